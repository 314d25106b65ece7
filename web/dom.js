// What every shev-dash page shares: elements built from parts (text is always text: a server
// string never becomes markup), and JSON from the API that says how to get in without a token.
"use strict";

// el("td", {className: "gap", title: "..."}, "text", child, ...): attributes are properties
// (or `style` as an object); children are nodes or text.
function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs)) {
    if (key === "style") Object.assign(node.style, value);
    else if (key === "dataset") Object.assign(node.dataset, value);
    else node[key] = value;
  }
  node.append(...children.flat(Infinity).filter(c => c !== null && c !== undefined).map(c => c instanceof Node ? c : String(c)));
  return node;
}

function fill(node, ...children) { node.replaceChildren(...children.flat(Infinity)); return node; }

class NoToken extends Error {}

async function getJSON(url) {
  const r = await fetch(url);
  if (r.status === 401) throw new NoToken(url);
  if (!r.ok) throw new Error(`${url}: ${r.status}`);
  return r.json();
}

// A page opened without the token says how to get in, instead of failing silently.
window.addEventListener("unhandledrejection", event => {
  if (!(event.reason instanceof NoToken)) return;
  fill(document.querySelector("main"), el("h2", {}, "A token is needed"),
    el("p", {}, "This rig answers only browsers that carry its token. Open the URL that ",
      el("code", {}, "shev-dash serve"), " printed when it started (it has ", el("code", {}, "?token=..."),
      " in it), or read the token from ", el("code", {}, "<data-dir>/token"), ". A view URL watches without driving."));
});

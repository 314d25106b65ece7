// What every shev-dash page shares: elements built from parts (text is always text: a server
// string never becomes markup), and JSON from the API that says how to get in without a token.
// The token the page was opened with (`?token=`) goes with each of its own requests: a header
// on fetches, the query on links, sockets and downloads. The rig never puts a token in a
// cookie (a browser sends a cookie to every port of the host, other servers' included).
"use strict";

const TOKEN = new URLSearchParams(location.search).get("token");

// `url` with the page's token, if it is one of the rig's own: this origin, or `rigOrigins`
// (the live dashboard's, which /api/health names). Any other address is left as it is.
const rigOrigins = new Set([location.origin]);
function withToken(url) {
  const target = new URL(url, location.href);
  if (!TOKEN || !rigOrigins.has(target.origin) || target.searchParams.has("token")) return target.href;
  target.searchParams.set("token", TOKEN);
  return target.href;
}

// fetch() of one of the rig's own addresses, with the token as a header
function api(url, options = {}) {
  const headers = new Headers(options.headers || {});
  if (TOKEN) headers.set("Authorization", `Bearer ${TOKEN}`);
  return fetch(url, {...options, headers});
}

// the address of one of this origin's websockets, with the token
function socketURL(path) { return withToken(path).replace(/^http/, "ws"); }

// the links the page came with (its menu) carry the token too; those it builds do (`el`)
for (const link of document.querySelectorAll("a[href]")) link.href = withToken(link.href);

// el("td", {className: "gap", title: "..."}, "text", child, ...): attributes are properties
// (or `style` as an object); children are nodes or text.
function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs)) {
    if (key === "href") node.href = withToken(value);
    else if (key === "style") Object.assign(node.style, value);
    else if (key === "dataset") Object.assign(node.dataset, value);
    else node[key] = value;
  }
  node.append(...children.flat(Infinity).filter(c => c !== null && c !== undefined).map(c => c instanceof Node ? c : String(c)));
  return node;
}

function fill(node, ...children) { node.replaceChildren(...children.flat(Infinity)); return node; }

class NoToken extends Error {}

async function getJSON(url) {
  const r = await api(url);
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

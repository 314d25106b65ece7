// shev-dash: what viser's page lacks for a driving rig, added to it when served (dashboard.py).
// - The arrow keys (and Home, End, PageUp, PageDown) drive the Accelerator pedal wherever the
//   focus is not on another control: the first press counts, no click on the slider first.
// - While this browser drives, its pedal sliders also go straight to the API's pedal socket.
// - The dashboard draws no 3-D scene, so viser's "Software WebGL rendering detected" notice is
//   moot: it is closed when it shows (in its first 30 s), and nothing else is touched.
// - The instrument panel arrives as keyframes and deltas (instruments.py's PanelStream), each an
//   inert <template> in an HTML element of its own; it is rebuilt here and shown in one element
//   beside the keyframe's, changed in place (text and attributes only), so the browser repaints
//   what moved, not the whole panel.
(() => {
  const PEDAL_KEYS = new Set(["ArrowUp", "ArrowDown", "ArrowLeft", "ArrowRight", "Home", "End", "PageUp", "PageDown"]);

  function pedalThumb(name) {  // viser's slider thumbs carry no name: the one on the label's row
    const labels = [...document.querySelectorAll("label, p, span, div")].filter(
      (x) => x.childElementCount === 0 && x.textContent.trim() === name);
    for (const label of labels) {
      for (let box = label.parentElement; box; box = box.parentElement) {
        const thumb = box.querySelector("[role=slider]");
        if (thumb) return thumb;
      }
    }
    return null;
  }

  const disabled = (thumb) => thumb.getAttribute("aria-disabled") === "true" || !!thumb.closest("[data-disabled]");
  const pedals = {Accelerator: null, Brake: null};
  function findPedals() {
    for (const name in pedals) if (!pedals[name] || !pedals[name].isConnected) pedals[name] = pedalThumb(name);
    return pedals.Accelerator && pedals.Brake && !disabled(pedals.Accelerator);  // whether this browser drives
  }

  document.addEventListener("keydown", (event) => {
    if (!PEDAL_KEYS.has(event.key) || event.altKey || event.ctrlKey || event.metaKey) return;
    const focused = document.activeElement;
    if (focused && focused !== document.body &&
        focused.closest("input, textarea, select, [role=slider], [role=tab], [role=listbox], [role=option], [contenteditable]")) return;
    if (!findPedals()) return;
    const thumb = pedals.Accelerator;
    event.preventDefault();
    event.stopPropagation();
    thumb.focus();
    thumb.dispatchEvent(new KeyboardEvent("keydown", {key: event.key, code: event.code, bubbles: true, cancelable: true}));
  }, true);

  // While this browser drives, each move of a pedal slider (key or pointer) also goes straight
  // to the API's pedal socket, as the /drive page sends (the token is the page's cookie):
  // viser's own path takes 50-150 ms to reach the car, the socket a few ms. viser's copy of the
  // same move follows and is set aside while the direct one is fresh (dashboard.py).
  const apiPort = (window.SHEV_DASH || {}).apiPort;
  let pedalSocket = null;
  if (apiPort) {
    setInterval(() => {  // open while this browser drives (a watcher's page never asks)
      if (pedalSocket && pedalSocket.readyState <= WebSocket.OPEN) return;
      if (findPedals()) {
        pedalSocket = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.hostname}:${apiPort}/api/pedals/ws`);
      }
    }, 200);
  }
  let userMovedAt = -Infinity;  // only the user's moves are sent, not the server's display of another driver's
  for (const type of ["keydown", "pointerdown", "pointermove"]) {
    document.addEventListener(type, (event) => {
      if (type !== "pointermove" || event.buttons) userMovedAt = performance.now();
    }, true);
  }
  new MutationObserver((changes) => {
    if (performance.now() - userMovedAt > 1000 || !pedalSocket || pedalSocket.readyState !== WebSocket.OPEN) return;
    if (!findPedals()) return;
    const {Accelerator: accelerator, Brake: brake} = pedals;
    if (!changes.some((change) => change.target === accelerator || change.target === brake)) return;
    pedalSocket.send(JSON.stringify({accelerator: Number(accelerator.getAttribute("aria-valuenow")),
                                     brake: Number(brake.getAttribute("aria-valuenow"))}));
  }).observe(document.body, {attributes: true, attributeFilter: ["aria-valuenow"], subtree: true});

  const NUMBER = /(-?[0-9]+(?:\.[0-9]+)?)/;  // instruments.py's NUMBER
  let keyframe = null;  // {key, parts} of the last keyframe
  let shown = null;  // the panel as shown, beside viser's keyframe element

  function morph(into, wanted) {
    const have = [...into.childNodes], want = [...wanted.childNodes];
    want.forEach((node, i) => {
      const old = have[i];
      if (!old) into.appendChild(node);
      else if (old.nodeType !== node.nodeType || old.nodeName !== node.nodeName) into.replaceChild(node, old);
      else if (node.nodeType === Node.TEXT_NODE) { if (old.nodeValue !== node.nodeValue) old.nodeValue = node.nodeValue; }
      else if (node.nodeType === Node.ELEMENT_NODE) {
        for (const {name, value} of node.attributes) if (old.getAttribute(name) !== value) old.setAttribute(name, value);
        for (const {name} of [...old.attributes]) if (!node.hasAttribute(name)) old.removeAttribute(name);
        morph(old, node);
      }
    });
    for (let i = have.length - 1; i >= want.length; i--) have[i].remove();
  }

  function show(numbers) {
    const parts = keyframe.parts.slice();
    for (const [i, number] of Object.entries(numbers)) parts[2 * Number(i) + 1] = number;
    const wanted = document.createElement("template");
    wanted.innerHTML = parts.join("");
    morph(shown, wanted.content);
  }

  function received(message) {
    if (message.classList.contains("shev-panel-keyframe")) {
      keyframe = {key: message.dataset.key, parts: message.dataset.html.split(NUMBER)};
      if (!shown || !shown.isConnected) {
        shown = document.createElement("div");
        shown.className = "shev-panel-shown";
        message.parentElement.after(shown);
      }
      show({});
    } else if (keyframe && shown && keyframe.key === message.dataset.key) {
      show(JSON.parse(message.dataset.numbers));
    }  // a delta ahead of its keyframe: the keyframe follows it
  }

  const PANEL_MESSAGES = "template.shev-panel-keyframe, template.shev-panel-delta";
  new MutationObserver((changes) => {
    for (const change of changes) {
      for (const node of change.addedNodes) {  // a new message, or a new element holding one
        if (node.nodeType !== Node.ELEMENT_NODE) continue;
        if (node.matches(PANEL_MESSAGES)) received(node);
        else node.querySelectorAll(PANEL_MESSAGES).forEach(received);
      }
    }
  }).observe(document.body, {childList: true, subtree: true});

  const notices = setInterval(() => {
    for (const notice of document.querySelectorAll(".mantine-Notification-root")) {
      if (notice.textContent.includes("Software WebGL rendering detected")) {
        notice.querySelector("button")?.click();
        clearInterval(notices);
      }
    }
  }, 250);
  setTimeout(() => clearInterval(notices), 30000);
})();

// shev-dash: what viser's page lacks for a driving rig, added to it when served (dashboard.py).
// - The arrow keys (and Home, End, PageUp, PageDown) drive the Accelerator pedal wherever the
//   focus is not on another control: the first press counts, no click on the slider first.
// - While this browser drives, its pedal sliders also go straight to the API's pedal socket.
// - The dashboard draws no 3-D scene, so viser's "Software WebGL rendering detected" notice is
//   moot: it is closed when it shows (in its first 30 s). Nor does it need viser's 3-D canvas,
//   which renders a frame at each message that is not for the controls alone, and where WebGL
//   is software each frame holds the page's main thread 20-50 ms on the GPU process (its pixels
//   read back for compositing): a key press then waited 10 ms at the median, 35 ms at worst,
//   before its handler ran. Once viser counts this browser as connected (the first panel has
//   come), the canvas's WebGL context is released; three.js draws nothing on a lost context.
// - The instrument panel arrives as keyframes and deltas (instruments.py's PanelStream), each an
//   inert <template> in an HTML element of its own; it is rebuilt here and shown in one element
//   beside the keyframe's, changed in place (text and attributes only), so the browser repaints
//   what moved, not the whole panel.
// - The plots come on a socket of their own (plotstream.py: a keyframe, then only new points)
//   and are drawn here with the vendored uPlot into the places the dashboard leaves for them
//   (`div.shev-plot`), oscilloscope style: the newest point at x = 0.
(() => {
  // viser's WebGL contexts, as its canvas makes them (this script runs before viser's module)
  const sceneContexts = [];
  let sceneReleased = false;
  const getContext = HTMLCanvasElement.prototype.getContext;
  HTMLCanvasElement.prototype.getContext = function (kind, ...options) {
    const context = getContext.call(this, kind, ...options);
    if (context && (kind === "webgl2" || kind === "webgl") && !sceneContexts.includes(context)) {
      sceneContexts.push(context);
      if (sceneReleased) queueMicrotask(releaseScene);  // a canvas made again later goes the same way
    }
    return context;
  };
  function releaseScene() {
    sceneReleased = true;
    for (const context of sceneContexts) if (!context.isContextLost()) context.getExtension("WEBGL_lose_context")?.loseContext();
  }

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
    if (!event.isTrusted || !PEDAL_KEYS.has(event.key) || event.altKey || event.ctrlKey || event.metaKey) return;  // not our own copy below
    const focused = document.activeElement;
    if (focused && findPedals() && (focused === pedals.Accelerator || focused === pedals.Brake)) {
      sendKeyMove(focused, event.key);  // the slider handles the key itself; its value goes ahead
      return;
    }
    if (focused && focused !== document.body &&
        focused.closest("input, textarea, select, [role=slider], [role=tab], [role=listbox], [role=option], [contenteditable]")) return;
    if (!findPedals()) return;
    const thumb = pedals.Accelerator;
    event.preventDefault();
    event.stopPropagation();
    sendKeyMove(thumb, event.key);
    thumb.focus();
    thumb.dispatchEvent(new KeyboardEvent("keydown", {key: event.key, code: event.code, bubbles: true, cancelable: true}));
  }, true);

  // While this browser drives, each move of a pedal slider (key or pointer) also goes straight
  // to the API's pedal socket, as the /drive page sends (the token is the page's cookie):
  // viser's own path takes 50-150 ms to reach the car, the socket a few ms. viser's copy of the
  // same move follows and is set aside while the direct one is fresh (dashboard.py).
  const apiPort = window.SHEV_DASH.apiPort;
  let pedalSocket = null;
  if (apiPort) {
    setInterval(() => {  // open while this browser drives (a watcher's page never asks)
      if (pedalSocket && pedalSocket.readyState <= WebSocket.OPEN) return;
      if (findPedals()) {
        pedalSocket = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.hostname}:${apiPort}/api/pedals/ws`);
      }
    }, 200);
  }
  // A key's move is sent at the key press, before the slider has drawn it (10-15 ms on a busy
  // page): the value the slider will take (Mantine's: one step, kept within the range and
  // rounded to the step's decimals), for the keys it takes; the slider's own change follows
  // with the same value and is not sent again.
  const STEP = window.SHEV_DASH.pedalStep;  // dashboard.py's PEDAL_STEP
  const DECIMALS = (String(STEP).split(".")[1] || "").length;
  const KEY_MOVES = {ArrowUp: 1, ArrowRight: 1, ArrowDown: -1, ArrowLeft: -1};
  let echo = null;  // what a key press sent, until the slider's own change brings the same
  function sendPedals(accelerator, brake, fromKey) {
    const text = JSON.stringify({accelerator, brake});
    if (!fromKey && text === echo) { echo = null; return; }
    if (!pedalSocket || pedalSocket.readyState !== WebSocket.OPEN) return;
    pedalSocket.send(text);
    echo = fromKey ? text : null;
  }
  function sendKeyMove(thumb, key) {
    const value = (t) => Number(t.getAttribute("aria-valuenow"));
    const low = Number(thumb.getAttribute("aria-valuemin")), high = Number(thumb.getAttribute("aria-valuemax"));
    let next;
    if (key in KEY_MOVES) next = Number(Math.min(Math.max(value(thumb) + KEY_MOVES[key] * STEP, low), high).toFixed(DECIMALS));
    else if (key === "Home") next = low;
    else if (key === "End") next = high;
    else return;
    userMovedAt = performance.now();
    const isAccelerator = thumb === pedals.Accelerator;
    sendPedals(isAccelerator ? next : value(pedals.Accelerator), isAccelerator ? value(pedals.Brake) : next, true);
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
    sendPedals(Number(accelerator.getAttribute("aria-valuenow")), Number(brake.getAttribute("aria-valuenow")));
  }).observe(document.body, {attributes: true, attributeFilter: ["aria-valuenow"], subtree: true});

  // One display clock: the panel's numbers and the plots' points arrive apart (10 and 20 times
  // a second), and each change is a frame for the browser to lay out, paint and composite (in
  // software where there is no GPU); they are applied together, in at most 20 frames a second.
  const DISPLAY_MS = 50;
  const pending = new Set();  // what brings the display up to date, each once a frame
  let frameAt = -Infinity, frameAsked = false;
  function redraw(update) {
    pending.add(update);
    if (frameAsked) return;
    frameAsked = true;
    setTimeout(() => requestAnimationFrame(() => {
      frameAsked = false;
      frameAt = performance.now();
      const updates = [...pending];
      pending.clear();
      for (const update of updates) update();
    }), Math.max(0, DISPLAY_MS - (performance.now() - frameAt)));
  }

  const NUMBER = /(-?[0-9]+(?:\.[0-9]+)?)/;  // instruments.py's NUMBER
  let keyframe = null;  // {key, parts} of the last keyframe
  let shown = null;  // the panel as shown, beside viser's keyframe element
  let numbers = {};  // the newest delta's, by position in the keyframe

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

  function showPanel() {
    const parts = keyframe.parts.slice();
    for (const [i, number] of Object.entries(numbers)) parts[2 * Number(i) + 1] = number;
    const wanted = document.createElement("template");
    wanted.innerHTML = parts.join("");
    morph(shown, wanted.content);
  }

  function received(message) {
    if (!sceneReleased) releaseScene();  // a panel comes once viser has counted this browser in
    if (message.classList.contains("shev-panel-keyframe")) {
      keyframe = {key: message.dataset.key, parts: message.dataset.html.split(NUMBER)};
      if (!shown || !shown.isConnected) {
        shown = document.createElement("div");
        shown.className = "shev-panel-shown";
        message.parentElement.after(shown);
      }
      numbers = {};
      redraw(showPanel);
    } else if (keyframe && shown && keyframe.key === message.dataset.key) {
      numbers = JSON.parse(message.dataset.numbers);
      redraw(showPanel);
    }  // a delta ahead of its keyframe: the keyframe follows it
  }

  const PANEL_MESSAGES = "template.shev-panel-keyframe, template.shev-panel-delta";
  const PLOT_PLACES = "div.shev-plot";
  new MutationObserver((changes) => {
    let placed = false;
    for (const change of changes) {
      for (const node of change.addedNodes) {  // a new panel message, or a new element holding one
        if (node.nodeType !== Node.ELEMENT_NODE) continue;
        if (node.matches(PANEL_MESSAGES)) received(node);
        else node.querySelectorAll(PANEL_MESSAGES).forEach(received);
        placed ||= node.matches(PLOT_PLACES) || node.querySelector(PLOT_PLACES) !== null;
      }
    }
    if (placed && plots.layout) redraw(drawPlots);  // a plot's place shown (again): draw into it at once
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

  // ----- the plots ---------------------------------------------------------------------------
  const plots = {layout: null, t: [], series: {}, cycle: {t: [], v: [], lo: [], hi: []}, drawn: new Map()};
  const placeWidth = (place) => Math.max(place.clientWidth, 200);
  const PLOT_HEIGHT = window.SHEV_DASH.plotHeight;  // dashboard.py's PLOT_COLUMN_HEAD_H, PLOT_FRAME_H, PLOT_MIN_H
  // its share of its column's height (the window's, less the column's tab), less its title and legend
  const placeHeight = (place) => Math.max(
    Math.floor((window.innerHeight - PLOT_HEIGHT.columnHead) / Number(place.dataset.share) - PLOT_HEIGHT.frame), PLOT_HEIGHT.least);
  const fit = (place) => plots.drawn.get(place)?.setSize({width: placeWidth(place), height: placeHeight(place)});
  const resized = new ResizeObserver((entries) => { for (const {target} of entries) fit(target); });
  window.addEventListener("resize", () => { for (const place of plots.drawn.keys()) if (place.isConnected) fit(place); });

  function decode(buffer) {  // plotstream.py's wire format
    const view = new DataView(buffer);
    const length = view.getUint32(0, true);
    const header = JSON.parse(new TextDecoder().decode(new Uint8Array(buffer, 4, length)));
    let at = 4 + length;
    const take = (Kind, n) => {  // copied out: a float64 column after float32 ones may start unaligned
      const out = Array.from(new Kind(buffer.slice(at, at + n * Kind.BYTES_PER_ELEMENT)));
      at += n * Kind.BYTES_PER_ELEMENT;
      return out;
    };
    const n = header.points, m = header.cycle_points;
    const message = {header, t: take(Float64Array, n), series: {}, cycle: {}};
    for (const name of header.signals) message.series[name] = take(Float32Array, n);
    message.cycle.t = take(Float64Array, m);
    for (const key of ["v", "lo", "hi"]) message.cycle[key] = take(Float32Array, m);
    return message;
  }

  function receivedPoints(message) {
    const {header} = message;
    if (header.kind === "keyframe") {
      plots.layout = header.layout;
      plots.t = message.t;
      plots.series = message.series;
      plots.cycle = message.cycle;
    } else if (plots.layout) {
      plots.t.push(...message.t);
      for (const name of header.signals) plots.series[name].push(...message.series[name]);
      for (const key of ["t", "v", "lo", "hi"]) plots.cycle[key].push(...message.cycle[key]);
    } else return;  // a delta before any keyframe cannot happen: the socket starts with one
    const newest = plots.t.length ? plots.t[plots.t.length - 1] : 0;
    const oldest = newest - plots.layout.window_s;
    const drop = plots.t.findIndex((t) => t >= oldest);
    if (drop > 0) {
      plots.t.splice(0, drop);
      for (const name in plots.series) plots.series[name].splice(0, drop);
    }
    const dropCycle = plots.cycle.t.findIndex((t) => t >= oldest);
    if (dropCycle > 0) for (const key in plots.cycle) plots.cycle[key].splice(0, dropCycle);
    redraw(drawPlots);
  }

  const gap = (v) => (Number.isFinite(v) ? v : null);

  function relativeTimes() {  // x relative to the newest point, as an oscilloscope shows it
    const newest = plots.t.length ? plots.t[plots.t.length - 1] : 0;
    return {newest, x: plots.t.map((t) => t - newest)};
  }

  function plotData(spec, {newest, x}) {
    const own = spec.series.filter((s) => !s.signal.startsWith("cycle"));
    const points = [x, ...own.map((s) => plots.series[s.signal].map(gap))];
    if (!spec.ahead) return points;
    const cycle = [plots.cycle.t.map((t) => t - newest), plots.cycle.v.map(gap), plots.cycle.lo.map(gap), plots.cycle.hi.map(gap)];
    return uPlot.join([points, cycle]);  // one x for both: each series null where it has no point
  }

  function mountPlot(place, times) {
    const spec = plots.layout.plots[Number(place.dataset.plot)];
    const {window_s: windowS, preview_s: previewS} = plots.layout;
    const options = {
      legend: {live: false},  // the numbers are the panel's: a live legend is a layout each frame
      title: spec.title, width: placeWidth(place), height: placeHeight(place),
      scales: {x: {time: false, range: [-windowS, spec.ahead ? previewS : 0]}, y: {range: spec.range}},
      axes: [{size: 30}, {size: 50}],
      series: [{label: "t (s)"}, ...spec.series.map((s) => ({
        label: s.label, stroke: s.stroke, width: s.signal === "vehicle_speed_kmh" ? 2 : s.signal.startsWith("cycle_") ? 1 : 1.5,
        dash: s.signal === "cycle" ? [6, 4] : undefined, spanGaps: true, points: {show: false}}))],
    };
    place.replaceChildren();
    plots.drawn.set(place, new uPlot(options, plotData(spec, times), place));
    resized.observe(place);
  }

  function drawPlots() {
    if (!plots.layout) return;
    for (const [place, chart] of plots.drawn) {
      if (!place.isConnected) {
        resized.unobserve(place);
        chart.destroy();
        plots.drawn.delete(place);
      }
    }
    const times = relativeTimes();  // one x for every plot
    for (const place of document.querySelectorAll(PLOT_PLACES)) {
      const chart = plots.drawn.get(place);
      if (!chart) mountPlot(place, times);
      else chart.setData(plotData(plots.layout.plots[Number(place.dataset.plot)], times));
    }
  }

  const plotSocket = window.SHEV_DASH.plotSocket;
  function openPlots() {
    const socket = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}${plotSocket}`);
    socket.binaryType = "arraybuffer";
    socket.onmessage = (event) => receivedPoints(decode(event.data));
    socket.onclose = () => setTimeout(openPlots, 1000);  // the server restarted, or the network dropped: again
  }
  if (plotSocket) openPlots();
})();

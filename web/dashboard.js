// shev-dash: what viser's page lacks for a driving rig, added to it when served (dashboard.py).
// - The arrow keys (and Home, End, PageUp, PageDown) drive the Accelerator pedal wherever the
//   focus is not on another control: the first press counts, no click on the slider first;
//   with Shift they drive the Brake. M marks the present time (a bookmark: the Bookmark button).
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
// - A value typed into a number box reaches the car only when committed: on Enter or on
//   leaving the box, after its range check (its slider's); out of range or not a number, it
//   is refused on the spot, the box says why and the car keeps its value; Escape puts it
//   back. (viser sends a box's value at every keystroke: typing 1600 into the mass set 1, 16,
//   160, then 1600 kg, each applied and logged.)
// - The token this page was opened with (`?token=`) goes with each of its connections: viser's
//   websocket (its worker is told the address with the token), the plots' socket, the API's
//   pedal socket and the links to the API. The rig never puts a token in a cookie: a browser
//   sends a cookie to every port of the host, other local servers' included.
(() => {
  const TOKEN = new URLSearchParams(location.search).get("token");
  const apiPort = window.SHEV_DASH.apiPort;
  const rigOrigins = new Set([location.origin]);
  if (apiPort) rigOrigins.add(`${location.protocol}//${location.hostname}:${apiPort}`);
  function withToken(url) {  // `url` with the page's token, if it is one of the rig's own addresses
    const target = new URL(url, location.href);
    const origin = target.origin.replace(/^ws/, "http");
    if (!TOKEN || !rigOrigins.has(origin) || target.searchParams.has("token")) return target.href;
    target.searchParams.set("token", TOKEN);
    return target.href;
  }
  const socketURL = (host, path) => withToken(`${location.protocol === "https:" ? "wss" : "ws"}://${host}${path}`);

  // viser connects from a worker of its own, to the address the page tells it
  const postToWorker = Worker.prototype.postMessage;
  Worker.prototype.postMessage = function (message, ...rest) {
    if (message && message.type === "set_server" && typeof message.server === "string") {
      message = {...message, server: withToken(message.server)};
    }
    return postToWorker.call(this, message, ...rest);
  };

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
    const onPedal = focused && findPedals() && (focused === pedals.Accelerator || focused === pedals.Brake);
    if (onPedal && !(event.shiftKey && focused === pedals.Accelerator)) {  // (Shift on the accelerator: the brake)
      sendKeyMove(focused, event.key);  // the slider handles the key itself; its value goes ahead
      return;
    }
    if (!onPedal && focused && focused !== document.body &&
        focused.closest("input, textarea, select, [role=slider], [role=tab], [role=listbox], [role=option], [contenteditable]")) return;
    if (!findPedals()) return;
    const thumb = event.shiftKey ? pedals.Brake : pedals.Accelerator;  // Shift with the same keys: the brake
    event.preventDefault();
    event.stopPropagation();
    sendKeyMove(thumb, event.key);
    thumb.focus();
    thumb.dispatchEvent(new KeyboardEvent("keydown", {key: event.key, code: event.code, bubbles: true, cancelable: true}));
  }, true);

  document.addEventListener("keydown", (event) => {  // M: a bookmark at the present time (the Bookmark button's)
    if (!event.isTrusted || (event.key !== "m" && event.key !== "M") || event.altKey || event.ctrlKey || event.metaKey) return;
    const focused = document.activeElement;
    if (focused && focused !== document.body && focused.closest("input, textarea, select, [contenteditable]")) return;
    const button = [...document.querySelectorAll("button")].find((b) => b.textContent.trim() === "Bookmark (M)");
    if (button) { event.preventDefault(); button.click(); }
  }, true);

  // While this browser drives, each move of a pedal slider (key or pointer) also goes straight
  // to the API's pedal socket, as the /drive page sends (with the page's token):
  // viser's own path takes 50-150 ms to reach the car, the socket a few ms. viser's copy of the
  // same move follows and is set aside while the direct one is fresh (dashboard.py).
  let pedalSocket = null;
  if (apiPort) {
    setInterval(() => {  // open while this browser drives (a watcher's page never asks)
      if (pedalSocket && pedalSocket.readyState <= WebSocket.OPEN) return;
      if (findPedals()) {
        pedalSocket = new WebSocket(socketURL(`${location.hostname}:${apiPort}`, "/api/pedals/ws"));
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

  // ----- typed values apply when committed ------------------------------------------------------
  const NUMBER_BOX = "input.mantine-NumberInput-input";
  const DECIMAL = /^[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?$/;
  const typedFrom = new WeakMap();  // a box being typed into -> what it showed before
  let committing = false;  // our own input event, which React is to hear
  const setText = Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, "value").set;
  const isBox = (node) => node instanceof HTMLInputElement && node.matches(NUMBER_BOX);

  function rangeOf(box) {  // the slider's on the same row, where there is one
    for (let row = box.parentElement, up = 0; row && up < 5; row = row.parentElement, up++) {
      const thumb = row.querySelector("[role=slider]");
      if (thumb) return {min: Number(thumb.getAttribute("aria-valuemin")), max: Number(thumb.getAttribute("aria-valuemax"))};
    }
    return null;
  }

  function say(box, why) {  // beside the box, for a few seconds
    const row = box.closest(".mantine-NumberInput-root") || box.parentElement;
    let note = row.parentElement.querySelector(":scope > .shev-refused");
    if (!note) {
      note = document.createElement("div");
      note.className = "shev-refused";
      note.setAttribute("role", "alert");
      note.style.cssText = "color:#c92a2a;font-size:0.7rem;line-height:1.2;margin-top:2px";
      row.after(note);
    }
    note.textContent = why;
    box.setAttribute("aria-invalid", "true");
    box.title = why;
    clearTimeout(note.hideTimer);
    note.hideTimer = setTimeout(() => { note.remove(); box.removeAttribute("aria-invalid"); box.title = ""; }, 5000);
  }

  function commit(box) {
    if (!typedFrom.has(box)) return;
    const before = typedFrom.get(box);
    typedFrom.delete(box);
    const text = box.value.trim();
    const range = rangeOf(box);
    let why = null;
    if (!DECIMAL.test(text)) why = `${JSON.stringify(text)} is not a number: the car keeps ${before}`;
    else if (range && (Number(text) < range.min || Number(text) > range.max)) {
      why = `${text} is outside ${range.min} to ${range.max}: the car keeps ${before}`;
    }
    if (why) {
      setText.call(box, before);  // React never heard the keystrokes: its value is still this one
      say(box, why);
      return;
    }
    committing = true;
    try { box.dispatchEvent(new Event("input", {bubbles: true})); } finally { committing = false; }
  }

  document.addEventListener("beforeinput", (event) => {  // what the box shows before the first keystroke changes it
    if (event.isTrusted && isBox(event.target) && !typedFrom.has(event.target)) typedFrom.set(event.target, event.target.value);
  }, true);
  document.addEventListener("input", (event) => {
    if (committing || !event.isTrusted || !isBox(event.target)) return;
    event.stopImmediatePropagation();  // held here: viser would send each keystroke
    if (!typedFrom.has(event.target)) typedFrom.set(event.target, "");
  }, true);
  document.addEventListener("change", (event) => {  // the browser's own, on leaving a changed box: React would take it
    if (!committing && isBox(event.target)) event.stopImmediatePropagation();
  }, true);
  document.addEventListener("keydown", (event) => {
    if (!isBox(event.target) || !typedFrom.has(event.target)) return;
    if (event.key === "Enter") { event.preventDefault(); commit(event.target); }
    else if (event.key === "Escape") { setText.call(event.target, typedFrom.get(event.target)); typedFrom.delete(event.target); }
  }, true);
  document.addEventListener("focusout", (event) => { if (isBox(event.target)) commit(event.target); }, true);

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
  const carryToken = (link) => { link.href = withToken(link.href); };  // the Logs folder's links to the API
  new MutationObserver((changes) => {
    let placed = false;
    for (const change of changes) {
      for (const node of change.addedNodes) {  // a new panel message, or a new element holding one
        if (node.nodeType !== Node.ELEMENT_NODE) continue;
        if (node.matches("a[href]")) carryToken(node);
        else node.querySelectorAll("a[href]").forEach(carryToken);
        if (node.matches(PANEL_MESSAGES)) received(node);
        else node.querySelectorAll(PANEL_MESSAGES).forEach(received);
        placed ||= node.matches(PLOT_PLACES) || node.querySelector(PLOT_PLACES) !== null;
      }
    }
    if (placed) { openPlots(); if (plots.layout) redraw(drawPlots); }  // a plot's place shown (again): draw into it at once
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
  // The layout (plotstream.py's keyframe) lists the plots: each its kind, window, series (signal,
  // label, unit, stroke) and axes (a unit each, a fixed range or none: automatic); the points
  // come in groups, one per window length, each with its own times.
  const plots = {feed: null, layout: null, groups: {}, cycle: {t: [], v: [], lo: [], hi: []}, marks: [], drawn: new Map()};
  const placeWidth = (place) => Math.max(place.clientWidth, 200);
  const PLOT_HEIGHT = window.SHEV_DASH.plotHeight;  // layout.py's PLOT_COLUMN_HEAD_H, PLOT_FRAME_H, PLOT_MIN_H
  // its share of its column's height (the window's, less the column's tab), less its title and legend
  const placeHeight = (place) => Math.max(
    Math.floor((window.innerHeight - PLOT_HEIGHT.columnHead) / Number(place.dataset.share) - PLOT_HEIGHT.frame), PLOT_HEIGHT.least);
  const fit = (place) => plots.drawn.get(place)?.setSize?.({width: placeWidth(place), height: placeHeight(place)});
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
    const groups = header.groups.map((g) => {
      const out = {window_s: g.window_s, t: take(Float64Array, g.points), series: {}};
      for (const name of g.signals) out.series[name] = take(Float32Array, g.points);
      return out;
    });
    const m = header.cycle_points, cycle = {t: take(Float64Array, m)};
    for (const key of ["v", "lo", "hi"]) cycle[key] = take(Float32Array, m);
    return {header, groups, cycle};
  }

  function receivedPoints(message) {
    const {header} = message;
    if (header.kind === "keyframe") {
      const layoutChanged = JSON.stringify(header.layout) !== JSON.stringify(plots.layout);
      plots.layout = header.layout;
      plots.groups = Object.fromEntries(message.groups.map((g) => [g.window_s, g]));
      plots.cycle = message.cycle;
      plots.marks = header.marks;
      if (layoutChanged) for (const [place, chart] of plots.drawn) { chart.destroy(); plots.drawn.delete(place); }
    } else if (plots.layout) {
      for (const g of message.groups) {
        const mine = plots.groups[g.window_s];
        if (!mine) continue;
        mine.t.push(...g.t);
        for (const name in g.series) mine.series[name].push(...g.series[name]);
      }
      for (const key of ["t", "v", "lo", "hi"]) plots.cycle[key].push(...message.cycle[key]);
      plots.marks.push(...header.marks);
    } else return;  // a delta before any keyframe cannot happen: the socket starts with one
    let widest = 0;
    for (const g of Object.values(plots.groups)) {
      widest = Math.max(widest, g.window_s);
      const newest = g.t.length ? g.t[g.t.length - 1] : 0;
      const drop = g.t.findIndex((t) => t >= newest - g.window_s);
      if (drop > 0) {
        g.t.splice(0, drop);
        for (const name in g.series) g.series[name].splice(0, drop);
      }
    }
    const newest = newestTime();
    const dropCycle = plots.cycle.t.findIndex((t) => t >= newest - widest);
    if (dropCycle > 0) for (const key in plots.cycle) plots.cycle[key].splice(0, dropCycle);
    plots.marks = plots.marks.filter(([t]) => t >= newest - widest);
    redraw(drawPlots);
  }

  function newestTime() {
    let newest = 0;
    for (const g of Object.values(plots.groups)) if (g.t.length) newest = Math.max(newest, g.t[g.t.length - 1]);
    return newest;
  }

  const gap = (v) => (Number.isFinite(v) ? v : null);

  function timeData(spec) {  // x relative to the newest point, as an oscilloscope shows it
    const g = plots.groups[spec.window_s] || {t: [], series: {}};
    const newest = g.t.length ? g.t[g.t.length - 1] : newestTime();
    const points = [g.t.map((t) => t - newest), ...spec.series.map((s) => (g.series[s.signal] || []).map(gap))];
    if (!spec.cycle) return points;
    const cycle = [plots.cycle.t.map((t) => t - newest), plots.cycle.v.map(gap), plots.cycle.lo.map(gap), plots.cycle.hi.map(gap)];
    return uPlot.join([points, cycle]);  // one x for both: each series null where it has no point
  }

  function markLines(spec) {  // the bookmarks within the plot's window: a dashed line and the note
    return {
      draw: [(u) => {
        const g = plots.groups[spec.window_s];
        const newest = g && g.t.length ? g.t[g.t.length - 1] : newestTime();
        const {ctx} = u, {top, height} = u.bbox;
        ctx.save();
        ctx.strokeStyle = "#7048e8";
        ctx.fillStyle = "#7048e8";
        ctx.setLineDash([4, 3]);
        ctx.font = `${11 * devicePixelRatio}px system-ui, sans-serif`;
        for (const [t, note] of plots.marks) {
          const x = u.valToPos(t - newest, "x", true);
          if (!(x >= u.bbox.left && x <= u.bbox.left + u.bbox.width)) continue;
          ctx.beginPath(); ctx.moveTo(x, top); ctx.lineTo(x, top + height); ctx.stroke();
          if (note) ctx.fillText(note, x + 3 * devicePixelRatio, top + 12 * devicePixelRatio);
        }
        ctx.restore();
      }],
    };
  }

  function mountTimePlot(place, spec) {
    const units = spec.axes.map((a) => a.unit);
    const scales = {x: {time: false, range: [-spec.window_s, spec.cycle ? plots.layout.preview_s : 0]}};
    for (const axis of spec.axes) scales[axis.unit] = axis.range ? {range: axis.range} : {auto: true};
    const axes = [{size: 30}, ...spec.axes.map((axis, k) => ({
      scale: axis.unit, label: axis.unit === "-" ? "" : axis.unit, labelSize: 14, size: 52, side: k === 0 ? 3 : 1,
      grid: {show: k === 0}}))];
    const series = [{label: "t (s)"}, ...spec.series.map((s) => ({
      label: s.label, stroke: s.stroke, scale: s.unit, width: s.signal === "vehicle_speed_kmh" ? 2 : 1.5,
      spanGaps: true, points: {show: false}}))];
    if (spec.cycle) {
      const unit = units[0];
      series.push({label: "cycle km/h", stroke: "#ff7f0e", scale: unit, dash: [6, 4], width: 1, spanGaps: true, points: {show: false}},
                  {label: "EPA band low", stroke: "#b8b8b8", scale: unit, width: 1, spanGaps: true, points: {show: false}},
                  {label: "high (2 mph, 1 s)", stroke: "#b8b8b8", scale: unit, width: 1, spanGaps: true, points: {show: false}});
    }
    const options = {
      legend: {live: false},  // the numbers are the panel's: a live legend is a layout each frame
      title: spec.title, width: placeWidth(place), height: placeHeight(place), scales, axes, series, hooks: markLines(spec),
    };
    place.replaceChildren();
    return new uPlot(options, timeData(spec), place);
  }

  // The XY plot: the engine's operating points of the last window over its map (mc/engine_map.py)
  function mountXYPlot(place, spec) {
    place.replaceChildren();
    const title = document.createElement("div");
    title.className = "u-title";
    title.textContent = spec.title;
    const drawnTitle = document.querySelector(".uplot .u-title");  // the time plots' look, which the page's styles set
    if (drawnTitle) title.style.font = getComputedStyle(drawnTitle).font;
    const canvas = document.createElement("canvas");
    place.append(title, canvas);
    const chart = {
      setSize({width, height}) { canvas.width = width * devicePixelRatio; canvas.height = height * devicePixelRatio;
        canvas.style.width = `${width}px`; canvas.style.height = `${height}px`; this.draw(); },
      destroy() { place.replaceChildren(); },
      draw() { drawXY(canvas, spec); },
      setData() { this.draw(); },
    };
    chart.setSize({width: placeWidth(place), height: placeHeight(place)});
    return chart;
  }

  function drawXY(canvas, spec) {
    const map = spec.map, ctx = canvas.getContext("2d"), r = devicePixelRatio;
    const W = canvas.width, H = canvas.height, left = 52 * r, bottom = 30 * r, top = 8 * r, right = 10 * r;
    const [x0, x1] = map.x_range, [y0, y1] = map.y_range;
    const px = (x) => left + (x - x0) / (x1 - x0) * (W - left - right);
    const py = (y) => H - bottom - (y - y0) / (y1 - y0) * (H - top - bottom);
    ctx.clearRect(0, 0, W, H);
    ctx.font = `${10 * r}px system-ui, sans-serif`;
    ctx.strokeStyle = "#ddd"; ctx.fillStyle = "#555"; ctx.lineWidth = r;
    for (let k = 0; k <= 4; k++) {
      const x = x0 + (x1 - x0) * k / 4, y = y0 + (y1 - y0) * k / 4;
      ctx.beginPath(); ctx.moveTo(px(x), top); ctx.lineTo(px(x), H - bottom); ctx.stroke();
      ctx.beginPath(); ctx.moveTo(left, py(y)); ctx.lineTo(W - right, py(y)); ctx.stroke();
      ctx.textAlign = k === 0 ? "left" : k === 4 ? "right" : "center";  // the end ticks stay inside
      ctx.fillText(x.toFixed(0), px(x), H - bottom + 12 * r);
      ctx.textAlign = "right";
      ctx.fillText(y.toFixed(0), left - 4 * r, py(y) + 3 * r);
    }
    ctx.textAlign = "center";  // the units as the time plots have them: under the x axis, beside the y axis
    ctx.fillText(`${map.x_unit}`, (left + W - right) / 2, H - 4 * r);
    ctx.save();
    ctx.translate(10 * r, (top + H - bottom) / 2);
    ctx.rotate(-Math.PI / 2);
    ctx.fillText(`${map.y_unit}`, 0, 0);
    ctx.restore();
    ctx.textAlign = "left";
    const polyline = ([xs, ys], stroke, width, dash = []) => {
      ctx.beginPath(); ctx.strokeStyle = stroke; ctx.lineWidth = width * r; ctx.setLineDash(dash);
      xs.forEach((x, k) => (k ? ctx.lineTo(px(x), py(ys[k])) : ctx.moveTo(px(x), py(ys[k]))));
      ctx.stroke(); ctx.setLineDash([]);
    };
    for (const contour of map.contours) {
      for (const line of contour.lines) polyline(line, "#9bb7d4", 1);
      const [xs, ys] = contour.lines[0], mid = Math.floor(xs.length / 2);
      ctx.fillStyle = "#5b7fa6"; ctx.fillText(contour.label, px(xs[mid]) + 2 * r, py(ys[mid]) - 2 * r);
    }
    polyline(map.full_load, "#444", 1.5);
    polyline(map.line, "#2ca02c", 2, [6 * r, 3 * r]);
    const g = plots.groups[spec.window_s];
    if (!g) return;
    const xs = g.series[spec.series[0].signal] || [], ys = g.series[spec.series[1].signal] || [];
    ctx.fillStyle = "rgba(214, 39, 40, 0.35)";
    for (let k = 0; k < xs.length; k++) {
      if (!Number.isFinite(xs[k]) || !Number.isFinite(ys[k]) || ys[k] <= 0) continue;
      ctx.beginPath(); ctx.arc(px(xs[k]), py(ys[k]), 2 * r, 0, 2 * Math.PI); ctx.fill();
    }
    const last = xs.length - 1;
    if (last >= 0 && Number.isFinite(xs[last]) && Number.isFinite(ys[last])) {
      ctx.fillStyle = "#b00020"; ctx.beginPath(); ctx.arc(px(xs[last]), py(ys[last]), 4 * r, 0, 2 * Math.PI); ctx.fill();
    }
  }

  function mountPlot(place) {
    const spec = plots.layout.plots[Number(place.dataset.plot)];
    if (!spec) return;
    const chart = spec.kind === "xy" ? mountXYPlot(place, spec) : mountTimePlot(place, spec);
    plots.drawn.set(place, chart);
    resized.observe(place);
  }

  function drawPlots() {
    if (!plots.layout) return;
    for (const [place, chart] of plots.drawn) {
      if (!place.isConnected || place.dataset.feed !== plots.feed) {
        resized.unobserve(place);
        chart.destroy();
        plots.drawn.delete(place);
      }
    }
    for (const place of document.querySelectorAll(PLOT_PLACES)) {
      if (place.dataset.feed !== plots.feed) continue;
      const chart = plots.drawn.get(place);
      const spec = plots.layout.plots[Number(place.dataset.plot)];
      if (!chart) mountPlot(place);
      else if (spec && spec.kind === "xy") chart.draw();
      else if (spec) chart.setData(timeData(spec));
    }
  }

  // the plot socket of this browser's layout (the places name its feed); again when the
  // layout changes, the server restarts or the network drops
  const plotSocket = window.SHEV_DASH.plotSocket;
  let plotConnection = null;
  function openPlots() {
    const place = document.querySelector(`${PLOT_PLACES}[data-feed]`);
    const feed = place ? place.dataset.feed : null;
    if (!feed || (plotConnection && plots.feed === feed && plotConnection.readyState <= WebSocket.OPEN)) return;
    if (plotConnection) { plotConnection.onclose = null; plotConnection.close(); }
    plots.feed = feed;
    plots.layout = null;
    const socket = new WebSocket(socketURL(location.host, `${plotSocket}?feed=${encodeURIComponent(feed)}`));
    socket.binaryType = "arraybuffer";
    socket.onmessage = (event) => { if (plots.feed === feed) receivedPoints(decode(event.data)); };
    socket.onclose = () => { if (plotConnection === socket) plotConnection = null; };
    plotConnection = socket;
  }
  if (plotSocket) setInterval(openPlots, 250);
})();

// Real pedals for shev-dash: read a device through the Gamepad API, calibrate each pedal,
// keep the mapping in this browser, and send both pedals to /api/pedals/ws at 50 Hz.
"use strict";

const SEND_MS = 20;
const PEDALS = ["accelerator", "brake"];
// W3C standard mapping: right trigger buttons[7], left trigger buttons[6]
const STANDARD = {accelerator: {kind: "button", index: 7, min: 0, max: 1, invert: false, deadzone: 0.02},
                  brake: {kind: "button", index: 6, min: 0, max: 1, invert: false, deadzone: 0.02}};
const keys = {accelerator: false, brake: false};
let socket = null, sent = 0, lastRate = performance.now(), calibrating = null;

function storageKey(pad) { return "shev-dash-pedals:" + pad.id; }

function mappingFor(pad) {
  const saved = localStorage.getItem(storageKey(pad));
  if (saved) return JSON.parse(saved);
  return JSON.parse(JSON.stringify(STANDARD));  // any device starts from the standard triggers
}

function saveMapping(pad, mapping) { localStorage.setItem(storageKey(pad), JSON.stringify(mapping)); }

function raw(pad, input) {
  if (input.kind === "axis") return pad.axes[input.index] ?? 0;
  const button = pad.buttons[input.index];
  return button ? (typeof button === "object" ? button.value : button) : 0;
}

function normalise(value, input) {
  const span = input.max - input.min;
  let x = span ? (value - input.min) / span : 0;
  x = Math.min(Math.max(x, 0), 1);
  if (input.invert) x = 1 - x;
  if (x < input.deadzone) return 0;
  return Math.min((x - input.deadzone) / (1 - input.deadzone), 1);
}

function selectedPad() {
  const index = document.getElementById("device").value;
  if (index === "") return null;
  return (navigator.getGamepads ? navigator.getGamepads() : [])[Number(index)] || null;
}

function readPedals() {
  const pad = selectedPad();
  if (!pad) return {accelerator: keys.accelerator ? 1 : 0, brake: keys.brake ? 1 : 0};
  const mapping = mappingFor(pad);
  if (calibrating) {
    const input = mapping[calibrating.pedal], value = raw(pad, input);
    calibrating.lo = Math.min(calibrating.lo, value);
    calibrating.hi = Math.max(calibrating.hi, value);
  }
  return Object.fromEntries(PEDALS.map(p => [p, normalise(raw(pad, mapping[p]), mapping[p])]));
}

function listDevices() {
  const select = document.getElementById("device"), chosen = select.value;
  const pads = navigator.getGamepads ? [...navigator.getGamepads()].filter(Boolean) : [];
  fill(select, el("option", {value: ""}, "keyboard"),
    pads.map(p => el("option", {value: String(p.index)}, `${p.id} (${p.mapping || "no standard mapping"})`)));
  if (pads.some(p => String(p.index) === chosen)) select.value = chosen;
  else if (pads.length) select.value = String(pads[0].index);
  buildTable();
}

function buildTable() {
  const table = document.getElementById("pedals"), pad = selectedPad();
  table.querySelectorAll("tr.pedal").forEach(r => r.remove());
  for (const pedal of PEDALS) {
    const row = document.createElement("tr");
    row.className = "pedal";
    row.id = "row-" + pedal;
    if (!pad) {
      row.append(el("td", {}, pedal), el("td", {colSpan: 6}, `${pedal === "accelerator" ? "↑" : "↓"} key`),
                 el("td", {className: "value"}, "0.00"));
    } else {
      const m = mappingFor(pad)[pedal];
      const number = (className, value, extra = {}) => el("input", {className, type: "number", value: String(value), ...extra});
      row.append(el("td", {}, pedal),
        el("td", {}, el("select", {className: "kind"}, el("option", {value: "button"}, "button"), el("option", {value: "axis"}, "axis")),
           number("index", m.index, {min: "0", max: "31"})),
        el("td", {}, number("min", m.min, {step: "0.01"})), el("td", {}, number("max", m.max, {step: "0.01"})),
        el("td", {}, el("input", {className: "invert", type: "checkbox", checked: m.invert})),
        el("td", {}, number("deadzone", m.deadzone, {min: "0", max: "0.5", step: "0.01"})),
        el("td", {}, el("button", {className: "calibrate"}, "calibrate")), el("td", {className: "value"}, "0.00"));
      row.querySelector(".kind").value = m.kind;
      row.addEventListener("change", () => {
        const mapping = mappingFor(pad);
        mapping[pedal] = {kind: row.querySelector(".kind").value, index: Number(row.querySelector(".index").value),
                          min: Number(row.querySelector(".min").value), max: Number(row.querySelector(".max").value),
                          invert: row.querySelector(".invert").checked,
                          deadzone: Math.min(Math.max(Number(row.querySelector(".deadzone").value), 0), 0.5)};
        saveMapping(pad, mapping);
      });
      row.querySelector(".calibrate").addEventListener("click", () => calibrate(pad, pedal));
    }
    table.appendChild(row);
  }
}

function calibrate(pad, pedal) {
  // press the pedal through its whole travel within three seconds; min and max are what it reached
  calibrating = {pedal, lo: Infinity, hi: -Infinity};
  document.getElementById("link").textContent = `calibrating ${pedal}: press it fully and release it…`;
  setTimeout(() => {
    const mapping = mappingFor(pad), input = mapping[pedal];
    if (calibrating.hi > calibrating.lo) { input.min = calibrating.lo; input.max = calibrating.hi; }
    calibrating = null;
    saveMapping(pad, mapping);
    buildTable();
    document.getElementById("link").textContent = socket && socket.readyState === 1 ? "driving" : "not connected";
  }, 3000);
}

function connect() {
  socket = new WebSocket(socketURL("/api/pedals/ws"));
  let opened = false;
  socket.onopen = () => { opened = true; document.getElementById("link").textContent = "driving"; };
  socket.onmessage = event => {
    const reply = JSON.parse(event.data);
    if (reply.error) document.getElementById("link").textContent = "refused: " + reply.error;
  };
  socket.onclose = event => {
    // a refused handshake never opens (the browser reports code 1006, not the server's reason)
    const why = opened ? "disconnected" : "refused: this page has no control (open it through the URL with the token)";
    document.getElementById("link").textContent = why + "; retrying…";
    setTimeout(connect, 1000);
  };
}

function tick() {
  const values = readPedals();
  for (const pedal of PEDALS) {
    const cell = document.querySelector(`#row-${pedal} .value`);
    if (cell) cell.textContent = values[pedal].toFixed(2);
  }
  if (socket && socket.readyState === 1) {
    socket.send(JSON.stringify(values));
    sent += 1;
  }
  const now = performance.now();
  if (now - lastRate >= 1000) {
    document.getElementById("rate").textContent = `${Math.round(sent * 1000 / (now - lastRate))} samples/s sent`;
    sent = 0;
    lastRate = now;
  }
}

window.addEventListener("gamepadconnected", listDevices);
window.addEventListener("gamepaddisconnected", listDevices);
document.getElementById("device").addEventListener("change", buildTable);
for (const [key, pedal] of [["ArrowUp", "accelerator"], ["ArrowDown", "brake"]]) {
  window.addEventListener("keydown", e => { if (e.key === key) { keys[pedal] = true; e.preventDefault(); } });
  window.addEventListener("keyup", e => { if (e.key === key) keys[pedal] = false; });
}
fetch("/api/health").then(r => r.json()).then(h => {
  const link = document.getElementById("dashboard-link");
  if (h.dashboard) { rigOrigins.add(new URL(h.dashboard).origin); link.href = withToken(h.dashboard); }
  else link.replaceWith("(dashboard not running)");
});
listDevices();
connect();
setInterval(tick, SEND_MS);

// Run history and comparison pages of shev-dash (plain JS, served by the API; nothing fetched from outside).
// (with dom.js; the comparison page also loads plots.js: uPlot charts and the colours)

function fmt(v, digits) { return v === null || v === undefined ? "–" : Number(v).toFixed(digits); }

function signed(v, digits) { return v === null || v === undefined ? "–" : (v >= 0 ? "+" : "") + Number(v).toFixed(digits); }

async function showHistory() {
  const dash = await getJSON("/api/dashboard");
  const link = document.getElementById("dashboard-link");
  if (dash.url) { rigOrigins.add(new URL(dash.url).origin); link.href = withToken(dash.url); }
  else link.replaceWith("(dashboard not running)");
  const runs = await getJSON("/api/runs");
  const body = document.querySelector("#runs tbody");
  fill(body, runs.length ? [] : el("tr", {}, el("td", {colSpan: 15}, "no runs yet: start one from the dashboard or POST /api/run")));
  for (const r of runs) {
    const logs = ["csv", "parquet", "mf4"].map(f => [el("a", {href: `/api/runs/${encodeURIComponent(r.id)}/log?format=${f}`}, f), " "]);
    body.append(el("tr", {},
      el("td", {}, el("input", {type: "checkbox", value: r.id})), el("td", {}, r.started_at),
      el("td", {className: `status-${r.status}`, title: r.reason || ""}, r.status), el("td", {}, r.cycle || "(manual)"),
      el("td", {}, r.strategy), el("td", {}, r.driver), el("td", {}, fmt(r.sim_time_s, 1)), el("td", {}, fmt(r.fuel_g, 1)),
      el("td", {}, fmt(r.fuel_l_per_100km, 2)), el("td", {}, `${fmt(r.soc_min, 3)}–${fmt(r.soc_max, 3)}`),
      el("td", {}, signed(r.iwr_pct, 2)), el("td", {}, fmt(r.rmsse_kmh, 2)), el("td", {}, fmt(r.tolerance_violations, 0)),
      el("td", {className: "gap"}, signed(r.gap_to_optimum_pct, 2)),
      el("td", {}, logs, el("a", {href: `/api/report?runs=${encodeURIComponent(r.id)}`}, "report"))));
  }
  const button = document.getElementById("compare");
  const report = document.getElementById("report");
  const ticked = () => [...body.querySelectorAll("input:checked")].map(x => x.value);
  body.addEventListener("change", () => {
    button.disabled = ticked().length < 2;
    report.disabled = ticked().length < 1;
  });
  button.addEventListener("click", () => { location.href = withToken("compare.html?runs=" + ticked().join(",")); });
  report.addEventListener("click", () => { location.href = withToken("/api/report?runs=" + ticked().join(",")); });
}

const DEFAULT_SIGNALS = ["vehicle_speed_kmh", "soc", "battery_power_w", "apu_power_w"];
const SUMMARY_ROWS = [["fuel_g", "fuel", "g", 1], ["fuel_l_per_100km", "fuel", "L/100 km", 2],
  ["fuel_corrected_g", "fuel corrected to the start's SOC", "g", 1], ["fuel_corrected_l_per_100km", "fuel corrected", "L/100 km", 2],
  ["distance_km", "distance", "km", 3], ["soc_initial", "SOC at the start", "", 3], ["soc_min", "SOC min", "", 4],
  ["soc_max", "SOC max", "", 4], ["soc_final", "SOC at the end", "", 4], ["engine_starts", "engine starts", "", 0],
  ["speed_error_rms_kmh", "speed error (RMS)", "km/h", 3], ["energy_balance_error_pct", "energy balance error", "%", 6],
  ["optimum_fuel_g", "optimum of the car and cycle (DP)", "g", 1], ["gap_to_optimum_pct", "gap to the optimum", "%", 2],
  ["drive_quality.iwr_pct", "inertial work rating IWR (J2951)", "%", 2], ["drive_quality.er_pct", "energy rating ER", "%", 2],
  ["drive_quality.dr_pct", "distance rating DR", "%", 2], ["drive_quality.eer_pct", "energy economy rating EER", "%", 2],
  ["drive_quality.ascr_pct", "absolute speed change rating ASCR", "%", 2], ["drive_quality.rmsse_kmh", "RMS speed error RMSSE", "km/h", 3],
  ["drive_quality.tolerance_violations", "outside EPA's 2 mph / 1 s band", "times", 0],
  ["drive_quality.tolerance_outside_s", "outside EPA's band", "s", 1]];

// a summary's figure by its dotted key ("drive_quality.iwr_pct")
const pick = (summary, key) => key.split(".").reduce((v, part) => (v === null || v === undefined ? undefined : v[part]), summary);
let charts = [];

async function showComparison() {
  const query = new URLSearchParams(location.search);
  const ids = (query.get("runs") || "").split(",").filter(Boolean);
  const chosen = (query.get("signals") || DEFAULT_SIGNALS.join(",")).split(",").filter(Boolean);
  const [catalogue, meta] = await Promise.all([getJSON("/api/signals"), Promise.all(ids.map(id => getJSON(`/api/runs/${id}`)))]);
  const units = Object.fromEntries(catalogue.map(s => [s.name, s.unit]));
  fill(document.getElementById("legend"), meta.map((m, k) =>
    el("span", {style: {color: COLOURS[k % COLOURS.length]}}, `■ ${m.id} · ${m.kind || "live"} · ${m.strategy} · ${m.cycle || "manual"} `)));
  const logged = catalogue.filter(s => s.kind === "recorded" || s.kind === "calculated");  // (figures are the live state's)
  fill(document.getElementById("signal-list"), logged.filter(s => s.name !== "time_s").map(s =>
    [el("label", {title: s.description}, el("input", {type: "checkbox", value: s.name, checked: chosen.includes(s.name)}), ` ${s.name}`), " "]));
  document.getElementById("redraw").onclick = () => {
    const picked = [...document.querySelectorAll("#signal-list input:checked")].map(x => x.value);
    query.set("signals", picked.join(","));
    location.search = query.toString();  // (the token stays in the query)
  };
  showSummary(meta);
  for (const c of charts) c.destroy();
  charts = [];
  const box = fill(document.getElementById("plots"));
  const traces = await Promise.all(ids.map(id => getJSON(`/api/runs/${id}/trace?signals=${chosen.join(",")}&points=1500`)));
  // runs are sampled on their own time grids: each is a group of (t, value) points joined by a line;
  // powers are shown in kW
  for (const name of chosen) {
    const scale = units[name] === "W" ? 1e-3 : 1, unit = units[name] === "W" ? "kW" : units[name] || "";
    const groups = traces.map((r, k) => ({label: `${meta[k].strategy} ${meta[k].id.slice(-8)}`,
      points: r.signals.time_s.map((t, i) => [t, r.signals[name][i] === null ? null : r.signals[name][i] * scale])}));
    charts.push(linesPlot(plotBox(box, `plot-${name}`), `${name} (${unit || "-"})`, "time (s)", unit, groups, unit));
  }
  const ledger = Object.keys((meta.find(m => m.summary) || {summary: {energy_kwh: {}}}).summary.energy_kwh || {});
  if (ledger.length) {
    charts.push(barsPlot(plotBox(box, "plot-energy"), "Energy ledger (kWh)", "kWh", ledger,
      meta.map(m => ({label: `${m.strategy} ${m.id.slice(-8)}`, values: ledger.map(k => (m.summary || {energy_kwh: {}}).energy_kwh[k] ?? null)})), "kWh"));
  }
}

function showSummary(meta) {
  const head = el("tr", {}, el("th"), meta.map((m, k) =>
    el("th", {style: {color: COLOURS[k % COLOURS.length]}}, m.strategy, el("br"), m.id.slice(-8))));
  const rows = SUMMARY_ROWS.map(([key, label, unit, digits]) => el("tr", {}, el("td", {}, `${label}${unit ? ` (${unit})` : ""}`),
    meta.map(m => el("td", {}, fmt(pick(m.summary || {}, key), digits)))));
  fill(document.getElementById("summary"), head, rows);
}

// each page names what it shows in <body data-page="...">: no inline script (the pages' policy is self-only)
({history: showHistory, comparison: showComparison})[document.body.dataset.page]?.();

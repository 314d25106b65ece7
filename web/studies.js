// The studies pages: the list of sweeps and calibrations, and one study's plots and rows (with dom.js and plots.js).
const REFRESH_MS = 3000;
const FIGURE_KEYS = ["fuel_corrected_l_per_100km", "fuel_l_per_100km", "fuel_corrected_g", "fuel_g", "soc_final", "soc_min",
  "soc_max", "soc_swing", "engine_starts", "apu_energy_kwh", "regen_energy_kwh", "speed_error_rms_kmh", "gap_to_optimum_pct",
  "value"];

function num(v, digits = 4) {
  if (v === null || v === undefined || v === "") return "–";
  return typeof v === "number" ? (Number.isInteger(v) ? String(v) : v.toPrecision(digits)) : String(v);
}

async function showList() {
  const studies = await getJSON("/api/studies");
  const body = document.querySelector("#studies tbody");
  fill(body, studies.length ? [] : el("tr", {}, el("td", {colSpan: 10}, "no studies yet")));
  for (const s of studies) {
    const req = s.request || {}, res = s.result || {};
    const strategies = s.kind === "sweep" ? (req.strategies || []).join(", ") || "(the car's)" : req.strategy;
    body.append(el("tr", {},
      el("td", {}, el("a", {href: `?id=${encodeURIComponent(s.id)}`}, s.id)), el("td", {}, s.kind),
      el("td", {className: `status-${s.status}`, title: s.error || ""}, s.status),
      el("td", {}, `${s.done}/${s.total}`), el("td", {}, `${req.cycle} ×${req.repeat}`), el("td", {}, strategies),
      el("td", {}, num(res.baseline_value)), el("td", {}, num(res.best_value)),
      el("td", {}, res.gap_closed_pct === null || res.gap_closed_pct === undefined ? "–" : res.gap_closed_pct.toFixed(0) + " %"),
      el("td", {}, new Date(s.created * 1000).toLocaleString())));
  }
}

let shown = {plots: []};

async function showStudy(id) {
  document.getElementById("list").hidden = true;
  document.getElementById("study").hidden = false;
  const study = await getJSON(`/api/studies/${encodeURIComponent(id)}`);
  const table = await getJSON(`/api/studies/${encodeURIComponent(id)}/rows`);
  const rows = table.rows.map(r => Object.fromEntries(table.columns.map((c, i) => [c, r[i]])));
  const req = study.request, res = study.result || {};
  document.getElementById("title").textContent =
    `${study.id}: ${study.kind} on ${req.cycle} ×${req.repeat}` + (study.kind === "calibration" ? ` (${req.strategy}, minimising ${req.objective})` : "");
  let summary = `${study.status} · ${study.done} of ${study.total} ${study.kind === "sweep" ? "points" : "trials"}`;
  if (study.error) summary += ` · ${study.error}`;
  if (study.kind === "calibration" && res.baseline_value !== undefined) {
    summary += ` · baseline ${num(res.baseline_value)}${res.baseline_feasible ? "" : " (breaks a constraint)"}`
      + ` · best ${num(res.best_value)}` + (res.best_trial !== null ? ` (trial ${res.best_trial})` : "");
    if (req.constraints && req.constraints.length) summary += ` · constraints: ${req.constraints.join(", ")}`;
    summary += " · " + gapClosed(res);
  }
  document.getElementById("summary").textContent = summary;
  if (study.dask_dashboard) {
    rigOrigins.add(new URL(study.dask_dashboard).origin);  // the rig's own scheduler: its link carries the token
    document.getElementById("summary").append(" · ", el("a", {href: study.dask_dashboard}, "Dask dashboard"));
  }
  showActions(study, res);
  const figures = FIGURE_KEYS.filter(k => table.columns.includes(k));
  const select = document.getElementById("figure");
  const chosen = select.value || (study.kind === "calibration" ? "value" : "fuel_corrected_l_per_100km");
  fill(select, figures.map(k => el("option", {selected: k === chosen}, k)));
  select.onchange = () => drawPlots(study, rows, select.value);
  drawPlots(study, rows, select.value || chosen);
  drawRows(table);
  if (study.status === "queued" || study.status === "running") setTimeout(() => showStudy(id), REFRESH_MS);
}

function gapClosed(res) {
  // the baseline's and the best trial's gaps to the DP optimum at their own final SOC, and how much closed
  const pct = v => (v >= 0 ? "+" : "") + v.toFixed(2) + " %";
  const parts = ["baseline", "best"].filter(k => res[`${k}_gap_pct`] !== null && res[`${k}_gap_pct`] !== undefined)
    .map(k => `${k} ${pct(res[`${k}_gap_pct`])}`);
  if (!parts.length) return res.optimum_error ? `gap to the optimum not known (${res.optimum_error})` : "gap to the optimum: when the study ends";
  let text = "gap to the DP optimum at the same final SOC: " + parts.join(", ");
  if (res.gap_closed_pct !== null && res.gap_closed_pct !== undefined) text += ` (${res.gap_closed_pct.toFixed(0)} % of it closed)`;
  return text;
}

function showActions(study, res) {
  const box = fill(document.getElementById("actions"));
  const id = encodeURIComponent(study.id);
  if (study.kind === "sweep") box.append(el("a", {href: `/api/studies/${id}/table.parquet`}, "table (Parquet)"));
  if (study.kind === "calibration" && res.best_value !== null && res.best_value !== undefined) {
    const applied = el("span", {id: "applied"});
    const apply = el("button", {id: "apply"}, "Load the best set into the live car");
    apply.onclick = async () => {
      const r = await api(`/api/studies/${id}/apply`, {method: "POST"});
      const body = await r.json();
      applied.textContent = r.ok ? `loaded (${body.strategy})` : `refused: ${(body.detail || []).map(d => d.msg).join("; ")}`;
    };
    box.append(el("a", {href: `/api/studies/${id}/best.toml`}, "best parameter set (TOML)"), " · ", apply, " ", applied);
  }
}

function drawPlots(study, rows, figure) {
  for (const p of shown.plots) p.destroy();
  shown.plots = [];
  const box = fill(document.getElementById("plots"));
  const ok = rows.filter(r => r.error === null || r.error === undefined);
  const keys = study.kind === "sweep" ? Object.keys(study.request.vary || {})
    : Object.keys(ok[0] || {}).filter(k => k.includes(".") && !k.startsWith("energy_kwh."));
  const groupsBy = study.kind === "sweep" ? (r => r["controller.strategy"]) : (r => r.feasible ? "feasible" : "breaks a constraint");
  const label = figure === "value" ? study.request.objective : figure;
  if (study.kind === "calibration") {
    const trials = rows.filter(r => r.value !== null);
    let best = Infinity;
    const bestSoFar = rows.filter(r => r.value !== null && r.feasible).map(r => [r.trial, best = Math.min(best, r.value)]);
    bestSoFar.label = "best so far (feasible)";
    shown.plots.push(scatterPlot(plotBox(box, "plot-history"), "Optimisation history", "trial", study.request.objective,
      groups(trials, groupsBy, r => [r.trial, r.value]), bestSoFar));
  }
  for (const key of keys) {
    shown.plots.push(scatterPlot(plotBox(box, `plot-${key}`), `${label} against ${key}`, key, label,
      groups(ok.filter(r => r[figure] !== null && r[key] !== null), groupsBy, r => [r[key], r[figure]])));
  }
  const tradeoff = ok.filter(r => r.soc_final !== null && r.fuel_l_per_100km !== null && r.soc_final !== undefined);
  if (tradeoff.length) {
    const soc0 = study.request.soc0;
    const point = r => [Math.abs(r.soc_final - soc0), r.fuel_l_per_100km];
    const front = paretoFront(tradeoff.map(point));
    front.label = "Pareto front";
    shown.plots.push(scatterPlot(plotBox(box, "plot-pareto"), "Fuel against SOC deviation", "|SOC final − initial|",
      "fuel L/100 km (uncorrected)", groups(tradeoff, groupsBy, point), front));
  }
}

// Rows grouped into series by `by`; a calibration's trials always as feasible (coloured) and
// infeasible (grey), in that order
const TRIAL_GROUPS = {"feasible": "#1f77b4", "breaks a constraint": "#9a9a9a"};

function groups(rows, by, point) {
  const out = new Map(rows.length && by(rows[0]) in TRIAL_GROUPS
    ? Object.entries(TRIAL_GROUPS).map(([label, colour]) => [label, {label, colour, points: []}]) : []);
  for (const r of rows) {
    const label = String(by(r));
    if (!out.has(label)) out.set(label, {label, points: []});
    out.get(label).points.push(point(r));
  }
  return [...out.values()].filter(g => g.points.length);
}

function drawRows(table) {
  const head = document.querySelector("#rows thead"), body = document.querySelector("#rows tbody");
  const columns = table.columns.filter(c => c !== "point_id" && !c.startsWith("energy_kwh."));
  fill(head, el("tr", {}, columns.map(c => el("th", {}, c))));
  fill(body, table.rows.map(r => {
    const row = Object.fromEntries(table.columns.map((c, i) => [c, r[i]]));
    return el("tr", {}, columns.map(c => el("td", {}, num(row[c]))));
  }));
}

const studyId = new URLSearchParams(location.search).get("id");
if (studyId) showStudy(studyId); else { showList(); setInterval(showList, REFRESH_MS); }

// Run history and comparison pages of shev-dash (plain JS, served by the API; nothing fetched from outside).
// (the comparison page also loads plots.js: uPlot charts and the colours)

async function getJSON(url) {
  const r = await fetch(url);
  if (!r.ok) throw new Error(`${url}: ${r.status}`);
  return r.json();
}

function fmt(v, digits) { return v === null || v === undefined ? "–" : Number(v).toFixed(digits); }

async function showHistory() {
  const dash = await getJSON("/api/dashboard");
  const link = document.getElementById("dashboard-link");
  if (dash.url) link.href = dash.url; else link.replaceWith("(dashboard not running)");
  const runs = await getJSON("/api/runs");
  const body = document.querySelector("#runs tbody");
  body.innerHTML = "";
  if (!runs.length) body.innerHTML = '<tr><td colspan="11">no runs yet: start one from the dashboard or POST /api/run</td></tr>';
  for (const r of runs) {
    const tr = document.createElement("tr");
    const logs = ["csv", "parquet", "mf4"].map(f => `<a href="/api/runs/${r.id}/log?format=${f}">${f}</a>`).join(" ")
      + ` <a href="/api/report?runs=${r.id}">report</a>`;
    tr.innerHTML = `<td><input type="checkbox" value="${r.id}"></td><td>${r.started_at}</td>
      <td class="status-${r.status}" title="${r.reason || ""}">${r.status}</td><td>${r.cycle || "(manual)"}</td>
      <td>${r.strategy}</td><td>${r.driver}</td><td>${fmt(r.sim_time_s, 1)}</td><td>${fmt(r.fuel_g, 1)}</td>
      <td>${fmt(r.fuel_l_per_100km, 2)}</td><td>${fmt(r.soc_min, 3)}–${fmt(r.soc_max, 3)}</td><td>${logs}</td>`;
    body.appendChild(tr);
  }
  const button = document.getElementById("compare");
  const report = document.getElementById("report");
  const ticked = () => [...body.querySelectorAll("input:checked")].map(x => x.value);
  body.addEventListener("change", () => {
    button.disabled = ticked().length < 2;
    report.disabled = ticked().length < 1;
  });
  button.addEventListener("click", () => { location.href = "compare.html?runs=" + ticked().join(","); });
  report.addEventListener("click", () => { location.href = "/api/report?runs=" + ticked().join(","); });
}

async function showComparison() {
  const ids = (new URLSearchParams(location.search).get("runs") || "").split(",").filter(Boolean);
  const signals = [["vehicle_speed_kmh", "Vehicle speed", "km/h", 1], ["soc", "SOC", "-", 1],
                   ["battery_power_w", "Battery power", "kW", 1e-3], ["apu_power_w", "APU power", "kW", 1e-3]];
  const runs = await Promise.all(ids.map(id => getJSON(`/api/runs/${id}/trace?signals=${signals.map(s => s[0]).join(",")}&points=1500`)));
  const meta = await Promise.all(ids.map(id => getJSON(`/api/runs/${id}`)));
  document.getElementById("legend").innerHTML = meta.map((m, k) =>
    `<span style="color:${COLOURS[k % COLOURS.length]}">■ ${m.id} · ${m.strategy} · ${m.cycle || "manual"} · ${fmt(m.fuel_g, 1)} g</span>`).join("");
  // runs are sampled on their own time grids: each is a group of (t, value) points joined by a line
  const box = document.getElementById("plots");
  for (const [name, title, unit, scale] of signals) {
    const groups = runs.map((r, k) => ({label: `${meta[k].strategy} ${meta[k].id.slice(-8)}`,
      points: r.signals.time_s.map((t, i) => [t, r.signals[name][i] === null ? null : r.signals[name][i] * scale])}));
    linesPlot(plotBox(box, `plot-${name}`), `${title} (${unit})`, "time (s)", unit, groups);
  }
}

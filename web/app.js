// Run history and comparison pages of shev-dash (plain JS, served by the API; nothing fetched from outside).
const COLOURS = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b"];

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

function drawLines(svg, traces, scale) {
  const W = 900, H = 220, L = 50, B = 24;
  let xmax = 0, ymin = Infinity, ymax = -Infinity;
  for (const t of traces) {
    for (let i = 0; i < t.x.length; i++) {
      const y = t.y[i] * scale;
      if (y === null || Number.isNaN(y)) continue;
      xmax = Math.max(xmax, t.x[i]); ymin = Math.min(ymin, y); ymax = Math.max(ymax, y);
    }
  }
  if (!isFinite(ymin)) return;
  if (ymax === ymin) { ymax += 1; ymin -= 1; }
  const px = x => L + (W - L - 10) * x / (xmax || 1);
  const py = y => H - B - (H - B - 10) * (y - ymin) / (ymax - ymin);
  let out = `<line x1="${L}" y1="${H - B}" x2="${W - 10}" y2="${H - B}" stroke="#888"/>`;
  out += `<text x="${L - 4}" y="${py(ymax) + 4}" text-anchor="end" font-size="11">${ymax.toFixed(2)}</text>`;
  out += `<text x="${L - 4}" y="${py(ymin) + 4}" text-anchor="end" font-size="11">${ymin.toFixed(2)}</text>`;
  out += `<text x="${W - 10}" y="${H - 6}" text-anchor="end" font-size="11">${xmax.toFixed(0)} s</text>`;
  traces.forEach((t, k) => {
    const pts = t.x.map((x, i) => t.y[i] === null ? null : `${px(x).toFixed(1)},${py(t.y[i] * scale).toFixed(1)}`).filter(Boolean);
    out += `<polyline fill="none" stroke="${COLOURS[k % COLOURS.length]}" stroke-width="1.5" points="${pts.join(" ")}"/>`;
  });
  svg.innerHTML = out;
}

async function showComparison() {
  const ids = (new URLSearchParams(location.search).get("runs") || "").split(",").filter(Boolean);
  const signals = ["vehicle_speed_kmh", "soc", "battery_power_w", "apu_power_w"];
  const runs = await Promise.all(ids.map(id => getJSON(`/api/runs/${id}/trace?signals=${signals.join(",")}&points=1500`)));
  const meta = await Promise.all(ids.map(id => getJSON(`/api/runs/${id}`)));
  document.getElementById("legend").innerHTML = meta.map((m, k) =>
    `<span style="color:${COLOURS[k % COLOURS.length]}">■ ${m.id} · ${m.strategy} · ${m.cycle || "manual"} · ${fmt(m.fuel_g, 1)} g</span>`).join("");
  for (const s of signals) {
    const traces = runs.map(r => ({x: r.signals.time_s, y: r.signals[s]}));
    drawLines(document.getElementById(`plot-${s}`), traces, s.endsWith("_w") ? 1e-3 : 1);
  }
}

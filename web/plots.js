// Charts of the shev-dash pages, drawn with uPlot (vendored in vendor/uplot): axes with ticks,
// values on hover, drag to zoom, double-click to zoom out.
const COLOURS = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf"];

function plotWidth(el) { return Math.max(320, Math.min(el.clientWidth || 600, 900)); }

// A chart of groups of (x, y) points: groups = [{label, points: [[x, y], ...], colour?}],
// drawn as points (`asLines` false) or lines, plus an optional dashed `line` ([[x, y], ...]
// with a `label`). uPlot wants one sorted x for all series: the groups are merged, each series
// null where it has no point (lines span those gaps).
// `xAxis`: uPlot's options of the x axis beyond its label (the bars' category names).
function groupChart(el, title, xLabel, yLabel, groups, line, asLines, unit, bars, xAxis = {}) {
  const all = groups.map(g => g.points);
  if (line) all.push(line);
  const xs = [...new Set(all.flat().map(p => p[0]))].sort((a, b) => a - b);
  const index = new Map(xs.map((x, i) => [x, i]));
  const column = pts => { const y = new Array(xs.length).fill(null); for (const [x, v] of pts) y[index.get(x)] = v; return y; };
  const series = groups.map((g, k) => ({label: g.label, y: column(g.points), colour: g.colour || COLOURS[k % COLOURS.length],
                                        dots: !asLines}));
  if (line) series.push({label: line.label || "front", y: column(line), colour: "#000", width: 1, dash: [4, 3], dots: false});
  const opts = {
    title, width: plotWidth(el), height: bars ? 380 : 260,
    scales: {x: {time: false}},
    axes: [{label: xLabel, ...xAxis}, {label: yLabel}],
    series: [{label: xLabel}, ...series.map(s => ({
      label: s.label, stroke: s.colour, width: s.width || 1.5, dash: s.dash, spanGaps: !s.dots && !bars,
      points: {show: s.dots, size: 7, fill: s.colour}, fill: bars ? s.colour : undefined,
      paths: bars ? uPlot.paths.bars({size: [0.9 / Math.max(1, groups.length), 80]}) : s.dots ? () => null : undefined,
      value: unit ? (u, v) => (v === null || v === undefined ? "–" : `${Number(v).toPrecision(4)} ${unit}`) : undefined,
    }))],
  };
  return new uPlot(opts, [xs, ...series.map(s => s.y)], el);
}

function scatterPlot(el, title, xLabel, yLabel, groups, line) { return groupChart(el, title, xLabel, yLabel, groups, line, false); }

function linesPlot(el, title, xLabel, yLabel, groups, unit) { return groupChart(el, title, xLabel, yLabel, groups, null, true, unit); }

// Grouped bars: categories along x (their names on the axis), one series per group, side by side.
function barsPlot(el, title, yLabel, categories, groups, unit) {
  const n = groups.length;
  const shifted = groups.map((g, k) => ({...g, points: g.values.map((v, i) => [i + (k - (n - 1) / 2) * 0.8 / n, v])}));
  // every category named, slanted so that long names do not run into each other
  const xAxis = {splits: () => categories.map((_, i) => i), values: (u, splits) => splits.map(x => categories[x] ?? ""),
                 rotate: 40, size: 130, gap: 4};
  return groupChart(el, title, "", yLabel, shifted, null, true, unit, true, xAxis);
}

// The points not dominated by another (both coordinates minimised), in x order.
function paretoFront(points) {
  const sorted = [...points].sort((a, b) => a[0] - b[0] || a[1] - b[1]);
  const front = [];
  let best = Infinity;
  for (const p of sorted) if (p[1] < best) { front.push(p); best = p[1]; }
  return front;
}

function plotBox(container, id) {
  const box = document.createElement("figure");
  box.className = "plot";
  box.id = id;
  container.appendChild(box);
  return box;
}

"""Reports: the reference experiment's figures for one run, or a comparison of several.

One page per report, built with matplotlib (vector figures: SVG inside a self-contained HTML
page, or a PDF): vehicle speed against the cycle; SOC; demanded, APU and battery power (the
reference paper's "the APU follows the demand" figure); the engine's operating points on its
efficiency map; the working-mode timeline; a Sankey diagram of the run's energy ledger; the
summary table; and the parameters that differ from the default vehicle. A run comes from the
run store (its journal) or from a log file (CSV, Parquet or MF4, with its `.json` sidecar).
"""

from __future__ import annotations

import datetime
import html
import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import __version__
from .export import read_journal, table_meta, table_signals, write_atomic
from ..extras import require

DRAW_BUCKETS = 2500  # a longer series is drawn as each bucket's min and max: the envelope, at print resolution
SUMMARY_ROWS = (  # (key, label, format)
    ("distance_km", "distance (km)", "{:.3f}"), ("fuel_g", "fuel (g)", "{:.1f}"),
    ("fuel_l_per_100km", "fuel (L/100 km)", "{:.2f}"),
    ("fuel_corrected_l_per_100km", "fuel, SOC-corrected (L/100 km)", "{:.2f}"),
    ("soc_initial", "SOC initial", "{:.4f}"), ("soc_final", "SOC final", "{:.4f}"),
    ("soc_min", "SOC min", "{:.4f}"), ("soc_max", "SOC max", "{:.4f}"),
    ("engine_starts", "engine starts", "{:d}"), ("speed_error_rms_kmh", "speed error rms (km/h)", "{:.3f}"),
    ("speed_error_max_kmh", "speed error max (km/h)", "{:.2f}"),
    ("energy_balance_error_pct", "energy balance error (%)", "{:.1e}"),
    # SAE J2951's drive quality and EPA's tolerance (a followed cycle's summary.drive_quality)
    ("drive_quality.iwr_pct", "inertial work rating IWR (%)", "{:+.2f}"), ("drive_quality.er_pct", "energy rating ER (%)", "{:+.2f}"),
    ("drive_quality.dr_pct", "distance rating DR (%)", "{:+.2f}"), ("drive_quality.eer_pct", "energy economy rating EER (%)", "{:+.2f}"),
    ("drive_quality.ascr_pct", "abs. speed change rating ASCR (%)", "{:+.2f}"),
    ("drive_quality.rmsse_kmh", "RMS speed error RMSSE (km/h)", "{:.3f}"),
    ("drive_quality.tolerance_violations", "outside 2 mph / 1 s (times)", "{:d}"),
    ("drive_quality.tolerance_outside_s", "outside 2 mph / 1 s (s)", "{:.1f}"),
)
MODE_COLOURS = ("#2ca02c", "#1f77b4", "#d62728")  # electric, hybrid, braking


def summary_value(summary: dict, key: str):
    """A summary's figure by its dotted key ("drive_quality.iwr_pct"); None where it has none."""
    value = summary
    for part in key.split("."):
        value = value.get(part) if isinstance(value, dict) else None
    return value


class ReportError(ValueError):
    """A source that cannot be reported on (the message names it)."""


@dataclass
class RunData:
    label: str
    columns: dict[str, np.ndarray]
    units: dict[str, str]
    summary: dict = field(default_factory=dict)
    params: dict | None = None

    def has(self, *names: str) -> bool:
        return all(n in self.columns for n in names)

    def thinned(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """The series to draw: whole if short, else the min and max of each of `DRAW_BUCKETS`
        buckets in time order (no peak is lost; the summary's figures never come from this)."""
        t, y = self.columns["time_s"], self.columns[name]
        per = len(t) // DRAW_BUCKETS
        if per < 2:
            return t, y
        n = per * DRAW_BUCKETS
        tb, yb = t[:n].reshape(DRAW_BUCKETS, per), y[:n].reshape(DRAW_BUCKETS, per)
        lo, hi = yb.argmin(axis=1), yb.argmax(axis=1)
        first, second = np.minimum(lo, hi), np.maximum(lo, hi)
        rows = np.arange(DRAW_BUCKETS)
        ts = np.column_stack((tb[rows, first], tb[rows, second])).ravel()
        ys = np.column_stack((yb[rows, first], yb[rows, second])).ravel()
        return np.concatenate((ts, t[n:])), np.concatenate((ys, y[n:]))


# ----- sources ----------------------------------------------------------------------------------


def from_store(store, run_id: str) -> RunData:
    info = store.get(run_id)
    table = read_journal(store.journal(run_id))
    return _from_table(table, run_id, info.get("summary") or {}, info.get("params"))


def from_log(path: str | Path) -> RunData:
    """A log file as written by `run --log`, the API or the dashboard, with its sidecar."""
    path = Path(path)
    if not path.is_file():
        raise ReportError(f"{path}: no such log file")
    side_path = path.with_name(path.name + ".json")
    side = json.loads(side_path.read_text()) if side_path.is_file() else {}
    suffix = path.suffix.lower()
    try:
        if suffix == ".arrows":
            return _from_table(read_journal(path), path.name, side.get("summary") or {}, side.get("params"))
        if suffix == ".parquet":
            import pyarrow.parquet as pq
            return _from_table(pq.read_table(path), path.name, side.get("summary") or {}, side.get("params"))
        if suffix == ".csv":
            import pyarrow.csv as pacsv
            with open(path) as f:
                header, second = f.readline(), f.readline()
            old_style = " [" in header  # logs of 0.x wrote `name [unit]` and no units line
            table = pacsv.read_csv(path, read_options=pacsv.ReadOptions(skip_rows_after_names=0 if old_style else 1))
            columns, units = {}, {}
            for name, unit in zip(table.column_names, second.rstrip("\n").split(",")):
                plain, _, bracketed = name.partition(" [")
                columns[plain] = table.column(name).to_numpy()
                units[plain] = bracketed.rstrip("]") if old_style else unit
            return RunData(path.name, columns, units, side.get("summary") or {}, side.get("params"))
        if suffix == ".mf4":
            from asammdf import MDF
            mdf = MDF(path)
            try:
                columns, units = {}, {}
                for group in mdf.groups:
                    for channel in group.channels:
                        if channel.name in columns or channel.name in ("time", "t"):
                            continue
                        signal = mdf.get(channel.name, raw=True)  # a mode's number, not its text conversion
                        columns.setdefault("time_s", signal.timestamps)
                        columns[channel.name] = signal.samples.astype(float)
                        units[channel.name] = signal.unit
            finally:
                mdf.close()
            units["time_s"] = "s"
            return RunData(path.name, columns, units, side.get("summary") or {}, side.get("params"))
    except (OSError, ValueError, KeyError) as exc:
        raise ReportError(f"{path}: cannot be read as a {suffix[1:]} log ({exc})") from None
    raise ReportError(f"{path}: a log is .csv, .parquet, .mf4 or .arrows, not {suffix or 'no suffix'}")


def _from_table(table, label: str, summary: dict, params: dict | None) -> RunData:
    units = {s["name"]: s["unit"] for s in table_signals(table)}
    columns = {name: table.column(name).to_numpy() for name in table.column_names}
    if not summary:
        summary = table_meta(table).get("summary") or {}
    return RunData(label, columns, units, summary, params)


# ----- figures ----------------------------------------------------------------------------------


def _figure(height: float = 3.0):
    from matplotlib.figure import Figure  # no pyplot: no global state, safe in any thread
    fig = Figure(figsize=(9.0, height), layout="constrained")
    return fig, fig.add_subplot()


def fig_speed(runs: list[RunData]):
    fig, ax = _figure()
    for k, run in enumerate(runs):
        ax.plot(*run.thinned("vehicle_speed_kmh"), lw=1.0, label=f"vehicle {run.label}" if len(runs) > 1 else "vehicle")
        if k == 0 and run.has("cycle_speed_kmh"):
            ax.plot(*run.thinned("cycle_speed_kmh"), "--", lw=1.0, color="black", label="cycle")
    ax.set(xlabel="time (s)", ylabel="speed (km/h)", title="Vehicle speed and the cycle's requested speed")
    ax.legend(loc="upper right", fontsize=8)
    return fig


def fig_soc(runs: list[RunData]):
    fig, ax = _figure(2.6)
    for run in runs:
        ax.plot(*run.thinned("soc"), lw=1.2, label=run.label)
    ax.set(xlabel="time (s)", ylabel="SOC (-)", title="Battery state of charge")
    if len(runs) > 1:
        ax.legend(fontsize=8)
    return fig


def fig_power(runs: list[RunData]):
    fig, ax = _figure()
    if len(runs) == 1:
        run = runs[0]
        for name, label, colour in (("demand_power_w", "demand", "#1f77b4"), ("apu_power_w", "APU", "#2ca02c"),
                                    ("battery_power_w", "battery", "#d62728")):
            t, y = run.thinned(name)
            ax.plot(t, y / 1000.0, lw=0.9, color=colour, label=label)
        ax.set_title("Demanded DC-bus power, APU power and battery power (discharge > 0)")
    else:
        for run in runs:
            t, y = run.thinned("apu_power_w")
            ax.plot(t, y / 1000.0, lw=0.9, label=run.label)
        ax.set_title("APU power")
    ax.axhline(0.0, color="grey", lw=0.5)
    ax.set(xlabel="time (s)", ylabel="power (kW)")
    ax.legend(loc="upper right", fontsize=8)
    return fig


def fig_engine_map(run: RunData):
    """The operating points (engine on) over the engine's efficiency map from the run's own
    parameters (or the default vehicle's)."""
    from sim_core.blocks.engine import Engine
    from sim_core.errors import ParameterError
    from sim_core.params import BLOCK_SECTIONS, load_params, params_from_dict
    from sim_core.units import RPM_PER_RADPS
    note = ""
    params = load_params()
    if run.params:
        try:  # the run's engine; a measured map file it names may not be on this machine
            own = params_from_dict({k: v for k, v in run.params.items() if k in BLOCK_SECTIONS})
            engine = Engine(own.engine, own.map_data("engine"))
        except ParameterError as exc:
            note = f" (map of the default engine: {exc})"
            engine = Engine(params.engine, params.map_data("engine"))
    else:
        engine = Engine(params.engine, params.map_data("engine"))
    speeds = np.linspace(engine.fuel_map.xs[0], engine.fuel_map.xs[-1], 60)
    top = max(engine.max_torque_nm(w) for w in speeds)
    torques = np.linspace(1.0, top, 50)
    eff = np.array([[engine.efficiency(t, w) if t <= engine.max_torque_nm(w) else np.nan for w in speeds] for t in torques])
    fig, ax = _figure(3.6)
    contours = ax.contourf(speeds * RPM_PER_RADPS, torques, eff * 100.0, levels=12, cmap="viridis")
    fig.colorbar(contours, ax=ax, label="efficiency (%)")
    ax.plot(speeds * RPM_PER_RADPS, [engine.max_torque_nm(w) for w in speeds], color="black", lw=1.2, label="full load")
    if run.has("engine_state", "engine_speed_rpm", "engine_torque_nm"):
        on = run.columns["engine_state"] == 3
        stride = max(1, int(on.sum()) // 5000)
        ax.scatter(run.columns["engine_speed_rpm"][on][::stride], run.columns["engine_torque_nm"][on][::stride],
                   s=3, color="#ff7f0e", alpha=0.5, label="operating points")
    ax.set(xlabel="engine speed (rpm)", ylabel="engine torque (Nm)", title="Engine operating points on the efficiency map" + note)
    ax.legend(loc="lower right", fontsize=8)
    return fig


def fig_modes(runs: list[RunData]):
    from sim_core.signals import Mode
    fig, ax = _figure(0.5 + 0.45 * len(runs))
    for row, run in enumerate(runs):
        t, mode = run.columns["time_s"], run.columns["mode"].astype(int)
        edges = np.flatnonzero(np.diff(mode)) + 1
        starts = np.concatenate(([0], edges))
        ends = np.concatenate((edges, [len(mode) - 1]))
        for m in Mode:
            spans = [(t[a], t[b] - t[a]) for a, b in zip(starts, ends) if mode[a] == m]
            ax.broken_barh(spans, (row - 0.4, 0.8), color=MODE_COLOURS[m], label=m.label if row == 0 else None)
    ax.set_yticks(range(len(runs)), [run.label for run in runs], fontsize=8)
    ax.set(xlabel="time (s)", title="Working mode")
    ax.legend(loc="upper right", ncols=3, fontsize=8)
    return fig


def fig_sankey(run: RunData):
    """Where the energy went (kWh): fuel and battery in, road loads and losses out."""
    from matplotlib.sankey import Sankey
    from sim_core.simulator import LEDGER_SINKS
    energy = run.summary.get("energy_kwh") or {}
    if "fuel" not in energy:
        return None
    sources = {"fuel": energy["fuel"], "battery": max(energy.get("battery_out", 0.0), 0.0)}
    sinks = {k.replace("_", " "): energy.get(k, 0.0) for k in LEDGER_SINKS}
    if energy.get("battery_out", 0.0) < 0.0:
        sinks["battery charged"] = -energy["battery_out"]
    retuned = energy.get("retuned", 0.0)  # kinetic energy a live change of the mass added (or took)
    if retuned > 0.0:
        sources["live tuning"] = retuned
    elif retuned < 0.0:
        sinks["live tuning"] = -retuned
    total = sum(sources.values())
    if total <= 0.0:
        return None
    small = {k: v for k, v in sinks.items() if abs(v) < 0.02 * total}
    sinks = {k: v for k, v in sinks.items() if k not in small}
    if small:
        sinks["other"] = sum(small.values())
    road = ("aero", "rolling", "grade", "friction brake", "accessories")  # up: what the road, brakes and loads took
    losses = ("engine loss", "generator loss", "motor loss", "gear loss", "battery loss", "shaft damping", "other")  # down
    flows, labels, orientations, lengths = [], [], [], []
    for name, value in sources.items():
        if value > 0.0:
            flows.append(value), labels.append(name), orientations.append(0), lengths.append(0.25)
    for group, side in ((road, 1), (losses, -1), (tuple(k for k in sinks if k not in road + losses), 0)):
        for k, name in enumerate(n for n in group if n in sinks):
            flows.append(-sinks[name]), labels.append(name), orientations.append(side)
            lengths.append(0.25 if side == 0 else (0.3, 0.75)[k % 2])  # staggered, so labels do not collide
    fig, ax = _figure(5.0)
    ax.axis("off")
    Sankey(ax=ax, scale=1.0 / total, unit=" kWh", format="%.3f", gap=0.5, margin=0.6).add(
        flows=flows, labels=labels, orientations=orientations, pathlengths=lengths, facecolor="#9ecae1",
        trunklength=1.6).finish()
    ax.set_adjustable("box")  # Sankey fixes the limits and the aspect: let the box give (no warning at draw)
    for text in ax.texts:
        text.set_fontsize(8)
    ax.set_title("Energy flow (kWh)")
    return fig


# ----- the page --------------------------------------------------------------------------------


def changed_params(params: dict | None) -> list[tuple[str, object, object]]:
    """(section.key, default, value) for every parameter that differs from the default vehicle."""
    from sim_core.params import load_params
    if not params:
        return []
    defaults = load_params().to_dict()
    out = []
    for section, values in params.items():
        if not isinstance(values, dict):
            continue
        for key, value in values.items():
            default = defaults.get(section, {}).get(key, "(none)")
            if value != default:
                out.append((f"{section}.{key}", default, value))
    return out


def figures(runs: list[RunData]) -> list:
    out = [fig_speed(runs), fig_soc(runs), fig_power(runs), fig_modes(runs)]
    if len(runs) == 1:
        out.insert(3, fig_engine_map(runs[0]))
        sankey = fig_sankey(runs[0])
        if sankey is not None:
            out.append(sankey)
    return out


def _needs(runs: list[RunData]) -> None:
    for run in runs:
        missing = [n for n in ("time_s", "vehicle_speed_kmh", "soc", "apu_power_w", "demand_power_w",
                               "battery_power_w", "mode") if n not in run.columns]
        if missing:
            raise ReportError(f"{run.label}: the log has no {', '.join(missing)}")
        if not len(run.columns["time_s"]):
            raise ReportError(f"{run.label}: the log is empty")


def _cell(value, fmt: str) -> str:
    if value is None:
        return "–"
    try:
        return fmt.format(value)
    except (ValueError, TypeError):
        return str(value)


def html_report(runs: list[RunData]) -> str:
    require("report")
    _needs(runs)
    title = f"shev-dash report: {runs[0].label}" if len(runs) == 1 else f"shev-dash comparison of {len(runs)} runs"
    svgs = []
    for fig in figures(runs):
        buffer = io.StringIO()
        fig.savefig(buffer, format="svg")
        svgs.append(buffer.getvalue()[buffer.getvalue().index("<svg"):])
    head = "".join(f"<th>{html.escape(r.label)}</th>" for r in runs)
    rows = "".join(f"<tr><td>{label}</td>" + "".join(f"<td>{_cell(summary_value(r.summary, key), fmt)}</td>" for r in runs) + "</tr>"
                   for key, label, fmt in (("strategy", "strategy", "{}"), ("cycle", "cycle", "{}")) + SUMMARY_ROWS)
    changes = []
    for run in runs:
        diff = changed_params(run.params)
        body = "".join(f"<tr><td>{html.escape(k)}</td><td>{html.escape(str(d))}</td><td>{html.escape(str(v))}</td></tr>"
                       for k, d, v in diff)
        table = f"<table><tr><th>parameter</th><th>default</th><th>this run</th></tr>{body}</table>"
        changes.append(f"<h3>{html.escape(run.label)}</h3>" + (table if diff else "<p>the default vehicle, unchanged</p>"))
    when = datetime.datetime.now().isoformat(timespec="seconds")
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>body{{font-family:sans-serif;max-width:60rem;margin:1rem auto;color:#222}}table{{border-collapse:collapse;margin:.5rem 0}}
td,th{{border:1px solid #ccc;padding:.2rem .6rem;text-align:right}}td:first-child,th:first-child{{text-align:left}}
svg{{width:100%;height:auto}}</style></head><body>
<h1>{html.escape(title)}</h1>
<p>shev-dash {__version__}, made {when}.</p>
<h2>Summary</h2><table><tr><th></th>{head}</tr>{rows}</table>
<h2>Figures</h2>{''.join(f'<figure>{svg}</figure>' for svg in svgs)}
<h2>Parameters that differ from the default vehicle</h2>{''.join(changes)}
</body></html>
"""


def pdf_report(runs: list[RunData], path: Path) -> None:
    require("report")
    from matplotlib.backends.backend_pdf import PdfPages
    from matplotlib.figure import Figure
    _needs(runs)
    with PdfPages(path, metadata={"Title": "shev-dash report", "Creator": f"shev-dash {__version__}"}) as pdf:
        page = Figure(figsize=(8.27, 11.69))
        lines = [f"shev-dash report ({__version__})", ""]
        for run in runs:
            lines.append(f"{run.label}: {run.summary.get('strategy', '?')} on {run.summary.get('cycle', '?')}")
            lines += [f"    {label:34s} {_cell(summary_value(run.summary, key), fmt)}" for key, label, fmt in SUMMARY_ROWS]
            lines += [f"    {k} = {v} (default {d})" for k, d, v in changed_params(run.params)] or ["    the default vehicle"]
            lines.append("")
        page.text(0.06, 0.96, "\n".join(lines), va="top", family="monospace", fontsize=8)
        pdf.savefig(page)
        for fig in figures(runs):
            pdf.savefig(fig)


def write_report(runs: list[RunData], out: str | Path) -> Path:
    """Write the report for `runs` to `out` (.html or .pdf), atomically."""
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in (".html", ".pdf"):
        raise ReportError(f"{out}: a report is .html or .pdf")
    if suffix == ".html":
        text = html_report(runs)
        write_atomic(out, lambda tmp: tmp.write_text(text))
    else:
        write_atomic(out, lambda tmp: pdf_report(runs, tmp))
    return out


def run_report_html(store_root: str, run_ids: list[str]) -> str:
    """The HTML report of stored runs (for the API: runs in the reader process)."""
    from .store import RunStore
    store = RunStore(store_root, read_only=True)  # the server's store: never marks its running run interrupted
    return html_report([from_store(store, run_id) for run_id in run_ids])

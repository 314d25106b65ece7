"""Command line: `shev-dash serve | run | compare | sweep | calibrate | report | cycles | params | bench`."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import signal
import sys
import time
from pathlib import Path

from sim_core.errors import InputError
from sim_core.simulator import DEFAULT_KERNEL, KERNELS, ModelError

from ..live.scheduling import DEFAULT_RT_PRIORITY

KERNEL_HELP = ("compiled (numba, the default) or python (the same model functions interpreted, for a debugger; "
               "NUMBA_DISABLE_JIT=1 interprets the compiled loop itself)")

SUMMARY_ROWS = (
    ("cycle", "", "{}"), ("strategy", "", "{}"), ("dt_s", "s", "{:g}"), ("steps", "", "{}"),
    ("sim_time_s", "s", "{:.1f}"), ("wall_time_s", "s", "{:.2f}"), ("realtime_factor", "x", "{:.1f}"),
    ("distance_km", "km", "{:.3f}"), ("fuel_g", "g", "{:.1f}"), ("fuel_l_per_100km", "L/100km", "{:.2f}"),
    ("soc_initial", "", "{:.3f}"), ("soc_final", "", "{:.4f}"), ("soc_min", "", "{:.4f}"), ("soc_max", "", "{:.4f}"),
    ("speed_error_rms_kmh", "km/h", "{:.3f}"), ("speed_error_max_kmh", "km/h", "{:.3f}"),
    ("fuel_corrected_g", "g", "{:.1f}"), ("engine_starts", "", "{}"), ("apu_energy_kwh", "kWh", "{:.3f}"),
    ("regen_energy_kwh", "kWh", "{:.3f}"), ("energy_balance_error_pct", "%", "{:.2e}"),
)


def format_summary(s: dict) -> str:
    lines = []
    for key, unit, fmt in SUMMARY_ROWS:
        value = s.get(key)
        text = "-" if value is None else fmt.format(value)
        lines.append(f"{key:26s} {text:>14s} {unit}")
    lines.append("energy (kWh):")
    for key, value in s["energy_kwh"].items():
        lines.append(f"  {key:24s} {value:14.4f}")
    return "\n".join(lines)


def _in_range(convert: type, low: float, high: float = math.inf, above_low: bool = False):
    """An argparse type: the text as `convert` (int or float), checked to lie in the range."""
    kind = "a whole number" if convert is int else "a number"
    wanted = f"> {low:g}" if above_low else f">= {low:g}" if high == math.inf else f"in [{low:g}, {high:g}]"

    def parse(text: str):
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {kind}, got {text!r}") from None
        if not ((value > low if above_low else value >= low) and value <= high):  # NaN fails too
            raise argparse.ArgumentTypeError(f"must be {wanted}, got {text}")
        return value

    return parse


def _checked(rule):
    """An argparse type from one of the model's own rules (so the CLI refuses what the model would)."""
    def parse(text: str):
        try:
            return rule(float(text))
        except ValueError as exc:  # a number that is not one, or the rule's ParameterError
            raise argparse.ArgumentTypeError(str(exc) if isinstance(exc, InputError) else f"must be a number, got {text!r}") from None
    return parse


def _soc(text: str) -> float:
    from sim_core.blocks.battery import check_soc
    return _checked(check_soc)(text)


def _plant_step(text: str) -> float:
    from sim_core.simulator import check_plant_step
    return _checked(check_plant_step)(text)


_positive_float = _in_range(float, 0.0, above_low=True)
_positive_int = _in_range(int, 1)
_rt_priority = _in_range(int, 0, 99)


def _strategy(text: str) -> str:
    """An argparse type: a registered strategy's name, or `file.py:ClassName` (loaded and
    registered now; its name is returned)."""
    from sim_core.errors import ParameterError
    from sim_core.strategies import get, registry
    try:
        return registry.load_file(text).name if ".py:" in text else get(text).name
    except ParameterError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


CONTROLLERS = ("builtin", "can", "can-loopback")


def can_options(p, controller: bool = False, pedals: bool = False) -> None:
    """The CAN link's options (python-can interface and channel, the DBC and its mapping)."""
    if controller:
        p.add_argument("--controller", choices=CONTROLLERS, default="builtin",
                       help="builtin; can: commands from an external controller on the bus; can-loopback: the "
                            "reference controller in this process over a virtual bus (the whole DBC path)")
    if pedals:
        p.add_argument("--pedals", choices=("dashboard", "can"), default="dashboard",
                       help="can: manual driving takes the DRIVER_PEDALS frame from a pedal box on the bus")
    p.add_argument("--can-interface", default="virtual", help="python-can interface: virtual (default), socketcan, ...")
    p.add_argument("--can-channel", default="shev-dash", help="the bus channel (vcan0, can0, ...; default shev-dash)")
    p.add_argument("--can-dbc", help="your own DBC file (default: the one shipped, shev_dash/hil/data/shev_dash.dbc)")
    p.add_argument("--can-mapping", help="TOML naming your DBC's messages and signals ([messages], [signals])")
    if controller:
        p.add_argument("--can-hold-ms", type=_in_range(float, 0.0, 10000.0), default=50.0,
                       help="hold the last command this long without a valid answer, then the safe state (default 50)")
        p.add_argument("--can-reply-ms", type=_in_range(float, 0.1, 10000.0), default=5.0,
                       help="wait this long (wall time) for each answer (default 5; can-loopback: 1000)")


def can_link(a) -> dict:
    """The CAN options as keywords of `can_link.make_controller` (and `serve`)."""
    return {"interface": a.can_interface, "channel": a.can_channel, "dbc": a.can_dbc, "mapping": a.can_mapping,
            "hold_s": a.can_hold_ms / 1000.0, "reply_timeout_s": a.can_reply_ms / 1000.0}


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="shev-dash", description="Real-time testing of series-hybrid energy-management strategies.")
    sub = ap.add_subparsers(dest="command")

    serve = sub.add_parser("serve", help="start the real-time engine, the live dashboard and the API (the default)")
    serve.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    serve.add_argument("--port", type=int, default=8080, help="dashboard port (default 8080)")
    serve.add_argument("--api-port", type=int, default=8000, help="API port (default 8000)")
    serve.add_argument("--data-dir", help="where run logs and the run index live (default ~/.local/share/shev-dash)")
    serve.add_argument("--vehicle", help="vehicle parameter file (TOML)")
    serve.add_argument("--token", help="session token every control needs (default: $SHEV_DASH_TOKEN, else a new one, printed)")
    serve.add_argument("--rt-priority", type=_rt_priority, default=DEFAULT_RT_PRIORITY,
                       help=f"SCHED_FIFO priority of the simulation thread while paced (default {DEFAULT_RT_PRIORITY}; 0: normal scheduling)")
    cluster_options(serve, "local Dask worker processes for studies (default: one fewer than the cores)")
    can_options(serve, controller=True, pedals=True)

    best = sub.add_parser("optimum", help="the fuel optimum of a cycle by dynamic programming, and its schedule "
                                          "replayed in the forward model")
    best.add_argument("--cycle", default="arterial", help="built-in cycle name or CSV path (default arterial)")
    best.add_argument("--repeat", type=_positive_int, default=1)
    best.add_argument("--soc0", type=_soc, default=0.7, help="initial SOC (default 0.7)")
    best.add_argument("--soc-final", type=_soc, help="the least SOC at the end (default: soc0)")
    best.add_argument("--soc-window", default="0.4,0.9", help="the SOC the path must stay in, LOW,HIGH (default 0.4,0.9)")
    best.add_argument("--step", type=_positive_float, default=1.0, help="DP stage in s (whole controller steps; default 1)")
    best.add_argument("--soc-step", type=_positive_float, default=0.00025, help="SOC grid step (default 0.00025)")
    best.add_argument("--vehicle")
    best.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE")
    best.add_argument("--out", help="write the APU schedule (JSON: step_s, apu_power_w, engine_on, soc)")
    best.add_argument("--no-cache", dest="cache", action="store_false",
                      help="solve again even if this car, cycle and model were solved before")
    best.add_argument("--json", action="store_true")

    fmu = sub.add_parser("fmu", help="the plant as an FMI 2.0 co-simulation FMU (pythonfmu)")
    fmu_sub = fmu.add_subparsers(dest="fmu_command", required=True)
    export = fmu_sub.add_parser("export", help="write plant.fmu: the controller's commands (or the pedals) in, the measurement out")
    export.add_argument("out", help="the FMU file (.fmu)")
    export.add_argument("--vehicle", help="vehicle parameter file (TOML); its maps go into the FMU")
    export.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE")
    export.add_argument("--inputs", choices=("commands", "pedals"), default="commands",
                        help="commands: the controller stays outside (default); pedals: the built-in controller inside")
    export.add_argument("--soc0", type=_soc, default=0.7, help="initial SOC (default 0.7)")

    controller = sub.add_parser("controller", help="the built-in controller on a CAN bus, answering a plant "
                                                   "(`run|serve --controller can` on the other end)")
    controller.add_argument("--vehicle", help="vehicle parameter file (TOML)")
    controller.add_argument("--strategy", type=_strategy, help="energy-management strategy (default from the vehicle file)")
    can_options(controller)

    run = sub.add_parser("run", help="run a cycle with the PI driver as fast as possible and print a summary")
    run.add_argument("--cycle", default="arterial", help="built-in cycle name or CSV path (default arterial)")
    run.add_argument("--strategy", type=_run_strategy, metavar="NAME|FILE.py:CLASS|optimum:FILE",
                     help="energy-management strategy: a registered name (see `shev-dash params`), a class in a "
                          "Python file, or optimum:FILE, a schedule from `shev-dash optimum --out FILE` "
                          "(default from the vehicle file)")
    run.add_argument("--dt", type=_plant_step, default=0.001, help="plant step in s (default 0.001)")
    run.add_argument("--repeat", type=_positive_int, default=1, help="drive the cycle N times back to back")
    run.add_argument("--soc0", type=_soc, default=0.7, help="initial SOC (default 0.7)")
    run.add_argument("--vehicle", help="vehicle parameter file (TOML); default: the built-in series hybrid")
    run.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                     help="override one parameter (repeatable)")
    run.add_argument("--log", help="write the run log (.csv, .parquet or .mf4) and its .json sidecar")
    run.add_argument("--raster", type=_positive_float, default=0.01, help="log raster in s (a multiple of the 10 ms control step)")
    run.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    run.add_argument("--kernel", choices=KERNELS, default=DEFAULT_KERNEL, help=KERNEL_HELP)
    can_options(run, controller=True)

    compare = sub.add_parser("compare", help="run every strategy on the same cycle and print one row each")
    compare.add_argument("--cycle", default="arterial")
    compare.add_argument("--repeat", type=_positive_int, default=1)
    compare.add_argument("--soc0", type=_soc, default=0.7)
    compare.add_argument("--dt", type=_plant_step, default=0.001)
    compare.add_argument("--vehicle")
    compare.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE")
    compare.add_argument("--strategy", dest="strategies", type=_strategy, action="append", metavar="NAME|FILE.py:CLASS",
                         help="a strategy to compare (repeatable; default: every registered one)")
    compare.add_argument("--json", action="store_true", help="print a JSON list of summaries")
    compare.add_argument("--kernel", choices=KERNELS, default=DEFAULT_KERNEL, help=KERNEL_HELP)
    compare.add_argument("--no-optimum", dest="optimum", action="store_false",
                         help="skip the DP optimum and gap columns (a solve per strategy: about half a minute on ARTERIAL when not cached)")

    def study_options(p, strategy_help: str) -> None:
        p.add_argument("--cycle", default="arterial", help="built-in cycle name or CSV path (default arterial)")
        p.add_argument("--repeat", type=_positive_int, default=1, help="drive the cycle N times back to back")
        p.add_argument("--soc0", type=_soc, default=0.7, help="initial SOC (default 0.7)")
        p.add_argument("--dt", type=_plant_step, default=0.001, help="plant step in s (default 0.001)")
        p.add_argument("--vehicle", help="vehicle parameter file (TOML); default: the built-in series hybrid")
        p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                       help="fix one parameter for every point (repeatable)")
        p.add_argument("--strategy", required=strategy_help.startswith("the"), help=strategy_help)
        cluster_options(p, "private cluster: worker processes (default: one per core)")
        p.add_argument("--seed", type=_in_range(int, 0), default=0, help="random design or sampler seed (default 0)")
        p.add_argument("--kernel", choices=KERNELS, default=DEFAULT_KERNEL, help=KERNEL_HELP)
        p.add_argument("--json", action="store_true", help="JSON lines: one per point or trial, then the result")

    sweep = sub.add_parser("sweep", help="a grid or random design over parameters and strategies, on Dask; one Parquet row per point")
    study_options(sweep, "strategies, comma-separated (default: the vehicle file's)")
    sweep.add_argument("--vary", action="append", default=[], metavar="SECTION.KEY=A,B,C|START:STOP:COUNT",
                       help="a varied parameter: a list of values or an evenly spaced range (repeatable)")
    sweep.add_argument("--design", choices=("grid", "random"), default="grid",
                       help="grid: every combination; random: --points draws (lists by choice, ranges uniformly)")
    sweep.add_argument("--points", type=_positive_int, default=20, help="random design: points to draw (default 20)")
    sweep.add_argument("--optimum", action="store_true",
                       help="also each point's gap to the DP optimum of its car (a solve per car and final SOC, cached)")
    sweep.add_argument("--out", required=True, help="the study's Parquet file (points already in it are skipped)")

    calibrate = sub.add_parser("calibrate", help="optuna over a strategy's tunable parameters, trials on Dask; writes the best vehicle file")
    study_options(calibrate, "the strategy to calibrate")
    calibrate.add_argument("--objective", default="fuel_corrected_l_per_100km", help="the figure to minimise (default fuel_corrected_l_per_100km)")
    calibrate.add_argument("--constraint", dest="constraints", action="append", default=[], metavar="EXPR",
                           help='e.g. "soc_min>=0.6" or "abs(soc_final-soc_initial)<=0.02" (repeatable)')
    calibrate.add_argument("--trials", type=_positive_int, default=100, help="finished trials the study should have (default 100)")
    calibrate.add_argument("--no-optimum", dest="optimum", action="store_false",
                           help="skip the baseline's and the best trial's gaps to the DP optimum (two solves at the end)")
    calibrate.add_argument("--space", action="append", default=[], metavar="SECTION.KEY=LOW:HIGH",
                           help="search this range (replaces or adds to the strategy's own; repeatable)")
    calibrate.add_argument("--storage", help="optuna storage URL (default: SQLite in the data directory)")
    calibrate.add_argument("--data-dir", help="where the study database lives (default ~/.local/share/shev-dash)")
    calibrate.add_argument("--study", help="study name (default: derived from the question, so a rerun continues it)")
    calibrate.add_argument("--out", required=True, help="the best parameter set, as a whole vehicle file (.toml)")

    report = sub.add_parser("report", help="a report (HTML or PDF) of a run or a log file, or a comparison of several")
    report.add_argument("sources", nargs="+", metavar="RUN|LOG",
                        help="a run id from the data directory, or a log file (.csv, .parquet, .mf4 with its .json sidecar)")
    report.add_argument("--out", default="report.html", help="report.html or report.pdf (default report.html)")
    report.add_argument("--data-dir", help="where the runs are (default ~/.local/share/shev-dash)")

    sub.add_parser("cycles", help="list the built-in cycles")

    params = sub.add_parser("params", help="list every parameter with unit, range and default")
    params.add_argument("--strategy", type=_strategy, action="append", metavar="FILE.py:CLASS",
                        help="also load a strategy from a file, to list its parameters")
    params.add_argument("--json", action="store_true")

    bench = sub.add_parser("bench", help="benchmarks that print figures (model speed; real-time pacing)")
    bench.add_argument("what", choices=("model", "realtime", "dashboard", "soak", "sweep", "latency"))
    bench.add_argument("--points", type=_positive_int, default=40, help="sweep: points (default 40)")
    bench.add_argument("--repeat", type=_positive_int, default=3, help="sweep: cycle repeats per point (default 3)")
    bench.add_argument("--workers", type=_positive_int, help="sweep: Dask workers (default: one per core)")
    bench.add_argument("--browsers", type=_in_range(int, 0), default=None,
                       help="dashboard: headless browsers to open (default 2); soak: (default 0)")
    bench.add_argument("--runs", type=_positive_int, default=5, help="model: runs to take the median of")
    bench.add_argument("--seconds", type=_positive_float, default=None,
                       help="realtime: seconds to run, repeating the cycle as needed (default: the cycle once)")
    bench.add_argument("--hours", type=_positive_float, default=8.0, help="soak: simulated hours (default 8)")
    bench.add_argument("--time-scale", type=_in_range(float, 0.1, 10.0), default=10.0, help="soak: time scale (default 10)")
    bench.add_argument("--cycle", default="arterial")
    bench.add_argument("--rt-priority", type=_rt_priority, default=DEFAULT_RT_PRIORITY,
                       help=f"realtime, dashboard: SCHED_FIFO priority of the simulation thread (default {DEFAULT_RT_PRIORITY}; 0: normal scheduling)")
    bench.add_argument("--in-process", action="store_true",
                       help="realtime, dashboard, soak: the loop as a thread of this process, as before the board "
                            "(default: on its board, a process of its own, as serve runs it)")
    bench.add_argument("--samples", type=_positive_int, default=200, help="latency: pedal changes per case (default 200)")
    bench.add_argument("--json", action="store_true")
    bench.add_argument("--kernel", choices=KERNELS + ("both",), default="both",
                       help="model: the kernels to measure (default both)")
    return ap


def cluster_options(p, workers_help: str) -> None:
    """Where studies run: a private local cluster (TLS with a pair of its own), or an existing one."""
    p.add_argument("--scheduler", metavar="tls://HOST:8786",
                   help="an existing Dask cluster's scheduler (default: a private cluster of local worker processes, "
                        "TLS on 127.0.0.1 with a certificate pair made for it)")
    for part, what in (("ca", "the CA file"), ("cert", "this client's certificate"), ("key", "this client's key")):
        p.add_argument(f"--scheduler-tls-{part}", metavar="FILE",
                       help=f"--scheduler's TLS: {what} (default: Dask's configuration, distributed.comm.tls.*)")
    p.add_argument("--workers", type=_positive_int, help=workers_help)
    p.add_argument("--dask-dashboard", action="store_true",
                   help="also Dask's dashboard (off by default), reached on 127.0.0.1 with the token only")


def cluster_spec(a, tokens: tuple[str, ...] = ()):
    from ..studies.cluster import ClusterSpec
    return ClusterSpec(scheduler=a.scheduler, workers=a.workers, tls_ca=a.scheduler_tls_ca, tls_cert=a.scheduler_tls_cert,
                       tls_key=a.scheduler_tls_key, dashboard=a.dask_dashboard, tokens=tokens)


def cmd_serve(a) -> int:
    from ..server.serve import serve
    return serve(host=a.host, port=a.port, api_port=a.api_port, data_dir=a.data_dir, vehicle=a.vehicle,
                 rt_priority=a.rt_priority, token=a.token, cluster=cluster_spec(a),
                 controller=a.controller, pedals=a.pedals, can=can_link(a))


@contextlib.contextmanager
def progress_bar(total_sim_s: float, label: str, stream=None, force: bool = False):
    """A progress bar on a terminal (simulated time, real-time factor, time left); yields a
    function taking the share done (0..1), or None when `stream` is not a terminal."""
    stream = stream or sys.stderr
    if not (force or stream.isatty()):
        yield None
        return
    from tqdm import tqdm
    started = time.perf_counter()
    fmt = "{desc} {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} s simulated [{elapsed}<{remaining}{postfix}]"
    with tqdm(total=total_sim_s, desc=label, file=stream, bar_format=fmt, dynamic_ncols=True, leave=False) as bar:
        def update(fraction: float) -> None:
            bar.n = min(total_sim_s, fraction * total_sim_s)
            wall = time.perf_counter() - started
            bar.set_postfix_str(f"{bar.n / wall:.0f}x real time" if wall > 0 else "", refresh=False)
            bar.refresh()
        yield update


def _drive_seconds(a) -> float:
    from sim_core.cycles import load_cycle
    return load_cycle(a.cycle).duration_s * a.repeat


def _run_strategy(text: str) -> str:
    """`run --strategy`: a strategy as elsewhere, or `optimum:FILE`, a schedule written by
    `shev-dash optimum --out FILE`, played by the built-in controller."""
    return text if text.startswith("optimum:") else _strategy(text)


def cmd_run(a) -> int:
    from ..studies.batch import prepare_params, run_batch
    from ..hil.can_link import make_controller
    schedule = a.strategy[len("optimum:"):] if a.strategy and a.strategy.startswith("optimum:") else None
    params = prepare_params(a.vehicle, a.overrides, None if schedule else a.strategy)
    if schedule:
        if a.controller != "builtin":
            raise InputError("strategy", "a schedule is played by the built-in controller: not with --controller " + a.controller)
        from sim_core.blocks.controller import VehicleController
        from sim_core.strategies.schedule import ScheduleStrategy
        controller = VehicleController(params, strategy=ScheduleStrategy.from_file(schedule))
    else:
        controller = make_controller(a.controller, params, **can_link(a))
    try:
        with progress_bar(_drive_seconds(a), a.cycle) if not a.json else contextlib.nullcontext() as progress:
            summary = run_batch(cycle=a.cycle, params=params, dt_s=a.dt, repeat=a.repeat, soc0=a.soc0, log_path=a.log,
                                raster_s=a.raster, progress=progress, kernel=a.kernel, controller=controller)
    finally:
        if getattr(controller, "close", None) is not None:
            controller.close()
    if a.json:
        print(json.dumps(summary))
    else:
        print(format_summary(summary))
        if a.log:
            print(f"log written to {a.log} (+ {a.log}.json)")
    return 0


COMPARE_COLUMNS = (
    ("strategy", "{:>15s}", "strategy"), ("fuel_g", "{:8.1f}", "fuel g"), ("fuel_l_per_100km", "{:7.2f}", "L/100km"),
    ("fuel_corrected_g", "{:8.1f}", "fuel* g"), ("fuel_corrected_l_per_100km", "{:8.2f}", "L/100km*"),
    ("soc_initial", "{:6.3f}", "soc0"), ("soc_final", "{:6.3f}", "soc1"), ("soc_min", "{:6.3f}", "min"),
    ("soc_max", "{:6.3f}", "max"), ("engine_starts", "{:6d}", "starts"), ("apu_energy_kwh", "{:7.3f}", "APU kWh"),
    ("regen_energy_kwh", "{:8.3f}", "regen kWh"), ("speed_error_rms_kmh", "{:8.3f}", "err km/h"),
    ("optimum_fuel_g", "{:9.1f}", "optimum g"), ("gap_to_optimum_pct", "{:+7.2f}", "gap %"),
)


def format_compare(rows: list[dict]) -> str:
    with_optimum = any("optimum_fuel_g" in r for r in rows)
    columns = [c for c in COMPARE_COLUMNS if with_optimum or c[0] not in ("optimum_fuel_g", "gap_to_optimum_pct")]
    head = " ".join(f"{title:>{len(fmt.format(0 if 'd' in fmt or 'f' in fmt else ''))}s}" for _, fmt, title in columns)
    lines = [head]
    for r in rows:
        lines.append(" ".join(fmt.format(r[key]) if r.get(key) is not None else f"{'-':>{len(title)}s}"
                              for key, fmt, title in columns))
    lines.append("* corrected to zero change of stored battery energy at the run's own APU efficiency")
    if with_optimum:
        lines.append("optimum: the DP optimum of the car on the cycle (shev-dash optimum) from the same start to the "
                     "same final SOC as the run; gap: the run's fuel against it")
    return "\n".join(lines)


def cmd_compare(a) -> int:
    from sim_core.strategies import names
    from ..studies.batch import run_compare
    chosen = tuple(a.strategies or names())
    with progress_bar(_drive_seconds(a) * len(chosen), f"{a.cycle}, {len(chosen)} strategies") if not a.json \
            else contextlib.nullcontext() as progress:
        rows = run_compare(cycle=a.cycle, repeat=a.repeat, soc0=a.soc0, dt_s=a.dt, vehicle=a.vehicle,
                           overrides=a.overrides, strategies=chosen, progress=progress, kernel=a.kernel,
                           optimum=a.optimum)
    print(json.dumps(rows) if a.json else format_compare(rows))
    return 0


def cmd_report(a) -> int:
    from ..io.report import ReportError, from_log, from_store, write_report
    from ..io.store import RUN_ID, RunStore
    store = None
    runs = []
    try:
        for source in a.sources:
            if RUN_ID.fullmatch(source) and not Path(source).exists():
                if store is None:
                    from ..server.serve import default_data_dir
                    store = RunStore(a.data_dir or default_data_dir(), read_only=True)  # a server may be using it
                try:
                    runs.append(from_store(store, source))
                except (KeyError, FileNotFoundError):
                    raise InputError("run", f"no run {source} with a log in {store.root}") from None
            else:
                runs.append(from_log(source))
        out = write_report(runs, a.out)
    except ReportError as exc:
        raise InputError("report", str(exc)) from None
    print(f"report written to {out}")
    return 0


def cmd_cycles(a) -> int:
    from sim_core.cycles import builtin_names, load_cycle
    print(f"{'name':12s} {'duration_s':>10s} {'distance_km':>11s} {'max_kmh':>8s} {'stops':>5s}")
    for name in builtin_names():
        s = load_cycle(name).summary()
        print(f"{name:12s} {s['duration_s']:10.0f} {s['distance_km']:11.3f} {s['max_speed_kmh']:8.2f} {s['stops']:5d}")
    return 0


def cmd_params(a) -> int:
    from sim_core.paramspec import describe
    from sim_core.params import SECTIONS
    table = {name: describe(cls) for name, cls in SECTIONS.items()}
    if a.json:
        print(json.dumps(table, indent=1))
        return 0
    for section, rows in table.items():
        print(f"[{section}]")
        for r in rows:
            bounds = " ".join(f"{k}{r[k]}" for k in ("gt", "ge", "lt", "le") if k in r).replace("gt", ">").replace("ge", ">=").replace("lt", "<").replace("le", "<=")
            live = " (live)" if r["live"] else ""
            print(f"  {r['name']:34s} {str(r['default']):>22s} {r['unit']:10s} {bounds:22s} {r['doc']}{live}")
    return 0


def _study_inputs(a):
    from sim_core.cycles import load_cycle
    from ..studies.batch import prepare_params
    return prepare_params(a.vehicle, a.overrides), load_cycle(a.cycle)


@contextlib.contextmanager
def _cluster(a):
    import logging
    from ..studies.cluster import cluster_client, dashboard_link
    from ..server.security import new_token
    logging.getLogger("distributed").setLevel(logging.WARNING)
    spec = cluster_spec(a, (new_token(),) if a.dask_dashboard else ())
    with cluster_client(spec) as client:
        link = dashboard_link(client, spec)
        shown = f"{link}?token={spec.tokens[0]}" if link and spec.tokens else link or "off (--dask-dashboard)"
        print(f"dask: {len(client.nthreads())} workers; dashboard {shown}", file=sys.stderr)
        yield client


def _count_bar(total: int, label: str, a):
    if a.json or not sys.stderr.isatty():
        return None
    from tqdm import tqdm
    return tqdm(total=total, desc=label, file=sys.stderr, dynamic_ncols=True)


def cmd_sweep(a) -> int:
    from ..studies.design import design_size, parse_variation
    from ..studies.sweep import check_study_path, run_sweep
    check_study_path(a.out)
    params, cycle = _study_inputs(a)
    variations = [parse_variation(text) for text in a.vary]
    strategies = [_strategy(name.strip()) for name in a.strategy.split(",")] if a.strategy else [params.controller.strategy]
    total = design_size(variations, strategies, a.design, a.points)
    bar = _count_bar(total, f"sweep {a.cycle}", a)

    def on_row(row: dict, done: int, of: int) -> None:
        if a.json:
            print(json.dumps({"done": done, "total": of, "row": row}, default=str), flush=True)
        elif bar is not None:
            bar.n = done
            bar.set_postfix_str("failed: " + row["error"][:60] if row["error"] else "", refresh=True)

    with _cluster(a) as client:
        try:
            result = run_sweep(client, params, cycle, variations, strategies, a.out, repeat=a.repeat, soc0=a.soc0,
                               dt_s=a.dt, kernel=a.kernel, design=a.design, count=a.points, seed=a.seed, on_row=on_row,
                               optimum=a.optimum)
        finally:
            if bar is not None:
                bar.close()
    if a.json:
        print(json.dumps(result))
    else:
        print(f"{result['points']} points: {result['ran']} run, {result['skipped']} already in {a.out}, "
              f"{result['failed']} failed; written to {a.out}")
    return 0


def cmd_calibrate(a) -> int:
    from ..studies.calibrate import calibrate, default_storage, search_space, vehicle_file_text
    from ..studies.design import parse_constraint
    from ..server.serve import default_data_dir
    from ..studies.sweep import figure_keys
    from sim_core.cache import write_atomically
    if not a.out.lower().endswith(".toml"):
        raise InputError("out", f"the best parameter set is written as a .toml vehicle file, got {a.out!r}")
    params, cycle = _study_inputs(a)
    strategy = _strategy(a.strategy)
    keys = figure_keys()
    if a.objective not in keys:
        raise InputError("objective", f"unknown figure {a.objective!r} (known: {', '.join(sorted(keys))})")
    constraints = [parse_constraint(text, keys) for text in a.constraints]
    dims = search_space(strategy, a.space)
    storage = a.storage or default_storage(a.data_dir or default_data_dir())
    bar = _count_bar(a.trials, f"calibrate {strategy}", a)

    def on_trial(trial: dict) -> None:
        if a.json:
            print(json.dumps(trial), flush=True)
        elif bar is not None:
            bar.n = trial["trials"]
            bar.refresh()

    with _cluster(a) as client:
        try:
            result = calibrate(client, params, cycle, strategy, a.objective, constraints, a.trials, storage, dims,
                               repeat=a.repeat, soc0=a.soc0, dt_s=a.dt, kernel=a.kernel, seed=a.seed, name=a.study,
                               on_trial=on_trial, optimum=a.optimum)
        finally:
            if bar is not None:
                bar.close()
    best = result.pop("best_params_full")
    if best is not None:
        write_atomically(Path(a.out), vehicle_file_text(best).encode())
    result["out"] = a.out if best is not None else None
    if a.json:
        print(json.dumps(result))
    else:
        print(f"study {result['study']}: {result['trials']} trials, {result['feasible']} feasible")
        print(f"baseline {a.objective} = {result['baseline_value']:.4f}" + ("" if result["baseline_feasible"] else " (breaks a constraint)"))
        if best is None:
            print("no trial met every constraint: nothing written")
        else:
            print(f"best     {a.objective} = {result['best_value']:.4f} (trial {result['best_trial']})")
            for key, value in result["best_params"].items():
                print(f"  {key} = {value:.6g}")
            print(f"written to {a.out}: `shev-dash run --vehicle {a.out} --cycle {a.cycle} --repeat {a.repeat}` reproduces it")
        if a.optimum:
            print(_gap_closed_line(result))
    return 0 if best is not None else 1


def _gap_closed_line(result: dict) -> str:
    """How far the baseline and the best trial are from the DP optimum (each against the
    optimum to its own final SOC), and how much of the baseline's gap the calibration closed."""
    parts = [f"{name} {result[f'{name}_gap_pct']:+.2f} % (optimum {result[f'{name}_optimum_fuel_g']:.2f} g)"
             for name in ("baseline", "best") if result.get(f"{name}_gap_pct") is not None]
    line = "gap to the DP optimum at the same final SOC: " + (", ".join(parts) or "not known")
    if result.get("gap_closed_pct") is not None:
        line += f"; {result['gap_closed_pct']:.0f} % of the baseline's gap closed"
    if result.get("optimum_error"):
        line += f" ({result['optimum_error']})"
    return line


def cmd_optimum(a) -> int:
    from sim_core.cache import write_atomically
    from sim_core.cycles import load_cycle
    from sim_core.optimum import optimum, replay_controller
    from ..studies.batch import prepare_params, run_batch
    try:
        window = tuple(float(x) for x in a.soc_window.split(","))
    except ValueError:
        raise InputError("soc-window", f"must be LOW,HIGH, got {a.soc_window!r}") from None
    if len(window) != 2:
        raise InputError("soc-window", f"must be LOW,HIGH, got {a.soc_window!r}")
    params = prepare_params(a.vehicle, a.overrides)
    cycle = load_cycle(a.cycle).repeated(a.repeat)
    result = optimum(params, cycle, soc0=a.soc0, soc_final=a.soc_final, step_s=a.step, cache=a.cache,
                     soc_window=window, soc_step=a.soc_step)
    replay = run_batch(cycle, params=params, soc0=a.soc0, controller=replay_controller(params, result))
    # like for like: the DP from the same start to where the replay ended
    at_replay_end = optimum(params, cycle, soc0=a.soc0, soc_final=min(max(replay["soc_final"], window[0]), window[1]),
                            step_s=a.step, cache=a.cache, soc_window=window, soc_step=a.soc_step)
    if a.out:
        keep = {k: result[k] for k in ("step_s", "apu_power_w", "engine_on", "soc", "fuel_g", "cycle")}
        write_atomically(Path(a.out), json.dumps(keep).encode())
    figures = {k: v for k, v in result.items() if not isinstance(v, list)}
    figures["replay"] = {k: replay[k] for k in ("fuel_g", "fuel_corrected_g", "fuel_corrected_l_per_100km", "soc_final",
                                                 "engine_starts", "energy_balance_error_pct")}
    figures["replay"]["optimum_at_its_final_soc_g"] = at_replay_end["fuel_g"]
    if a.json:
        print(json.dumps(figures, default=float))
        return 0
    print(f"optimum of {result['cycle']} by DP ({result['stages']} stages of {result['step_s']:g} s, SOC grid of "
          f"{result['soc_points']} points in {window}, {result['apu_levels']} APU levels): "
          + ("from the cache, " if result["cached"] else "") + f"solved in {result['solve_s']:.1f} s, "
          f"{result['memory_mb']:.0f} MB of cost-to-go")
    print(f"  DP:     {result['fuel_g']:.2f} g, {result['fuel_l_per_100km']:.3f} L/100 km, SOC {a.soc0:.3f} -> "
          f"{result['soc_final']:.4f}, {result['starts']} engine starts")
    print(f"  replay: {replay['fuel_g']:.2f} g, corrected to the start's SOC {replay['fuel_corrected_g']:.2f} g "
          f"({replay['fuel_corrected_l_per_100km']:.3f} L/100 km), SOC -> {replay['soc_final']:.4f}, "
          f"{replay['engine_starts']} starts; the DP to that SOC: {at_replay_end['fuel_g']:.2f} g, so the replay is "
          f"{100.0 * (replay['fuel_g'] / at_replay_end['fuel_g'] - 1.0):+.2f} % on it")
    print("  (the replay is the forward car: the shaft runs up to each new level in a fraction of a second, the "
          "demand varies within each stage, the plant steps at 1 ms; the DP holds each stage's power at once)")
    return 0


def cmd_fmu(a) -> int:
    from ..studies.batch import prepare_params
    from ..hil.fmu import export_fmu
    out = export_fmu(prepare_params(a.vehicle, a.overrides), a.out, inputs=a.inputs, soc0=a.soc0)
    print(f"FMI 2.0 co-simulation FMU written to {out} (inputs: {a.inputs}); load it with any FMI master, e.g. fmpy")
    return 0


def cmd_controller(a) -> int:
    import threading
    from ..studies.batch import prepare_params
    from ..hil.can_link import CanSchema, ReferenceController, open_bus
    params = prepare_params(a.vehicle, (), a.strategy)
    reference = ReferenceController(open_bus(a.can_interface, a.can_channel), params, CanSchema(a.can_dbc, a.can_mapping))
    print(f"controller ({params.controller.strategy}) on {a.can_interface} {a.can_channel}: answering the plant; "
          "Ctrl-C stops", flush=True)
    stop = threading.Event()
    try:
        reference.serve(stop)
    except KeyboardInterrupt:
        pass
    finally:
        reference.bus.shutdown()
        print(f"answered {reference.answered} steps ({reference.bad_checksum} frames with a bad checksum dropped)")
    return 0


def cmd_bench(a) -> int:
    from ..bench.benchmarks import bench_dashboard, bench_latency, bench_model, bench_realtime, bench_soak, bench_sweep
    if a.what == "latency":
        return bench_latency(samples=a.samples, browsers=(a.browsers,) if a.browsers is not None else (0, 2, 5),
                             as_json=a.json, rt_priority=a.rt_priority)
    if a.what == "sweep":
        return bench_sweep(points=a.points, repeat=a.repeat, workers=a.workers, as_json=a.json, cycle=a.cycle)
    if a.what == "model":
        return bench_model(runs=a.runs, as_json=a.json, cycle=a.cycle,
                           kernels=KERNELS if a.kernel == "both" else (a.kernel,))
    if a.what == "dashboard":
        return bench_dashboard(seconds=a.seconds or 60.0, browsers=max(1, a.browsers if a.browsers is not None else 2),
                               as_json=a.json, cycle=a.cycle, rt_priority=a.rt_priority, in_process=a.in_process)
    if a.what == "soak":
        return bench_soak(hours=a.hours, time_scale=a.time_scale, browsers=a.browsers or 0, as_json=a.json,
                          rt_priority=a.rt_priority, in_process=a.in_process)
    return bench_realtime(seconds=a.seconds, as_json=a.json, cycle=a.cycle, rt_priority=a.rt_priority,
                          in_process=a.in_process)


def main(argv: list[str] | None = None) -> int:
    """The program (`argv` None: the command line) or a call with the given arguments."""
    parser = build_parser()
    as_program = argv is None
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or (argv[0].startswith("-") and argv[0] not in ("-h", "--help")):
        argv = ["serve"] + argv  # `shev-dash [--port ...]` is `shev-dash serve [--port ...]`
    a = parser.parse_args(argv)
    handlers = {"serve": cmd_serve, "run": cmd_run, "compare": cmd_compare, "sweep": cmd_sweep,
                "calibrate": cmd_calibrate, "controller": cmd_controller,
                "fmu": cmd_fmu, "optimum": cmd_optimum, "report": cmd_report, "cycles": cmd_cycles, "params": cmd_params, "bench": cmd_bench}
    signal.signal(signal.SIGTERM, _terminate)
    try:
        return handlers[a.command](a)
    except InputError as exc:
        print(f"shev-dash: error: {exc}", file=sys.stderr)
        return 2
    except ModelError as exc:
        print(f"shev-dash: the model stopped: {exc}" + _log_note(a, "log so far in"), file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        if as_program:  # on the way out, the log written: a further Ctrl-C or SIGTERM changes nothing
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
        print("shev-dash: interrupted" + _log_note(a, "log so far written to"), file=sys.stderr)
        return 130


def _log_note(a, words: str) -> str:
    """What became of the log after an interruption: only a file that exists is called written."""
    log = getattr(a, "log", None)
    if not log:
        return ""
    return f"; {words} {log}" if Path(log).exists() else f"; no log was written to {log}"


def _terminate(signum, frame):
    """SIGTERM ends a command the way Ctrl-C does, so logs are written on the way out."""
    raise KeyboardInterrupt("terminated")

"""`shev-dash run` and `shev-dash compare`: a cycle driven by the PI driver as fast as the
model goes, one strategy or all of them."""

from __future__ import annotations

import contextlib
import json
import sys
import time

from sim_core.errors import InputError

from sim_core.runspec import BATCH

from ..machine_code import compile_first
from .options import can_link, can_options, drive_seconds, load_vehicle, positive_float, progress_bar, run_spec, spec_options, strategy_name


def add_parsers(sub) -> dict:
    run = sub.add_parser("run", help="run a cycle with the PI driver as fast as possible and print a summary")
    spec_options(run, BATCH, skip=("strategy",))
    run.add_argument("--strategy", type=run_strategy, metavar="NAME|FILE.py:CLASS|optimum:FILE",
                     help="energy-management strategy: a registered name (see `shev-dash params`), a class in a "
                          "Python file, or optimum:FILE, a schedule from `shev-dash optimum --out FILE` "
                          "(default from the vehicle file)")
    run.add_argument("--log", help="write the run log (.csv, .parquet or .mf4) and its .json sidecar")
    run.add_argument("--raster", type=positive_float, default=0.01, help="log raster in s (a multiple of the 10 ms control step)")
    run.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    can_options(run, controller=True)

    compare = sub.add_parser("compare", help="run every strategy on the same cycle and print one row each")
    spec_options(compare, BATCH, skip=("strategy",))
    compare.add_argument("--strategy", dest="strategies", type=strategy_name, action="append", metavar="NAME|FILE.py:CLASS",
                         help="a strategy to compare (repeatable; default: every registered one)")
    compare.add_argument("--json", action="store_true", help="print a JSON list of summaries")
    compare.add_argument("--no-optimum", dest="optimum", action="store_false",
                         help="skip the DP optimum and gap columns (a solve per strategy: a few seconds on ARTERIAL when not cached)")
    return {"run": cmd_run, "compare": cmd_compare}


SUMMARY_ROWS = (
    ("cycle", "", "{}"), ("strategy", "", "{}"), ("dt_s", "s", "{:g}"), ("steps", "", "{}"),
    ("sim_time_s", "s", "{:.1f}"), ("wall_time_s", "s", "{:.2f}"), ("realtime_factor", "x", "{:.1f}"),
    ("kernel_time_s", "s", "{:.3f}"), ("kernel_realtime_factor", "x", "{:.1f}"),
    ("distance_km", "km", "{:.3f}"), ("fuel_g", "g", "{:.1f}"), ("fuel_l_per_100km", "L/100km", "{:.2f}"),
    ("soc_initial", "", "{:.3f}"), ("soc_final", "", "{:.4f}"), ("soc_min", "", "{:.4f}"), ("soc_max", "", "{:.4f}"),
    ("start", "", "{}"), ("ambient_c", "degC", "{:.1f}"), ("battery_temperature_start_c", "degC", "{:.1f}"),
    ("battery_temperature_mean_c", "degC", "{:.1f}"), ("battery_temperature_final_c", "degC", "{:.1f}"),
    ("engine_coolant_start_c", "degC", "{:.1f}"), ("engine_coolant_final_c", "degC", "{:.1f}"),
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


def run_strategy(text: str) -> str:
    """`run --strategy`: a strategy as elsewhere, or `optimum:FILE`, a schedule written by
    `shev-dash optimum --out FILE`, played by the built-in controller."""
    return text if text.startswith("optimum:") else strategy_name(text)


def cmd_run(a) -> int:
    from ..studies.batch import run_batch
    from ..hil.can_link import make_controller
    schedule = a.strategy[len("optimum:"):] if a.strategy and a.strategy.startswith("optimum:") else None
    spec = run_spec(a, BATCH, strategy=None if schedule else a.strategy)
    car = load_vehicle(a)
    params = spec.params(car)
    controller = strategy = None
    if schedule:
        if a.controller != "builtin":
            raise InputError("strategy", "a schedule is played by the built-in controller: not with --controller " + a.controller)
        from sim_core.strategies.schedule import ScheduleStrategy
        strategy = ScheduleStrategy.from_file(schedule)
    else:
        controller = make_controller(a.controller, params, **can_link(a))
    compile_first(sys.stderr)  # standard output may be JSON
    try:
        with progress_bar(drive_seconds(spec), spec.cycle_name) if not a.json else contextlib.nullcontext() as progress:
            summary = run_batch(spec, car, log_path=a.log, raster_s=a.raster, progress=progress, controller=controller,
                                strategy=strategy)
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
    spec = run_spec(a, BATCH)
    chosen = tuple(a.strategies or names())
    compile_first(sys.stderr)  # standard output may be JSON
    if a.optimum:
        print(f"compare: also solving the DP optimum of the car on {spec.cycle_name} for each strategy's gap "
              f"(kept in the cache once solved; --no-optimum skips it)", file=sys.stderr, flush=True)
    with progress_bar(drive_seconds(spec) * len(chosen), f"{spec.cycle_name}, {len(chosen)} strategies") if not a.json \
            else contextlib.nullcontext() as progress:
        rows = run_compare(spec, load_vehicle(a), strategies=chosen, progress=progress, optimum=a.optimum,
                           optimum_done=None if a.json else _say_optimum(len(chosen)))
    print(json.dumps(rows) if a.json else format_compare(rows))
    return 0


def _say_optimum(count: int):
    started = time.perf_counter()

    def said(strategy: str, solved: int) -> None:
        print(f"  optimum for {strategy}'s gap: {solved} of {count} solved, {time.perf_counter() - started:.1f} s",
              file=sys.stderr, flush=True)
    return said

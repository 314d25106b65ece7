"""`shev-dash sweep` and `shev-dash calibrate`: studies on a Dask cluster (the `studies` extra)."""

from __future__ import annotations

import contextlib
import json
import sys
from pathlib import Path

from sim_core.errors import InputError

from sim_core.runspec import BATCH

from .options import (cluster_options, cluster_spec, in_range, load_vehicle, positive_int, run_spec, spec_options,
                      strategy_name)


def study_options(p, strategy_help: str) -> None:
    spec_options(p, BATCH, skip=("strategy",), helps={"overrides": "fix one parameter for every point (repeatable)"})
    p.add_argument("--strategy", required=strategy_help.startswith("the"), help=strategy_help)
    cluster_options(p, local="threads")
    p.add_argument("--seed", type=in_range(int, 0), default=0, help="random design or sampler seed (default 0)")
    p.add_argument("--json", action="store_true", help="JSON lines: one per point or trial, then the result")


def add_parsers(sub) -> dict:
    sweep = sub.add_parser("sweep", help="a grid or random design over parameters and strategies, on Dask; one Parquet row per point")
    study_options(sweep, "strategies, comma-separated (default: the vehicle file's)")
    sweep.add_argument("--vary", action="append", default=[], metavar="SECTION.KEY=A,B,C|START:STOP:COUNT",
                       help="a varied parameter: a list of values or an evenly spaced range (repeatable)")
    sweep.add_argument("--design", choices=("grid", "random"), default="grid",
                       help="grid: every combination; random: --points draws (lists by choice, ranges uniformly)")
    sweep.add_argument("--points", type=positive_int, default=20, help="random design: points to draw (default 20)")
    sweep.add_argument("--optimum", action="store_true",
                       help="also each point's gap to the DP optimum of its car (a solve per car and final SOC, cached)")
    sweep.add_argument("--out", required=True, help="the study's Parquet file (points already in it are skipped)")

    calibrate = sub.add_parser("calibrate",
                               help="optuna over a strategy's tunable parameters, trials on Dask; writes the best vehicle file")
    study_options(calibrate, "the strategy to calibrate")
    calibrate.add_argument("--objective", default="fuel_corrected_l_per_100km",
                           help="the figure to minimise (default fuel_corrected_l_per_100km)")
    calibrate.add_argument("--constraint", dest="constraints", action="append", default=[], metavar="EXPR",
                           help='e.g. "soc_min>=0.6" or "abs(soc_final-soc_initial)<=0.02" (repeatable)')
    calibrate.add_argument("--trials", type=positive_int, default=100, help="finished trials the study should have (default 100)")
    calibrate.add_argument("--no-optimum", dest="optimum", action="store_false",
                           help="skip the baseline's and the best trial's gaps to the DP optimum (two solves at the end)")
    calibrate.add_argument("--space", action="append", default=[], metavar="SECTION.KEY=LOW:HIGH",
                           help="search this range (replaces or adds to the strategy's own; repeatable)")
    calibrate.add_argument("--storage", help="optuna storage URL (default: SQLite in the data directory)")
    calibrate.add_argument("--data-dir", help="where the study database lives (default ~/.local/share/shev-dash)")
    calibrate.add_argument("--study", help="study name (default: derived from the question, so a rerun continues it)")
    calibrate.add_argument("--out", required=True, help="the best parameter set, as a whole vehicle file (.toml)")
    return {"sweep": cmd_sweep, "calibrate": cmd_calibrate}


@contextlib.contextmanager
def _workers(a):
    import logging
    from ..studies.cluster import dashboard_link, study_workers
    from ..access import new_token
    logging.getLogger("distributed").setLevel(logging.WARNING)
    spec = cluster_spec(a, (new_token(),) if a.dask_dashboard else ())
    with study_workers(spec) as workers:
        link = dashboard_link(workers, spec)
        shown = f"{link}?token={spec.tokens[0]}" if link and spec.tokens else link
        print(f"runs on {spec.described()}" + (f"; Dask dashboard {shown}" if shown else ""), file=sys.stderr)
        yield workers


def _count_bar(total: int, label: str, a):
    if a.json or not sys.stderr.isatty():
        return None
    from tqdm import tqdm
    return tqdm(total=total, desc=label, file=sys.stderr, dynamic_ncols=True)


def cmd_sweep(a) -> int:
    from ..studies.design import design_size, parse_variation
    from ..studies.sweep import check_study_path, run_sweep
    check_study_path(a.out)
    car, spec = load_vehicle(a), run_spec(a, BATCH, strategy=None)
    variations = [parse_variation(text) for text in a.vary]
    strategies = ([strategy_name(name.strip()) for name in a.strategy.split(",")] if a.strategy
                  else [spec.params(car).controller.strategy])
    total = design_size(variations, strategies, a.design, a.points)
    bar = _count_bar(total, f"sweep {spec.cycle_name}", a)

    def on_row(row: dict, done: int, of: int) -> None:
        if a.json:
            print(json.dumps({"done": done, "total": of, "row": row}, default=str), flush=True)
        elif bar is not None:
            bar.n = done
            bar.set_postfix_str("failed: " + row["error"][:60] if row["error"] else "", refresh=True)

    with _workers(a) as workers:
        try:
            result = run_sweep(workers, car, spec, variations, strategies, a.out, design=a.design, count=a.points,
                               seed=a.seed, on_row=on_row, optimum=a.optimum)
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
    strategy = strategy_name(a.strategy)
    car, spec = load_vehicle(a), run_spec(a, BATCH, strategy=strategy)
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

    with _workers(a) as workers:
        try:
            result = calibrate(workers, car, spec, a.objective, constraints, a.trials, storage, dims, seed=a.seed,
                               name=a.study, on_trial=on_trial, optimum=a.optimum)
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
        broken = "" if result["baseline_feasible"] else " (breaks a constraint)"
        print(f"baseline {a.objective} = {result['baseline_value']:.4f}{broken}")
        if best is None:
            print("no trial met every constraint: nothing written")
        else:
            print(f"best     {a.objective} = {result['best_value']:.4f} (trial {result['best_trial']})")
            for key, value in result["best_params"].items():
                print(f"  {key} = {value:.6g}")
            print(f"written to {a.out}: `shev-dash run --vehicle {a.out} --cycle {spec.cycle_name} --repeat {spec.repeat}` "
                  "reproduces it")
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

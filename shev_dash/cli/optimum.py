"""`shev-dash optimum`: the fuel optimum of a cycle by dynamic programming, replayed in the forward model."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from sim_core.errors import InputError

from sim_core.runspec import STUDY

from ..machine_code import compile_first
from ..progress import process_age_s
from .options import load_vehicle, positive_float, run_spec, soc_value, spec_options


def add_parsers(sub) -> dict:
    best = sub.add_parser("optimum", help="the fuel optimum of a cycle by dynamic programming, and its schedule "
                                          "replayed in the forward model")
    spec_options(best, STUDY, skip=("dt_s", "strategy"))
    best.add_argument("--soc-final", type=soc_value, help="the least SOC at the end (default: soc0)")
    best.add_argument("--soc-window", default="0.4,0.9", help="the SOC the path must stay in, LOW,HIGH (default 0.4,0.9)")
    best.add_argument("--step", type=positive_float, default=1.0, help="DP stage in s (whole controller steps; default 1)")
    best.add_argument("--soc-step", type=positive_float, default=0.00025, help="SOC grid step (default 0.00025)")
    best.add_argument("--out", help="write the APU schedule (JSON: step_s, apu_power_w, engine_on, soc)")
    best.add_argument("--no-cache", dest="cache", action="store_false",
                      help="solve again even if this car, cycle and model were solved before")
    best.add_argument("--json", action="store_true")
    return {"optimum": cmd_optimum}


def cmd_optimum(a) -> int:
    from sim_core.cache import write_atomically
    from sim_core.optimum import optimum, replay_strategy
    from ..studies.batch import run_batch
    try:
        window = tuple(float(x) for x in a.soc_window.split(","))
    except ValueError:
        raise InputError("soc-window", f"must be LOW,HIGH, got {a.soc_window!r}") from None
    if len(window) != 2:
        raise InputError("soc-window", f"must be LOW,HIGH, got {a.soc_window!r}")
    spec = run_spec(a, STUDY)
    car = load_vehicle(a)
    compiling_s = compile_first(sys.stderr)  # standard output may be JSON
    wall = {"start": time.perf_counter()}
    before_s = process_age_s()  # the interpreter's start, the imports, the car's load (and the compiling)
    result = optimum(car, spec, soc_final=a.soc_final, step_s=a.step, cache=a.cache, soc_window=window, soc_step=a.soc_step)
    wall["optimum"] = time.perf_counter()
    replay = run_batch(spec, car, strategy=replay_strategy(result))
    wall["replay"] = time.perf_counter()
    # like for like: the DP from the same start to where the replay ended
    at_replay_end = optimum(car, spec, soc_final=min(max(replay["soc_final"], window[0]), window[1]),
                            step_s=a.step, cache=a.cache, soc_window=window, soc_step=a.soc_step)
    wall["end"] = time.perf_counter()
    if a.out:
        keep = {k: result[k] for k in ("step_s", "apu_power_w", "engine_on", "soc", "fuel_g", "cycle")}
        write_atomically(Path(a.out), json.dumps(keep).encode())
    figures = {k: v for k, v in result.items() if not isinstance(v, list)}
    figures["replay"] = {k: replay[k] for k in ("fuel_g", "fuel_corrected_g", "fuel_corrected_l_per_100km", "soc_final",
                                                 "engine_starts", "energy_balance_error_pct")}
    figures["replay"]["optimum_at_its_final_soc_g"] = at_replay_end["fuel_g"]
    figures["wall_time_s"] = {"total": wall["end"] - wall["start"] + (before_s or 0.0), "compiling": compiling_s,
                              "before": None if before_s is None else before_s - compiling_s,
                              "optimum": wall["optimum"] - wall["start"],
                              "replay": wall["replay"] - wall["optimum"], "optimum_at_replay_end": wall["end"] - wall["replay"]}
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
    took = figures["wall_time_s"]
    before = f"the start (interpreter, imports, the car) {took['before']:.1f} s, " if before_s is not None else ""
    if compiling_s:
        before += f"compiling the model (once on this machine) {compiling_s:.1f} s, "
    print(f"  wall time {took['total']:.1f} s since the command started: {before}the optimum {took['optimum']:.1f} s "
          f"(the demand run, the engine's start costs and the DP's {result['solve_s']:.1f} s of solve), the replay "
          f"{took['replay']:.1f} s, the DP to the replay's SOC {took['optimum_at_replay_end']:.1f} s")
    return 0

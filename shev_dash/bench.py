"""Benchmarks that print figures (never timed unit tests): medians of several runs."""

from __future__ import annotations

import json
import statistics
import time

from sim_core.cycles import load_cycle
from sim_core.params import load_params
from sim_core.simulator import Simulator


def _python_loop_us() -> float:
    """A fixed pure-Python float loop, to compare machines: median us per 100 iterations."""
    samples = []
    for _ in range(7):
        t = time.perf_counter()
        for _ in range(200):
            x = 0.0
            for i in range(100):
                x += i * 0.5
        samples.append((time.perf_counter() - t) / 200 * 1e6)
    return statistics.median(samples)


def bench_model(runs: int = 5, as_json: bool = False, cycle: str = "arterial", dt_s: float = 0.001) -> int:
    params = load_params()
    drive = load_cycle(cycle)
    results = {}
    for strategy in ("thermostat",):
        walls = []
        steps = 0
        for _ in range(runs):
            sim = Simulator(params.with_overrides({"controller.strategy": strategy}), drive, soc0=0.35, dt_s=dt_s)
            t = time.perf_counter()
            sim.run()
            walls.append(time.perf_counter() - t)
            steps = sim.step_count
        wall = statistics.median(walls)
        results[strategy] = {"runs": runs, "steps": steps, "sim_time_s": drive.duration_s, "wall_time_median_s": wall,
                             "wall_time_min_s": min(walls), "wall_time_max_s": max(walls),
                             "steps_per_s": steps / wall, "step_cost_us": wall / steps * 1e6,
                             "realtime_factor": drive.duration_s / wall}
    out = {"cycle": cycle, "dt_s": dt_s, "python_loop_us_per_100": _python_loop_us(), "strategies": results}
    if as_json:
        print(json.dumps(out))
        return 0
    print(f"model benchmark: {cycle}, dt {dt_s * 1000:g} ms, median of {runs} runs "
          f"(machine: {out['python_loop_us_per_100']:.2f} us per 100-iteration float loop)")
    print(f"{'strategy':16s} {'steps/s':>10s} {'us/step':>8s} {'realtime x':>10s} {'wall s (min-max)':>20s}")
    for name, r in results.items():
        print(f"{name:16s} {r['steps_per_s']:10.0f} {r['step_cost_us']:8.2f} {r['realtime_factor']:10.1f} "
              f"{r['wall_time_median_s']:8.2f} ({r['wall_time_min_s']:.2f}-{r['wall_time_max_s']:.2f})")
    return 0

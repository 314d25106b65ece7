"""`shev-dash bench model`: the model's speed, the compiled and the interpreted kernels against a
plain Python loop and FASTSim where it is installed, and a warm start's wall time; medians of
several runs, printed (never a timed unit test)."""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sim_core.cycles import load_cycle
from sim_core.params import load_params
from sim_core.simulator import Simulator
from sim_core.units import KMH_PER_MPS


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


def built_in_strategies() -> tuple[str, ...]:
    """The strategies shev-dash brings (the registry's, not a user's or a package's)."""
    from sim_core.strategies import strategies
    return tuple(info.name for info in strategies() if info.origin == "built in")


def _median_run(params, drive, dt_s: float, kernel: str, runs: int) -> dict:
    """Median wall time of `runs` whole-cycle runs (the build, with its compilation or cache
    load, is not timed; `first_build_s` is the first build's time in this process)."""
    walls, builds = [], []
    sim = None
    for _ in range(runs):
        t = time.perf_counter()
        sim = Simulator(params, drive, soc0=0.5, dt_s=dt_s, kernel=kernel)
        builds.append(time.perf_counter() - t)
        t = time.perf_counter()
        sim.run()
        walls.append(time.perf_counter() - t)
    wall = statistics.median(walls)
    return {"runs": runs, "steps": sim.step_count, "wall_time_median_s": wall, "wall_time_min_s": min(walls),
            "wall_time_max_s": max(walls), "ns_per_step": wall / sim.step_count * 1e9,
            "realtime_factor": drive.duration_s / wall, "fuel_g": sim.engine.fuel_g, "first_build_s": builds[0]}


def _fastsim_prius(drive, runs: int) -> dict | None:
    """FASTSim 3's 2016 Prius on the same cycle (1 s steps), if FASTSim is installed:
    the median of `runs` walks (building the SimDrive is not timed, as ours is not)."""
    try:
        import fastsim
    except ImportError:
        return None
    cycle = fastsim.Cycle.from_pydict({"time_seconds": [float(t) for t in drive.time_s],
                                       "speed_meters_per_second": [v / KMH_PER_MPS for v in drive.speed_kmh]})
    vehicle = fastsim.Vehicle.from_resource("2016_TOYOTA_Prius_Two.yaml")
    vehicle.set_save_interval(None)
    walls = []
    for _ in range(runs):
        run = fastsim.SimDrive(vehicle, cycle)
        t = time.perf_counter()
        run.walk()
        walls.append(time.perf_counter() - t)
    wall = statistics.median(walls)
    return {"version": getattr(fastsim, "__version__", "?"), "vehicle": "2016_TOYOTA_Prius_Two", "dt_s": 1.0,
            "wall_time_median_s": wall, "realtime_factor": drive.duration_s / wall}


def _wall_time_s(command: list[str], env: dict[str, str] | None = None, runs: int = 3) -> float:
    """Median wall time of `command` in a new process, after one run to warm every cache."""
    walls = []
    for n in range(runs + 1):
        t = time.perf_counter()
        subprocess.run(command, check=True, stdout=subprocess.DEVNULL, env=env)
        if n:
            walls.append(time.perf_counter() - t)
    return statistics.median(walls)


# numba's own start: import it and call one cached function, in a cache folder of its own
_NUMBA_FLOOR = """
import sys
sys.path.insert(0, sys.argv[1])
import numba_floor
numba_floor.add_one(1.0)
"""


def _warm_start_s(cycle: str) -> dict[str, float]:
    """Median wall time of a whole `shev-dash run --cycle NAME --json` in a new process with
    warm caches, and of numba's start alone (import, one cached function): the floor that
    any compiled run pays. Python may write its bytecode cache, as it does for a user
    (PYTHONDONTWRITEBYTECODE would make it compile the changed modules at every start)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    run_s = _wall_time_s([sys.executable, "-m", "shev_dash", "run", "--cycle", cycle, "--json"], env)
    with tempfile.TemporaryDirectory() as folder:
        Path(folder, "numba_floor.py").write_text(
            "from numba import njit\n\n\n@njit(cache=True)\ndef add_one(x):\n    return x + 1.0\n")
        floor_s = _wall_time_s([sys.executable, "-c", _NUMBA_FLOOR, folder],
                               {**env, "NUMBA_CACHE_DIR": str(Path(folder, "cache"))})
    return {"run_s": run_s, "numba_floor_s": floor_s}


def bench_model(runs: int = 5, as_json: bool = False, cycle: str = "arterial",
                kernels: tuple[str, ...] = ("compiled", "python"), dts: tuple[float, ...] = (0.001, 0.01)) -> int:
    """Per kernel, plant step and built-in strategy: real-time factor and ns per step (median
    of `runs`); fuel at each step against the finest; FASTSim 3's Prius on the same cycle when
    it is installed; and the wall time of a whole `shev-dash run` from warm caches."""
    params = load_params()
    drive = load_cycle(cycle)
    results = []
    for kernel in kernels:
        for dt_s in dts:
            for strategy in built_in_strategies():
                r = _median_run(params.with_overrides({"controller.strategy": strategy}), drive, dt_s, kernel,
                                runs if kernel == "compiled" else max(1, min(runs, 3)))
                results.append({"kernel": kernel, "dt_s": dt_s, "strategy": strategy, **r})
    finest = min(dts)
    for r in results:
        ref = next(x for x in results if x["kernel"] == r["kernel"] and x["strategy"] == r["strategy"] and x["dt_s"] == finest)
        r["fuel_vs_finest_pct"] = 100.0 * (r["fuel_g"] / ref["fuel_g"] - 1.0) if ref["fuel_g"] else 0.0
    fastsim = _fastsim_prius(drive, runs)
    out = {"cycle": cycle, "duration_s": drive.duration_s, "python_loop_us_per_100": _python_loop_us(),
           "results": results, "fastsim": fastsim, "warm_start_s": _warm_start_s(cycle)}
    if as_json:
        print(json.dumps(out))
        return 0
    print(f"model benchmark: {cycle} ({drive.duration_s:g} s), median of {runs} runs (python kernel: up to 3); "
          f"machine: {out['python_loop_us_per_100']:.2f} us per 100-iteration float loop")
    print(f"{'kernel':9s} {'dt ms':>5s} {'strategy':15s} {'realtime x':>10s} {'ns/step':>8s} {'fuel g':>9s} "
          f"{'vs finest':>9s} {'first build s':>13s}")
    for r in results:
        print(f"{r['kernel']:9s} {r['dt_s'] * 1000:5g} {r['strategy']:15s} {r['realtime_factor']:10.0f} "
              f"{r['ns_per_step']:8.0f} {r['fuel_g']:9.3f} {r['fuel_vs_finest_pct']:8.4f}% {r['first_build_s']:13.2f}")
    if fastsim is None:
        print("FASTSim: not installed (pip install -e '.[bench]' to compare)")
    else:
        print(f"FASTSim {fastsim['version']}, {fastsim['vehicle']} at 1 s steps: {fastsim['realtime_factor']:.0f}x real time")
        for r in results:
            if r["kernel"] == "compiled" and r["dt_s"] == max(dts):
                print(f"  shev-dash compiled at {r['dt_s'] * 1000:g} ms, {r['strategy']}: "
                      f"{r['realtime_factor'] / fastsim['realtime_factor']:.2f} x FASTSim's simulated seconds per wall second")
    warm = out["warm_start_s"]
    print(f"warm start: `shev-dash run --cycle {cycle}` takes {warm['run_s']:.2f} s of wall time in all (median of 3); "
          f"numba's own start alone (import, one cached function) {warm['numba_floor_s']:.2f} s")
    return 0

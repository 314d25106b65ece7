"""`shev-dash bench`: the benchmarks that print figures (their code is `shev_dash.bench`, imported only here)."""

from __future__ import annotations

from sim_core.simulator import KERNELS

from .options import in_range, positive_float, positive_int, rt_priority_option


MODES = {
    "model": "the model's speed: both kernels against a plain Python loop (and FASTSim if installed), a warm start",
    "blocks": "where a plant step's nanoseconds go: each block, the control period, the recorder",
    "realtime": "a paced run's real-time bar: drift, dropped steps, late frames, CPU, as serve runs it",
    "dashboard": "the bar with headless browsers on the dashboard",
    "soak": "hours of simulated time at a time scale: memory, log, drift over the whole run",
    "latency": "pedal to plant: slider, key and API changes until the loop takes them, with 0, 2 and 5 browsers",
    "sweep": "a sweep on threads and on the private Dask cluster against the ideal: time, points per minute (studies extra)",
}


def add_parsers(sub) -> dict:
    import argparse
    bench = sub.add_parser("bench", help="benchmarks that print figures (model speed; real-time pacing; latency; sweeps)",
                           formatter_class=argparse.RawDescriptionHelpFormatter,
                           description="Benchmarks that print figures (medians; never a pass or fail):\n"
                                       + "\n".join(f"  {name:<10} {text}" for name, text in MODES.items()))
    bench.add_argument("what", choices=tuple(MODES), help="the benchmark (see above)")
    common = bench.add_argument_group("every benchmark")
    common.add_argument("--cycle", default="arterial", help="the cycle (default arterial)")
    common.add_argument("--json", action="store_true", help="the figures as JSON")
    model = bench.add_argument_group("model")
    model.add_argument("--runs", type=positive_int, default=5, help="runs to take the median of (default 5)")
    model.add_argument("--kernel", choices=KERNELS + ("both",), default="both", help="the kernels to measure (default both)")
    paced = bench.add_argument_group("realtime, dashboard, soak, latency")
    rt_priority_option(paced, "")
    paced.add_argument("--in-process", action="store_true",
                       help="(not latency) the loop as a thread of this process, as before the board "
                            "(default: on its board, a process of its own, as serve runs it)")
    paced.add_argument("--seconds", type=positive_float, default=None,
                       help="realtime: seconds to run, repeating the cycle as needed (default: the cycle once); "
                            "dashboard: (default 60)")
    paced.add_argument("--browsers", type=in_range(int, 0), default=None,
                       help="dashboard: headless browsers to open (default 2); soak: (default 0); latency: (default 0, 2 and 5)")
    paced.add_argument("--extra-signals", type=in_range(int, 0, 40), default=0,
                       help="dashboard: signals plotted beyond the default layout's (default 0)")
    paced.add_argument("--xcp-signals", type=in_range(int, 0, 100), default=0,
                       help="dashboard: an XCP master (pyXCP) runs a DAQ list of this many signals meanwhile (default 0: none)")
    paced.add_argument("--xcp-event", choices=("control", "plant"), default="control",
                       help="dashboard: the DAQ list's event: control (10 ms) or plant (every 1 ms step) (default control)")
    paced.add_argument("--hours", type=positive_float, default=8.0, help="soak: simulated hours (default 8)")
    paced.add_argument("--time-scale", type=in_range(float, 0.1, 10.0), default=10.0, help="soak: time scale (default 10)")
    paced.add_argument("--samples", type=positive_int, default=200, help="latency: pedal changes per case (default 200)")
    sweep = bench.add_argument_group("sweep")
    sweep.add_argument("--points", type=positive_int, default=48, help="points: masses 1,200-1,800 kg (default 48)")
    sweep.add_argument("--repeat", type=positive_int, default=1, help="cycle repeats per point (default 1)")
    sweep.add_argument("--workers", type=positive_int, help="workers, threads and processes alike (default: one per core)")
    sweep.add_argument("--rounds", type=positive_int, default=3, help="rounds, threads and processes alternated (default 3)")
    return {"bench": cmd_bench}


BROWSER_BENCH_MODULES = ("playwright", "httpx2", "psutil")  # of the test extra


def cmd_bench(a) -> int:
    import importlib.util

    from sim_core.errors import InputError
    from ..extras import require
    if a.what in ("dashboard", "latency") or (a.what == "soak" and a.browsers):  # said now, not after a minute of running
        missing = [m for m in BROWSER_BENCH_MODULES if importlib.util.find_spec(m) is None]
        if missing:
            raise InputError("bench", f"bench {a.what} drives browsers and counts processes: {', '.join(missing)} "
                                      "not installed (pip install -e '.[test]')")
    if a.what == "sweep":
        require("studies")
    from ..bench.benchmarks import bench_dashboard, bench_latency, bench_realtime, bench_soak, bench_sweep
    from ..bench.model import bench_model
    if a.what == "latency":
        return bench_latency(samples=a.samples, browsers=(a.browsers,) if a.browsers is not None else (0, 2, 5),
                             as_json=a.json, rt_priority=a.rt_priority)
    if a.what == "sweep":
        return bench_sweep(points=a.points, repeat=a.repeat, workers=a.workers, as_json=a.json, cycle=a.cycle,
                           rounds=a.rounds)
    if a.what == "blocks":
        from ..bench.blocks import bench_blocks
        return bench_blocks(as_json=a.json, cycle=a.cycle)
    if a.what == "model":
        return bench_model(runs=a.runs, as_json=a.json, cycle=a.cycle,
                           kernels=KERNELS if a.kernel == "both" else (a.kernel,))
    if a.what == "dashboard":
        return bench_dashboard(seconds=a.seconds or 60.0, browsers=max(1, a.browsers if a.browsers is not None else 2),
                               as_json=a.json, cycle=a.cycle, rt_priority=a.rt_priority, in_process=a.in_process,
                               extra_signals=a.extra_signals, xcp_signals=a.xcp_signals, xcp_event=a.xcp_event)
    if a.what == "soak":
        return bench_soak(hours=a.hours, time_scale=a.time_scale, browsers=a.browsers or 0, as_json=a.json,
                          rt_priority=a.rt_priority, in_process=a.in_process)
    return bench_realtime(seconds=a.seconds, as_json=a.json, cycle=a.cycle, rt_priority=a.rt_priority,
                          in_process=a.in_process)

"""`shev-dash bench`: the benchmarks that print figures (their code is `shev_dash.bench`, imported only here)."""

from __future__ import annotations

from sim_core.simulator import KERNELS

from .options import in_range, positive_float, positive_int, rt_priority_option


def add_parsers(sub) -> dict:
    bench = sub.add_parser("bench", help="benchmarks that print figures (model speed; real-time pacing)")
    bench.add_argument("what", choices=("model", "realtime", "dashboard", "soak", "sweep", "latency"))
    bench.add_argument("--points", type=positive_int, default=40, help="sweep: points (default 40)")
    bench.add_argument("--repeat", type=positive_int, default=3, help="sweep: cycle repeats per point (default 3)")
    bench.add_argument("--workers", type=positive_int, help="sweep: Dask workers (default: one per core)")
    bench.add_argument("--browsers", type=in_range(int, 0), default=None,
                       help="dashboard: headless browsers to open (default 2); soak: (default 0); latency: (default 0, 2 and 5)")
    bench.add_argument("--runs", type=positive_int, default=5, help="model: runs to take the median of")
    bench.add_argument("--seconds", type=positive_float, default=None,
                       help="realtime: seconds to run, repeating the cycle as needed (default: the cycle once)")
    bench.add_argument("--hours", type=positive_float, default=8.0, help="soak: simulated hours (default 8)")
    bench.add_argument("--time-scale", type=in_range(float, 0.1, 10.0), default=10.0, help="soak: time scale (default 10)")
    bench.add_argument("--cycle", default="arterial")
    rt_priority_option(bench, "realtime, dashboard, soak, latency: ")
    bench.add_argument("--in-process", action="store_true",
                       help="realtime, dashboard, soak: the loop as a thread of this process, as before the board "
                            "(default: on its board, a process of its own, as serve runs it)")
    bench.add_argument("--samples", type=positive_int, default=200, help="latency: pedal changes per case (default 200)")
    bench.add_argument("--json", action="store_true")
    bench.add_argument("--kernel", choices=KERNELS + ("both",), default="both",
                       help="model: the kernels to measure (default both)")
    return {"bench": cmd_bench}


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

"""Benchmarks that print figures (never timed unit tests): medians of several runs."""

from __future__ import annotations

import contextlib
import json
import math
import statistics
import tempfile
import time

from sim_core.cycles import load_cycle
from sim_core.params import load_params
from sim_core.simulator import Simulator

from .scheduling import DEFAULT_RT_PRIORITY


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
    for strategy in ("fuzzy", "thermostat"):
        walls = []
        steps = 0
        for _ in range(runs):
            sim = Simulator(params.with_overrides({"controller.strategy": strategy}), drive, soc0=0.5, dt_s=dt_s)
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


def _served_runner(data_dir: str, rt_priority: int):
    """A runner set up as `shev-dash serve` sets it up: with a run store (so the periodic log
    checkpoints are part of what is measured)."""
    from .realtime import RealtimeRunner
    from .store import RunStore
    return RealtimeRunner(store=RunStore(data_dir), rt_priority=rt_priority)


def bench_realtime(seconds: float | None = None, as_json: bool = False, cycle: str = "arterial",
                   rt_priority: int = DEFAULT_RT_PRIORITY) -> int:
    """Drive the cycle (repeated as often as `seconds` needs) paced to the wall clock with the PI
    driver and print the real-time figures, per 10-minute window on a long run."""
    duration = load_cycle(cycle).duration_s
    seconds = seconds or duration
    repeat = max(1, math.ceil(seconds / duration))
    with tempfile.TemporaryDirectory(prefix="shev-bench-") as data_dir:
        runner = _served_runner(data_dir, rt_priority)
        if not as_json:
            print(f"real-time benchmark: {cycle} x{repeat}, dt 1 ms, frames {runner.frame_s * 1000:g} ms, "
                  f"{seconds:g} s of wall time ...", flush=True)
        runner.start(cycle=cycle, driver="pi", time_scale=1.0, repeat=repeat)
        windows = _watch(runner, seconds + (5.0 if seconds >= repeat * duration else 0.0), as_json)
        runner.stop("benchmark done")
    out = {"cycle": cycle, "repeat": repeat, "seconds": seconds, **_realtime_figures(runner), "windows": windows}
    return _report_realtime(out, as_json, f"steps {out['steps']}, sim time {out['sim_time_s']:.1f} s, frames {out['frames']}")


def bench_soak(hours: float = 8.0, time_scale: float = 10.0, browsers: int = 0, as_json: bool = False,
               rt_priority: int = DEFAULT_RT_PRIORITY) -> int:
    """A long manual run at constant accelerator 0.25 (cruise at about 118 km/h), paced at
    `time_scale`, with `browsers` dashboard pages open: the real-time figures, RSS, log size
    and write rate per 10 simulated minutes."""
    from .realtime import check_time_scale
    check_time_scale(time_scale)
    wall_s = hours * 3600.0 / time_scale
    with tempfile.TemporaryDirectory(prefix="shev-soak-") as data_dir:
        runner = _served_runner(data_dir, rt_priority)
        with _browsers(runner, browsers):
            if not as_json:
                print(f"soak: {hours:g} simulated hours at time scale {time_scale:g} ({wall_s / 60:.1f} min of wall time), "
                      f"manual cruise at accelerator 0.25, {browsers} browsers", flush=True)
            runner.start(cycle=None, driver="manual", time_scale=time_scale)
            runner.set_pedals(0.25, 0.0)
            windows = _watch(runner, wall_s, as_json)
            runner.stop("soak done")
        out = {"hours": hours, "time_scale": time_scale, "browsers": browsers, **_realtime_figures(runner),
               "windows": windows}
    return _report_realtime(out, as_json, f"steps {out['steps']}, sim time {out['sim_time_s'] / 3600:.2f} h, "
                                          f"frames {out['frames']}")


WINDOW_SIM_S = 600.0
LATE_FRAMES_SHOWN = 5


def _paced_pi_run(runner, cycle: str, seconds: float) -> None:
    """Drive `cycle` with the PI driver at 1x for `seconds` of wall time (a whole cycle ends
    by itself, so it gets a few seconds' grace), then stop."""
    runner.start(cycle=cycle, driver="pi", time_scale=1.0)
    whole = seconds >= load_cycle(cycle).duration_s
    runner.wait(timeout=seconds + 5.0 if whole else seconds)
    runner.stop("benchmark done")


def _watch(runner, wall_s: float, quiet: bool) -> list[dict]:
    """Follow a paced run for `wall_s` (or until it ends): one row of figures per 10 simulated
    minutes (worst drift and latest frame start within the window, RSS, log size, write rate),
    with the frames that ran more than half a frame late and what else was going on then."""
    from .realtime import rss_mb
    from .stalls import describe
    rows = []
    end = time.monotonic() + wall_s
    boundary = WINDOW_SIM_S
    runner.metrics.take_window()
    window_start = time.monotonic()
    while time.monotonic() < end and runner.status in ("running", "paused"):
        time.sleep(0.25)
        sim_s = runner.snapshot()["sim_time_s"]
        if sim_s >= boundary or runner.status not in ("running", "paused") or time.monotonic() >= end:
            window = runner.metrics.take_window()
            log = runner.log
            frames = window["drift_max_ms"] / (runner.frame_s * 1000.0 * _scale(runner))
            row = {"sim_min": round(sim_s / 60.0, 1), "drift_max_ms": round(window["drift_max_ms"], 2),
                   "drift_max_frames": round(frames, 2),
                   "wake_late_max_ms": round(window["wake_late_max_ms"], 2), "overruns": runner.metrics.overruns,
                   "dropped_steps": runner.metrics.dropped_steps, "rss_mb": round(rss_mb(), 1),
                   "log_mb": round(log.bytes / 1e6, 1) if log else 0.0,
                   "write_kb_per_s": round(log.write_rate_bps / 1e3, 1) if log else 0.0}
            stall_log = runner.metrics.stall_log
            row["late_frames"] = [describe(stall, stall_log.explain(stall)) for stall in stall_log.since(window_start)]
            window_start = time.monotonic()
            rows.append(row)
            if not quiet:
                print("  " + "  ".join(f"{k} {v}" for k, v in row.items() if k != "late_frames"), flush=True)
                for line in row["late_frames"][:LATE_FRAMES_SHOWN]:
                    print("    late frame: " + line, flush=True)
                if len(row["late_frames"]) > LATE_FRAMES_SHOWN:
                    print(f"    ... and {len(row['late_frames']) - LATE_FRAMES_SHOWN} more late frames", flush=True)
            boundary = (sim_s // WINDOW_SIM_S + 1) * WINDOW_SIM_S
    return rows


def _realtime_figures(runner) -> dict:
    """The real-time bar's figures of a finished paced run."""
    m = runner.realtime_figures()
    snap = runner.snapshot()
    frame_ms = snap["frame_ms"]
    return {"sim_time_s": snap["sim_time_s"], "steps": snap["steps"], "frame_ms": frame_ms,
            "turnaround_us": m["turnaround_us"], "overruns": m["overruns"], "dropped_steps": m["dropped_steps"],
            "drift_max_ms": abs(m["drift_max_ms"]), "cpu_pct": m["cpu_pct"], "frames": m["frames"],
            "late_wakeups": m["late_wakeups"], "wake_late_max_ms": m["wake_late_max_ms"], "scheduling": m["scheduling"],
            "log_writes": runner.log.writes if runner.log is not None else 0,
            "log_bytes": runner.log.bytes if runner.log is not None else 0,
            # one frame of wall time carries frame x time scale of simulated time
            "drift_max_frames": abs(m["drift_max_ms"]) / (frame_ms * _scale(runner)),
            "meets_bar": m["dropped_steps"] == 0 and abs(m["drift_max_ms"]) <= frame_ms * _scale(runner)}


def _scale(runner) -> float:
    scale = runner.config.time_scale
    return 1.0 if scale in ("max", float("inf")) else float(scale)


def _report_realtime(out: dict, as_json: bool, heading: str) -> int:
    """Print a paced run's figures: one JSON object, or `heading` and the figures in words."""
    if as_json:
        print(json.dumps(out))
        return 0
    print(heading)
    t = out["turnaround_us"]
    print(f"turnaround  p50 {t['p50']:.1f} us   p99 {t['p99']:.1f} us   max {t['max']:.1f} us (p50/p99 over the last 20000 steps)")
    print(f"overruns {out['overruns']}   dropped steps {out['dropped_steps']}   late wake-ups {out['late_wakeups']}   "
          f"latest frame start {out['wake_late_max_ms']:.2f} ms late")
    print(f"max drift {out['drift_max_ms']:.2f} ms of simulated time = {out['drift_max_frames']:.2f} frames   "
          f"simulation-thread CPU {out['cpu_pct']:.1f} %   "
          f"scheduling {out['scheduling']}")
    print(f"run log: {out['log_writes']} blocks streamed to disk ({out['log_bytes'] / 1e6:.1f} MB) by the writer thread")
    print("bar (zero dropped steps, drift within one frame of 10 ms x time scale): " + ("met" if out["meets_bar"] else "NOT met"))
    return 0


@contextlib.contextmanager
def _browsers(runner, count: int, refresh_hz: float = 20.0):
    """`count` headless Chromium pages on the runner's dashboard (plots at `refresh_hz`), each
    arriving with the token as a user would; yields the dashboard (None for no browsers)."""
    if not count:
        yield None
        return
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        raise SystemExit("browsers need the playwright package (pip install -e '.[test]') and /usr/bin/chromium") from None
    from .dashboard import Dashboard
    from .security import AccessPolicy, new_token
    args = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
            "--disable-component-update", "--disable-sync"]
    with sync_playwright() as p:
        dash = Dashboard(runner, AccessPolicy(new_token()), port=0, refresh_hz=refresh_hz)
        browser = p.chromium.launch(executable_path="/usr/bin/chromium", headless=True, args=args)
        try:
            for _ in range(count):
                page = browser.new_page(viewport={"width": 1600, "height": 1000})
                page.goto(dash.token_url)
                page.get_by_role("button", name="Take control").wait_for(timeout=60000)
            time.sleep(2.0)
            yield dash
        finally:
            browser.close()
            dash.stop()


def bench_dashboard(seconds: float = 60.0, browsers: int = 2, as_json: bool = False, cycle: str = "arterial",
                    rt_priority: int = DEFAULT_RT_PRIORITY) -> int:
    """The real-time bar with the dashboard open in `browsers` headless Chromium pages
    (plots refreshed at 20 Hz): the same figures as `bench realtime`."""
    with tempfile.TemporaryDirectory(prefix="shev-bench-") as data_dir:
        runner = _served_runner(data_dir, rt_priority)
        with _browsers(runner, browsers) as dash:
            _paced_pi_run(runner, cycle, seconds)
            clients = len(dash.server.get_clients())
    out = {"cycle": cycle, "seconds": seconds, "browsers": browsers, "connected_clients": clients, "plot_hz": 20,
           **_realtime_figures(runner)}
    return _report_realtime(out, as_json, f"dashboard benchmark: {cycle} at 1x for {seconds:g} s, {browsers} browsers "
                                          f"({clients} connected), plots at 20 Hz")

"""The real-time, dashboard, latency and sweep benchmarks (the model's is `bench.model`): figures printed,
never timed unit tests; medians of several runs."""

from __future__ import annotations

import contextlib
import json
import math
import os
import statistics
import tempfile
import time
from pathlib import Path

from sim_core.cycles import load_cycle
from sim_core.params import load_params
from sim_core.runspec import RunSpec

from ..service.rig import Rig

from ..live.runner import ACTIVE
from ..live.scheduling import DEFAULT_RT_PRIORITY
from .daq import daq_master
from .browsers import (STAMP_DRAGS, STAMP_KEY_EVENTS, drag_to_plant_ms, key_press_to_plant_ms, open_browsers,
                       slider_after, until_taken)


@contextlib.contextmanager
def _served_runner(data_dir: str, rt_priority: int, in_process: bool = False):
    """A runner set up as `shev-dash serve` sets it up: the loop on its board (a process of its
    own), with a run store (so the periodic log checkpoints are part of what is measured).
    `in_process`: the loop as a thread of this process instead, as before the board (for
    comparisons in one run)."""
    from ..live.board import BoardRunner
    from ..io.library import CycleLibrary
    from ..live.realtime import RealtimeRunner
    from ..io.store import RunStore
    store = RunStore(data_dir)
    cycles = CycleLibrary(store.root / "cycles")
    if in_process:
        runner = RealtimeRunner(store=store, rt_priority=rt_priority, cycles=cycles)
        try:
            yield runner
        finally:
            runner.stop("benchmark done")
        return
    runner = BoardRunner(store=store, rt_priority=rt_priority, cycles=cycles)
    try:
        yield runner
    finally:
        runner.close("benchmark done")


def bench_realtime(seconds: float | None = None, as_json: bool = False, cycle: str = "arterial",
                   rt_priority: int = DEFAULT_RT_PRIORITY, in_process: bool = False) -> int:
    """Drive the cycle (repeated as often as `seconds` needs) paced to the wall clock with the PI
    driver and print the real-time figures, per 10-minute window on a long run."""
    duration = load_cycle(cycle).duration_s
    seconds = seconds or duration
    repeat = max(1, math.ceil(seconds / duration))
    with (tempfile.TemporaryDirectory(prefix="shev-bench-") as data_dir,
          _served_runner(data_dir, rt_priority, in_process) as runner):
        if not as_json:
            print(f"real-time benchmark: {cycle} x{repeat}, dt 1 ms, frames {runner.frame_s * 1000:g} ms, "
                  f"{seconds:g} s of wall time ...", flush=True)
        runner.start(cycle=cycle, driver="pi", time_scale=1.0, repeat=repeat)
        windows = _watch(runner, seconds + (5.0 if seconds >= repeat * duration else 0.0), as_json)
        runner.stop("benchmark done")
        out = {"cycle": cycle, "repeat": repeat, "seconds": seconds, **_realtime_figures(runner), "windows": windows}
    return _report_realtime(out, as_json, f"steps {out['steps']}, sim time {out['sim_time_s']:.1f} s, frames {out['frames']}")


def bench_soak(hours: float = 8.0, time_scale: float = 10.0, browsers: int = 0, as_json: bool = False,
               rt_priority: int = DEFAULT_RT_PRIORITY, in_process: bool = False) -> int:
    """A long manual run at constant accelerator 0.25 (cruise at about 118 km/h), paced at
    `time_scale`, with `browsers` dashboard pages open: the real-time figures, RSS, log size
    and write rate per 10 simulated minutes."""
    from sim_core.runspec import check_time_scale
    check_time_scale(time_scale)
    wall_s = hours * 3600.0 / time_scale
    with (tempfile.TemporaryDirectory(prefix="shev-soak-") as data_dir,
          _served_runner(data_dir, rt_priority, in_process) as runner):
        with open_browsers(runner, browsers):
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


def _paced_pi_run(runner, cycle: str, seconds: float) -> dict:
    """Drive `cycle` with the PI driver at 1x for `seconds` of wall time (a whole cycle ends
    by itself, so it gets a few seconds' grace), then stop. Returns the host's steal over the
    run and its worst late frames, each with what else ran then."""
    runner.start(cycle=cycle, driver="pi", time_scale=1.0)
    started = time.monotonic()
    runner.window_figures(started)  # the steal count starts here
    whole = seconds >= load_cycle(cycle).duration_s
    runner.wait(timeout=seconds + 5.0 if whole else seconds)
    window = runner.window_figures(started)
    runner.stop("benchmark done")
    return {"steal_pct": window["steal_pct"], "late_frames": window["late_frames"]}


def _watch(runner, wall_s: float, quiet: bool) -> list[dict]:
    """Follow a paced run for `wall_s` (or until it ends): one row of figures per 10 simulated
    minutes (worst drift and latest frame start within the window, RSS of the board's
    process, log size, write rate), with the frames that ran more than half a frame late and
    what else was going on then."""
    rows = []
    end = time.monotonic() + wall_s
    boundary = WINDOW_SIM_S
    window_start = time.monotonic()
    runner.window_figures(window_start)
    while time.monotonic() < end and runner.status in ACTIVE:
        time.sleep(0.25)
        sim_s = runner.snapshot().sim_time_s
        if sim_s >= boundary or runner.status not in ACTIVE or time.monotonic() >= end:
            w = runner.window_figures(window_start)
            row = {"sim_min": round(sim_s / 60.0, 1), "drift_max_ms": round(w["drift_max_ms"], 2),
                   "drift_max_frames": round(w["drift_max_ms"] / (runner.frame_s * 1000.0 * _scale(runner)), 2),
                   "wake_late_max_ms": round(w["wake_late_max_ms"], 2),
                   "steal_pct": None if w["steal_pct"] is None else round(w["steal_pct"], 2), "overruns": w["overruns"],
                   "dropped_steps": w["dropped_steps"], "rss_mb": round(w["rss_mb"], 1), "log_mb": round(w["log_mb"], 1),
                   "write_kb_per_s": round(w["write_kb_per_s"], 1), "late_frames": w["late_frames"]}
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
    frame_ms = snap.frame_ms
    return {"sim_time_s": snap.sim_time_s, "steps": snap.steps, "frame_ms": frame_ms,
            "turnaround_us": m["turnaround_us"], "overruns": m["overruns"], "dropped_steps": m["dropped_steps"],
            "drift_max_ms": abs(m["drift_max_ms"]), "cpu_pct": m["cpu_pct"], "frames": m["frames"],
            "late_wakeups": m["late_wakeups"], "wake_late_max_ms": m["wake_late_max_ms"], "scheduling": m["scheduling"],
            "log_writes": (m["log"] or {}).get("writes", 0), "log_bytes": (m["log"] or {}).get("bytes", 0),
            # one frame of wall time carries frame x time scale of simulated time
            "drift_max_frames": abs(m["drift_max_ms"]) / (frame_ms * _scale(runner)),
            "meets_bar": m["dropped_steps"] == 0 and abs(m["drift_max_ms"]) <= frame_ms * _scale(runner)}


def _scale(runner) -> float:
    scale = runner.spec.time_scale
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
    if "late_frames" in out:
        steal = "unknown" if out["steal_pct"] is None else f"{out['steal_pct']:.2f} %"
        print(f"the host stole {steal} of the CPU meanwhile; {len(out['late_frames'])} frames ran more than half a frame late"
              + (", the last ones:" if out["late_frames"] else ""))
        for line in out["late_frames"][-LATE_FRAMES_SHOWN:]:
            print(f"  {line}")
    print("bar (zero dropped steps, drift within one frame of 10 ms x time scale): " + ("met" if out["meets_bar"] else "NOT met"))
    return 0


def bench_dashboard(seconds: float = 60.0, browsers: int = 2, as_json: bool = False, cycle: str = "arterial",
                    rt_priority: int = DEFAULT_RT_PRIORITY, in_process: bool = False, extra_signals: int = 0,
                    xcp_signals: int = 0, xcp_event: str = "control") -> int:
    """The real-time bar with the dashboard open in `browsers` headless Chromium pages
    (plots refreshed at 20 Hz; the default layout, with `extra_signals` more plotted): the same
    figures as `bench realtime`, and the bytes each browser is sent. `xcp_signals`: an XCP
    master (pyXCP) runs a DAQ list of that many signals on the `xcp_event` ("control": 10 ms,
    "plant": every 1 ms step) meanwhile; then the samples it received against the rows or
    steps run, and the slave's lost packets."""
    import psutil
    with (tempfile.TemporaryDirectory(prefix="shev-bench-") as data_dir,
          _served_runner(data_dir, rt_priority, in_process) as runner):
        with open_browsers(runner, browsers, extra_signals=extra_signals) as opened, \
                (daq_master(opened.dashboard.rig, opened.dashboard.policy, xcp_signals, xcp_event) if xcp_signals
                 else contextlib.nullcontext()) as daq:
            browsers_cpu = _ChildrenCpu()
            server = psutil.Process()
            server_cpu_s, since = sum(server.cpu_times()[:2]), time.monotonic()
            host = _paced_pi_run(runner, cycle, seconds)
            server_cpu_pct = 100.0 * (sum(server.cpu_times()[:2]) - server_cpu_s) / (time.monotonic() - since)
            clients = len(opened.dashboard.server.get_clients()) if opened.dashboard is not None else 0
            sent = opened.sent.rates(browsers) if opened.sent else {"kb_per_s": 0.0, "messages_per_s": 0.0}
            out = {"cycle": cycle, "seconds": seconds, "browsers": browsers, "connected_clients": clients, "plot_hz": 20,
                   "extra_signals": extra_signals,
                   "loop": "thread" if in_process else "board", **_realtime_figures(runner), **host,
                   "sent_kb_per_s_per_browser": sent["kb_per_s"], "sent_messages_per_s_per_browser": sent["messages_per_s"],
                   "browsers_cpu_pct": browsers_cpu.pct(), "server_cpu_pct": server_cpu_pct}
    if daq is not None:
        out["xcp"] = dict(daq)
    _report_realtime(out, as_json, f"dashboard benchmark: {cycle} at 1x for {seconds:g} s, {browsers} browsers "
                                   f"({clients} connected), plots at 20 Hz, the default layout"
                                   f"{f' and {extra_signals} more signals' if extra_signals else ''}, the loop on {_where(in_process)}")
    if not as_json:
        print(f"each browser received {out['sent_kb_per_s_per_browser']:.0f} kB/s in "
              f"{out['sent_messages_per_s_per_browser']:.1f} websocket messages/s; the browsers' processes took "
              f"{out['browsers_cpu_pct']:.0f} % of one core; this process (dashboard, hub, API side) "
              f"{out['server_cpu_pct']:.0f} %")
        if daq is not None:
            events = (f"{out['steps']} plant steps" if xcp_event == "plant" else f"{out['steps'] // 10} control periods")
            print(f"XCP DAQ: {daq['signals']} signals on the {'1 ms plant' if xcp_event == 'plant' else '10 ms control'} "
                  f"event, {daq['samples']} samples received for {events} run; the slave lost {daq['lost_dtos']} "
                  f"packets, the hub {daq['hub_lost_rows']} rows")
    return 0


class _ChildrenCpu:
    """CPU of this process's children (the browsers: Playwright's driver and Chromium's
    processes) from now on, in % of one core."""

    def __init__(self):
        self._since = time.monotonic()
        self._start = self._cpu_s()

    @staticmethod
    def _cpu_s() -> dict:
        import psutil
        out = {}
        for child in psutil.Process().children(recursive=True):
            with contextlib.suppress(psutil.Error):
                t = child.cpu_times()
                out[child.pid] = t.user + t.system
        return out

    def pct(self) -> float:
        now = self._cpu_s()
        used = sum(cpu - self._start.get(pid, 0.0) for pid, cpu in now.items())
        return 100.0 * used / max(time.monotonic() - self._since, 1e-9)


def bench_sweep(points: int = 48, repeat: int = 1, workers: int | None = None, dt_s: float = 0.001,
                as_json: bool = False, cycle: str = "arterial", rounds: int = 3,
                strategies: tuple[str, ...] = ("fuzzy",)) -> int:
    """A sweep of `points` masses (1,200-1,800 kg) crossed with `strategies`, each `repeat` times the
    cycle at plant step `dt_s`, on threads and on the private Dask cluster of processes, alternated
    for `rounds` rounds; against the ideal: the same points run one after another in this process
    (each its own run's time, as `run` reports it), over the workers. Every figure counts the
    workers' start and close; medians over the rounds."""
    from ..studies.cluster import ClusterSpec, study_workers
    from ..studies.design import design_points, parse_variation
    from ..studies.sweep import StudyTable, make_tasks, run_point, run_sweep
    per_strategy = max(1, points // len(strategies))
    mass = parse_variation(f"vehicle.mass_kg=1200:1800:{per_strategy}")
    params, spec = load_params(), RunSpec(cycle=load_cycle(cycle), repeat=repeat, dt_s=dt_s, driver="pi")
    tasks = make_tasks(params, spec, design_points([mass], list(strategies), "grid", 0, 0))
    run_point(tasks[0])  # this process's kernel loaded before anything is timed
    figures: dict = {"cycle": cycle, "repeat": repeat, "dt_s": dt_s, "points": len(tasks), "strategies": list(strategies)}
    kinds = ("threads", "processes")
    seen: dict = {kind: [] for kind in kinds}
    alone = []
    for _ in range(rounds):
        alone.append(sum(run_point(task)["wall_time_s"] for task in tasks))
        for kind in kinds:
            cluster = ClusterSpec(workers=workers or os.cpu_count(), local=kind)
            with tempfile.TemporaryDirectory() as folder:
                started = time.perf_counter()
                with study_workers(cluster) as on:
                    up_s = time.perf_counter() - started
                    count = on.count
                    result = run_sweep(on, params, spec, [mass], list(strategies), Path(folder) / "bench.parquet")
                    swept_s = time.perf_counter() - started - up_s
                total_s = time.perf_counter() - started
                rows = StudyTable(Path(folder) / "bench.parquet").rows
            seen[kind].append({"workers": count, "start_s": up_s, "sweep_s": swept_s, "close_s": total_s - up_s - swept_s,
                               "total_s": total_s, "failed": result["failed"],
                               "median_point_s": statistics.median(r["worker_s"] for r in rows),
                               "slowest_point_s": max(r["worker_s"] for r in rows)})
    count = seen["threads"][0]["workers"]
    ideal_s = statistics.median(alone) / count
    figures.update(workers=count, alone_s=statistics.median(alone), ideal_s=ideal_s)
    for kind in kinds:
        medians = {key: statistics.median(r[key] for r in seen[kind]) for key in seen[kind][0] if key != "workers"}
        medians["of_ideal"] = medians["total_s"] / ideal_s
        medians["points_per_minute"] = 60.0 * len(tasks) / medians["total_s"]
        medians["total_s_each"] = [round(r["total_s"], 3) for r in seen[kind]]
        figures[kind] = medians
    if as_json:
        print(json.dumps(figures))
        return 0
    print(f"sweep benchmark: {len(tasks)} points ({', '.join(strategies)} x {per_strategy} masses), {cycle} x{repeat} "
          f"at {dt_s * 1000:g} ms, {count} workers, medians of {rounds} rounds alternated")
    print(f"  ideal {ideal_s:.2f} s: the points one after another in this process took {figures['alone_s']:.2f} s "
          f"(their runs' own times), over {count} workers")
    for kind in kinds:
        f = figures[kind]
        print(f"  {kind:9s} {f['total_s']:.2f} s in all = {f['of_ideal']:.2f}x the ideal ({f['points_per_minute']:.0f} "
              f"points a minute): start {f['start_s']:.2f} s, sweep {f['sweep_s']:.2f} s, close {f['close_s']:.2f} s; "
              f"a point {f['median_point_s'] * 1000:.0f} ms (median), the slowest {f['slowest_point_s'] * 1000:.0f} ms; "
              f"{f['failed']:g} failed; each round {f['total_s_each']}")
    return 0


def _where(in_process: bool) -> str:
    return "a thread of the server's process (as before the board)" if in_process else "its board (a process of its own)"


def bench_latency(samples: int = 200, browsers: tuple[int, ...] = (0, 2, 5), as_json: bool = False,
                  rt_priority: int = DEFAULT_RT_PRIORITY, loops: tuple[str, ...] = ("thread", "board")) -> int:
    """Input to plant, as the API serves it: a pedal change by HTTP (PUT /api/pedals) and by the
    /drive page's websocket, and a parameter change (PATCH /api/params), each timed from the
    request to the frame that takes it (the loop stamps the wall time it takes new pedals), and
    a fuzzy retune; with browsers open, also the dashboard's Accelerator slider moved in the
    first of them by key presses and by dragging (timed from the browser's own event); with 0,
    2 and 5 dashboard browsers open; the loop as a thread of the server (before the board) and
    on the board, alternated in one run. Beside them the
    drift and dropped steps of each segment and the CPU of each process (% of one core)."""
    import random
    import socket

    import httpx2 as httpx  # the test extra's HTTP client (benchmarks need the test extra anyway: browsers)
    import psutil
    from websockets.sync.client import connect

    from ..server.api import create_app
    from ..access import AccessPolicy, new_token
    from ..server.serve import api_in_thread
    rows = []
    for count in browsers:
        for loop in loops:
            with (tempfile.TemporaryDirectory(prefix="shev-latency-") as data_dir,
                  _served_runner(data_dir, rt_priority, loop == "thread") as runner):
                policy = AccessPolicy(new_token())
                with socket.socket() as probe:
                    probe.bind(("127.0.0.1", 0))
                    port = probe.getsockname()[1]
                with api_in_thread(create_app(Rig(runner, runner.store, library=runner.cycles), policy), port), \
                        open_browsers(runner, count, policy=policy, api_url=f"http://127.0.0.1:{port}") as opened:
                    base = f"http://127.0.0.1:{port}"
                    auth = {"Authorization": f"Bearer {policy.token}"}
                    runner.start(cycle=None, driver="manual", time_scale=1.0)
                    processes = [psutil.Process()] + ([psutil.Process(runner.process.pid)] if loop == "board" else [])
                    cpu0, wall0 = [p.cpu_times() for p in processes], time.monotonic()
                    rng = random.Random(count)
                    key_ms, drag_ms = _slider_latency(runner, opened, rng, samples // 2) if count else ([], [])
                    with httpx.Client(base_url=base, headers=auth) as client, \
                            connect(f"ws://127.0.0.1:{port}/api/pedals/ws", additional_headers=auth) as ws:
                        http_ms, ws_ms, param_ms, fuzzy_ms = [], [], [], []
                        for k in range(samples):
                            value = round(0.1 + 0.001 * k, 3)
                            time.sleep(rng.uniform(0.0, 0.02))  # any phase of the frame
                            sent_at = time.time()
                            if k % 2:
                                client.put("/api/pedals", json={"accelerator": value, "brake": 0.0}).raise_for_status()
                            else:
                                ws.send(json.dumps({"accelerator": value, "brake": 0.0}))
                            (http_ms if k % 2 else ws_ms).append(until_taken(runner, value, sent_at))
                        for k in range(max(10, samples // 10)):
                            for changes, times in (({"vehicle.mass_kg": 1300.0 + k}, param_ms),
                                                   ({"fuzzy.membership_scale": round(1.2 + 0.01 * k, 2)}, fuzzy_ms)):
                                time.sleep(rng.uniform(0.0, 0.02))
                                t0 = time.perf_counter()
                                client.patch("/api/params", json=changes).raise_for_status()
                                times.append((time.perf_counter() - t0) * 1000.0)
                    wall = time.monotonic() - wall0
                    cpu = [100.0 * (sum(p.cpu_times()[:2]) - sum(c[:2])) / wall for p, c in zip(processes, cpu0)]
                    figures = runner.realtime_figures()
                    runner.stop("benchmark done")
            row = {"loop": loop, "browsers": count, "samples": samples,
                   "http_pedal_to_frame_ms": _percentiles(http_ms), "ws_pedal_to_frame_ms": _percentiles(ws_ms),
                   "param_applied_ms": _percentiles(param_ms), "fuzzy_retune_applied_ms": _percentiles(fuzzy_ms),
                   "key_event_to_frame_ms": _percentiles(key_ms) if key_ms else None,
                   "drag_event_to_frame_ms": _percentiles(drag_ms) if drag_ms else None,
                   "drift_max_ms": round(abs(figures["drift_max_ms"]), 2),
                   "dropped_steps": figures["dropped_steps"], "wake_late_max_ms": round(figures["wake_late_max_ms"], 2),
                   "scheduling": figures["scheduling"], "cpu_pct": {"server": round(cpu[0], 1),
                                                                    "board": round(cpu[1], 1) if len(cpu) > 1 else None}}
            rows.append(row)
            if not as_json:
                h, w, q, f = (row[k] for k in ("http_pedal_to_frame_ms", "ws_pedal_to_frame_ms", "param_applied_ms",
                                               "fuzzy_retune_applied_ms"))
                print(f"{loop:6s} {count} browsers: pedal to frame HTTP p50 {h['p50']:.1f} p99 {h['p99']:.1f} ms, "
                      f"websocket p50 {w['p50']:.1f} p99 {w['p99']:.1f} ms; parameter applied p50 {q['p50']:.1f} "
                      f"p99 {q['p99']:.1f} ms, a fuzzy retune p50 {f['p50']:.1f} p99 {f['p99']:.1f} ms; "
                      + (f"dashboard slider, from the browser's event to the frame: key press p50 "
                         f"{row['key_event_to_frame_ms']['p50']:.1f} p99 {row['key_event_to_frame_ms']['p99']:.1f} ms, "
                         f"drag p50 {row['drag_event_to_frame_ms']['p50']:.1f} p99 {row['drag_event_to_frame_ms']['p99']:.1f} ms; "
                         if key_ms else "")
                      + f"drift max {row['drift_max_ms']} ms, dropped {row['dropped_steps']}, "
                      f"latest frame start {row['wake_late_max_ms']} ms; CPU server {row['cpu_pct']['server']} % "
                      f"board {row['cpu_pct']['board']} %; {row['scheduling']}", flush=True)
    if as_json:
        print(json.dumps(rows))
    return 0


def _slider_latency(runner, opened, rng, samples: int) -> tuple[list[float], list[float]]:
    """The first browser takes control and moves the Accelerator slider by key presses (one
    step, 0.01, right and back), then by dragging it; each timed from the browser's event (its
    keydown's or pointermove's timestamp, on the wall clock) to the frame that took it (the
    page sends it by both paths, viser's and the API's pedal socket: whichever comes first)."""
    page, dash = opened.pages[0], opened.dashboard
    page.get_by_role("button", name="Take control").click()
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline and not (dash.driver_id is not None and dash.driver_id in dash.pedals.handles
                                                 and not any(h.disabled for h in dash.pedals.handles[dash.driver_id])):
        time.sleep(0.05)
    page.wait_for_timeout(500)  # the browser has the enabled slider too
    accelerator = slider_after(page, "Accelerator")
    accelerator.focus()
    page.evaluate(STAMP_KEY_EVENTS)
    page.keyboard.press("Home")
    released_by = time.time() + 5.0
    while runner.snapshot().signals.accel_pedal != 0.0:  # released (it may have been already: no new stamp)
        if time.time() > released_by:
            raise RuntimeError("the accelerator was not released within 5 s")
        time.sleep(0.001)
    presses = []
    for k in range(samples):
        time.sleep(rng.uniform(0.06, 0.1))  # past viser's 50 ms input throttle: each press its own message
        presses.append(key_press_to_plant_ms(page, runner, "ArrowRight" if k % 2 == 0 else "ArrowLeft", 0.01 if k % 2 == 0 else 0.0))
    # the same slider dragged: the button held on its track, the mouse moved in single steps
    # between a quarter and a half of its length, each move a new value
    left, top, width, height = accelerator.evaluate(
        "(e) => { const r = e.closest('.mantine-Slider-root').getBoundingClientRect(); return [r.x, r.y, r.width, r.height]; }")
    page.evaluate(STAMP_DRAGS)
    middle = top + height / 2
    page.mouse.move(left + 0.25 * width, middle)
    page.mouse.down()
    drags = []
    for k in range(samples):
        time.sleep(rng.uniform(0.06, 0.1))
        drags.append(drag_to_plant_ms(page, runner, left + (0.5 if k % 2 == 0 else 0.25) * width + rng.uniform(-2.0, 2.0), middle))
    page.mouse.up()
    page.keyboard.press("Home")
    return presses, drags


def _percentiles(values: list[float]) -> dict:
    ordered = sorted(values)
    return {"p50": statistics.median(ordered), "p99": ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))],
            "max": ordered[-1]}

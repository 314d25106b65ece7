"""Batch runs: a cycle driven by the PI driver as fast as the machine allows.

The log streams to a journal while the run records (memory stays flat on runs of any length)
and is exported when the run ends. An interruption (Ctrl-C, SIGTERM) or a model error still
writes the log so far; a second signal during that write is deferred, not fatal.
"""

from __future__ import annotations

import contextlib
import math
import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from dataclasses import replace
from typing import Callable, Iterable

from sim_core.cycles import Cycle
from sim_core.errors import InputError
from sim_core.drive_quality import DriveQuality, RoadLoad
from sim_core.history import History
from sim_core.params import Params, load_params
from sim_core.runspec import RunSpec
from sim_core.simulator import ModelError, Simulator
from sim_core.summary import run_summary

from ..live.interrupts import signals_deferred

# simulated seconds between progress reports and cancellation checks: 6 ms of wall time at 5,000x;
# each is a return from the kernel, which in threads of a study means taking the interpreter lock again
CHUNK_S = 30.0
OPTIMUM_MAX_S = 3000.0  # the DP keeps every stage's cost-to-go: 350 MB per 1000 s of cycle (10x ARTERIAL: 1.2 GB peak)
BATCH_BLOCK_ROWS = 1000


class Cancelled(Exception):
    """The batch was asked to stop; its log so far was written."""


def run_batch(spec: RunSpec, params: Params | None = None, *, log_path: str | Path | None = None, raster_s: float = 0.01,
              journal_path: str | Path | None = None, progress: Callable[[float], None] | None = None,
              should_stop: Callable[[], bool] | None = None, summary_out: dict | None = None, controller=None,
              strategy=None, chunk_s: float = CHUNK_S) -> dict:
    """Run `spec` with the PI driver on the car `params` (before the spec's changes; default
    the built-in vehicle) and return the summary. With `log_path`, also write the log (format
    from its suffix) and its sidecar; with `journal_path`, keep the journal there instead (the
    run store's folder). `progress(fraction)` is called every simulated second; `should_stop()`
    true ends the run early with its log written (raises Cancelled). When the run ends early,
    its summary so far is put in `summary_out["summary"]`. `controller`: another controller
    than the built-in one (an external one over CAN): its link figures join the summary and
    its events the log. `strategy`: a strategy object for the built-in controller instead of
    the one `params` name (a replayed schedule), named in the summary and log. `chunk_s`:
    simulated seconds between progress reports, cancellation checks and interruptions (inf:
    the drive in one call of the kernel, as a study's point runs)."""
    from ..io.export import Journal, check_log_path
    if spec.driver != "pi":
        raise InputError("driver", "a batch run is driven by the PI driver")
    params = spec.params(params or load_params())
    drive = spec.drive()
    if log_path:
        check_log_path(log_path)
    journal = None
    if log_path or journal_path:
        target = Path(journal_path) if journal_path else _journal_beside(Path(log_path))
        history = History(params.controller.step_s, raster_s, block_rows=BATCH_BLOCK_ROWS, window_rows=1)
        journal = Journal(target, history.signals, history.raster_s,
                          run={"id": target.parent.name if journal_path else Path(log_path).stem, "kind": "batch",
                               **spec.settings(), "strategy": strategy.name if strategy else params.controller.strategy,
                               "start": params.environment.start, "ambient_c": params.environment.ambient_c})
        history.sink = journal.append
    else:
        history = None
    sim = Simulator(params, drive, soc0=spec.soc0, dt_s=spec.dt_s, history=history, kernel=spec.kernel, controller=controller,
                    strategy=strategy)
    quality = DriveQuality(RoadLoad.of_vehicle(params.vehicle))  # on the speed trace the kernel keeps, log or not
    sim.watch_speed_trace(quality.add_rows)
    start = time.perf_counter()
    try:
        while not sim.finished:
            sim.run(min(sim.time_s + chunk_s, drive.duration_s))
            if progress is not None:
                progress(sim.time_s / drive.duration_s)
            if should_stop is not None and should_stop():
                raise Cancelled(f"cancelled at t = {sim.time_s:.1f} s")
    except (KeyboardInterrupt, ModelError, Cancelled) as exc:
        # nothing lost: the log so far goes to disk before the interruption propagates
        if journal is not None:
            with signals_deferred():
                history.flush()
                sim.flush_speed_trace()
                summary = _summary(sim, params, controller, time.perf_counter() - start, quality)
                summary["interrupted"] = str(exc) or type(exc).__name__
                if summary_out is not None:
                    summary_out["summary"] = summary
                _finish_log(history, journal, log_path, summary,
                            _events(controller) + [{"sim_time_s": sim.time_s, "kind": "interrupted", "reason": summary["interrupted"]}])
        raise
    except BaseException:
        if journal is not None:
            journal.close()
        raise
    with signals_deferred() if journal is not None else contextlib.nullcontext():
        if history is not None:
            history.flush()
        sim.flush_speed_trace()
        summary = _summary(sim, params, controller, time.perf_counter() - start, quality)
        if journal is not None:
            _finish_log(history, journal, log_path, summary, _events(controller))
    return summary


def _summary(sim, params, controller, wall_time_s: float, quality) -> dict:
    # a built-in controller given its own strategy (a replayed schedule) is named by it
    name = getattr(getattr(sim.controller, "strategy", None), "name", None) or params.controller.strategy
    summary = run_summary(sim, name, wall_time_s, quality)
    figures = getattr(controller, "figures", None)
    if figures is not None:
        summary["controller_link"] = figures()
    return summary


def _events(controller) -> list:
    return list(getattr(controller, "events", ()))


def _journal_beside(log_path: Path) -> Path:
    return log_path.with_name(f".{log_path.name}.{os.getpid()}.arrows")


def _finish_log(history: History, journal, log_path, summary: dict, events: list) -> None:
    from ..io.export import write_log
    history.flush()
    journal.close()
    if log_path:
        try:
            write_log(log_path, journal.path, summary=summary, events=events)
        finally:
            with contextlib.suppress(OSError):
                journal.path.unlink()


OPTIMUM_INPUTS = ("fuel_g", "soc_final", "battery_temperature_mean_c")  # what `optimum_figures` reads of a run beside its start


def optimum_figures(params: Params, drive: Cycle, summary: dict, max_duration_s: float = OPTIMUM_MAX_S) -> dict:
    """The DP optimum of the car on the driven cycle from the run's start SOC to (at least) its
    final SOC (`sim_core.optimum`, cached), and the run's gap to it: fuel against fuel, no
    correction for a change of stored energy; with the reason instead when there is none (the
    run ended outside the DP's SOC window, no schedule, a cycle too long). The DP holds the
    pack at one temperature: the run's mean (to 0.01 K), so a pack the run warmed is not a
    better battery than the optimum's."""
    from sim_core.optimum import gap_to_optimum_pct, held_car, optimum
    if drive.duration_s > max_duration_s:
        return {"optimum_fuel_g": None, "gap_to_optimum_pct": None,
                "optimum_error": f"the cycle lasts {drive.duration_s:.0f} s; the optimum is solved up to {max_duration_s:.0f} s"}
    try:
        best = optimum(held_car(params, summary["battery_temperature_mean_c"]), RunSpec(cycle=drive, soc0=summary["soc_initial"]),
                       soc_final=summary["soc_final"])
    except InputError as exc:
        return {"optimum_fuel_g": None, "gap_to_optimum_pct": None, "optimum_error": str(exc)}
    return {"optimum_fuel_g": best["fuel_g"], "gap_to_optimum_pct": gap_to_optimum_pct(summary["fuel_g"], best["fuel_g"])}


def run_compare(spec: RunSpec, params: Params | None = None, *, strategies: Iterable[str] | None = None,
                progress: Callable[[float], None] | None = None, optimum: bool = True,
                optimum_done: Callable[[str, int], None] | None = None) -> list[dict]:
    """Every strategy (or `strategies`) on `spec`'s drive with the PI driver, on the car
    `params` (default the built-in vehicle): one summary each. `progress` gets the share of the
    runs done. With `optimum`, each row also has the DP optimum of the cycle from the same
    start to the same final SOC as the strategy's run (`sim_core.optimum`) and its gap to it:
    `optimum_fuel_g`, `gap_to_optimum_pct`; the optima are solved side by side, one per core
    (the DP's loops release the interpreter lock), and `optimum_done(strategy, solved so far)`
    is told of each."""
    from sim_core.strategies import names as registered
    base = replace(spec, strategy=None).params(params or load_params())
    names = tuple(strategies or registered())
    rows = []
    for k, name in enumerate(names):
        share = None if progress is None else (lambda f, k=k: progress((k + f) / len(names)))
        rows.append(run_batch(replace(spec, strategy=name), base, progress=share))
    if optimum:
        drive = spec.drive()
        solved = []
        lock = threading.Lock()

        def solve(row: dict) -> dict:
            figures = optimum_figures(base, drive, row, max_duration_s=math.inf)
            if optimum_done is not None:
                with lock:
                    solved.append(row["strategy"])
                    optimum_done(row["strategy"], len(solved))
            return figures

        with ThreadPoolExecutor(max_workers=max(1, min(len(rows), os.cpu_count() or 1))) as pool:
            for row, figures in zip(rows, list(pool.map(solve, rows))):
                row.update(figures)
    return rows

"""Batch runs: a cycle driven by the PI driver as fast as the machine allows."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Iterable

from sim_core.cycles import load_cycle
from sim_core.errors import ParameterError
from sim_core.history import History
from sim_core.params import Params, load_params, parse_override
from sim_core.simulator import ModelError, Simulator
from sim_core.summary import run_summary


def prepare_params(vehicle: str | Path | None = None, overrides: Iterable[str] = (),
                   strategy: str | None = None) -> Params:
    params = load_params(vehicle)
    changes = dict(parse_override(text) for text in overrides)
    if strategy is not None:
        changes["controller.strategy"] = strategy
    return params.with_overrides(changes) if changes else params


def run_batch(cycle: str = "arterial", strategy: str | None = None, dt_s: float = 0.001, repeat: int = 1,
              soc0: float = 0.7, vehicle: str | Path | None = None, overrides: Iterable[str] = (),
              log_path: str | Path | None = None, raster_s: float = 0.01, params: Params | None = None) -> dict:
    """Run and return the summary; with `log_path`, also write the log (format from its suffix)."""
    params = params or prepare_params(vehicle, overrides, strategy)
    if isinstance(repeat, bool) or not isinstance(repeat, int) or repeat < 1:
        raise ParameterError("repeat", f"must be a whole number >= 1, got {repeat!r}")
    drive = load_cycle(cycle).repeated(repeat)
    history = History(params.controller.step_s, raster_s) if log_path else None
    if log_path:
        from .export import check_log_path
        check_log_path(log_path)
    sim = Simulator(params, drive, soc0=soc0, dt_s=dt_s, history=history)
    start = time.perf_counter()
    try:
        sim.run()
    except (KeyboardInterrupt, ModelError) as exc:
        # nothing lost: the log so far goes to disk before the interruption propagates
        if log_path:
            from .export import write_log
            summary = run_summary(sim, params.controller.strategy, time.perf_counter() - start)
            summary["interrupted"] = str(exc) or type(exc).__name__
            write_log(log_path, history, summary=summary, events=[{"sim_time_s": sim.time_s, "kind": "interrupted",
                                                                   "reason": summary["interrupted"]}])
        raise
    wall = time.perf_counter() - start
    summary = run_summary(sim, params.controller.strategy, wall)
    if log_path:
        from .export import write_log
        write_log(log_path, history, summary=summary, events=[])
    return summary


def run_compare(cycle: str = "arterial", repeat: int = 1, soc0: float = 0.7, dt_s: float = 0.001,
                vehicle: str | Path | None = None, overrides: Iterable[str] = (),
                strategies: Iterable[str] | None = None) -> list[dict]:
    """Every strategy on the same cycle with the PI driver: one summary each."""
    from sim_core.strategies import NAMES
    base = prepare_params(vehicle, overrides)
    return [run_batch(cycle, dt_s=dt_s, repeat=repeat, soc0=soc0,
                      params=base.with_overrides({"controller.strategy": name}))
            for name in (strategies or NAMES)]

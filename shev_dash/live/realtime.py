"""The real-time engine (the DS1103's part): the model stepped in a thread, paced to the wall
clock in frames, taking pedal and parameter changes while it runs, recording every signal.

Its parts: `pacing.Pacer` keeps time frame by frame, `scheduling.SchedulingPolicy` chooses
the thread's scheduling class, `logwriter.LogWriter` streams the log; this module is the run
session that joins them to the model.

Every change from outside (pedals, parameters, time scale, pause) is queued and applied at a
step boundary by the simulation thread, and recorded as an event with its simulation time.
An exception inside the model stops the run cleanly with its reason. With a run store, the
log streams to disk as the run records (`LogWriter`: a block of rows every second, events as
they happen, the summary every `checkpoint_s`), written by a thread of its own; the
simulation thread only hands blocks over. A log that cannot be written stops the run as
"failed", with what was written kept.
"""

from __future__ import annotations

import gc
import math
import os
import resource
import sys
import threading
import time
import traceback
from collections import deque
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from sim_core.cycles import load_cycle
from sim_core.errors import InputError, ParameterError
from sim_core.blocks.battery import check_soc
from sim_core.catalogue import Signal, live_values
from sim_core.drive_quality import SAMPLE_S, DriveQuality, tolerance_band_kmh
from sim_core.history import History
from sim_core.params import Params, field_of, load_params
from sim_core.simulator import DRIVER_MODES, Simulator
from sim_core.strategies import names as strategy_names
from sim_core.summary import run_summary
from sim_core.units import KMH_PER_MPS

from .logwriter import LogWriter
from .pacing import AS_FAST_AS_POSSIBLE, Metrics, Pacer
from .scheduling import DEFAULT_RT_PRIORITY, SchedulingPolicy, helper_priority, use_paced_scheduling
from ..io.store import RunStore

TIME_SCALE_MIN, TIME_SCALE_MAX = 0.1, 10.0
RECENT_EVENTS = 200  # kept in memory for the API and the dashboard; all of them go to the log
COMMAND_WAIT_S = 2.0  # how long a caller waits for the simulation thread to apply its command
# who moves the pedals (`set_pedals`'s source): a script, the dashboard's sliders by viser's
# path or straight to the API's pedal socket (the same sliders, sooner), the /drive page, CAN
PEDAL_SOURCES = ("api", "dashboard sliders", "drive page", "CAN pedal box", "dashboard sliders, direct")
API_PEDALS, DASHBOARD_PEDALS, DRIVE_PAGE_PEDALS, CAN_PEDALS, DASHBOARD_DIRECT = PEDAL_SOURCES


@dataclass(frozen=True)
class RunConfig:
    cycle: str | None = "arterial"
    strategy: str | None = None
    driver: str = "pi"
    soc0: float = 0.7
    time_scale: float = 1.0
    dt_s: float = 0.001
    repeat: int = 1  # the cycle driven this many times back to back


def check_time_scale(value: Any) -> float:
    if value in ("max", "inf", "fast"):
        return AS_FAST_AS_POSSIBLE
    if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
        raise InputError("time_scale", f"must be a number in [{TIME_SCALE_MIN}, {TIME_SCALE_MAX}] or 'max', got {value!r}")
    if value == math.inf:
        return value
    if not TIME_SCALE_MIN <= value <= TIME_SCALE_MAX:
        raise InputError("time_scale", f"must be in [{TIME_SCALE_MIN}, {TIME_SCALE_MAX}] or 'max', got {value}")
    return float(value)


def check_pedal(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(name, f"must be a number in [0, 1], got {value!r}")
    if not math.isfinite(value) or not 0.0 <= value <= 1.0:
        raise InputError(name, f"must be in [0, 1], got {value}")
    return float(value)


def checked_pedals(driver: str, accelerator: Any, brake: Any) -> tuple[float, float]:
    """Both pedals checked, for a run whose driver is `driver` (the PI driver's are its own)."""
    accel, brk = check_pedal("accelerator", accelerator), check_pedal("brake", brake)
    if driver == "pi":
        raise InputError("driver", "the PI driver holds the pedals; start a manual or assist run to drive")
    return accel, brk


def check_config(config: RunConfig) -> RunConfig:
    if config.driver not in DRIVER_MODES:
        raise InputError("driver", f"must be one of {', '.join(DRIVER_MODES)}, got {config.driver!r}")
    if config.strategy is not None and config.strategy not in strategy_names():
        raise InputError("strategy", f"must be one of {', '.join(strategy_names())}, got {config.strategy!r}")
    if config.cycle is None and config.driver != "manual":
        raise InputError("cycle", f"driver {config.driver!r} needs a cycle (only manual driving runs without one)")
    check_soc(config.soc0)
    check_time_scale(config.time_scale)
    if isinstance(config.repeat, bool) or not isinstance(config.repeat, int) or not 1 <= config.repeat <= 10_000:
        raise InputError("repeat", f"must be a whole number in [1, 10000], got {config.repeat!r}")
    return config


def realtime_signals(metrics) -> tuple[Signal, ...]:
    """The real-time figures recorded beside the model's signals (`metrics()`: the run's Metrics)."""
    return (
        Signal("rt_turnaround_max_us", "us", "longest step turnaround in the last frame (per step of its slowest control period)",
               lambda s: metrics().frame_turnaround_max_us),
        Signal("rt_overruns", "-", "frames whose work outlasted the frame", lambda s: metrics().overruns),
        Signal("rt_dropped_steps", "-", "steps dropped after falling behind", lambda s: metrics().dropped_steps),
        Signal("rt_drift_ms", "ms", "simulation time minus scaled wall time", lambda s: metrics().drift_ms),
        Signal("rt_wake_late_max_ms", "ms", "latest frame start so far, after its due time", lambda s: metrics().wake_late_max_ms),
        Signal("rt_cpu_pct", "%", "CPU use of the simulation thread", lambda s: metrics().cpu_pct),
    )


class RealtimeRunner:
    def __init__(self, vehicle: str | None = None, params: Params | None = None, store: RunStore | None = None,
                 frame_s: float = 0.01, raster_s: float = 0.01, max_lag_s: float = 0.25, checkpoint_s: float = 5.0,
                 rt_priority: int = DEFAULT_RT_PRIORITY, cycles=None, clock=time.perf_counter, sleep=time.sleep,
                 controller=None, page=None):
        """`rt_priority`: the SCHED_FIFO priority of the paced simulation thread (1-99), 0 for
        normal scheduling. `clock` and `sleep` pace the run (the wall clock; a test gives its own).
        `controller`: another controller than the built-in one (an external one over CAN),
        reset for each run; its events join the run's and its link figures the real-time ones.
        `page`: where another process reads this runner and writes its pedals (`board.SharedPage`:
        its `ring` and `rows` hold the live window, `publish(snapshot)` takes each frame's
        state, `take_pedals()` gives pedals set since the last frame, or None)."""
        if isinstance(rt_priority, bool) or not isinstance(rt_priority, int) or not 0 <= rt_priority <= 99:
            raise InputError("rt_priority", f"must be a whole number in [0, 99], got {rt_priority!r}")
        self.base_params = params or load_params(vehicle)
        self.store = store
        self.cycles = cycles  # resolves the names a run is started with (None: load_cycle)
        self._clock, self._sleep = clock, sleep
        self.rt_priority = rt_priority
        self.log: LogWriter | None = None
        self.frame_s = frame_s
        self.raster_s = raster_s
        self.max_lag_s = max_lag_s
        self.checkpoint_s = checkpoint_s
        self._lock = threading.RLock()
        self._commands: deque = deque()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.config = RunConfig()
        self.status = "ready"
        self.reason = ""
        self.run_id: str | None = None
        self.events: deque = deque(maxlen=RECENT_EVENTS)
        self.pedal_source: tuple[str, float] = ("", 0.0)  # who last moved the pedals, and when (monotonic)
        self.pedals_wall_time = None  # when the loop took the present pedals (time.time()): input-to-plant figures
        self._unlogged: list[dict] = []
        self.controller = controller
        self._controller_events_seen = 0
        self.page = page
        self._steal_mark = cpu_ticks()
        self.recording_number = 0  # which recording the live window holds: one more at every prepared run
        self._prepare(self.config)

    # ----- set-up (caller's thread, never while the thread runs) -----------------------------

    def _prepare(self, config: RunConfig) -> None:
        config = check_config(config)
        params = self.base_params
        if config.strategy is not None:
            params = params.with_overrides({"controller.strategy": config.strategy})
        cycle = (self.cycles.load(config.cycle) if self.cycles is not None else load_cycle(config.cycle)) if config.cycle else None
        if cycle is not None:
            cycle = cycle.repeated(config.repeat)
        self.metrics = Metrics()
        self.pacer = Pacer(self.metrics, self.frame_s, self.max_lag_s, self._clock, self._sleep)
        # without a run store nothing is logged: only the live window is kept
        page = self.page
        history = History(params.controller.step_s, self.raster_s, extra=self._realtime_signals(), sink=_discard,
                          ring=page.ring if page is not None else None, rows_out=page.rows if page is not None else None)
        # a followed cycle is judged as the trace is recorded (SAE J2951), on the car's road
        # load at the start: a live change of mass changes the car, not the yardstick
        self.drive_quality = DriveQuality.watching(history, params.vehicle) if cycle is not None else None
        if self.controller is not None:
            self.controller.reset()
            self._controller_events_seen = getattr(self.controller, "event_total", 0)
        self.sim = Simulator(params, cycle, soc0=config.soc0, dt_s=config.dt_s, driver_mode=config.driver, history=history,
                             controller=self.controller)
        self.history = history
        self.recording_number += 1
        self.config = config
        self.time_scale = check_time_scale(config.time_scale)
        self.events.clear()
        self._unlogged = []
        self.status, self.reason, self.run_id = "ready", "", None
        self._paused = False
        self._publish()

    def _realtime_signals(self) -> tuple[Signal, ...]:
        return realtime_signals(lambda: self.metrics)  # the current Metrics object at sample time

    def start(self, config: RunConfig | None = None, **changes) -> str | None:
        """Start a run (a fresh one unless the present one is ready); returns its run id."""
        with self._lock:
            if self.status in ("running", "paused"):
                raise InputError("run", f"a run is already {self.status}; stop or reset it first")
            config = replace(config or self.config, **changes)
            if config != self.config or self.status != "ready":
                self._prepare(config)
            if self.store is not None:
                self.run_id = self.store.new_run(config.cycle, self.sim.params.controller.strategy, config.driver)
                feed = helper_priority(self.rt_priority)
                self.log = LogWriter(self.store, self.run_id, self.history.signals, self.history.raster_s,
                                     on_failure=self._log_failed,
                                     scheduling=lambda: use_paced_scheduling(feed),
                                     record_slow=self.metrics.stall_log.moment)
                self.history.sink = self.log.block
            else:
                self.log = None
            self._event("start", {"config": config.__dict__, "run_id": self.run_id})
            self._stop.clear()
            self._commands.clear()  # nothing meant for an earlier run reaches this one
            self.status = "running"
            self._thread = threading.Thread(target=self._run, name="shev-sim", daemon=True)
            self._thread.start()
            return self.run_id

    def pause(self) -> None:
        """Pause the active run; returns once the simulation thread has paused it."""
        self._require_active()
        self._submit(("pause", None), wait=True)

    def resume(self) -> None:
        self._require_active()
        self._submit(("resume", None), wait=True)

    def _log_failed(self, reason: str) -> None:
        """The log writer could not write: stop the run (the final status says "failed")."""
        self.reason = reason
        self._stop.set()

    def stop(self, reason: str = "stopped by the user") -> None:
        with self._lock:
            thread = self._thread
            if thread is None or not thread.is_alive():
                return
            self.reason = reason
            self._stop.set()
        thread.join(timeout=30)

    def reset(self) -> None:
        """Stop any run and make a fresh one with the same configuration, ready to start."""
        self.stop("reset")
        with self._lock:
            self._prepare(self.config)

    def wait(self, timeout: float | None = None) -> bool:
        thread = self._thread
        if thread is not None:
            thread.join(timeout)
        return thread is None or not thread.is_alive()

    def _require_active(self) -> None:
        if self.status not in ("running", "paused"):
            raise InputError("run", f"no run is active (status {self.status})")

    # ----- inputs from any thread -----------------------------------------------------------

    def set_pedals(self, accelerator: Any, brake: Any, source: str = API_PEDALS) -> None:
        """Manual pedals; `source` says who moved them (the dashboard's sliders, the /drive
        page, a script), so every display can show what drives the car."""
        accel, brk = checked_pedals(self.config.driver, accelerator, brake)
        self.pedal_source = (source, time.monotonic())
        self._submit(("pedals", (accel, brk)))

    def set_time_scale(self, value: Any) -> float:
        scale = check_time_scale(value)
        self._submit(("time_scale", scale))
        return scale

    def set_params(self, changes: dict[str, Any]) -> list[str]:
        """Validate and apply `section.key` changes (live parameters only); returns the keys.
        The slow part (a new fuzzy surface) runs here, in the caller's thread."""
        if not isinstance(changes, dict) or not changes:
            raise ParameterError("params", "give at least one section.key: value")
        for key in changes:
            field_of(key)
        with self._lock:
            new = self.sim.params.with_overrides(changes)
            apply = self.sim.prepare_params(new)
        self._submit(("params", apply), wait=True)  # what the caller reads next is the new value
        return sorted(changes)

    def load_params(self, new: Params) -> None:
        """A whole parameter set (e.g. a saved file): applied at once while no run is active;
        during a run only its live parameters may differ from the present ones."""
        with self._lock:
            if self.status in ("running", "paused"):
                apply = self.sim.prepare_params(new)
                self._submit(("params", apply), wait=True)
            else:
                self.base_params = new
                self._prepare(replace(self.config, strategy=new.controller.strategy))

    def _submit(self, command: tuple, wait: bool = False) -> None:
        """Hand a command to the simulation thread (applied at its next frame), or apply it
        here when no run is active. `wait`: return once it is applied (up to COMMAND_WAIT_S)."""
        applied = threading.Event() if wait else None
        with self._lock:
            if self.status in ("running", "paused"):
                self._commands.append((*command, applied))
            else:
                self._apply((*command, None))
                return
        if applied is not None:
            applied.wait(COMMAND_WAIT_S)

    def _apply(self, command: tuple) -> None:
        kind, value, applied = command
        sim = self.sim
        if kind == "pedals":
            held = sim.manual_pedals
            if (held.accel_pedal, held.brake_pedal) != value:  # a pedal device repeats itself at 50 Hz: log changes
                sim.set_pedals(*value)
                self.pedals_wall_time = self._event("pedals", {"accelerator": value[0], "brake": value[1]})["wall_time"]
        elif kind == "params":
            values = {k: _get(sim.params, k) for k in value()}
            self.base_params = self.base_params.with_overrides(values)
            self._event("params", values)
        elif kind == "time_scale":
            self.time_scale = value
            self.pacer.anchor(self.sim.time_s)
            self._event("time_scale", {"time_scale": value if value != math.inf else "max"})
        elif kind == "pause":
            if self.status == "running":
                self.status = "paused"
                self._event("pause", {})
        elif kind == "resume":
            if self.status == "paused":
                self.status = "running"
                self.pacer.anchor(self.sim.time_s)
                self._event("resume", {})
        if applied is not None:
            applied.set()

    def _take_page_pedals(self) -> None:
        pedals = self.page.take_pedals()
        if pedals is not None:
            accel, brake, source = pedals
            self.pedal_source = (source, time.monotonic())
            self._apply(("pedals", (accel, brake), None))

    def _event(self, kind: str, detail: dict) -> dict:
        event = {"sim_time_s": round(self.sim.time_s, 6), "wall_time": time.time(), "kind": kind, **detail}
        self.events.append(event)
        self._unlogged.append(event)
        return event

    def _log_events(self) -> None:
        total = getattr(self.controller, "event_total", 0)
        if total > self._controller_events_seen:  # the link's own events (lost answers, safe state) join the run's
            fresh = list(self.controller.events)[-min(total - self._controller_events_seen, len(self.controller.events)):]
            for event in fresh:
                self._event("controller", {"what": event["what"], "detail": event["detail"]})
            self._controller_events_seen = total
        if self.log is not None and self._unlogged:
            events, self._unlogged = self._unlogged, []
            self.log.events(events)

    # ----- the simulation thread --------------------------------------------------------------

    def _run(self) -> None:
        # CPython hands the interpreter lock to a waiting thread only every 5 ms by default;
        # at 0.5 ms the simulation thread gets it back within a twentieth of its frame when
        # the dashboard or the API is busy in Python.
        switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(min(switch_interval, 0.0005))
        # A full garbage collection walks every object of the process (viser, numpy, FastAPI:
        # about 110 000) and was measured at 33 ms, stalling one step by 16 ms with the
        # dashboard open. Collect once now and freeze the survivors, so later collections
        # only walk what the run itself allocates.
        gc.collect()
        gc.freeze()
        stall_log = self.metrics.stall_log
        stall_log.watch_collector()
        try:
            self._paced_loop()
        finally:
            stall_log.unwatch_collector()
            gc.unfreeze()
            sys.setswitchinterval(switch_interval)

    def _paced_loop(self) -> None:
        sim, metrics, pacer = self.sim, self.metrics, self.pacer
        policy = SchedulingPolicy(self.rt_priority, metrics, lambda text: self._event("scheduling", {"scheduling": text}))
        pacer.start(sim.time_s)
        last_checkpoint = self._clock()
        checkpoint_done = threading.Event()
        checkpoint_done.set()
        final = "stopped"
        try:
            while not self._stop.is_set():
                if self.page is not None:
                    self._take_page_pedals()
                while self._commands:
                    self._apply(self._commands.popleft())
                policy.update(self.time_scale, pacer.busy_since, self._clock())
                running = self.status == "running"
                pacer.begin_frame(running)
                steps = pacer.steps_owed(sim.time_s, sim.dt_s, self.time_scale, paused=self.status == "paused")
                now = pacer.run_steps(sim, steps)
                pacer.measure(sim.time_s, self.time_scale, running, now)
                self._publish()
                if sim.finished:
                    final = "finished"
                    self.reason = "end of cycle"
                    break
                self._log_events()
                if self.log is not None and now - last_checkpoint >= self.checkpoint_s and checkpoint_done.is_set():
                    checkpoint_done = self.log.checkpoint(self.summary(), "running", "")
                    last_checkpoint = now
                pacer.wait_for_next_frame(self.time_scale, now)
        except Exception as exc:  # the model failed: stop cleanly, keep state and log
            final = "error"
            self.reason = f"{type(exc).__name__}: {exc}"
            self._event("error", {"reason": self.reason, "traceback": traceback.format_exc(limit=5)})
        policy.release()
        pacer.finish()
        self._finish(final)

    def _finish(self, final: str) -> None:
        """The run's last word: its status, the events and summary written, the log closed."""
        with self._lock:
            if self.log is not None and self.log.failure is not None:
                final = "failed"
            self.status = final
            self._event(final, {"reason": self.reason})
            self._publish()
            if self.log is not None:
                self.history.flush()
                self._log_events()
                self.log.finish(self.summary(), final, self.reason)
                if self.log.failure is not None and final != "failed":
                    self.status = "failed"
                    self.reason = f"{self.reason}; {self.log.failure}" if self.reason else self.log.failure
                    self._publish()

    # ----- outputs --------------------------------------------------------------------------

    def summary(self) -> dict:
        s = run_summary(self.sim, self.sim.params.controller.strategy, drive_quality=self.drive_quality)
        s["realtime"] = self.metrics.summary()
        s["status"] = self.status
        return s

    def _publish(self) -> None:
        """The latest signals (every one of the catalogue) and the run's state as one dict,
        replaced whole: readers never see half an update."""
        sim = self.sim
        distance_km = sim.vehicle.distance_m / 1000.0
        fuel_l = sim.engine.fuel_g / sim.params.engine.fuel_density_g_per_l
        m = self.metrics
        snapshot = live_values(sim)
        snapshot.update({
            "status": self.status, "reason": self.reason, "run_id": self.run_id, "recording": self.recording_number,
            "cycle": self.config.cycle, "strategy": sim.params.controller.strategy, "driver": self.config.driver,
            "time_scale": "max" if self.time_scale == AS_FAST_AS_POSSIBLE else self.time_scale,
            "sim_time_s": sim.time_s, "steps": sim.step_count, "frame_ms": self.frame_s * 1000.0,
            "cycle_duration_s": sim.cycle.duration_s if sim.cycle else None,
            "fuel_l_per_100km": fuel_l / distance_km * 100.0 if distance_km > 0.05 else None,
            "turnaround_max_us": m.turnaround_max_us, "frame_turnaround_max_us": m.frame_turnaround_max_us,
            "overruns": m.overruns, "dropped_steps": m.dropped_steps, "drift_ms": m.drift_ms,
            "drift_max_ms": m.drift_max_ms, "wake_late_max_ms": m.wake_late_max_ms, "cpu_pct": m.cpu_pct,
            "scheduling": m.scheduling,
            "pedal_source": "PI driver" if self.config.driver == "pi" else self.pedal_source[0] or None,
            "pedals_wall_time": self.pedals_wall_time,
            "controller_link": getattr(self.controller, "state", None),
            "drive_quality": self.drive_quality.figures() if self.drive_quality is not None else None,
        })
        self._snapshot = snapshot
        if self.page is not None:
            self.page.publish(snapshot)

    def snapshot(self) -> dict:
        return self._snapshot

    @property
    def params(self) -> Params:
        """The parameter set of the present run (live edits included)."""
        return self.sim.params

    def realtime_figures(self) -> dict:
        figures = self.metrics.summary()
        log = self.log
        figures["log"] = {"rows": log.rows, "bytes": log.bytes, "writes": log.writes, "write_rate_bps": log.write_rate_bps,
                          "failure": log.failure} if log is not None else None
        figures["rss_mb"] = rss_mb()
        link = getattr(self.controller, "figures", None)
        figures["controller_link"] = link() if link is not None else None
        return figures

    def window_figures(self, since_s: float) -> dict:
        """The figures of the window since the last call (worst drift and latest frame start
        within it, the counts so far, memory, log) and the late frames since `since_s`
        (monotonic clock), each described with what else ran meanwhile."""
        from .stalls import describe
        m = self.metrics
        window = m.take_window()
        stall_log = m.stall_log
        log = self.log
        now = cpu_ticks()
        steal, self._steal_mark = steal_share(self._steal_mark, now), now
        return {"drift_max_ms": window["drift_max_ms"], "wake_late_max_ms": window["wake_late_max_ms"],
                "steal_pct": steal,
                "overruns": m.overruns, "dropped_steps": m.dropped_steps, "rss_mb": rss_mb(),
                "log_mb": log.bytes / 1e6 if log else 0.0, "write_kb_per_s": log.write_rate_bps / 1e3 if log else 0.0,
                "late_frames": [describe(stall, stall_log.explain(stall)) for stall in stall_log.since(since_s)]}

    def plot_traces(self, names: tuple[str, ...], window_s: float, points: int) -> tuple[int, dict]:
        """The last `window_s` of each signal, oscilloscope style (see `thinned_tails`)."""
        history = self.history
        return thinned_tails(history.tail_array, names, int(window_s / history.raster_s), points, len(history))

    def cycle_preview(self, offsets_s, at_s: float | None = None) -> tuple:
        """The cycle speed (km/h) at `at_s` (default: the present time) plus each offset, with
        its tolerance band (see `preview_speeds`)."""
        sim = self.sim
        return preview_speeds(sim.speed_ref, sim.cycle.duration_s if sim.cycle else 0.0,
                              sim.time_s if at_s is None else at_s, offsets_s)


def thinned_tails(tail, names, count: int, points: int, recorded: int) -> tuple[int, dict]:
    """The last `count` of `recorded` samples of each signal, thinned to at most `points` each
    and right-aligned in a NaN-padded array of `points`.

    As an oscilloscope draws: the points are every `stride`-th row of the run (rows 0, stride,
    2 stride, ...), so a point once drawn stays the same sample as the window moves on.
    `tail(name, count, end)` gives the last `count` rows before row `end`. Returns the
    newest point's number (-1 before the first; the picture changes only when it does) and
    the traces."""
    stride = max(1, count // points)
    newest = (recorded - 1) // stride if recorded else -1
    end = newest * stride + 1
    out = {}
    for name in names:
        values = tail(name, count, end)[::-1][::stride][:points][::-1] if newest >= 0 else ()
        padded = np.full(points, np.nan)
        if len(values):
            padded[points - len(values):] = values
        out[name] = padded
    return newest, out


def preview_speeds(speed_table, duration_s: float, now_s: float, offsets_s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cycle's speed in km/h (`speed_table`, a Table1D in m/s) at `now_s` plus each offset,
    with EPA's tolerance band around it (`drive_quality.tolerance_band_kmh`): (speed, lower,
    upper), NaN outside the cycle or without one."""
    at_s = now_s + np.asarray(offsets_s, dtype=float)
    if speed_table is None or not len(at_s):
        nan = np.full(len(at_s), np.nan)
        return nan, nan.copy(), nan.copy()
    xs, ys = np.asarray(speed_table.xs), np.asarray(speed_table.ys) * KMH_PER_MPS
    grid_s = np.arange(at_s.min() - 1.0, at_s.max() + 1.0 + 1e-9, SAMPLE_S)  # the band's 10 Hz schedule, 1 s beyond
    lower, upper = tolerance_band_kmh(np.interp(grid_s, xs, ys))
    outside = (at_s < 0.0) | (at_s > duration_s)
    out = [np.interp(at_s, xs, ys), np.interp(at_s, grid_s, lower), np.interp(at_s, grid_s, upper)]
    for trace in out:
        trace[outside] = np.nan
    return tuple(out)


def cpu_ticks() -> tuple[int, int] | None:
    """(steal, all) CPU ticks of the machine since boot (/proc/stat), or None off Linux. Steal
    is the time a virtual machine's host ran something else while it had work: a late frame
    the host caused, told apart from one the rig caused."""
    try:
        with open("/proc/stat") as f:
            fields = [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    return (fields[7] if len(fields) > 7 else 0), sum(fields[:8])


def steal_share(since: tuple[int, int] | None, now: tuple[int, int] | None) -> float | None:
    """The share of CPU time (%) the host stole between two `cpu_ticks()`."""
    if since is None or now is None or now[1] <= since[1]:
        return None
    return 100.0 * (now[0] - since[0]) / (now[1] - since[1])


def _discard(block) -> None:
    pass


def rss_mb() -> float:
    """Resident memory of this process now (Linux /proc; peak RSS elsewhere), in MB."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3


def _get(params: Params, dotted: str):
    section, _, key = dotted.partition(".")
    value = getattr(getattr(params, section), key)
    return list(value) if isinstance(value, tuple) else value



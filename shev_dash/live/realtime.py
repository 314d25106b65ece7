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
import functools
import math
import sys
import threading
import time
import traceback
from collections import deque
from dataclasses import replace
from typing import Any


import numpy as np

from sim_core.cycles import load_cycle
from sim_core.errors import InputError, ParameterError
from sim_core.catalogue import Signal, signal_readers
from sim_core.drive_quality import DriveQuality, RoadLoad
from sim_core.history import History, ring_rows
from sim_core.params import Params, field_of, load_params
from sim_core.runspec import RunSpec, check_time_scale
from sim_core.simulator import Simulator
from sim_core.summary import run_summary

from .logwriter import LogWriter
from .machine import cpu_ticks, rss_mb, steal_share
from .pacing import Metrics, Pacer, realtime_signals
from .pedals import API_PEDALS, checked_pedals
from .shared_page import STEP_COLUMNS, STEP_WINDOW_ROWS
from .scheduling import DEFAULT_RT_PRIORITY, SchedulingPolicy, helper_priority, use_paced_scheduling
from .snapshot import Energies, Signals, Snapshot, drive_figures
from .traces import preview_speeds, thinned_tails
from ..io.store import RunStore
from .runner import ACTIVE

ENERGIES_EVERY_S = 0.25  # the energy ledger's terms in the snapshot are this fresh (and final at a run's end)
RECENT_EVENTS = 200
MAX_NOTE = 200  # characters of a bookmark's note  # kept in memory for the API and the dashboard; all of them go to the log
COMMAND_WAIT_S = 2.0  # how long a caller waits for the simulation thread to apply its command


class RealtimeRunner:
    shares_interpreter = True  # its loop is a thread of this process

    def __init__(self, vehicle: str | None = None, params: Params | None = None, store: RunStore | None = None, *,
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
        self.spec = RunSpec()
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
        self._signal_readers = signal_readers()
        self._signal_count = len(self._signal_readers)
        self._quality_shown: tuple = (None, None)  # (drive-quality account, its revision) and its figures
        self._energies, self._energies_at = None, -math.inf
        self._steps_wanted = False
        self._step_window = (page.step_ring, page.step_rows) if page is not None else None
        self._prepare(self.spec)

    # ----- set-up (caller's thread, never while the thread runs) -----------------------------

    def _prepare(self, spec: RunSpec) -> None:
        params = spec.params(self.base_params)
        cycle = spec.drive(self.cycles.load if self.cycles is not None else load_cycle)
        self.metrics = Metrics()
        self.pacer = Pacer(self.metrics, self.frame_s, self.max_lag_s, self._clock, self._sleep)
        # without a run store nothing is logged: only the live window is kept
        page = self.page
        history = History(params.controller.step_s, self.raster_s, extra=self._realtime_signals(), sink=_discard,
                          ring=page.ring if page is not None else None, rows_out=page.rows if page is not None else None)
        if self.controller is not None:
            self.controller.reset()
            self._controller_events_seen = getattr(self.controller, "event_total", 0)
        self.sim = Simulator(params, cycle, soc0=spec.soc0, dt_s=spec.dt_s, driver_mode=spec.driver, history=history,
                             controller=self.controller, kernel=spec.kernel, paced=True)
        self.sim.step_history = self._step_recorder(spec.dt_s) if self._steps_wanted else None
        # a followed cycle is judged on the speed trace the kernel keeps (SAE J2951), as a batch
        # run is, a recorder's block of periods at a time, on the car's road load at the start: a
        # live change of mass changes the car, not the yardstick
        self.drive_quality = DriveQuality(RoadLoad.of_vehicle(params.vehicle)) if cycle is not None else None
        if self.drive_quality is not None:
            self.sim.watch_speed_trace(self.drive_quality.add_rows, rows=history.block_rows)
        self.history = history
        self.recording_number += 1
        self.spec = spec
        self.time_scale = check_time_scale(spec.time_scale)
        self.events.clear()
        self._unlogged = []
        self.status, self.reason, self.run_id = "ready", "", None
        self._energies_at = -math.inf  # the new run's ledger at its first frame
        self._publish()

    def _realtime_signals(self) -> tuple[Signal, ...]:
        return realtime_signals(lambda: self.metrics)  # the current Metrics object at sample time

    def start(self, spec: RunSpec | None = None, **changes) -> str | None:
        """Start a run of `spec` (default the last one) with `changes` to it (a fresh run unless
        the present one is ready); returns its run id."""
        with self._lock:
            if self.status in ACTIVE:
                raise InputError("run", f"a run is already {self.status}; stop or reset it first")
            spec = replace(spec or self.spec, **changes)
            if spec != self.spec or self.status != "ready":
                self._prepare(spec)
            if self.store is not None:
                self.run_id = self.store.new_run(spec.cycle_name, self.sim.params.controller.strategy, spec.driver)
                feed = helper_priority(self.rt_priority)
                environment = self.sim.params.environment
                self.log = LogWriter(self.store, self.run_id, self.history.signals, self.history.raster_s,
                                     on_failure=self._log_failed,
                                     scheduling=lambda: use_paced_scheduling(feed),
                                     record_slow=self.metrics.stall_log.moment,
                                     run={"kind": "live", **spec.settings(), "cycle": spec.cycle_name or "manual",
                                          "strategy": self.sim.params.controller.strategy,
                                          "start": environment.start, "ambient_c": environment.ambient_c})
                self.history.sink = self.log.block
            else:
                self.log = None
            self._event("start", {"spec": spec.settings(), "run_id": self.run_id})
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

    def stop(self, reason: str = "by the user") -> None:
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
            self._prepare(self.spec)

    def wait(self, timeout: float | None = None) -> bool:
        thread = self._thread
        if thread is not None:
            thread.join(timeout)
        return thread is None or not thread.is_alive()

    def _require_active(self) -> None:
        if self.status not in ACTIVE:
            raise InputError("run", f"no run is active (status {self.status})")

    # ----- inputs from any thread -----------------------------------------------------------

    def set_pedals(self, accelerator: Any, brake: Any, source: str = API_PEDALS) -> None:
        """Manual pedals; `source` says who moved them (the dashboard's sliders, the /drive
        page, a script), so every display can show what drives the car."""
        accel, brk = checked_pedals(self.spec.driver, accelerator, brake)
        self.pedal_source = (source, time.monotonic())
        self._submit(("pedals", (accel, brk)))

    def set_time_scale(self, value: Any) -> float:
        scale = check_time_scale(value)
        self._submit(("time_scale", scale))
        return scale

    def set_params(self, changes: dict[str, Any], source: str = "api") -> list[str]:
        """Validate and apply `section.key` changes (live parameters only); returns the keys.
        The slow part (a new fuzzy surface) runs here, in the caller's thread. Each change
        is logged with its old and new value and `source` (who made it)."""
        if not isinstance(changes, dict) or not changes:
            raise ParameterError("params", "give at least one section.key: value")
        for key in changes:
            field_of(key)
        with self._lock:
            new = self.sim.params.with_overrides(changes)
            apply = self.sim.prepare_params(new)
        self._submit(("params", (apply, source)), wait=True)  # what the caller reads next is the new value
        return sorted(changes)

    def bookmark(self, note: str, source: str = "api") -> dict:
        """Mark the present simulated time with `note` (an event: on plots, in logs, in replay)."""
        if not isinstance(note, str) or len(note) > MAX_NOTE:
            raise InputError("note", f"must be text of at most {MAX_NOTE} characters")
        with self._lock:
            return self._event("bookmark", {"note": note, "by": source})

    def load_params(self, new: Params, source: str = "api") -> None:
        """A whole parameter set (e.g. a saved file): applied at once while no run is active;
        during a run only its live parameters may differ from the present ones, and they
        change together, between two steps."""
        with self._lock:
            if self.status in ACTIVE:
                apply = self.sim.prepare_params(new)
                self._submit(("params", (apply, source)), wait=True)
            else:
                self.base_params = new
                self._prepare(replace(self.spec, strategy=new.controller.strategy))

    def record_steps(self, on: bool) -> None:
        """Record every plant step too (`read_step_rows`: the catalogue's signals at each 1 ms
        step, XCP's plant event), from the next frame and for the runs that follow, or stop.
        Off, the loop stops only at the control periods, as before."""
        with self._lock:
            self._steps_wanted = bool(on)
            self._submit(("step_history", self._step_recorder(self.sim.dt_s) if on else None), wait=True)

    def _step_recorder(self, dt_s: float) -> History:
        """A recorder of every plant step into the step window (on the shared page, or here),
        which starts again from row 0; nothing of it is kept beyond the window."""
        if self._step_window is None:
            self._step_window = (np.empty((STEP_WINDOW_ROWS, len(STEP_COLUMNS))), np.zeros(1, dtype=np.int64))
        ring, rows = self._step_window
        return History(dt_s, dt_s, block_rows=1_000, window_rows=len(ring), sink=_discard,
                       ring=ring, rows_out=rows)

    def _submit(self, command: tuple, wait: bool = False) -> None:
        """Hand a command to the simulation thread (applied at its next frame), or apply it
        here when no run is active. `wait`: return once it is applied (up to COMMAND_WAIT_S)."""
        applied = threading.Event() if wait else None
        with self._lock:
            if self.status in ACTIVE:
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
            apply, source = value
            before = sim.params
            keys = apply()
            values = {k: _get(sim.params, k) for k in keys}
            self.base_params = self.base_params.with_overrides(values)
            self._event("params", {**values, "old": {k: _get(before, k) for k in keys}, "by": source})
        elif kind == "step_history":
            sim.step_history = value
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
            timed = functools.partial(metrics.stall_log.timed, clock=self._clock)
            while not self._stop.is_set():
                with timed("pedals and commands"):
                    if self.page is not None:
                        self._take_page_pedals()
                    while self._commands:
                        self._apply(self._commands.popleft())
                with timed("scheduling policy"):
                    policy.update(self.time_scale, pacer.busy_since, self._clock())
                running = self.status == "running"
                pacer.begin_frame(running)
                steps = pacer.steps_owed(sim.time_s, sim.dt_s, self.time_scale, paused=self.status == "paused")
                now = pacer.run_steps(sim, steps)
                with timed("the frame's figures and state"):
                    pacer.measure(sim.time_s, self.time_scale, running, now)
                    self._publish()
                if sim.finished:
                    final = "finished"
                    self.reason = "end of cycle"
                    break
                with timed("events to the log"):
                    self._log_events()
                if self.log is not None and now - last_checkpoint >= self.checkpoint_s and checkpoint_done.is_set():
                    with timed("checkpoint summary"):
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
            self.history.flush()  # the last rows to the log, then shown
            self.sim.flush_speed_trace()  # and the last periods to the drive-quality account
            self._publish()
            if self.log is not None:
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
        """The latest signals (every one of the catalogue) and the run's state as one
        `Snapshot`, made whole before it is shown: readers never see half an update."""
        sim = self.sim
        distance_km = sim.vehicle.distance_m / 1000.0
        m = self.metrics
        quality = self.drive_quality
        if quality is not None and self._quality_shown[0] != (quality, quality.revision):
            self._quality_shown = ((quality, quality.revision), drive_figures(quality.figures()))
        now = time.monotonic()
        if now - self._energies_at >= ENERGIES_EVERY_S or self.status not in ACTIVE:
            ledger = sim.energy_ledger()
            self._energies, self._energies_at = Energies(*(ledger[k] / 3.6e6 for k in Energies._fields)), now
        snap = Snapshot(
            status=self.status, reason=self.reason, run_id=self.run_id, recording=self.recording_number,
            cycle=self.spec.cycle_name, strategy=sim.params.controller.strategy, driver=self.spec.driver,
            time_scale=self.time_scale, sim_time_s=sim.time_s, steps=sim.step_count, frame_ms=self.frame_s * 1000.0,
            cycle_duration_s=sim.cycle.duration_s if sim.cycle else None,
            fuel_l_per_100km=(sim.engine.fuel_g / sim.params.engine.fuel_density_g_per_l / distance_km * 100.0
                              if distance_km > 0.05 else None),
            turnaround_max_us=m.turnaround_max_us, frame_turnaround_max_us=m.frame_turnaround_max_us,
            overruns=m.overruns, dropped_steps=m.dropped_steps, drift_ms=m.drift_ms, drift_max_ms=m.drift_max_ms,
            wake_late_max_ms=m.wake_late_max_ms, cpu_pct=m.cpu_pct, scheduling=m.scheduling,
            pedal_source="PI driver" if self.spec.driver == "pi" else self.pedal_source[0] or None,
            pedals_wall_time=self.pedals_wall_time, controller_link=getattr(self.controller, "state", None),
            signals=Signals._make([read(sim) for read in self._signal_readers]),
            drive_quality=self._quality_shown[1] if quality is not None else None, energy_kwh=self._energies)
        self._snapshot = snap
        if self.page is not None:
            self.page.publish(snap)

    def snapshot(self) -> Snapshot:
        """The latest published state (the same object until a newer frame is published)."""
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

    @property
    def recorder_columns(self) -> tuple[str, ...]:
        """The recorder's signals, in its column order (what `read_rows` gives)."""
        return tuple(sig.name for sig in self.history.signals)

    def read_rows(self, first: int) -> tuple[int, np.ndarray]:
        """The recorded rows from row `first` the live window still holds (`ring_rows`)."""
        return self.history.rows_from(first)

    @property
    def step_columns(self) -> tuple[str, ...]:
        """The plant steps' signals (`read_step_rows`), in their column order."""
        return STEP_COLUMNS

    def read_step_rows(self, first: int) -> tuple[int, np.ndarray]:
        """The plant steps recorded since `record_steps(True)` from row `first` that the step
        window still holds (`ring_rows`); none while steps are not recorded."""
        if self._step_window is None:
            return first, np.empty((0, len(STEP_COLUMNS)))
        return ring_rows(*self._step_window, first)

    def plot_traces(self, names: tuple[str, ...], window_s: float, points: int, upto: int | None = None) -> tuple[int, dict]:
        """The last `window_s` of each signal, oscilloscope style (see `thinned_tails`), up
        to row `upto` (default: the newest)."""
        history = self.history
        recorded = len(history) if upto is None else min(upto, len(history))
        return thinned_tails(history.tail_array, names, int(window_s / history.raster_s), points, recorded)

    def cycle_preview(self, offsets_s, at_s: float | None = None) -> tuple:
        """The cycle speed (km/h) at `at_s` (default: the present time) plus each offset, with
        its tolerance band (see `preview_speeds`)."""
        sim = self.sim
        return preview_speeds(sim.speed_ref, sim.cycle.duration_s if sim.cycle else 0.0,
                              sim.time_s if at_s is None else at_s, offsets_s)


def _discard(block) -> None:
    pass


def _get(params: Params, dotted: str):
    section, _, key = dotted.partition(".")
    value = getattr(getattr(params, section), key)
    return list(value) if isinstance(value, tuple) else value



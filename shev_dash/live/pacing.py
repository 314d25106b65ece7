"""Pacing a simulation to the wall clock in frames (the DS1103's fixed-step task), and the
figures that show how well it kept time.

Each frame (default 10 ms) runs the plant steps that bring simulation time up to scaled wall
time at the moment those steps will be done (the frame's expected work, a running average,
is added: at time scale 10 a frame's 2-8 ms of work would otherwise leave the simulation
20-80 ms behind each time), then sleeps to the next frame. A late wake-up (this kind of host
sleeps up to a few ms late) is caught up in the next frame; only if the simulation falls
further behind than `max_lag_s` of wall time (that much wall time's worth of simulated time:
scaled, so a host that steals 100 ms costs nothing at any time scale; the compiled kernel
catches up 2.5 s of simulated time in about half a millisecond) are steps dropped, and they
are counted, never hidden.
"""

from __future__ import annotations

import threading
import time
from array import array

from sim_core.catalogue import Signal
from sim_core.runspec import AS_FAST_AS_POSSIBLE

from .stalls import Stall, StallLog, ThreadCensus, ThreadCounters

TURNAROUND_WINDOW = 20000
# A real-time thread that rtkit promoted is killed by the kernel after 200 ms without blocking
# (its RLIMIT_RTTIME, `rtkit.py`): frames that leave no time to sleep nap this long at least
# this often. A nap of 1 us does not block (the timer expires before the thread is put to
# sleep); 0.1 ms does.
LONGEST_RUN_WITHOUT_SLEEP_S = 0.05
NAP_S = 1e-4


class Metrics:
    """Real-time figures, written by the simulation thread, read by anyone."""

    __slots__ = ("turnaround_s", "_next", "turnaround_max_us", "frame_turnaround_max_us", "overruns",
                 "dropped_steps", "drift_ms", "drift_max_ms", "cpu_pct", "frames", "late_wakeups", "wake_late_max_ms",
                 "scheduling", "_percentiles", "window_drift_max_ms", "window_wake_late_max_ms", "stall_log")

    def __init__(self) -> None:
        self.turnaround_s = array("d", [0.0]) * TURNAROUND_WINDOW
        self._next = 0
        self.turnaround_max_us = self.frame_turnaround_max_us = 0.0
        self.overruns = self.dropped_steps = self.frames = self.late_wakeups = 0
        self.drift_ms = self.drift_max_ms = self.cpu_pct = self.wake_late_max_ms = 0.0
        self.scheduling = "normal"
        self._percentiles = (-1.0, 0.0, 0.0)  # (when, p50, p99)
        self.window_drift_max_ms = self.window_wake_late_max_ms = 0.0  # since the last take_window()
        self.stall_log = StallLog()

    def take_window(self) -> dict:
        """The worst drift and latest frame start since the last call (for figures per window
        of a long run), and start a new window."""
        out = {"drift_max_ms": self.window_drift_max_ms, "wake_late_max_ms": self.window_wake_late_max_ms}
        self.window_drift_max_ms = self.window_wake_late_max_ms = 0.0
        return out

    def _turnaround_percentiles(self) -> tuple[float, float]:
        """p50 and p99 of the last steps' turnarounds (us), sorted at most twice a second: a
        poller of the state must not cost a sort of 20 000 samples per request."""
        when, p50, p99 = self._percentiles
        now = time.monotonic()
        if now - when >= 0.5:
            ordered = sorted(self.turnaround_s[:min(self._next, TURNAROUND_WINDOW)])
            pick = (lambda q: ordered[min(len(ordered) - 1, int(q * len(ordered)))] * 1e6) if ordered else (lambda q: 0.0)
            p50, p99 = pick(0.5), pick(0.99)
            self._percentiles = (now, p50, p99)
        return p50, p99

    def summary(self) -> dict:
        p50, p99 = self._turnaround_percentiles()
        return {"turnaround_us": {"p50": p50, "p99": p99, "max": self.turnaround_max_us},
                "overruns": self.overruns, "dropped_steps": self.dropped_steps, "drift_ms": self.drift_ms,
                "drift_max_ms": self.drift_max_ms, "cpu_pct": self.cpu_pct, "frames": self.frames,
                "late_wakeups": self.late_wakeups, "wake_late_max_ms": self.wake_late_max_ms,
                "scheduling": self.scheduling}


class Pacer:
    """The timing of a paced run, frame by frame: when a frame was due and started, how many
    plant steps it owes, their turnaround, the drift after them and the sleep to the next
    frame. It never reads the model, only its simulation time."""

    __slots__ = ("metrics", "frame_s", "max_lag_s", "clock", "sleep", "wall0", "sim0", "due", "next_frame",
                 "frame_start", "work_s", "busy_since", "slept_at", "_cpu0", "_cpu_wall0", "_late_ms", "_frame_cpu", "_frame_usage",
                 "_counters", "_census", "_frame_threads", "_thread_id")

    def __init__(self, metrics: Metrics, frame_s: float, max_lag_s: float, clock, sleep):
        self.metrics = metrics
        self.frame_s = frame_s
        self.max_lag_s = max_lag_s
        self.clock, self.sleep = clock, sleep
        self.work_s = 0.0  # running average of a frame's work (wall time), the steps' own lead
        self.busy_since = None  # when the frames stopped leaving time to sleep
        self.slept_at = clock()  # when the thread last blocked
        self.wall0 = self.sim0 = 0.0
        self.due = self.next_frame = self.frame_start = 0.0
        self._cpu0 = self._cpu_wall0 = 0.0
        self._late_ms = self._frame_cpu = 0.0
        self._frame_usage = (0, 0, 0, 0.0)
        self._counters: ThreadCounters | None = None
        self._census: ThreadCensus | None = None
        self._frame_threads: dict[int, int] = {}
        self._thread_id = 0

    def anchor(self, sim_time_s: float) -> None:
        """Simulation time `sim_time_s` stands for wall time now (at a start, a resume or a new time scale)."""
        self.wall0 = self.clock()
        self.sim0 = sim_time_s

    def start(self, sim_time_s: float) -> None:
        """Called in the thread that will step the model (its counters are that thread's)."""
        self._counters = ThreadCounters()
        self._census = ThreadCensus()
        self._thread_id = threading.get_native_id()
        self._mark_frame_end()
        self.anchor(sim_time_s)
        self.slept_at = self.due = self.clock()
        self.next_frame = self.due + self.frame_s
        self._cpu0, self._cpu_wall0 = time.thread_time(), self.clock()

    def begin_frame(self, running: bool) -> None:
        m = self.metrics
        self.frame_start = self.clock()
        self._late_ms = 0.0
        if running:
            late_ms = self._late_ms = (self.frame_start - self.due) * 1000.0
            if late_ms > m.wake_late_max_ms:
                m.wake_late_max_ms = late_ms
            if late_ms > m.window_wake_late_max_ms:
                m.window_wake_late_max_ms = late_ms

    def steps_owed(self, sim_time_s: float, dt_s: float, time_scale: float, paused: bool) -> int:
        """Plant steps that bring simulation time to scaled wall time when they are done;
        beyond `max_lag_s` of wall time behind, the rest are dropped (counted, and the anchor
        moved)."""
        if paused:
            return 0
        if time_scale == AS_FAST_AS_POSSIBLE:
            return max(1, int(self.frame_s / dt_s))
        lag_s = self.sim0 + (self.frame_start + self.work_s - self.wall0) * time_scale - sim_time_s
        steps = int(lag_s / dt_s + 1e-9)
        limit = int(self.max_lag_s * time_scale / dt_s)
        if steps > limit:
            self.metrics.dropped_steps += steps - limit
            self.sim0 -= (steps - limit) * dt_s
            steps = limit
        return steps

    def run_steps(self, sim, steps: int) -> float:
        """Step the model one control period at a time (the kernel runs a period's plant steps
        in one call), timing each: a step's turnaround is its period's time per plant step.
        Returns the clock after the frame's work."""
        m, clock = self.metrics, self.clock
        ring, window = m.turnaround_s, TURNAROUND_WINDOW
        per = sim.steps_per_control
        worst = 0.0
        left = steps
        while left > 0:
            chunk = min(left, per - sim.step_count % per)
            t0 = clock()
            ran = sim.advance(chunk)
            t1 = clock()
            took = (t1 - t0) / ran if ran else 0.0
            for _ in range(ran):
                ring[m._next % window] = took
                m._next += 1
            if took > worst:
                worst = took
            left -= chunk
            if sim.finished or ran < chunk:
                break
            if t1 - self.slept_at >= LONGEST_RUN_WITHOUT_SLEEP_S:
                self.sleep(NAP_S)
                self.slept_at = clock()
        now = clock()
        if steps:
            self.work_s += 0.1 * ((now - self.frame_start) - self.work_s)
        m.frames += 1
        m.frame_turnaround_max_us = worst * 1e6
        if worst * 1e6 > m.turnaround_max_us:
            m.turnaround_max_us = worst * 1e6
        if now - self.frame_start > self.frame_s:
            m.overruns += 1
        if now - self.frame_start > 0.5 * self.frame_s or self._late_ms > 500.0 * self.frame_s:
            self._keep_stall(now, worst, steps)
        self._mark_frame_end()
        return now

    def finish(self) -> None:
        """The run is over: let go of the thread's counters."""
        if self._counters is not None:
            self._counters.close()
            self._counters = None
        if self._census is not None:
            self._census.close()
            self._census = None

    def _mark_frame_end(self) -> None:
        """The counters at the end of a frame: a late frame's evidence runs from here."""
        self._frame_cpu = time.thread_time()
        self._frame_usage = self._counters.read() if self._counters is not None else (0, 0, 0, 0.0)
        self._frame_threads = self._census.read(self.clock()) if self._census is not None else {}

    def _keep_stall(self, now: float, worst_step_s: float, steps: int) -> None:
        before = self._frame_usage
        preempted, voluntary, faults, queued_s = self._counters.read() if self._counters is not None else before
        others = () if self._census is None else self._census.busiest(
            self._frame_threads, self._census.read(now), self._thread_id)
        self.metrics.stall_log.stalls.append(Stall(
            self.frame_start, (now - self.frame_start) * 1000.0, (time.thread_time() - self._frame_cpu) * 1000.0,
            worst_step_s * 1000.0, self._late_ms, steps, preempted - before[0], faults - before[2],
            blocked=max(0, voluntary - before[1] - 1), queued_ms=(queued_s - before[3]) * 1000.0, others=others))

    def measure(self, sim_time_s: float, time_scale: float, running: bool, now: float) -> None:
        """Drift (simulation minus scaled wall time) after the frame, and the thread's CPU use."""
        m = self.metrics
        if running and time_scale != AS_FAST_AS_POSSIBLE:
            drift = (sim_time_s - (self.sim0 + (now - self.wall0) * time_scale)) * 1000.0
            m.drift_ms = drift
            if abs(drift) > abs(m.drift_max_ms):
                m.drift_max_ms = drift
            if abs(drift) > m.window_drift_max_ms:
                m.window_drift_max_ms = abs(drift)
        if now - self._cpu_wall0 >= 0.5:
            m.cpu_pct = 100.0 * (time.thread_time() - self._cpu0) / (now - self._cpu_wall0)
            self._cpu0, self._cpu_wall0 = time.thread_time(), now

    def wait_for_next_frame(self, time_scale: float, now: float) -> None:
        """Sleep to the next frame (none at time scale "max"); a frame that starts late is
        counted, and the frames after it keep their own grid."""
        clock = self.clock
        if time_scale == AS_FAST_AS_POSSIBLE:
            self.due = clock()
            self.next_frame = self.due + self.frame_s
            return
        delay = self.next_frame - clock()
        if delay > 0:
            self.sleep(delay)
            self.busy_since = None
            self.slept_at = clock()
        else:
            self.metrics.late_wakeups += 1
            self.busy_since = self.busy_since or now
        self.due, self.next_frame = self.next_frame, max(self.next_frame + self.frame_s, clock())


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

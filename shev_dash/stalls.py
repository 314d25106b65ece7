"""What the process was doing when a frame ran late: the evidence for a long run's rare stalls.

A frame whose work or wake-up takes more than half a frame is kept as a `Stall`, with the
simulation thread's own CPU time over the frame (a thread that waited for the interpreter lock
or was preempted shows wall time without CPU time), its involuntary context switches and page
faults (from getrusage of the thread), and the collector's and the log writer's slow moments
around it. Everything is a bounded ring: a soak of hours keeps the last few hundred.
"""

from __future__ import annotations

import gc
import resource
import threading
import time
from collections import deque
from typing import NamedTuple

KEEP = 256
SLOW_COLLECTION_S = 0.001
SLOW_WRITE_S = 0.005


class Stall(NamedTuple):
    at_s: float  # monotonic clock at the frame's start
    work_ms: float  # wall time of the frame's steps
    cpu_ms: float  # the simulation thread's CPU time over them
    worst_step_ms: float
    wake_late_ms: float  # how late the frame started
    steps: int
    preempted: int  # involuntary context switches of the thread during the frame
    faults: int  # page faults (minor + major) of the thread during the frame


class Moment(NamedTuple):
    """A slow moment of another part of the process: a garbage collection or a log write."""
    at_s: float
    ms: float
    what: str


def thread_usage() -> tuple[int, int]:
    """(involuntary context switches, page faults) of the calling thread so far."""
    u = resource.getrusage(resource.RUSAGE_THREAD)
    return u.ru_nivcsw, u.ru_minflt + u.ru_majflt


class StallLog:
    """Late frames and the slow moments around them, kept in rings that any thread may read."""

    def __init__(self) -> None:
        self.stalls: deque[Stall] = deque(maxlen=KEEP)
        self.moments: deque[Moment] = deque(maxlen=4 * KEEP)
        self._gc_start: dict[int, float] = {}

    def moment(self, at_s: float, ms: float, what: str) -> None:
        self.moments.append(Moment(at_s, ms, what))

    # the collector calls this in whichever thread triggered the collection
    def _on_gc(self, phase: str, info: dict) -> None:
        ident = threading.get_ident()
        if phase == "start":
            self._gc_start[ident] = time.monotonic()
            return
        start = self._gc_start.pop(ident, None)
        if start is not None:
            took = time.monotonic() - start
            if took >= SLOW_COLLECTION_S:
                self.moment(start, took * 1000.0, f"gc gen {info.get('generation')} in {threading.current_thread().name}"
                                                  f" ({info.get('collected', 0)} collected)")

    def watch_collector(self) -> None:
        if self._on_gc not in gc.callbacks:
            gc.callbacks.append(self._on_gc)

    def unwatch_collector(self) -> None:
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)

    def explain(self, stall: Stall, before_s: float = 0.05) -> list[Moment]:
        """The slow moments that overlap the stalled frame or end just before it."""
        start = stall.at_s - stall.wake_late_ms / 1000.0 - before_s
        end = stall.at_s + stall.work_ms / 1000.0
        return [m for m in list(self.moments) if m.at_s <= end and m.at_s + m.ms / 1000.0 >= start]

    def since(self, at_s: float) -> list[Stall]:
        return [s for s in list(self.stalls) if s.at_s >= at_s]


def describe(stall: Stall, moments: list[Moment]) -> str:
    """One line on a late frame: what it cost and what else was going on."""
    waited = stall.work_ms - stall.cpu_ms
    text = (f"frame started {stall.wake_late_ms:.1f} ms late, {stall.steps} steps took {stall.work_ms:.1f} ms "
            f"(thread CPU {stall.cpu_ms:.1f} ms, so {max(0.0, waited):.1f} ms waiting; worst step {stall.worst_step_ms:.1f} ms; "
            f"{stall.preempted} preemptions, {stall.faults} page faults)")
    if moments:
        text += "; meanwhile: " + ", ".join(f"{m.what} {m.ms:.1f} ms" for m in moments)
    return text

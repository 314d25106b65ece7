"""What the process was doing when a frame ran late: the evidence for a long run's rare stalls.

A frame whose work or wake-up takes more than half a frame is kept as a `Stall`, with what
tells the causes apart, counted for the simulation thread from the end of the frame before
(so the sleep and the wake-up are included) to the end of this one:
- its CPU time: time it computed;
- the time it sat in the run queue (`/proc/thread-self/schedstat`): runnable, but a core
  went to another task;
- its voluntary context switches beyond the one sleep (getrusage): it blocked, on the
  interpreter lock or on I/O;
- its involuntary ones and page faults;
- the CPU time every other thread of the process got meanwhile (`/proc/self/task/*/schedstat`):
  when the simulation thread waited for the interpreter lock, the thread that ran is the one
  that held it.
Wall time that none of these explains passed while the thread was, as far as this kernel
knows, running: on a virtual machine, the host took the core (steal). The collector's and the
log writer's slow moments around the frame are listed with it. Everything is a bounded ring:
a soak of hours keeps the last few hundred.
"""

from __future__ import annotations

import contextlib
import gc
import os
import resource
import threading
import time
from collections import deque
from typing import NamedTuple

KEEP = 256
SLOW_COLLECTION_S = 0.001
SLOW_WRITE_S = 0.005
SLOW_LOOP_WORK_S = 0.002  # the loop's own work between frames (commands, publishing, a checkpoint) this long is kept


class Stall(NamedTuple):
    at_s: float  # monotonic clock at the frame's start
    work_ms: float  # wall time of the frame's steps
    cpu_ms: float  # the simulation thread's CPU time from the end of the frame before
    worst_step_ms: float
    wake_late_ms: float  # how late the frame started
    steps: int
    preempted: int  # involuntary context switches of the thread (from the end of the frame before)
    faults: int  # page faults (minor + major) of the thread
    blocked: int = 0  # voluntary context switches beyond the frame's sleep: lock or I/O waits
    queued_ms: float = 0.0  # time runnable in the run queue, waiting for a core
    others: tuple = ()  # (thread name, CPU ms) of the other threads that ran most meanwhile


class Moment(NamedTuple):
    """A slow moment of another part of the process: a garbage collection or a log write."""
    at_s: float
    ms: float
    what: str


class ThreadCounters:
    """The calling thread's counters, read cheaply (a getrusage call and a pread): make it in
    the thread it is about."""

    def __init__(self) -> None:
        try:
            self._schedstat = os.open("/proc/thread-self/schedstat", os.O_RDONLY)
        except OSError:  # not Linux, or no schedstat: the run-queue wait reads 0
            self._schedstat = None

    def read(self) -> tuple[int, int, int, float]:
        """(involuntary switches, voluntary switches, page faults, run-queue wait in s) so far."""
        u = resource.getrusage(resource.RUSAGE_THREAD)
        queued_s = 0.0
        if self._schedstat is not None:
            fields = os.pread(self._schedstat, 96, 0).split()
            queued_s = int(fields[1]) * 1e-9 if len(fields) > 1 else 0.0
        return u.ru_nivcsw, u.ru_nvcsw, u.ru_minflt + u.ru_majflt, queued_s

    def close(self) -> None:
        if self._schedstat is not None:
            os.close(self._schedstat)
            self._schedstat = None


class ThreadCensus:
    """The CPU time of every thread of the process so far, by thread name, read from
    `/proc/self/task/<tid>/schedstat` (nanoseconds on a core). The thread list is read again
    at most once a second; the files stay open, so a reading is one pread per thread."""

    RELIST_S = 1.0

    def __init__(self) -> None:
        self._files: dict[int, int] = {}
        self._names: dict[int, str] = {}
        self._listed_at = -self.RELIST_S

    def _relist(self) -> None:
        try:
            tids = {int(t) for t in os.listdir("/proc/self/task")}
        except OSError:  # not Linux: nothing to read
            return
        python_names = {t.native_id: t.name for t in threading.enumerate()}
        for tid in list(self._files):
            if tid not in tids:
                os.close(self._files.pop(tid))
                self._names.pop(tid, None)
        for tid in tids - self._files.keys():
            try:
                self._files[tid] = os.open(f"/proc/self/task/{tid}/schedstat", os.O_RDONLY)
                with open(f"/proc/self/task/{tid}/comm") as comm:
                    self._names[tid] = python_names.get(tid) or comm.read().strip()
            except OSError:  # the thread ended between the listing and the open
                self._files.pop(tid, None)
        for tid, name in python_names.items():
            if tid in self._names:
                self._names[tid] = name

    def read(self, now_s: float) -> dict[int, int]:
        """{thread id: ns on a core so far}."""
        if now_s - self._listed_at >= self.RELIST_S:
            self._listed_at = now_s
            self._relist()
        cpu_ns = {}
        for tid, fd in self._files.items():
            try:
                cpu_ns[tid] = int(os.pread(fd, 96, 0).split(maxsplit=1)[0])
            except (OSError, ValueError, IndexError):  # the thread has ended
                pass
        return cpu_ns

    def busiest(self, before: dict[int, int], after: dict[int, int], skip: int, count: int = 3) -> tuple:
        """The `count` threads other than `skip` with the most CPU between two readings, as
        (name, ms), busiest first; threads that did not run are left out."""
        ran = [(self._names.get(tid, str(tid)), (ns - before[tid]) * 1e-6)
               for tid, ns in after.items() if tid != skip and tid in before and ns > before[tid]]
        ran.sort(key=lambda item: -item[1])
        return tuple(ran[:count])

    def close(self) -> None:
        for fd in self._files.values():
            os.close(fd)
        self._files.clear()


class StallLog:
    """Late frames and the slow moments around them, kept in rings that any thread may read."""

    def __init__(self) -> None:
        self.stalls: deque[Stall] = deque(maxlen=KEEP)
        self.moments: deque[Moment] = deque(maxlen=4 * KEEP)
        self._gc_start: dict[int, float] = {}

    def moment(self, at_s: float, ms: float, what: str) -> None:
        self.moments.append(Moment(at_s, ms, what))

    @contextlib.contextmanager
    def timed(self, what: str, clock=time.monotonic):
        """A piece of the loop's own work between frames, kept as a moment when it takes
        SLOW_LOOP_WORK_S or more (a late frame then names it)."""
        began = clock()
        try:
            yield
        finally:
            took = clock() - began
            if took >= SLOW_LOOP_WORK_S:
                self.moment(began, took * 1000.0, f"loop: {what}")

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
    """One line on a late frame: what it cost, where its time went, what else was going on."""
    lost = stall.wake_late_ms + stall.work_ms
    unexplained = lost - stall.cpu_ms - stall.queued_ms
    text = (f"frame started {stall.wake_late_ms:.1f} ms late, {stall.steps} steps took {stall.work_ms:.1f} ms "
            f"(worst step {stall.worst_step_ms:.1f} ms); since the frame before: thread CPU {stall.cpu_ms:.1f} ms, "
            f"{stall.queued_ms:.1f} ms queued for a core, {stall.blocked} lock or I/O waits, {stall.preempted} preemptions, "
            f"{stall.faults} page faults")
    if unexplained > 2.0 and not stall.blocked and not stall.preempted:
        text += f"; {unexplained:.1f} ms unexplained while running (the host's steal?)"
    if stall.others:
        text += "; other threads ran " + ", ".join(f"{name} {ms:.1f} ms" for name, ms in stall.others)
    if moments:
        text += "; meanwhile: " + ", ".join(f"{m.what} {m.ms:.1f} ms" for m in moments)
    return text

"""Scheduling policy of the simulation thread.

On a host shared with browsers, a normal thread that wakes for its frame can wait 10-20 ms
for a core (measured through /proc/thread-self/schedstat with two Chromium pages open).
Where allowed (Linux as root, CAP_SYS_NICE or an rtprio limit) the simulation thread
therefore runs in the SCHED_FIFO class while it is paced, as control tasks on a Linux
real-time target do; it sleeps most of each frame, and it falls back to normal scheduling
when it runs flat out (time scale "max", or frames that keep overrunning). The threads that
share its interpreter lock in short bursts (the log writer, the dashboard's feed) run one
priority below it (`helper_priority`): left in normal scheduling, they were measured waiting
up to 25 ms for a core while holding that lock, and the simulation thread with them.
"""

from __future__ import annotations

import os
import threading
from typing import Callable

from .pacing import AS_FAST_AS_POSSIBLE

DEFAULT_RT_PRIORITY = 10
SCHEDULING_OFF = "normal (real-time priority off)"
BUSY_S_BEFORE_DEMOTION = 1.0  # frames without a sleep for this long: give the core back


def use_fifo_scheduling(priority: int) -> str:
    """Move the calling thread into SCHED_FIFO at `priority` (Linux scheduling is per
    thread); returns what it got, in words, for the figures."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except AttributeError:
        return "normal (this system has no SCHED_FIFO)"
    except OSError as exc:
        return f"normal (SCHED_FIFO refused: {exc.strerror}; {how_to_grant(priority)})"
    return f"SCHED_FIFO {priority}"


def how_to_grant(priority: int) -> str:
    """The administrator's line that lets this user's threads into SCHED_FIFO at `priority`."""
    import getpass
    try:
        user = getpass.getuser()
    except (KeyError, OSError):
        user = "<user>"
    return (f"an administrator grants it with the line '{user} - rtprio {priority}' in "
            f"/etc/security/limits.d/shev-dash.conf (then log in again), or CAP_SYS_NICE")


def probe_fifo_scheduling(priority: int) -> str:
    """What a paced run's thread will get, tried in a throwaway thread (for the start-up lines)."""
    if not priority:
        return SCHEDULING_OFF
    got: list[str] = []
    probe = threading.Thread(target=lambda: got.append(use_fifo_scheduling(priority)), name="shev-fifo-probe")
    probe.start()
    probe.join()
    return got[0]


def helper_priority(rt_priority: int) -> int:
    """The SCHED_FIFO priority for threads that hold the interpreter lock in short bursts:
    just below the simulation thread, so it still preempts them (0: normal scheduling)."""
    return max(1, rt_priority - 1) if rt_priority else 0


def use_normal_scheduling() -> None:
    if hasattr(os, "sched_setscheduler"):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


class SchedulingPolicy:
    """Decides, frame by frame, whether the simulation thread should be in SCHED_FIFO, moves
    it, and reports each move (`record(text)`)."""

    __slots__ = ("rt_priority", "metrics", "record", "fifo", "refused", "demoted", "scale_seen")

    def __init__(self, rt_priority: int, metrics, record: Callable[[str], None]):
        self.rt_priority = rt_priority
        self.metrics = metrics
        self.record = record
        self.fifo = self.refused = self.demoted = False  # in SCHED_FIFO now; the system said no; too slow
        self.scale_seen = None
        if not rt_priority:
            metrics.scheduling = SCHEDULING_OFF

    def update(self, time_scale: float, busy_since: float | None, now: float) -> None:
        if time_scale != self.scale_seen:
            self.scale_seen, self.demoted = time_scale, False
        self.demoted = self.demoted or (busy_since is not None and now - busy_since >= BUSY_S_BEFORE_DEMOTION)
        wanted = bool(self.rt_priority) and not self.refused and not self.demoted and time_scale != AS_FAST_AS_POSSIBLE
        if wanted != self.fifo:
            why_not = "time scale max" if time_scale == AS_FAST_AS_POSSIBLE else f"frames overran for {BUSY_S_BEFORE_DEMOTION:g} s"
            if wanted:
                self.metrics.scheduling = use_fifo_scheduling(self.rt_priority)
            else:
                use_normal_scheduling()
                self.metrics.scheduling = f"normal ({why_not})"
            self.record(self.metrics.scheduling)
            self.fifo = self.metrics.scheduling.startswith("SCHED_FIFO")
            self.refused = wanted and not self.fifo

    def release(self) -> None:
        """Back to normal scheduling at the end of the run."""
        if self.fifo:
            use_normal_scheduling()
            self.fifo = False

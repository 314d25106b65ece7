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

Where SCHED_FIFO is refused (a normal user), the simulation thread asks RealtimeKit, the
desktop's real-time broker, for SCHED_RR at the same priority (`rtkit.py`), as audio servers
do for a normal user's session; only the simulation thread, whose frames block often enough
for rtkit's terms (the helpers' bursts are not bounded).

Where that is refused too or it is switched off, the thread stays in normal
scheduling with the shortest time slice Linux's EEVDF scheduler takes (0.1 ms, through
`sched_setattr`'s `sched_runtime`, kernel 6.12 and later; any user may ask for it). EEVDF
orders runnable tasks by virtual deadline, vruntime + slice: a task that sleeps most of its
frame and asks for a short slice wakes with the earliest deadline and preempts the browser
that holds the core, instead of waiting out that browser's 1.4 ms slices.
"""

from __future__ import annotations

import ctypes
import functools
import os
import sys
import threading
from typing import Callable

from .pacing import AS_FAST_AS_POSSIBLE
from .rtkit import make_thread_realtime

DEFAULT_RT_PRIORITY = 10
SCHEDULING_OFF = "normal (real-time priority off)"
SHORT_SLICE_NS = 100_000  # EEVDF's lowest accepted slice (kernel/sched/syscalls.c: 0.1 ms .. 100 ms)
BUSY_S_BEFORE_DEMOTION = 1.0  # frames without a sleep for this long: give the core back


def use_fifo_scheduling(priority: int, through_rtkit: bool = False) -> str:
    """Move the calling thread into SCHED_FIFO at `priority` (Linux scheduling is per
    thread), or where that is refused and `through_rtkit`, into SCHED_RR through rtkit;
    returns what it got, in words, for the figures."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except AttributeError:
        return "normal (this system has no SCHED_FIFO)"
    except OSError as exc:
        refused = f"SCHED_FIFO refused: {exc.strerror}"
        if not through_rtkit:
            return f"normal ({refused}; {how_to_grant(priority)})"
        got, why_not = make_thread_realtime(priority)
        if got:
            return f"SCHED_RR {got} through rtkit ({refused})"
        return f"normal ({refused}; {why_not}; {how_to_grant(priority)})"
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


def use_paced_scheduling(priority: int, through_rtkit: bool = False) -> str:
    """What a paced thread asks for: SCHED_FIFO at `priority` where allowed (or SCHED_RR
    through rtkit, when `through_rtkit`), else normal scheduling with the short EEVDF slice;
    returns what it got, and why, in words."""
    got = use_fifo_scheduling(priority, through_rtkit) if priority else SCHEDULING_OFF
    if got.startswith("SCHED_"):
        return got
    return use_normal_scheduling(SHORT_SLICE_NS) + got[len("normal"):]


def probe_fifo_scheduling(priority: int) -> str:
    """What a paced run's thread will get, tried in a throwaway thread (for the start-up lines)."""
    got: list[str] = []
    probe = threading.Thread(target=lambda: got.append(use_paced_scheduling(priority, through_rtkit=True)),
                             name="shev-fifo-probe")
    probe.start()
    probe.join()
    return got[0]


def helper_priority(rt_priority: int) -> int:
    """The SCHED_FIFO priority for threads that hold the interpreter lock in short bursts:
    just below the simulation thread, so it still preempts them (0: normal scheduling)."""
    return max(1, rt_priority - 1) if rt_priority else 0


class _SchedAttr(ctypes.Structure):
    """struct sched_attr of include/uapi/linux/sched/types.h (SCHED_ATTR_SIZE_VER1)."""
    _fields_ = [("size", ctypes.c_uint32), ("sched_policy", ctypes.c_uint32), ("sched_flags", ctypes.c_uint64),
                ("sched_nice", ctypes.c_int32), ("sched_priority", ctypes.c_uint32),
                ("sched_runtime", ctypes.c_uint64), ("sched_deadline", ctypes.c_uint64),
                ("sched_period", ctypes.c_uint64), ("sched_util_min", ctypes.c_uint32),
                ("sched_util_max", ctypes.c_uint32)]


SCHED_FLAG_RESET_ON_FORK = 0x01  # include/uapi/linux/sched.h
_SCHED_ATTR_SYSCALLS = {"x86_64": (314, 315), "aarch64": (274, 275)}  # (sched_setattr, sched_getattr)


def _sched_attr_syscalls() -> tuple[int, int] | None:
    return _SCHED_ATTR_SYSCALLS.get(os.uname().machine) if sys.platform == "linux" else None


@functools.cache
def _libc():
    return ctypes.CDLL(None, use_errno=True)


def use_normal_scheduling(slice_ns: int = 0) -> str:
    """Move the calling thread into normal scheduling (SCHED_OTHER, its nice value kept) with
    the EEVDF time slice `slice_ns` (0: the kernel's default); returns what it got, in words."""
    calls = _sched_attr_syscalls()
    if calls is None:  # not Linux on a machine we know the syscalls of
        if hasattr(os, "sched_setscheduler"):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        return "normal"
    # A thread rtkit promoted carries SCHED_RESET_ON_FORK, which only CAP_SYS_NICE may clear.
    keep = os.sched_getscheduler(0) & os.SCHED_RESET_ON_FORK
    attr = _SchedAttr(size=ctypes.sizeof(_SchedAttr), sched_policy=os.SCHED_OTHER,
                      sched_flags=SCHED_FLAG_RESET_ON_FORK if keep else 0,
                      sched_nice=os.getpriority(os.PRIO_PROCESS, 0), sched_runtime=slice_ns)
    if _libc().syscall(calls[0], 0, ctypes.byref(attr), 0) != 0:
        error = os.strerror(ctypes.get_errno())
        os.sched_setscheduler(0, os.SCHED_OTHER | keep, os.sched_param(0))
        return f"normal (a {slice_ns / 1e6:g} ms slice refused: {error})" if slice_ns else "normal"
    got = current_slice_ns()
    return f"normal, {got / 1e6:g} ms EEVDF slice" if slice_ns and got else "normal"


def current_slice_ns(thread_id: int = 0) -> int:
    """A thread's time slice as the kernel reports it (0: the caller; 0 where it cannot say)."""
    calls = _sched_attr_syscalls()
    if calls is None:
        return 0
    attr = _SchedAttr()
    if _libc().syscall(calls[1], thread_id, ctypes.byref(attr), ctypes.sizeof(_SchedAttr), 0) != 0:
        return 0
    return int(attr.sched_runtime)


class SchedulingPolicy:
    """Decides, frame by frame, how the simulation thread is scheduled (paced: SCHED_FIFO or
    the short slice; flat out: normal), moves it, and reports each move (`record(text)`)."""

    __slots__ = ("rt_priority", "metrics", "record", "paced", "demoted", "scale_seen")

    def __init__(self, rt_priority: int, metrics, record: Callable[[str], None]):
        self.rt_priority = rt_priority
        self.metrics = metrics
        self.record = record
        self.paced = self.demoted = False  # scheduled for pacing now; too slow for its time scale
        self.scale_seen = None
        metrics.scheduling = "normal"

    def update(self, time_scale: float, busy_since: float | None, now: float) -> None:
        if time_scale != self.scale_seen:
            self.scale_seen, self.demoted = time_scale, False
        self.demoted = self.demoted or (busy_since is not None and now - busy_since >= BUSY_S_BEFORE_DEMOTION)
        paced = not self.demoted and time_scale != AS_FAST_AS_POSSIBLE
        if paced == self.paced:
            return
        if paced:
            self.metrics.scheduling = use_paced_scheduling(self.rt_priority, through_rtkit=True)
        else:
            why_not = "time scale max" if time_scale == AS_FAST_AS_POSSIBLE else f"frames overran for {BUSY_S_BEFORE_DEMOTION:g} s"
            self.metrics.scheduling = f"{use_normal_scheduling()} ({why_not})"
        self.paced = paced
        self.record(self.metrics.scheduling)

    def release(self) -> None:
        """Back to normal scheduling, the kernel's default slice, at the end of the run."""
        if self.paced:
            use_normal_scheduling()
            self.paced = False

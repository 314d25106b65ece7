"""Figures of the machine a run shares: the CPU time a virtual machine's host stole, and this
process's resident memory."""

from __future__ import annotations

import os
import resource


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


def rss_mb() -> float:
    """Resident memory of this process now (Linux /proc; peak RSS elsewhere), in MB."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3

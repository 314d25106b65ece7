"""Words for a wait that says nothing itself (the model's first compilation: numba prints
nothing while it works), so that nothing slow is silent on a terminal."""

from __future__ import annotations

import contextlib
import os
import threading
import time
from pathlib import Path


@contextlib.contextmanager
def still_working(stream, what: str, expected: str, every_s: float = 5.0):
    """While the block runs, a line every `every_s` on `stream`: `what`, the seconds so far
    and what is `expected` (e.g. "15-30 s on 2 cores"); then how long it took."""
    done = threading.Event()
    started = time.perf_counter()

    def tick() -> None:
        while not done.wait(every_s):
            print(f"  {what}: {time.perf_counter() - started:.0f} s so far ({expected})", file=stream, flush=True)

    ticker = threading.Thread(target=tick, name="shev-still-working", daemon=True)
    ticker.start()
    try:
        yield
    finally:
        done.set()
        ticker.join()
    print(f"  {what}: done in {time.perf_counter() - started:.1f} s; the next start loads it", file=stream, flush=True)


def process_age_s() -> float | None:
    """Seconds since this process started, the interpreter's own start and the imports
    included (Linux: the start time in /proc/self/stat against /proc/uptime, to 0.01 s); None
    where there is no /proc."""
    try:
        start_ticks = int(Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()[19])
        uptime_s = float(Path("/proc/uptime").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None
    return max(0.0, uptime_s - start_ticks / os.sysconf("SC_CLK_TCK"))

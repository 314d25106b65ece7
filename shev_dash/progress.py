"""Words for a wait that says nothing itself (the model's first compilation: numba prints
nothing while it works), so that nothing slow is silent on a terminal."""

from __future__ import annotations

import contextlib
import threading
import time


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

"""How late a 10 ms sleeper wakes with the kernel's default EEVDF slice and with the short
one the board asks for without SCHED_FIFO (`shev_dash.live.scheduling.SHORT_SLICE_NS`), beside
CPU-bound neighbours in sessions of their own; A and B alternate in one run.

    python tools/wakeup_slice.py [--hogs 2] [--seconds 10] [--rounds 2]

Prints the wake-up lateness p50, p99 and max of each round (a figure, never a test).
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import time

from shev_dash.live.scheduling import SHORT_SLICE_NS, use_normal_scheduling


def hog(seconds: float) -> None:
    os.setsid()  # a session, and so an autogroup, of its own, as a browser has
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        pass


def sleeper(seconds: float, slice_ns: int, frame_s: float = 0.01) -> list[float]:
    """Lateness (ms) of each wake-up of a loop that sleeps to 10 ms deadlines and works 0.3 ms."""
    got = use_normal_scheduling(slice_ns)
    late = []
    deadline = time.monotonic()
    end = deadline + seconds
    while deadline < end:
        deadline += frame_s
        pause = deadline - time.monotonic()
        if pause > 0:
            time.sleep(pause)
        late.append((time.monotonic() - deadline) * 1000.0)
        work_until = time.perf_counter() + 0.0003
        while time.perf_counter() < work_until:
            pass
    use_normal_scheduling()
    print(f"  {got:32s}", end="")
    return late


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hogs", type=int, default=os.cpu_count() or 2)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--rounds", type=int, default=2)
    a = parser.parse_args()
    total = a.seconds * 2 * a.rounds + 2.0
    hogs = [multiprocessing.get_context("spawn").Process(target=hog, args=(total,)) for _ in range(a.hogs)]
    for h in hogs:
        h.start()
    time.sleep(1.0)
    print(f"{a.hogs} CPU-bound processes, {os.cpu_count()} cores; a 10 ms sleeper's wake-up lateness:")
    try:
        for _ in range(a.rounds):
            for slice_ns in (0, SHORT_SLICE_NS):
                late = sorted(sleeper(a.seconds, slice_ns))
                print(f"p50 {late[len(late) // 2]:.2f} ms   p99 {late[int(len(late) * 0.99)]:.2f} ms   "
                      f"max {late[-1]:.2f} ms   over 5 ms: {sum(x > 5.0 for x in late)} of {len(late)}")
    finally:
        for h in hogs:
            h.terminate()


if __name__ == "__main__":
    main()

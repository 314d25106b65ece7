"""Small helpers shared by the tests that watch a running simulation."""

import time


def wait_until(predicate, timeout: float = 20.0, poll_s: float = 0.05) -> bool:
    """Poll `predicate` until it holds or `timeout` seconds pass; returns whether it held."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(poll_s)
    return False

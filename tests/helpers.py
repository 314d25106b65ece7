"""Small helpers shared by the tests that watch a running simulation."""

import socket
import time

from shev_dash.serve import api_in_thread as served  # noqa: F401  (the API in a thread, as the tests serve it)


def wait_until(predicate, timeout: float = 20.0, poll_s: float = 0.05) -> bool:
    """Poll `predicate` until it holds or `timeout` seconds pass; returns whether it held."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(poll_s)
    return False


def free_port() -> int:
    """A TCP port on loopback that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]



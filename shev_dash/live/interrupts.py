"""Signals during the last write: a second Ctrl-C (or SIGTERM) must not cut the log short."""

from __future__ import annotations

import contextlib
import signal
import threading

DEFERRED = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def signals_deferred():
    """While the block runs, SIGINT and SIGTERM are noted instead of acted on (the program is
    already on its way out, writing what it has); afterwards the old handlers are back. Yields
    the list of signals that arrived meanwhile. Outside the main thread (where Python cannot
    set handlers) it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield []
        return
    arrived: list[int] = []
    previous = {sig: signal.signal(sig, lambda signum, frame: arrived.append(signum)) for sig in DEFERRED}
    try:
        yield arrived
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)

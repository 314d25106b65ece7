"""Every process the rig starts ends with the process that started it, kill -9 included.

A child blocked on a pipe or a queue whose ends it also holds never sees its parent die (the
reader pool's worker waited for good, and with it multiprocessing's resource tracker and the
shared memory it would have removed). Each child therefore watches its parent from a thread:
once the parent is gone (the child is handed to another process), `then` runs, and the child
exits outright if that has not ended it within `grace_s`.
"""

from __future__ import annotations

import os
import threading
import time

PARENT_POLL_S = 0.25


def watch_parent(then=None, grace_s: float = 2.0, poll_s: float = PARENT_POLL_S) -> None:
    """From now on, when this process's parent dies: `then()` (if given), then exit."""
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll_s)
        if then is not None:
            then()
            time.sleep(grace_s)
        os._exit(1)

    threading.Thread(target=watch, name="shev-parent-watch", daemon=True).start()

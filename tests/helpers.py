"""Small helpers shared by the tests that watch a running simulation."""

import importlib
import os
import socket
import time
from pathlib import Path

import pytest

from shev_dash.bench.browsers import CHROMIUM
from shev_dash.server.serve import api_in_thread as served  # noqa: F401  (the API in a thread, as the tests serve it)


IN_CI = bool(os.environ.get("CI"))


def need(module: str):
    """Import a dependency of a test module. Where it is missing, a contributor's run skips the
    module and says which (`-rs` lists it); in CI (`CI` set) the import fails the run, since
    there a missing dependency is a broken install, not a choice."""
    if IN_CI:
        return importlib.import_module(module)
    return pytest.importorskip(module, reason=f"{module} is not installed: pip install -e '.[test]'")


def need_chromium() -> str:
    """Debian's Chromium for the browser tests (Playwright drives it, never downloads one):
    missing, a skip on a contributor's machine and a failure in CI."""
    need("playwright.sync_api")
    if not Path(CHROMIUM).exists():
        message = f"{CHROMIUM} not found: install Debian's chromium package to run the browser tests"
        if IN_CI:
            pytest.fail(message, pytrace=False)
        pytest.skip(message, allow_module_level=True)
    return CHROMIUM


def fifo_allowed(priority: int) -> bool:
    """Whether this process may enter SCHED_FIFO at `priority`, read from the system itself
    (root, CAP_SYS_NICE in the effective set, or an rtprio limit), not from the code under test."""
    if not hasattr(os, "sched_setscheduler"):
        return False
    if os.geteuid() == 0:
        return True
    import resource
    with open("/proc/self/status") as status:
        cap_eff = int(next(line.split()[1] for line in status if line.startswith("CapEff:")), 16)
    return bool(cap_eff & (1 << 23)) or resource.getrlimit(resource.RLIMIT_RTPRIO)[0] >= priority


def kernel_takes_slices() -> bool:
    """Linux 6.12 and later take a thread's EEVDF slice through sched_setattr's sched_runtime."""
    if os.uname().sysname != "Linux":
        return False
    major, minor = (int(x) for x in os.uname().release.split(".")[:2])
    return (major, minor) >= (6, 12)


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



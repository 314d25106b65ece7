import os
from pathlib import Path

import pytest

REFERENCE = Path(__file__).resolve().parents[1].parent / "shared" / "reference"


@pytest.fixture(scope="session")
def reference_dir() -> Path:
    if not REFERENCE.is_dir():
        if os.environ.get("CI"):  # CI has ../shared beside the clone: a missing reference is a fault there
            pytest.fail(f"reference data not found at {REFERENCE}; CI must compare against it")
        pytest.skip(f"reference data not present at {REFERENCE} (only on the development machines)")
    return REFERENCE


@pytest.fixture(scope="session")
def default_params():
    from sim_core.params import load_params
    return load_params()


@pytest.fixture(scope="session")
def arterial_run(default_params):
    """One ARTERIAL run from SOC 0.35 so the thermostat runs the engine, with a log."""
    from sim_core.cycles import load_cycle
    from sim_core.history import History
    from sim_core.simulator import Simulator
    sim = Simulator(default_params, load_cycle("arterial"), soc0=0.35, history=History(default_params.controller.step_s))
    sim.run()
    return sim


MEASURED: list[str] = []  # figures tests measure as they go: printed at the end, never asserted as timings


@pytest.fixture
def report_figure(request):
    """`report_figure(text)`: a measured figure for the run's summary (timings are noisy on
    shared machines: a test reports them, the benchmarks judge them)."""
    return lambda text: MEASURED.append(f"{request.node.name}: {text}")


def pytest_sessionfinish(session):
    """A worker of pytest-xdist (the tests run in one per core) hands its figures to the
    process that prints the summary."""
    to_controller = getattr(session.config, "workeroutput", None)
    if to_controller is not None:
        to_controller["measured"] = list(MEASURED)


@pytest.hookimpl(optionalhook=True)  # pytest-xdist's hook: unknown without it (`-p no:xdist`)
def pytest_testnodedown(node, error):
    MEASURED.extend(getattr(node, "workeroutput", {}).get("measured", ()))


def pytest_terminal_summary(terminalreporter):
    if MEASURED:
        terminalreporter.section("figures the tests measured")
        for line in MEASURED:
            terminalreporter.write_line(line)

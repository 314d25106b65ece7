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

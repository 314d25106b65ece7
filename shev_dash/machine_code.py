"""The model's machine code, built on the first run on a machine (after an install or an
update of the model's sources or of numba) and kept in numba's disk cache after that."""

from __future__ import annotations

import subprocess
import sys
import time


def compile_beside() -> None:
    """What a second process compiles while the first compiles the kernel (numba compiles one
    function at a time, holding the interpreter lock): the fuzzy strategy's surface builder
    (building the default controller) and the DP's loops (a few stages of a small demand)."""
    import numpy as np
    from sim_core.blocks.controller import VehicleController
    from sim_core.optimum import solve
    from sim_core.params import load_params
    params = load_params()
    VehicleController(params)
    solve(params, np.array([2000.0, 6000.0, -1500.0, 3000.0]), soc_final=0.69, start_cost_g=0.5, cache=False)


def compile_first(stream) -> float:
    """The model compiled now, if this machine has not yet (the first run after an install),
    saying so and how long it has been on `stream`; else nothing. The kernel compiles here
    while a second process compiles the rest (`compile_beside`; if it fails, what it did not
    compile is compiled when first used). The seconds it took (0.0: nothing to compile)."""
    from sim_core.compiled import COMPILE_EXPECTED, say_first_build
    if not say_first_build(stream):
        return 0.0
    from sim_core.cycles import load_cycle
    from sim_core.params import load_params
    from sim_core.simulator import Simulator
    from .progress import still_working
    started = time.perf_counter()
    with still_working(stream, "compiling", COMPILE_EXPECTED):
        beside = subprocess.Popen([sys.executable, "-c", f"from {__name__} import compile_beside; compile_beside()"],
                                  stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:  # the kernel is the same whatever the strategy: the thermostat's needs nothing else compiled
            Simulator(load_params().with_overrides({"controller.strategy": "thermostat"}), load_cycle("arterial"))
        finally:
            beside.wait()
    return time.perf_counter() - started

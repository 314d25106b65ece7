"""The compiled kernel: numba compiles the plant's kernel functions into one loop.

Nothing here is physics: `run_plant` takes the records of `Simulator` (one-element
structured arrays) and calls `simulator.plant_step`, whose blocks' functions numba compiles
with it (`@njit(cache=True)`, no fastmath, so every operation is the interpreted one's). The
machine code is cached on disk (`NUMBA_CACHE_DIR` or next to the sources), so only the first
run on a machine pays the compilation.

`NUMBA_DISABLE_JIT=1` runs this same loop interpreted, for a debugger.
"""

from __future__ import annotations

from numba import njit

from .simulator import plant_step


@njit(cache=True)
def run_plant(veh, kv, mot, km, bat, kb, gen, kg, eng, ke, tables, bus, cmd, grade_pct, dt_s, steps):
    """Up to `steps` plant steps at one command; returns how many were done (fewer only when
    the battery could not deliver: the step that failed changed nothing of the battery)."""
    v, m, b, g, e = veh[0], mot[0], bat[0], gen[0], eng[0]
    k_v, k_m, k_b, k_g, k_e = kv[0], km[0], kb[0], kg[0], ke[0]
    bus_record, command = bus[0], cmd[0]
    for n in range(steps):
        if not plant_step(v, k_v, m, k_m, b, k_b, g, k_g, e, k_e, tables, bus_record, command, grade_pct, dt_s):
            return n
    return steps

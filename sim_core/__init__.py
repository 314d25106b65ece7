"""sim_core: the forward-facing series-hybrid model alone (no UI, web or thread code).

Typical use::

    from sim_core import Simulator, load_cycle, load_params
    sim = Simulator(load_params(), load_cycle("arterial"), soc0=0.7)
    sim.run()
"""

from .cycles import Cycle, load_cycle
from .params import Params, load_params
from .simulator import ModelError, Simulator

__all__ = ["Cycle", "ModelError", "Params", "Simulator", "load_cycle", "load_params"]

"""What every energy-management strategy sees and answers.

A strategy splits the DC-bus power demand between the APU and the battery:
P_batt = P_req - P_apu. It answers the APU's electrical power; the controller turns that
into an engine-generator operating point on the best-efficiency line.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol

from ..kernel import RecordSpec
from ..signals import STRATEGY_MEASUREMENTS


STRATEGY_INPUTS = RecordSpec("StrategyInputs", ("time_s", "dt_s", "demand_power_w", "apu_power_max_w", "engine_running")
                             + STRATEGY_MEASUREMENTS,
                             "Signals a strategy may use, refreshed by the controller every control step: the time, "
                             "its step, the DC-bus power demand, the APU's power limit, whether the engine fires (1 or 0), "
                             "and the measurements marked for strategies in `signals.MEASURED_SIGNALS`, under their names.",
                             __name__)
StrategyInputs = STRATEGY_INPUTS.python_type


@dataclass(frozen=True)
class StrategyKernel:
    """How the compiled controller calls a built-in strategy (`strategies.kernels`): its
    records and its kernel function `apu_power_w`. The function's parameters say what it is
    handed, by name: `s` its state, `k` its constants, `battery_s` and `battery_k` the
    controller's battery model, `tables` the controller's table bank, `u` the
    `StrategyInputs`. A strategy object that runs compiled holds its records as `s` (if it
    has a state) and `k`; its registry entry names its kernel (`StrategyInfo.kernel`)."""
    slot: str  # its records' names in the kernel's control group: <slot>_state, <slot>_constants
    state: RecordSpec | None
    constants: RecordSpec
    apu_power_w: Callable[..., float]


class Strategy(Protocol):
    name: str

    def apu_power_w(self, u: StrategyInputs) -> float:
        """Electrical APU power wanted now, >= 0 (0 asks for the engine off)."""
        ...

    def reset(self) -> None:
        ...

"""What every energy-management strategy sees and answers.

A strategy splits the DC-bus power demand between the APU and the battery:
P_batt = P_req - P_apu. It answers the APU's electrical power; the controller turns that
into an engine-generator operating point on the best-efficiency line.
"""

from __future__ import annotations

from typing import Protocol

from ..kernel import RecordSpec


class StrategyInputs:
    """Signals a strategy may use, refreshed by the controller every control step."""

    __slots__ = ("time_s", "dt_s", "soc", "demand_power_w", "speed_mps", "apu_power_max_w",
                 "batt_pwr_dis_max_w", "batt_pwr_chg_max_w", "apu_power_w", "engine_running",
                 "battery_temperature_c", "engine_coolant_c", "ambient_c")

    def __init__(self) -> None:
        for name in self.__slots__:
            setattr(self, name, 0.0)
        self.engine_running = False


STRATEGY_INPUTS = RecordSpec("StrategyInputsRecord", StrategyInputs.__slots__)

# The built-in strategies' codes: the compiled controller calls the one whose code it is given
# (`strategies.kernels.builtin_apu_power_w`); a strategy without a code runs in Python.
FUZZY, THERMOSTAT, POWER_FOLLOWER, ECMS = 0, 1, 2, 3


class Strategy(Protocol):
    name: str

    def apu_power_w(self, u: StrategyInputs) -> float:
        """Electrical APU power wanted now, >= 0 (0 asks for the engine off)."""
        ...

    def reset(self) -> None:
        ...

"""Thermostat (on/off) strategy, ADVISOR's PTC_SER.

The APU switches on when SOC falls below `soc_on`, off when it reaches `soc_off`, and
while on runs at a constant share of the engine's peak power at its best-efficiency point.
SOC swings across the band; the engine never follows the load.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import ParameterError
from ..paramspec import spec
from .base import StrategyInputs


@dataclass(frozen=True)
class ThermostatParams:
    soc_on: float = spec(0.4, "-", "SOC below which the APU switches on", gt=0, lt=1, live=True)
    soc_off: float = spec(0.8, "-", "SOC at which the APU switches off", gt=0, lt=1, live=True)
    power_fraction: float = spec(0.5, "-", "APU power while on, as a share of the engine's peak power", gt=0, le=1, live=True)

    def check(self, section: str) -> None:
        if self.soc_on >= self.soc_off:
            raise ParameterError(f"{section}.soc_on", f"must be below soc_off ({self.soc_off})")


class Thermostat:
    name = "thermostat"

    def __init__(self, p: ThermostatParams, engine_power_max_w: float, generator_efficiency: float):
        self.p = p
        self.engine_power_max_w = engine_power_max_w
        self.generator_efficiency = generator_efficiency
        self.on = False

    def retune(self, p) -> None:
        """Take changed parameters mid-run, keeping the present state."""
        self.p = p

    def reset(self) -> None:
        self.on = False

    def apu_power_w(self, u: StrategyInputs) -> float:
        if u.soc < self.p.soc_on:
            self.on = True
        elif u.soc >= self.p.soc_off:
            self.on = False
        if not self.on:
            return 0.0
        return min(self.p.power_fraction * self.engine_power_max_w * self.generator_efficiency, u.apu_power_max_w)

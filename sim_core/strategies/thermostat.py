"""Thermostat (on/off) strategy, ADVISOR's PTC_SER.

The APU switches on when SOC falls below `soc_on`, off when it reaches `soc_off`, and
while on runs at a constant share of the engine's peak power at its best-efficiency point.
SOC swings across the band; the engine never follows the load.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import ParameterError
from ..kernel import RecordSpec, field_property, kernel_function
from ..paramspec import spec
from .base import StrategyInputs, StrategyKernel


@dataclass(frozen=True)
class ThermostatParams:
    soc_on: float = spec(0.4, "-", "SOC below which the APU switches on", gt=0, lt=1, live=True, search=(0.35, 0.68), label="SOC on")
    soc_off: float = spec(0.8, "-", "SOC at which the APU switches off", gt=0, lt=1, live=True, search=(0.68, 0.85), label="SOC off")
    power_fraction: float = spec(0.5, "-", "APU power while on, as a share of the engine's peak power", gt=0, le=1, live=True,
                                 search=(0.2, 0.9))

    def check(self, section: str) -> None:
        if self.soc_on >= self.soc_off:
            raise ParameterError(f"{section}.soc_on", f"must be below soc_off ({self.soc_off})")


THERMOSTAT_STATE = RecordSpec("ThermostatState", ("on",))
THERMOSTAT_CONSTANTS = RecordSpec("ThermostatConstants", ("soc_on", "soc_off", "power_w"))


@kernel_function
def thermostat_apu_power_w(s, k, u):
    """On below soc_on, off at soc_off; while on, a constant power (capped by the APU's limit)."""
    if u.soc < k.soc_on:
        s.on = 1.0
    elif u.soc >= k.soc_off:
        s.on = 0.0
    if not s.on:
        return 0.0
    return k.power_w if k.power_w < u.apu_power_max_w else u.apu_power_max_w


THERMOSTAT_KERNEL = StrategyKernel("thermostat", THERMOSTAT_STATE, THERMOSTAT_CONSTANTS, thermostat_apu_power_w)


class Thermostat:
    name = "thermostat"

    def __init__(self, p: ThermostatParams, engine_power_max_w: float, generator_efficiency: float,
                 compiled: bool = False):
        self.s = THERMOSTAT_STATE.new(compiled)
        self.k = THERMOSTAT_CONSTANTS.new(compiled)
        self.engine_power_max_w = engine_power_max_w
        self.generator_efficiency = generator_efficiency
        self.retune(p)

    def retune(self, p) -> None:
        """Take changed parameters mid-run, keeping the present state."""
        self.p = p
        self.k.soc_on, self.k.soc_off = p.soc_on, p.soc_off
        self.k.power_w = p.power_fraction * self.engine_power_max_w * self.generator_efficiency

    on = field_property("s", "on", bool)

    def reset(self) -> None:
        self.s.on = 0.0

    def apu_power_w(self, u: StrategyInputs) -> float:
        return thermostat_apu_power_w(self.s, self.k, u)

"""Power follower, ADVISOR's PTC_SERFO.

The APU follows the bus demand plus an SOC correction,
    P = P_req + P_cs clip(((hi + lo)/2 - SOC) / ((hi - lo)/2), -1, 1),
clamped to [min_fraction, max_fraction] x the engine's peak power (the maximum may be
exceeded when SOC is below `soc_lo` or the battery cannot meet the demand), rate-limited
(+2 kW/s, -3 kW/s by default). The engine switches on below `soc_lo` or when the battery
cannot meet the demand, off above `soc_hi`, and stays off at least `min_off_s`.

With those rules alone the 15 % minimum power keeps charging on a light urban cycle until
SOC reaches `soc_hi`, and from there SOC swings across the band like the thermostat. The
`light_load_off` rule (on by default; off gives ADVISOR's behaviour) also stops the engine
when SOC is above mid-band and the target is below the minimum power, and starts it again
when the target exceeds the minimum (after `min_off_s`) or SOC falls below mid-band, so the
SOC correction holds SOC near mid-band.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import ParameterError
from ..kernel import RecordSpec, field_property, kernel_function
from ..paramspec import spec
from .base import StrategyInputs, StrategyKernel


@dataclass(frozen=True)
class PowerFollowerParams:
    soc_lo: float = spec(0.4, "-", "lower SOC bound: the engine switches on below it", gt=0, lt=1, live=True,
                         search=(0.35, 0.7), label="SOC low")
    soc_hi: float = spec(0.8, "-", "upper SOC bound: the engine switches off above it", gt=0, lt=1, live=True,
                         search=(0.7, 0.85), label="SOC high")
    charge_power_w: float = spec(5000.0, "W", "SOC-correction power cs_charge_pwr", ge=0, le=1e6, live=True, search=(0.0, 15000.0))
    min_fraction: float = spec(0.15, "-", "minimum APU power share of the engine's peak", ge=0, le=1, live=True, search=(0.05, 0.3))
    max_fraction: float = spec(0.55, "-", "maximum APU power share of the engine's peak", gt=0, le=1, live=True, search=(0.3, 0.9))
    rate_up_w_per_s: float = spec(2000.0, "W/s", "APU power rise limit", gt=0, le=1e6, live=True, search=(500.0, 10000.0))
    rate_down_w_per_s: float = spec(3000.0, "W/s", "APU power fall limit", gt=0, le=1e6, live=True, search=(500.0, 10000.0))
    min_off_s: float = spec(90.0, "s", "minimum time the engine stays off", ge=0, le=3600, live=True, search=(0.0, 300.0))
    start_on: bool = spec(True, "-", "engine on at the start of a run")
    light_load_off: bool = spec(True, "-", "also stop the engine at light load above mid-band (see module doc)", live=True)

    def check(self, section: str) -> None:
        if self.soc_lo >= self.soc_hi:
            raise ParameterError(f"{section}.soc_lo", f"must be below soc_hi ({self.soc_hi})")
        if self.min_fraction > self.max_fraction:
            raise ParameterError(f"{section}.min_fraction", f"must not exceed max_fraction ({self.max_fraction})")


POWER_FOLLOWER_STATE = RecordSpec("PowerFollowerState", ("on", "power_w", "off_since_s"))
POWER_FOLLOWER_CONSTANTS = RecordSpec("PowerFollowerConstants", (
    "soc_lo", "soc_hi", "charge_power_w", "power_min_w", "power_max_w", "rate_up_w_per_s", "rate_down_w_per_s",
    "min_off_s", "light_load_off"))


@kernel_function
def power_follower_apu_power_w(s, k, u):
    """The power follower of the module docstring: demand plus SOC correction, clamped and
    rate-limited, with its on/off rules."""
    mid, half = 0.5 * (k.soc_hi + k.soc_lo), 0.5 * (k.soc_hi - k.soc_lo)
    correction = min(max((mid - u.soc) / half, -1.0), 1.0)
    target = u.demand_power_w + k.charge_power_w * correction
    lo = k.power_min_w
    hi = k.power_max_w
    shortfall = u.demand_power_w > u.battery_discharge_limit_w
    light = k.light_load_off and u.soc > mid and target < lo
    rested = u.time_s - s.off_since_s >= k.min_off_s
    if s.on and (u.soc > k.soc_hi or light) and not shortfall:
        s.on = 0.0
        s.off_since_s = u.time_s
    elif not s.on:
        wanted = shortfall or (k.light_load_off and (target >= lo or u.soc < mid))
        if u.soc < k.soc_lo or (wanted and rested):
            s.on = 1.0
    if not s.on:
        s.power_w = 0.0
        return 0.0
    if u.soc < k.soc_lo or u.demand_power_w - u.battery_discharge_limit_w > hi:
        hi = u.apu_power_max_w
    target = min(max(target, lo), hi)
    step_up, step_down = k.rate_up_w_per_s * u.dt_s, k.rate_down_w_per_s * u.dt_s
    s.power_w = min(max(target, s.power_w - step_down), s.power_w + step_up)
    return s.power_w


POWER_FOLLOWER_KERNEL = StrategyKernel("power_follower", POWER_FOLLOWER_STATE, POWER_FOLLOWER_CONSTANTS,
                                       power_follower_apu_power_w)


class PowerFollower:
    name = "power-follower"

    def __init__(self, p: PowerFollowerParams, engine_power_max_w: float, compiled: bool = False):
        self.s = POWER_FOLLOWER_STATE.new(compiled)
        self.k = POWER_FOLLOWER_CONSTANTS.new(compiled)
        self.engine_power_max_w = engine_power_max_w
        self.retune(p)
        self.reset()

    def retune(self, p) -> None:
        """Take changed parameters mid-run, keeping the present state."""
        self.p = p
        k = self.k
        for name in ("soc_lo", "soc_hi", "charge_power_w", "rate_up_w_per_s", "rate_down_w_per_s", "min_off_s"):
            setattr(k, name, getattr(p, name))
        k.power_min_w = p.min_fraction * self.engine_power_max_w
        k.power_max_w = p.max_fraction * self.engine_power_max_w
        k.light_load_off = float(p.light_load_off)

    on = field_property("s", "on", bool)

    power_w = field_property("s", "power_w")

    def reset(self) -> None:
        self.s.on = float(self.p.start_on)
        self.s.power_w = 0.0
        self.s.off_since_s = -1e9

    def apu_power_w(self, u: StrategyInputs) -> float:
        return power_follower_apu_power_w(self.s, self.k, u)

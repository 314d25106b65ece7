"""Equivalent consumption minimisation strategy (ECMS), SOC-adaptive.

Each control step picks the APU power from a grid (plus "off") that minimises
    fuel_power(P_apu) + s * P_chem(P_req - P_apu),
where P_chem is the battery's internal (chemical) power for that terminal power, Rint losses
and coulombic efficiency included, and the equivalence factor adapts with SOC,
s = s0 + k_p (SOC_ref - SOC), so the run ends charge-sustaining
(Onori, Serrao & Rizzoni, *Hybrid Electric Vehicles: Energy Management Strategies*,
Springer 2016, ch. 6). For a series hybrid the search is one-dimensional.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..blocks.battery import battery_state_maps, chemical_power_w, rint_current_a
from ..kernel import RecordSpec, field_property, kernel_function
from ..paramspec import spec
from .base import StrategyInputs, StrategyKernel


@dataclass(frozen=True)
class EcmsParams:
    soc_target: float = spec(0.7, "-", "SOC the equivalence factor steers to", gt=0.1, lt=0.9, live=True)
    equivalence_factor: float = spec(3.1, "-", "s0: fuel power per unit of battery chemical power at the target", gt=0, le=20,
                                     live=True, search=(2.0, 4.5), label="factor s0")
    soc_gain: float = spec(30.0, "-", "k_p: change of s per unit SOC error", ge=0, le=1000, live=True, search=(0.0, 200.0),
                           label="SOC gain")
    grid_points: int = spec(20, "-", "APU power candidates between the operating line's ends", ge=2, le=200)
    engine_on_cost_w: float = spec(300.0, "W", "cost added to running candidates (discourages chatter)", ge=0, le=1e5,
                                   live=True, search=(0.0, 2000.0))


ECMS_STATE = RecordSpec("EcmsState", ("equivalence",))
# candidates: offset of the 1-D table candidate APU power -> fuel power (its axis is the grid)
ECMS_CONSTANTS = RecordSpec("EcmsConstants", ("soc_target", "equivalence_factor", "soc_gain", "engine_on_cost_w",
                                              "candidates"))


@kernel_function
def battery_chemical_power_w(bs, bk, terminal_w):
    """Battery internal power for a terminal power at the battery model's present SOC (Rint,
    the battery block's own relations); infinite where the battery cannot deliver it."""
    r = bs.r_discharge_ohm if terminal_w >= 0 else bs.r_charge_ohm
    current = rint_current_a(bs.ocv_v, r, terminal_w)
    if current != current:
        return math.inf
    return chemical_power_w(bs.ocv_v, current, bk.coulombic_efficiency)


@kernel_function
def ecms_apu_power_w(s, k, battery_s, battery_k, tables, u):
    """The candidate that minimises fuel power + s P_chem (+ the running cost), with s
    adapted to the SOC error; `battery_s`, `battery_k`: the controller's battery model, placed at the
    measured SOC and pack temperature."""
    equivalence = k.equivalence_factor + k.soc_gain * (k.soc_target - u.soc)
    s.equivalence = equivalence
    battery_s.soc = u.soc
    battery_s.temperature_c = u.battery_temperature_c
    battery_state_maps(battery_s, battery_k, tables)
    at = int(k.candidates)
    n = int(tables[at])
    best, best_cost = 0.0, math.inf
    for c in range(n):
        apu = tables[at + 2 + c]
        if apu > u.apu_power_max_w:
            break
        battery = u.demand_power_w - apu
        if battery > u.battery_discharge_limit_w or battery < -u.battery_charge_limit_w:
            continue
        cost = tables[at + 2 + n + c] + equivalence * battery_chemical_power_w(battery_s, battery_k, battery)
        if apu > 0.0:
            cost += k.engine_on_cost_w
        if cost < best_cost:
            best, best_cost = apu, cost
    if best_cost == math.inf:  # nothing meets the battery limits: run the APU flat out
        top = tables[at + 1 + n]
        best = top if top < u.apu_power_max_w else u.apu_power_max_w
    return best


ECMS_KERNEL = StrategyKernel("ecms", ECMS_STATE, ECMS_CONSTANTS, ecms_apu_power_w)


class Ecms:
    name = "ecms"

    def __init__(self, p: EcmsParams, line, battery, fuel_lhv_j_per_g: float, compiled: bool = False):
        """`line` and `battery` are the controller's own models (the battery is placed at the
        measured SOC before each decision; its tables are in the bank the candidates join)."""
        self.s = ECMS_STATE.new(compiled)
        self.k = ECMS_CONSTANTS.new(compiled)
        self.battery = battery
        top = line.power_max_w
        low = top / p.grid_points
        candidates = [0.0] + [low + (top - low) * k / (p.grid_points - 1) for k in range(p.grid_points)]
        fuel_power_w = [0.0] + [line.fuel_rate_g_per_s(c) * fuel_lhv_j_per_g for c in candidates[1:]]
        self.k.candidates = battery.bank.add1(candidates, fuel_power_w)
        self.retune(p)
        self.reset()

    equivalence = field_property("s", "equivalence")

    def retune(self, p) -> None:
        """Take changed parameters mid-run, keeping the present state."""
        self.p = p
        for name in ("soc_target", "equivalence_factor", "soc_gain", "engine_on_cost_w"):
            setattr(self.k, name, getattr(p, name))

    def reset(self) -> None:
        self.s.equivalence = self.p.equivalence_factor

    def chemical_power_w(self, terminal_w: float) -> float:
        return battery_chemical_power_w(self.battery.s, self.battery.k, terminal_w)

    def apu_power_w(self, u: StrategyInputs) -> float:
        return ecms_apu_power_w(self.s, self.k, self.battery.s, self.battery.k, self.battery.tables, u)

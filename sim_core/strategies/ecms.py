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

from ..blocks.battery import chemical_power_w, rint_current_a
from ..paramspec import spec
from .base import StrategyInputs


@dataclass(frozen=True)
class EcmsParams:
    soc_target: float = spec(0.7, "-", "SOC the equivalence factor steers to", gt=0.1, lt=0.9, live=True)
    equivalence_factor: float = spec(3.1, "-", "s0: fuel power per unit of battery chemical power at the target", gt=0, le=20, live=True)
    soc_gain: float = spec(30.0, "-", "k_p: change of s per unit SOC error", ge=0, le=1000, live=True)
    grid_points: int = spec(20, "-", "APU power candidates between the operating line's ends", ge=2, le=200)
    engine_on_cost_w: float = spec(300.0, "W", "cost added to running candidates (discourages chatter)", ge=0, le=1e5, live=True)


class Ecms:
    name = "ecms"

    def __init__(self, p: EcmsParams, line, battery, fuel_lhv_j_per_g: float):
        """`line` and `battery` are the controller's own models (the battery is placed at the
        measured SOC before each decision)."""
        self.p = p
        self.line = line
        self.battery = battery
        self.lhv = fuel_lhv_j_per_g
        top = line.power_max_w
        low = top / p.grid_points
        self.candidates = [0.0] + [low + (top - low) * k / (p.grid_points - 1) for k in range(p.grid_points)]
        self.fuel_power_w = [0.0] + [line.fuel_rate_g_per_s(c) * fuel_lhv_j_per_g for c in self.candidates[1:]]
        self.equivalence = p.equivalence_factor

    def retune(self, p) -> None:
        """Take changed parameters mid-run, keeping the present state."""
        self.p = p

    def reset(self) -> None:
        self.equivalence = self.p.equivalence_factor

    def chemical_power_w(self, terminal_w: float) -> float:
        """Battery internal power for a terminal power at the model's present SOC (Rint, the
        battery block's own relations); infinite where the battery cannot deliver it."""
        bat = self.battery
        r = bat.r_discharge_ohm if terminal_w >= 0 else bat.r_charge_ohm
        current = rint_current_a(bat.ocv_v, r, terminal_w)
        if current != current:
            return math.inf
        return chemical_power_w(bat.ocv_v, current, bat.p.coulombic_efficiency)

    def apu_power_w(self, u: StrategyInputs) -> float:
        p = self.p
        s = p.equivalence_factor + p.soc_gain * (p.soc_target - u.soc)
        self.equivalence = s
        self.battery.set_soc(u.soc)
        best, best_cost = 0.0, math.inf
        for apu, fuel in zip(self.candidates, self.fuel_power_w):
            if apu > u.apu_power_max_w:
                break
            battery = u.demand_power_w - apu
            if battery > u.batt_pwr_dis_max_w or battery < -u.batt_pwr_chg_max_w:
                continue
            cost = fuel + s * self.chemical_power_w(battery) + (p.engine_on_cost_w if apu > 0.0 else 0.0)
            if cost < best_cost:
                best, best_cost = apu, cost
        if best_cost == math.inf:  # nothing meets the battery limits: run the APU flat out
            best = min(self.candidates[-1], u.apu_power_max_w)
        return best

"""Best-efficiency operating line of the engine-generator set (APU).

For each electrical output power P_el the line gives the shaft speed and engine torque that
burn the least fuel: minimise fuel_rate(T_e, w) over w subject to, in the steady state of the
shaft (J dw/dt = T_e - T_L - c w = 0), T_e = T_L + c w with T_L w eta_g(w, T_L) = P_el, and
T_e <= T_max(w), T_L <= T_gen,max. (The damping c w is 0.5-0.9 % of the torque on the line:
left out, every command delivered that much less power than the line's fuel paid for, which
the DP optimum's replay found.) The speed is then made non-decreasing in power so the
set never slows down when asked for more (ADVISOR's series control locus is built the same
way: best efficiency per power level).
"""

from __future__ import annotations

import functools

from .blocks.engine import Engine, EngineParams
from .blocks.generator import GeneratorParams, GeneratorShaft
from .maps import Table1D, read_map_file


@functools.lru_cache(maxsize=8)
def _line_for(engine: EngineParams, generator: GeneratorParams, base_dir: str) -> "OperatingLine":
    return OperatingLine(Engine(engine, read_map_file("engine", engine.map_file, base_dir)),
                         GeneratorShaft(generator, engine.inertia_kg_m2, read_map_file("generator", generator.map_file, base_dir)))


class OperatingLine:
    """P_el -> (speed, engine torque, fuel rate), tabulated once per set of maps."""

    __slots__ = ("power_max_w", "speed", "torque", "fuel", "powers_w")

    def __init__(self, engine: Engine, generator: GeneratorShaft, points: int = 41, speed_points: int = 120):
        speeds = engine.fuel_map.xs
        w_lo, w_hi = speeds[0], min(speeds[-1], generator.p.speed_max_radps)
        grid = [w_lo + (w_hi - w_lo) * k / (speed_points - 1) for k in range(speed_points)]

        damping = generator.p.viscous_damping_nm_s

        def engine_torque_for(p_el: float, w: float) -> float:
            load = p_el / (w * generator.p.efficiency)
            for _ in range(3):
                load = p_el / (w * generator.eff_map(w, load))
            return load + damping * w

        def feasible(torque: float, w: float) -> bool:
            return (torque <= engine.max_torque_nm(w) * (1 + 1e-9)
                    and torque - damping * w <= generator.p.torque_max_nm * (1 + 1e-9))

        p_max = 0.0
        for w in grid:
            load = min(engine.max_torque_nm(w) - damping * w, generator.p.torque_max_nm)
            p_max = max(p_max, load * w * generator.eff_map(w, load))
        self.power_max_w = p_max
        powers = [p_max * k / (points - 1) for k in range(points)]
        best_speed, best_torque, best_fuel = [], [], []
        floor = w_lo
        for p_el in powers:
            choice = None
            for w in grid:
                if w < floor:
                    continue
                t = engine_torque_for(p_el, w) if p_el > 0 else 0.0
                if not feasible(t, w):
                    continue
                fuel = engine.fuel_map(w, t)
                if choice is None or fuel < choice[2]:
                    choice = (w, t, fuel)
            if choice is None:  # nothing feasible above the floor: stay on the full-load edge
                w = grid[-1]
                choice = (w, engine_torque_for(p_el, w), engine.fuel_map(w, engine_torque_for(p_el, w)))
            floor = choice[0]
            best_speed.append(choice[0])
            best_torque.append(choice[1])
            best_fuel.append(choice[2])
        self.powers_w = powers
        self.speed = Table1D(powers, best_speed, name="operating_line.speed")
        self.torque = Table1D(powers, best_torque, name="operating_line.torque")
        self.fuel = Table1D(powers, best_fuel, name="operating_line.fuel")

    @classmethod
    def from_params(cls, params) -> "OperatingLine":
        """The line of a vehicle's engine and generator, built from its parameter set. A line
        is a fixed table, so one is shared by everyone who asks for the same engine and
        generator (building it takes about 20 ms: a run's summary must not pay that in the
        simulation thread)."""
        return _line_for(params.engine, params.generator, params.base_dir)

    def best_efficiency(self, fuel_lhv_j_per_g: float) -> float:
        """The highest electrical output per fuel energy anywhere on the line."""
        return max(p / (self.fuel_rate_g_per_s(p) * fuel_lhv_j_per_g) for p in self.powers_w[1:])

    def point(self, power_el_w: float) -> tuple[float, float]:
        """(speed rad/s, engine torque Nm) for an electrical power command."""
        return self.speed(power_el_w), self.torque(power_el_w)

    def fuel_rate_g_per_s(self, power_el_w: float) -> float:
        return self.fuel(power_el_w)

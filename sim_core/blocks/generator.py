"""Generator on the engine shaft, its speed controller, and the shaft dynamics of the APU.

Effects modelled: the common shaft of engine and generator,
    J dw/dt = T_e - T_L - c w            (J = J_engine + J_generator)
generator electrical power from a 2-D efficiency map over (speed, torque), torque and
current limits, cranking the engine as a starter motor, and a speed controller that
holds the shaft at the speed the vehicle controller asks for (the engine supplies the
torque, the generator's load torque sets the speed).

Sources: the shaft equation is Newton's second law for rotation (the reference SHEV model,
J dw/dt = T_e - T_L - c w); the speed loop is a proportional controller with torque
feedforward, T_L = T_e,est - c w + J k (w - w_ref), which gives first-order speed dynamics
with time constant 1/k.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import ParameterError
from ..integrate import step_nonnegative
from ..kernel import RecordSpec, field_property, kernel_function, lookup2
from ..maps import Table2D
from ..paramspec import spec
from .block import Block


@dataclass(frozen=True)
class GeneratorParams:
    torque_max_nm: float = spec(102.3, "Nm", "maximum torque (generating and motoring)", gt=0, le=5000)
    speed_max_radps: float = spec(733.0, "rad/s", "maximum speed", gt=0, le=3000)
    inertia_kg_m2: float = spec(0.01, "kg m^2", "rotor inertia", ge=0, le=50)
    viscous_damping_nm_s: float = spec(0.002, "Nm s/rad", "viscous friction coefficient c of the shaft", ge=0, le=1)
    efficiency: float = spec(0.95, "-", "constant efficiency of the default map (both directions)", gt=0, le=1)
    current_max_a: float = spec(480.0, "A", "inverter current limit on the DC side", gt=0, le=5000)
    crank_torque_nm: float = spec(40.0, "Nm", "torque the generator applies to crank the engine", gt=0, le=1000)
    speed_loop_rate_per_s: float = spec(8.0, "1/s", "speed-loop gain k (1/time constant)", gt=0, le=200)
    map_file: str = spec("", "path", "optional measured efficiency map (JSON: speed_radps, torque_nm, efficiency)")


def default_efficiency_map(p: GeneratorParams) -> dict:
    speeds = [p.speed_max_radps * i / 10 for i in range(11)]
    torques = [p.torque_max_nm * i / 10 for i in range(11)]
    return {"speed_radps": speeds, "torque_nm": torques,
            "efficiency": [[p.efficiency for _ in torques] for _ in speeds]}


@kernel_function
def electrical_power_w(mech_power_w: float, efficiency: float) -> float:
    """Generating (mechanical power in > 0): P_el = eta P_m; motoring: P_el = P_m / eta (< 0)."""
    return mech_power_w * efficiency if mech_power_w >= 0.0 else mech_power_w / efficiency


SHAFT_STATE = RecordSpec("ShaftState", ("speed_radps", "load_torque_nm", "electrical_power_w", "loss_w",
                                        "mechanical_j", "electrical_j", "loss_j", "damping_j"))
SHAFT_CONSTANTS = RecordSpec("ShaftConstants", ("inertia_kg_m2", "viscous_damping_nm_s", "torque_max_nm",
                                                "crank_torque_nm", "efficiency", "speed_loop_rate_per_s", "eff_map"))


@kernel_function
def generator_load_torque(s, k, tables, engine_torque_nm, engine_firing, cranking, speed_ref_radps, power_out_max_w):
    """Speed controller: the load torque that pulls the shaft towards the requested speed,
    and the generator's efficiency there: (torque, efficiency)."""
    w = s.speed_radps
    if cranking:
        return -k.crank_torque_nm, lookup2(tables, int(k.eff_map), w, k.crank_torque_nm)
    if not engine_firing:
        return 0.0, k.efficiency  # no load: no power, whatever the efficiency
    torque = engine_torque_nm - k.viscous_damping_nm_s * w + k.inertia_kg_m2 * k.speed_loop_rate_per_s * (w - speed_ref_radps)
    if torque < 0.0:
        torque = 0.0  # never motor a running engine: let it accelerate on its own torque
    elif torque > k.torque_max_nm:
        torque = k.torque_max_nm
    eff = lookup2(tables, int(k.eff_map), w, torque)
    if w > 0.0 and torque * w * eff > power_out_max_w:
        torque = (power_out_max_w if power_out_max_w > 0.0 else 0.0) / (w * eff)
    return torque, eff


@kernel_function
def shaft_step(s, k, engine_torque_nm, load_torque_nm, efficiency, dt_s):
    """Integrate the shaft one step, J dw/dt = T_e - T_L - c w, at the load torque and
    efficiency `generator_load_torque` chose; returns the engine torque actually applied (the
    engine's friction holds the shaft at rest instead of turning it backwards)."""
    w0 = s.speed_radps
    damping = k.viscous_damping_nm_s * w0
    w1, alpha = step_nonnegative(w0, (engine_torque_nm - load_torque_nm - damping) / k.inertia_kg_m2, dt_s)
    if w1 == 0.0:
        engine_torque_nm = k.inertia_kg_m2 * alpha + load_torque_nm + damping
    w_mean = 0.5 * (w0 + w1)
    mech = load_torque_nm * w_mean
    power = electrical_power_w(mech, efficiency) if mech else 0.0
    s.speed_radps = w1
    s.load_torque_nm = load_torque_nm
    s.electrical_power_w = power
    s.loss_w = mech - power
    s.mechanical_j += mech * dt_s
    s.electrical_j += power * dt_s
    s.loss_j += (mech - power) * dt_s
    s.damping_j += damping * w_mean * dt_s
    return engine_torque_nm


class GeneratorShaft(Block):
    """Inputs: engine torque, engine state, speed request, bus power the generator may
    deliver. Outputs: shaft speed, load torque, electrical power (positive = into the bus)."""

    state_spec, constants_spec = SHAFT_STATE, SHAFT_CONSTANTS

    def __init__(self, p: GeneratorParams, engine_inertia_kg_m2: float, map_data: dict | None = None,
                 compiled: bool = False, bank=None):
        super().__init__(compiled, bank)
        data = map_data or default_efficiency_map(p)
        for i, row in enumerate(data["efficiency"]):
            for j, e in enumerate(row):
                if not 0.0 < float(e) <= 1.0:
                    raise ParameterError(f"generator.map_file: efficiency[{i}][{j}]", f"must be in (0, 1], got {e}")
        self.eff_map = Table2D(data["speed_radps"], data["torque_nm"], data["efficiency"], name="generator.efficiency")
        self.p = p
        k = self.k
        k.inertia_kg_m2 = engine_inertia_kg_m2 + p.inertia_kg_m2
        for name in ("viscous_damping_nm_s", "torque_max_nm", "crank_torque_nm", "efficiency", "speed_loop_rate_per_s"):
            setattr(k, name, getattr(p, name))
        k.eff_map = self.eff_map.add_to(self.bank)

    inertia_kg_m2 = field_property("k", "inertia_kg_m2")

    def kinetic_energy_j(self) -> float:
        return 0.5 * self.inertia_kg_m2 * self.speed_radps * self.speed_radps

    def load_torque_for(self, engine_torque_nm: float, engine_firing: bool, cranking: bool,
                        speed_ref_radps: float, power_out_max_w: float) -> tuple[float, float]:
        return generator_load_torque(self.s, self.k, self.tables, engine_torque_nm, engine_firing, cranking,
                                     speed_ref_radps, power_out_max_w)

    def step(self, engine_torque_nm: float, load_torque_nm: float, efficiency: float, dt_s: float) -> float:
        return shaft_step(self.s, self.k, engine_torque_nm, load_torque_nm, efficiency, dt_s)

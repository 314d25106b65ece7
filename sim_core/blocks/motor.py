"""Traction motor with its inverter: motoring and regenerating.

Effects modelled: torque envelope (constant torque up to base speed, constant power above),
losses from a 2-D map over (speed, torque) for both signs of torque, the inverter's current
limit at the present bus voltage, rotor inertia (booked in the vehicle's rotating mass).

Electrical power: P_el = T w + P_loss(w, T) (positive = drawn from the bus).
The default loss map comes from the loss model of Guzzella & Sciarretta, *Vehicle Propulsion
Systems*, 3rd ed., sec. 4.3: P_loss = k_cu T^2 + k_fe w + k_w w^3 + P_0 (copper, iron,
windage, constant); measured efficiency maps load from a file instead (`map_file`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

from ..errors import ParameterError
from ..kernel import RecordSpec, kernel_function, lookup2
from ..maps import Table2D
from ..paramspec import spec
from .block import Block


@dataclass(frozen=True)
class MotorParams:
    torque_max_nm: float = spec(271.0, "Nm", "peak torque up to base speed (both motoring and generating)", gt=0, le=5000)
    power_max_w: float = spec(75000.0, "W", "peak mechanical power above base speed", gt=0, le=1e6)
    speed_max_radps: float = spec(1047.2, "rad/s", "maximum rotor speed", gt=0, le=3000)
    inertia_kg_m2: float = spec(0.05, "kg m^2", "rotor inertia", ge=0, le=10)
    current_max_a: float = spec(480.0, "A", "inverter current limit on the DC side", gt=0, le=5000)
    copper_loss_w_per_nm2: float = spec(0.15, "W/Nm^2", "loss model: copper loss coefficient k_cu", ge=0, le=100)
    iron_loss_w_per_radps: float = spec(4.5, "W/(rad/s)", "loss model: iron loss coefficient k_fe", ge=0, le=100)
    windage_loss_w_per_radps3: float = spec(1.5e-6, "W/(rad/s)^3", "loss model: windage coefficient k_w", ge=0, le=1)
    constant_loss_w: float = spec(300.0, "W", "loss model: constant (inverter, excitation) loss P_0", ge=0, le=20000)
    map_file: str = spec("", "path", "optional measured map (JSON: speed_radps, torque_nm, efficiency); replaces the loss model")

    def check(self, section: str) -> None:
        if self.power_max_w > self.torque_max_nm * self.speed_max_radps:
            raise ParameterError(f"{section}.power_max_w",
                                 "exceeds torque_max_nm x speed_max_radps: the envelope would be torque-limited everywhere")


@kernel_function
def max_torque_nm(p, speed_radps):
    """Torque envelope T_max(w) = min(T_peak, P_max / w) (constant torque, then constant power).
    `p`: anything with torque_max_nm and power_max_w (the parameters or the constants record)."""
    if speed_radps <= 0.0:
        return p.torque_max_nm
    limit = p.power_max_w / speed_radps
    return limit if limit < p.torque_max_nm else p.torque_max_nm


def loss_model_w(p: MotorParams, speed_radps: float, torque_nm: float) -> float:
    """P_loss = k_cu T^2 + k_fe |w| + k_w |w|^3 + P_0 (Guzzella & Sciarretta sec. 4.3)."""
    w = abs(speed_radps)
    return (p.copper_loss_w_per_nm2 * torque_nm * torque_nm + p.iron_loss_w_per_radps * w
            + p.windage_loss_w_per_radps3 * w ** 3 + p.constant_loss_w)


def loss_from_efficiency_w(speed_radps: float, torque_nm: float, efficiency: float) -> float:
    """Loss implied by an efficiency map: |P|(1/eta - 1) motoring, |P|(1 - eta) generating."""
    mech = abs(speed_radps * torque_nm)
    return mech * (1.0 / efficiency - 1.0) if torque_nm >= 0.0 else mech * (1.0 - efficiency)


@functools.lru_cache(maxsize=16)
def parametric_loss_map(p: MotorParams) -> Table2D:
    """The loss model's map over (speed, torque) (kept for the parameters, which are frozen:
    a sweep of the car's mass builds it once; read only)."""
    speeds = [p.speed_max_radps * i / 20 for i in range(21)]
    torques = [p.torque_max_nm * (i - 20) / 20 for i in range(41)]
    z = [[loss_model_w(p, w, t) for t in torques] for w in speeds]
    return Table2D(speeds, torques, z, name="motor.loss_map")


def build_loss_map(p: MotorParams, map_data: dict | None = None) -> Table2D:
    """Loss map over (speed, torque). From a measured efficiency map, the zero-speed row takes
    the losses of the first positive-speed row (an efficiency says nothing at w = 0)."""
    if map_data is None:
        return parametric_loss_map(p)
    speeds, torques, eff = map_data["speed_radps"], map_data["torque_nm"], map_data["efficiency"]
    for i, row in enumerate(eff):
        for j, e in enumerate(row):
            if not 0.0 < float(e) <= 1.0:
                raise ParameterError(f"motor.map_file: efficiency[{i}][{j}]", f"must be in (0, 1], got {e}")
    rows = []
    for i, w in enumerate(speeds):
        src = i if w > 0 else next((k for k, s in enumerate(speeds) if s > 0), i)
        ws = speeds[src]
        rows.append([loss_from_efficiency_w(ws, t, eff[src][j]) if t != 0 else 0.0
                     for j, t in enumerate(torques)])
    return Table2D(speeds, torques, rows, name="motor.map_file")


MOTOR_STATE = RecordSpec("MotorState", ("torque_nm", "speed_radps", "electrical_power_w", "loss_w",
                                         "mechanical_j", "electrical_j", "loss_j", "regen_j"))
MOTOR_CONSTANTS = RecordSpec("MotorConstants", ("torque_max_nm", "power_max_w", "current_max_a", "loss_map"))


@kernel_function
def motor_loss_w(k, tables, speed_radps, torque_nm):
    return lookup2(tables, int(k.loss_map), speed_radps, torque_nm)


@kernel_function
def motor_idle_loss_w(k, tables, speed_radps):
    """Loss at zero torque: iron, windage and constant losses while turning, none at rest."""
    return motor_loss_w(k, tables, speed_radps, 0.0) if speed_radps > 0.0 else 0.0


@kernel_function
def motor_electrical_power_w(k, tables, speed_radps, torque_nm):
    """P_el = T w + P_loss(w, T) at a steady operating point (what a controller expects)."""
    return torque_nm * speed_radps + motor_loss_w(k, tables, speed_radps, torque_nm)


@kernel_function
def motor_limit_torque(k, tables, torque_cmd_nm, speed_radps, bus_voltage_v, drive_power_avail_w, regen_power_avail_w):
    """Clamp a torque command to the envelope, the inverter current limit at the present
    bus voltage and the power the bus can supply (motoring) or absorb (regenerating).
    Returns (torque, its loss in W) at this speed: the loss is found on the way."""
    hi = max_torque_nm(k, speed_radps)
    torque = hi if torque_cmd_nm > hi else -hi if torque_cmd_nm < -hi else torque_cmd_nm
    if torque < 0.0 and speed_radps <= 0.0:
        torque = 0.0  # no regenerative torque at standstill
    if torque == 0.0:
        return 0.0, motor_idle_loss_w(k, tables, speed_radps)
    # motoring draws electrical power, regenerating returns it: cap its magnitude
    sign = 1.0 if torque > 0.0 else -1.0
    current_power_w = bus_voltage_v * k.current_max_a
    avail = drive_power_avail_w if sign > 0.0 else regen_power_avail_w
    cap = current_power_w if current_power_w < avail else avail
    if cap <= 0.0:
        return 0.0, motor_idle_loss_w(k, tables, speed_radps)
    loss = motor_loss_w(k, tables, speed_radps, torque)
    if sign * (torque * speed_radps + loss) <= cap:
        return torque, loss
    # the torque at which |T w + P_loss(T)| = cap: T = (+-cap - P_loss) / w, iterated on the
    # loss (a contraction: P_loss changes by far less than T w per newton-metre); at
    # standstill, where T w = 0, the torque is scaled instead
    for _ in range(8):
        if speed_radps > 0.0:
            torque = (sign * cap - loss) / speed_radps
            torque = 0.0 if torque * sign < 0.0 else torque
        else:
            torque *= cap / (sign * (torque * speed_radps + loss))
        loss = motor_loss_w(k, tables, speed_radps, torque)
        if abs(sign * (torque * speed_radps + loss) - cap) <= 1e-6 * cap:
            break
    if sign * (torque * speed_radps + loss) > cap:  # not settled: stay inside the limit
        torque *= cap / (sign * (torque * speed_radps + loss))
        loss = motor_loss_w(k, tables, speed_radps, torque)
    return torque, loss


@kernel_function
def motor_deliver(s, torque_nm, loss_w, speed_start_radps, speed_mean_radps, dt_s):
    """Book one step at a delivered torque and its loss (from `motor_limit_torque`); returns
    the electrical power drawn from the bus, P_el = T w + P_loss."""
    mech = torque_nm * speed_mean_radps
    power = mech + loss_w
    s.torque_nm = torque_nm
    s.speed_radps = speed_start_radps
    s.electrical_power_w = power
    s.loss_w = loss_w
    s.mechanical_j += mech * dt_s
    s.electrical_j += power * dt_s
    s.loss_j += loss_w * dt_s
    if power < 0.0:
        s.regen_j -= power * dt_s
    return power


class Motor(Block):
    """Inputs: torque command, shaft speed, bus voltage and the bus power available.
    Outputs: delivered torque and electrical power; energy accumulators for the ledger."""

    state_spec, constants_spec = MOTOR_STATE, MOTOR_CONSTANTS

    def __init__(self, p: MotorParams, map_data: dict | None = None, compiled: bool = False, bank=None):
        super().__init__(compiled, bank)
        self.p = p
        self.loss_map = build_loss_map(p, map_data)
        k = self.k
        k.torque_max_nm, k.power_max_w, k.current_max_a = p.torque_max_nm, p.power_max_w, p.current_max_a
        k.loss_map = self.loss_map.add_to(self.bank)

    def electrical_power_at(self, speed_radps: float, torque_nm: float) -> float:
        return motor_electrical_power_w(self.k, self.tables, speed_radps, torque_nm)

    def limit_torque_nm(self, torque_cmd_nm: float, speed_radps: float, bus_voltage_v: float,
                        drive_power_avail_w: float, regen_power_avail_w: float) -> tuple[float, float]:
        return motor_limit_torque(self.k, self.tables, torque_cmd_nm, speed_radps, bus_voltage_v,
                                  drive_power_avail_w, regen_power_avail_w)

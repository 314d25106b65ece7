"""The catalogue of signals: the one list of what can be seen of a running vehicle.

Each signal has a name (its unit in the name), a unit, a description and how to read it off
the simulator. The recorder's columns, the log headers (`name [unit]`), the live snapshot the
API and dashboard show, and the dashboard's displays are all derived from it. A signal that
carries a mode or state is a small integer in logs; `labels` names its values (an `IntEnum`),
and the live snapshot shows the name.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

from .signals import EngineReason, EngineState, Mode
from .units import KMH_PER_MPS, RPM_PER_RADPS


class Signal(NamedTuple):
    name: str
    unit: str
    description: str
    read: Callable
    labels: type | None = None


SIGNALS: tuple[Signal, ...] = (
    Signal("time_s", "s", "simulation time", lambda s: s.time_s),
    Signal("cycle_speed_kmh", "km/h", "requested (cycle) speed", lambda s: s.cycle_speed_mps * KMH_PER_MPS),
    Signal("vehicle_speed_kmh", "km/h", "vehicle speed", lambda s: s.vehicle.speed_mps * KMH_PER_MPS),
    Signal("acceleration_mps2", "m/s^2", "vehicle acceleration", lambda s: s.vehicle.accel_mps2),
    Signal("distance_km", "km", "distance driven", lambda s: s.vehicle.distance_m / 1000.0),
    Signal("grade_pct", "%", "road grade (cycle plus offset)", lambda s: s.grade_pct + s.vehicle.p.grade_offset_pct),
    Signal("accel_pedal", "-", "accelerator pedal 0..1", lambda s: s.pedals.accel_pedal),
    Signal("brake_pedal", "-", "brake pedal 0..1", lambda s: s.pedals.brake_pedal),
    Signal("driver_p_term", "-", "PI driver proportional term", lambda s: s.driver.p_term),
    Signal("driver_i_term", "-", "PI driver integral term", lambda s: s.driver.i_term),
    Signal("mode", "-", "working mode: 0 electric, 1 hybrid, 2 braking", lambda s: int(s.diagnostics.mode), Mode),
    Signal("engine_reason", "-", "why the engine runs: 0 off, 1 demand, 2 minimum on time, 3 low SOC",
           lambda s: int(s.diagnostics.engine_reason), EngineReason),
    Signal("demand_power_w", "W", "demanded DC-bus power (traction + accessories)", lambda s: s.diagnostics.dem_pwr_w),
    Signal("demand_torque_nm", "Nm", "demanded wheel torque (negative = braking)", lambda s: s.diagnostics.dem_trq_nm),
    Signal("apu_power_request_w", "W", "APU electrical power the strategy asks for", lambda s: s.diagnostics.apu_pwr_req_w),
    Signal("apu_power_cmd_w", "W", "APU electrical power command", lambda s: s.cmd.apu_pwr_cmd_w),
    Signal("apu_power_w", "W", "APU (generator) electrical power into the bus", lambda s: s.generator.electrical_power_w),
    Signal("battery_power_w", "W", "battery terminal power (positive = discharge)", lambda s: s.battery.power_w),
    Signal("motor_power_w", "W", "motor electrical power (negative = regenerating)", lambda s: s.motor.electrical_power_w),
    Signal("accessory_power_w", "W", "accessory electrical load", lambda s: s.accessory_power_w),
    Signal("friction_brake_power_w", "W", "friction brake power", lambda s: s.vehicle.brake_force_n * s.vehicle.speed_mps),
    Signal("friction_brake_force_n", "N", "friction brake force at the wheels", lambda s: s.vehicle.brake_force_n),
    Signal("regen_brake_force_n", "N", "regenerative brake force at the wheels",
           lambda s: -s.vehicle.wheel_force_n if s.vehicle.wheel_force_n < 0.0 else 0.0),
    Signal("motor_torque_nm", "Nm", "motor torque delivered", lambda s: s.motor.torque_nm),
    Signal("motor_torque_cmd_nm", "Nm", "motor torque commanded", lambda s: s.cmd.mot_trq_cmd_nm),
    Signal("motor_speed_rpm", "rpm", "motor speed", lambda s: s.motor.speed_radps * RPM_PER_RADPS),
    Signal("soc", "-", "battery state of charge 0..1", lambda s: s.battery.soc),
    Signal("battery_voltage_v", "V", "battery terminal voltage", lambda s: s.battery.voltage_v),
    Signal("battery_current_a", "A", "battery current (positive = discharge)", lambda s: s.battery.current_a),
    Signal("battery_ocv_v", "V", "battery open-circuit voltage", lambda s: s.battery.ocv_v),
    Signal("battery_discharge_limit_w", "W", "battery discharge power limit", lambda s: s.battery.discharge_limit_w),
    Signal("battery_charge_limit_w", "W", "battery charge power limit", lambda s: s.battery.charge_limit_w),
    Signal("battery_temperature_c", "degC", "battery pack temperature", lambda s: s.battery.temperature_c),
    Signal("battery_fan", "-", "battery cooling fan: 1 running, 0 off", lambda s: s.battery.fan_on),
    Signal("engine_coolant_c", "degC", "engine coolant temperature", lambda s: s.engine.coolant_c),
    Signal("ambient_c", "degC", "air temperature around the car", lambda s: s.params.environment.ambient_c),
    Signal("engine_state", "-", "engine: 0 off, 1 cranking, 2 idle, 3 on", lambda s: int(s.engine.state), EngineState),
    Signal("engine_speed_rpm", "rpm", "engine-generator shaft speed", lambda s: s.generator.speed_radps * RPM_PER_RADPS),
    Signal("engine_speed_cmd_rpm", "rpm", "shaft speed requested from the generator", lambda s: s.cmd.gen_spd_cmd_radps * RPM_PER_RADPS),
    Signal("engine_torque_nm", "Nm", "engine brake torque", lambda s: s.engine.torque_nm),
    Signal("engine_throttle", "-", "engine torque command 0..1", lambda s: s.engine.throttle),
    Signal("generator_torque_nm", "Nm", "generator load torque", lambda s: s.generator.load_torque_nm),
    Signal("fuel_rate_g_per_s", "g/s", "fuel rate", lambda s: s.engine.fuel_rate_g_per_s),
    Signal("fuel_g", "g", "fuel used", lambda s: s.engine.fuel_g),
)

UNITS = {sig.name: sig.unit for sig in SIGNALS}


_PLAIN = tuple((sig.name, sig.read) for sig in SIGNALS if sig.labels is None)
_NAMED = tuple((sig.name, sig.read, {int(v): v.label for v in sig.labels}) for sig in SIGNALS if sig.labels is not None)
LABELS = {name: labels for name, _, labels in _NAMED}  # a mode's or state's name by its logged number


def live_values(sim) -> dict:
    """Every signal's present value, modes and states by name (the live snapshot's part; read
    at every frame, so the readers are prepared once)."""
    values = {name: read(sim) for name, read in _PLAIN}
    for name, read, labels in _NAMED:
        values[name] = labels[read(sim)]
    return values


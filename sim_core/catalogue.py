"""The catalogue of signals: the one list of what can be seen of a running vehicle.

Each signal has a name (its unit in the name), a unit, a description and how to read it off
the simulator; a signal of the bus is declared in the bus' table (`signals.BUS_SIGNALS`) and
only named here (`bus(name)`), in the place it takes in the list. The recorder's columns,
the log headers (`name [unit]`), the live snapshot the API and dashboard show, and the
dashboard's displays are all derived from it. A signal that
carries a mode or state is a small integer in logs; `labels` names its values (an `IntEnum`),
and the live snapshot shows the name.
"""

from __future__ import annotations

from operator import attrgetter
from typing import Callable, NamedTuple

from .signals import BUS_SIGNALS, COMMAND_SIGNALS, DIAGNOSTIC_SIGNALS, DRIVER_SIGNALS, MEASURED_SIGNALS
from .units import KMH_PER_MPS


class Signal(NamedTuple):
    name: str
    unit: str
    description: str
    read: Callable
    labels: type | None = None
    source: str | None = None  # the path `read` reads (times `factor`), where that is all it does
    factor: float = 1.0


_RECORD_OF = {**{sig.name: "pedals" for sig in DRIVER_SIGNALS}, **{sig.name: "cmd" for sig in COMMAND_SIGNALS},
              **{sig.name: "diagnostics" for sig in DIAGNOSTIC_SIGNALS}, **{sig.name: "meas" for sig in MEASURED_SIGNALS}}


def bus(name: str) -> Signal:
    """The catalogue's signal for a signal of the bus (`signals.BUS_SIGNALS`): its name, or
    the name of the unit it is shown in, read off the plant where the table says how (its
    state now) or else off the bus record (its last value)."""
    sig = BUS_SIGNALS[name]
    source = sig.source or f"{_RECORD_OF[name]}.{name}"
    if sig.shown is None:
        return field(name, sig.unit, sig.description, source, labels=sig.labels)
    shown, unit, factor = sig.shown
    return field(shown, unit, sig.description, source, factor, sig.labels)


def field(name: str, unit: str, description: str, source: str, factor: float = 1.0, labels: type | None = None) -> Signal:
    """A signal that is a value on the simulator (`source`, a path such as "vehicle.speed_mps")
    times `factor`: read off it as it is, or, by a recorder that can (`History`), straight off
    the kernel's records (`Simulator.record_field`), the same float."""
    read = attrgetter(source)
    return Signal(name, unit, description, read if factor == 1.0 else _scaled(read, factor), labels, source, factor)


def _scaled(read: Callable, factor: float) -> Callable:
    return lambda s: read(s) * factor


SIGNALS: tuple[Signal, ...] = (
    field("time_s", "s", "simulation time", "time_s"),
    field("cycle_speed_kmh", "km/h", "requested (cycle) speed", "cycle_speed_mps", KMH_PER_MPS),
    bus("vehicle_speed_mps"),
    field("acceleration_mps2", "m/s^2", "vehicle acceleration", "vehicle.accel_mps2"),
    Signal("distance_km", "km", "distance driven", lambda s: s.vehicle.distance_m / 1000.0),
    Signal("grade_pct", "%", "road grade (cycle plus offset)", lambda s: s.grade_pct + s.vehicle.p.grade_offset_pct),
    bus("accel_pedal"),
    bus("brake_pedal"),
    field("driver_p_term", "-", "PI driver proportional term", "driver.p_term"),
    field("driver_i_term", "-", "PI driver integral term", "driver.i_term"),
    bus("mode"),
    bus("engine_reason"),
    bus("demand_power_w"),
    bus("demand_torque_nm"),
    bus("apu_power_request_w"),
    bus("apu_power_cmd_w"),
    bus("apu_power_w"),
    field("battery_power_w", "W", "battery terminal power (positive = discharge)", "battery.power_w"),
    field("motor_power_w", "W", "motor electrical power (negative = regenerating)", "motor.electrical_power_w"),
    bus("accessory_power_w"),
    Signal("friction_brake_power_w", "W", "friction brake power", lambda s: s.vehicle.brake_force_n * s.vehicle.speed_mps),
    field("friction_brake_force_n", "N", "friction brake force at the wheels", "vehicle.brake_force_n"),
    bus("friction_brake_force_cmd_n"),
    Signal("regen_brake_force_n", "N", "regenerative brake force at the wheels",
           lambda s: -s.vehicle.wheel_force_n if s.vehicle.wheel_force_n < 0.0 else 0.0),
    bus("regen_brake_force_request_n"),
    field("motor_torque_nm", "Nm", "motor torque delivered", "motor.torque_nm"),
    bus("motor_torque_cmd_nm"),
    bus("motor_torque_max_nm"),
    bus("motor_torque_min_nm"),
    bus("motor_speed_radps"),
    bus("soc"),
    bus("battery_voltage_v"),
    field("battery_current_a", "A", "battery current (positive = discharge)", "battery.current_a"),
    field("battery_ocv_v", "V", "battery open-circuit voltage", "battery.ocv_v"),
    bus("battery_discharge_limit_w"),
    bus("battery_charge_limit_w"),
    bus("battery_temperature_c"),
    field("battery_fan", "-", "battery cooling fan: 1 running, 0 off", "battery.fan_on"),
    bus("engine_coolant_c"),
    bus("ambient_c"),
    bus("engine_state"),
    bus("engine_on"),
    bus("engine_speed_radps"),
    bus("engine_speed_cmd_radps"),
    field("engine_torque_nm", "Nm", "engine brake torque", "engine.torque_nm"),
    bus("engine_torque_cmd_nm"),
    Signal("engine_throttle", "-", "engine torque command 0..1", lambda s: s.engine.throttle),
    field("generator_torque_nm", "Nm", "generator load torque", "generator.load_torque_nm"),
    field("fuel_rate_g_per_s", "g/s", "fuel rate", "engine.fuel_rate_g_per_s"),
    field("fuel_g", "g", "fuel used", "engine.fuel_g"),
)
SHOWN_NAME = {name: bus(name).name for name in BUS_SIGNALS}  # a bus signal's name in the catalogue

UNITS = {sig.name: sig.unit for sig in SIGNALS}


LABELS = {sig.name: {int(v): v.label for v in sig.labels} for sig in SIGNALS if sig.labels is not None}  # by logged number


def signal_readers() -> tuple[Callable, ...]:
    """Each signal's reader, in the catalogue's order (modes and states as their codes)."""
    return tuple(sig.read for sig in SIGNALS)

"""Recording: every signal of the model on a raster, with units, in bounded memory.

The catalogue below is the single list of logged signals (name, unit, description, how to
read it off the simulator). A `History` samples them at the controller rate or a multiple
of it into typed arrays. When it reaches `max_samples` it halves its resolution (keeps every
other sample, doubles the raster) so memory stays bounded on runs of any length and the
start of the run is never lost.
"""

from __future__ import annotations

from array import array
from typing import Callable, NamedTuple, Sequence

from .blocks.engine import RPM_PER_RADPS

MODES = ("electric", "hybrid", "braking")
ENGINE_STATES = ("off", "cranking", "idle", "on")
MODE_CODE = {m: i for i, m in enumerate(MODES)}
ENGINE_CODE = {s: i for i, s in enumerate(ENGINE_STATES)}


class Signal(NamedTuple):
    name: str
    unit: str
    description: str
    read: Callable


def _regen_force_n(s) -> float:
    t = s.motor.torque_nm
    return -t * s.vehicle.overall_ratio / (s.vehicle.p.wheel_radius_m * s.vehicle.p.gear_efficiency) if t < 0 else 0.0


SIGNALS: tuple[Signal, ...] = (
    Signal("time_s", "s", "simulation time", lambda s: s.time_s),
    Signal("cycle_speed_kmh", "km/h", "requested (cycle) speed", lambda s: s.cycle_speed_mps * 3.6),
    Signal("vehicle_speed_kmh", "km/h", "vehicle speed", lambda s: s.vehicle.speed_mps * 3.6),
    Signal("acceleration_mps2", "m/s^2", "vehicle acceleration", lambda s: s.vehicle.accel_mps2),
    Signal("distance_km", "km", "distance driven", lambda s: s.vehicle.distance_m / 1000.0),
    Signal("grade_pct", "%", "road grade (cycle plus offset)", lambda s: s.grade_pct + s.vehicle.p.grade_offset_pct),
    Signal("accel_pedal", "-", "accelerator pedal 0..1", lambda s: s.pedals.accel_pedal),
    Signal("brake_pedal", "-", "brake pedal 0..1", lambda s: s.pedals.brake_pedal),
    Signal("driver_p_term", "-", "PI driver proportional term", lambda s: s.driver.p_term),
    Signal("driver_i_term", "-", "PI driver integral term", lambda s: s.driver.i_term),
    Signal("mode", "-", "working mode: 0 electric, 1 hybrid, 2 braking", lambda s: MODE_CODE[s.cmd.mode]),
    Signal("demand_power_w", "W", "demanded DC-bus power (traction + accessories)", lambda s: s.cmd.dem_pwr_w),
    Signal("demand_torque_nm", "Nm", "demanded wheel torque (negative = braking)", lambda s: s.cmd.dem_trq_nm),
    Signal("apu_power_cmd_w", "W", "APU electrical power command", lambda s: s.cmd.apu_pwr_cmd_w),
    Signal("apu_power_w", "W", "APU (generator) electrical power into the bus", lambda s: s.generator.electrical_power_w),
    Signal("battery_power_w", "W", "battery terminal power (positive = discharge)", lambda s: s.battery.power_w),
    Signal("motor_power_w", "W", "motor electrical power (negative = regenerating)", lambda s: s.motor.electrical_power_w),
    Signal("accessory_power_w", "W", "accessory electrical load", lambda s: s.accessory_power_w),
    Signal("friction_brake_power_w", "W", "friction brake power", lambda s: s.vehicle.brake_force_n * s.vehicle.speed_mps),
    Signal("friction_brake_force_n", "N", "friction brake force at the wheels", lambda s: s.vehicle.brake_force_n),
    Signal("regen_brake_force_n", "N", "regenerative brake force at the wheels", _regen_force_n),
    Signal("motor_torque_nm", "Nm", "motor torque delivered", lambda s: s.motor.torque_nm),
    Signal("motor_torque_cmd_nm", "Nm", "motor torque commanded", lambda s: s.cmd.mot_trq_cmd_nm),
    Signal("motor_speed_rpm", "rpm", "motor speed", lambda s: s.motor.speed_radps * RPM_PER_RADPS),
    Signal("soc", "-", "battery state of charge 0..1", lambda s: s.battery.soc),
    Signal("battery_voltage_v", "V", "battery terminal voltage", lambda s: s.battery.voltage_v),
    Signal("battery_current_a", "A", "battery current (positive = discharge)", lambda s: s.battery.current_a),
    Signal("battery_ocv_v", "V", "battery open-circuit voltage", lambda s: s.battery.ocv_v),
    Signal("battery_discharge_limit_w", "W", "battery discharge power limit", lambda s: s.battery.discharge_limit_w),
    Signal("battery_charge_limit_w", "W", "battery charge power limit", lambda s: s.battery.charge_limit_w),
    Signal("engine_state", "-", "engine: 0 off, 1 cranking, 2 idle, 3 on", lambda s: ENGINE_CODE[s.engine.state]),
    Signal("engine_speed_rpm", "rpm", "engine-generator shaft speed", lambda s: s.generator.speed_radps * RPM_PER_RADPS),
    Signal("engine_speed_cmd_rpm", "rpm", "shaft speed requested from the generator", lambda s: s.cmd.gen_spd_cmd_radps * RPM_PER_RADPS),
    Signal("engine_torque_nm", "Nm", "engine brake torque", lambda s: s.engine.torque_nm),
    Signal("engine_throttle", "-", "engine torque command 0..1", lambda s: s.engine.throttle),
    Signal("generator_torque_nm", "Nm", "generator load torque", lambda s: s.generator.load_torque_nm),
    Signal("fuel_rate_g_per_s", "g/s", "fuel rate", lambda s: s.engine.fuel_rate_g_per_s),
    Signal("fuel_g", "g", "fuel used", lambda s: s.engine.fuel_g),
)


class History:
    """`extra` signals (read off whatever their readers close over, e.g. the real-time runner)
    are recorded beside the model's own."""

    __slots__ = ("raster_s", "every", "max_samples", "signals", "columns", "_readers", "_count", "_stride", "_halvings")

    def __init__(self, control_step_s: float, raster_s: float = 0.01, max_samples: int = 720_000,
                 extra: tuple[Signal, ...] = ()):
        every = raster_s / control_step_s
        if raster_s <= 0 or abs(every - round(every)) > 1e-6 or round(every) < 1:
            from .errors import ParameterError
            raise ParameterError("raster_s", f"must be a whole multiple of the control step {control_step_s} s, got {raster_s!r}")
        self.raster_s = raster_s
        self.every = int(round(every))
        self.max_samples = max_samples
        self.signals = SIGNALS + tuple(extra)
        self.columns = {sig.name: array("d") for sig in self.signals}
        self._readers = [(self.columns[sig.name].append, sig.read) for sig in self.signals]
        self._count = 0
        self._stride = self.every
        self._halvings = 0  # odd while halving: a sequence count for readers in other threads

    def __len__(self) -> int:
        return len(self.columns["time_s"])

    def sample(self, sim) -> None:
        """Called at every control update; records every `every`-th one."""
        self._count += 1
        if (self._count - 1) % self._stride:
            return
        for append, read in self._readers:
            append(read(sim))
        if len(self.columns["time_s"]) >= self.max_samples:
            self._halvings += 1
            self.columns = {name: col[::2] for name, col in self.columns.items()}
            self._readers = [(self.columns[sig.name].append, sig.read) for sig in self.signals]
            self._stride *= 2
            self.raster_s *= 2
            self._halvings += 1

    def frozen(self) -> "FrozenHistory":
        """A consistent copy of everything recorded so far, safe to take from another thread
        while this one records (e.g. to write a checkpoint away from the simulation thread):
        the copy is retried if a halving ran meanwhile."""
        while True:
            before = self._halvings
            columns, raster_s = self.columns, self.raster_s
            n = min(len(col) for col in columns.values())
            copied = {name: col[:n] for name, col in columns.items()}
            if before % 2 == 0 and self._halvings == before:
                return FrozenHistory(self.signals, copied, raster_s)

    def tail_array(self, name: str, count: int):
        """The last `count` samples of one signal as a numpy array. The slice is a copy taken in
        one step under the interpreter lock, so it is safe while another thread records and the
        recording array stays free to grow."""
        import numpy as np
        return np.frombuffer(self.columns[name][-count:], dtype=float)


class FrozenHistory(NamedTuple):
    """A finished copy of a History's records (or a log read back), shaped like one for the
    exporters."""
    signals: tuple[Signal, ...]
    columns: dict[str, Sequence[float]]
    raster_s: float

    def __len__(self) -> int:
        return len(self.columns["time_s"])

"""Recording: every signal of the model on a raster, with units, in bounded memory.

The catalogue below is the single list of logged signals (name, unit, description, how to
read it off the simulator). A `History` samples them at the controller rate or a multiple
of it, in blocks of rows that a sink streams away (the run log on disk), keeping only a
bounded window in memory.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np

from .errors import ParameterError
from .units import KMH_PER_MPS, RPM_PER_RADPS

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
    Signal("cycle_speed_kmh", "km/h", "requested (cycle) speed", lambda s: s.cycle_speed_mps * KMH_PER_MPS),
    Signal("vehicle_speed_kmh", "km/h", "vehicle speed", lambda s: s.vehicle.speed_mps * KMH_PER_MPS),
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
    """Records every signal (plus `extra` ones, read off whatever their readers close over,
    e.g. the real-time runner) once every `raster_s`, at full resolution for as long as the
    run lasts, in bounded memory.

    Rows are collected in blocks of `block_rows`. A full block goes to `sink` (the log
    writer: it streams blocks to disk), or, without a sink, stays in memory (a short batch
    run). The last `window_rows` rows are also kept in a ring for live plots. Nothing is ever
    thinned: the log of a long run has every sample from its start.
    """

    __slots__ = ("raster_s", "every", "signals", "index", "block_rows", "window_rows", "sink", "blocks",
                 "rows", "_block", "_fill", "_ring", "_readers", "_count")

    def __init__(self, control_step_s: float, raster_s: float = 0.01, extra: tuple[Signal, ...] = (),
                 block_rows: int = 100, window_rows: int = 15_000, sink: Callable | None = None):
        every = raster_s / control_step_s
        if raster_s <= 0 or abs(every - round(every)) > 1e-6 or round(every) < 1:
            raise ParameterError("raster_s", f"must be a whole multiple of the control step {control_step_s} s, got {raster_s!r}")
        self.raster_s = raster_s
        self.every = int(round(every))
        self.signals = SIGNALS + tuple(extra)
        self.index = {sig.name: k for k, sig in enumerate(self.signals)}
        self.block_rows = block_rows
        self.window_rows = window_rows
        self.sink = sink
        self.blocks: list[np.ndarray] = []  # full blocks, kept only without a sink
        self.rows = 0  # rows recorded so far
        self._block = np.empty((block_rows, len(self.signals)))
        self._fill = 0
        self._ring = np.full((window_rows, len(self.signals)), np.nan)
        self._readers = tuple(sig.read for sig in self.signals)
        self._count = 0

    def __len__(self) -> int:
        return self.rows

    def sample(self, sim) -> None:
        """Called at every control update; records every `every`-th one."""
        self._count += 1
        if (self._count - 1) % self.every:
            return
        row = [read(sim) for read in self._readers]
        self._block[self._fill] = row
        self._ring[self.rows % self.window_rows] = row  # one assignment: a reader never sees half a row
        self._fill += 1
        self.rows += 1
        if self._fill == self.block_rows:
            self._hand_over(self._block)
            self._block = np.empty_like(self._block)
            self._fill = 0

    def flush(self) -> None:
        """Hand over the partly filled block (at the end of a run, or before a checkpoint)."""
        if self._fill:
            self._hand_over(self._block[:self._fill].copy())
            self._fill = 0

    def _hand_over(self, block: np.ndarray) -> None:
        if self.sink is None:
            self.blocks.append(block)
        else:
            self.sink(block)

    def columns(self) -> dict[str, np.ndarray]:
        """Every kept row by signal (a sinkless history: its whole run; with a sink: only the
        rows not yet handed over)."""
        parts = self.blocks + ([self._block[:self._fill]] if self._fill else [])
        table = np.concatenate(parts) if parts else np.empty((0, len(self.signals)))
        return {sig.name: table[:, k] for k, sig in enumerate(self.signals)}

    def tail_array(self, name: str, count: int) -> np.ndarray:
        """The last `count` (at most `window_rows`) samples of one signal, oldest first. One
        `take` copies them in a single step, safe while the simulation thread records."""
        rows = self.rows
        count = min(count, rows, self.window_rows)
        picks = np.arange(rows - count, rows) % self.window_rows
        return np.take(self._ring[:, self.index[name]], picks)

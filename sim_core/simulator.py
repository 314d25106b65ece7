"""The one place where the blocks are wired together: a fixed-step forward-facing SHEV.

Signal flow of one plant step (dt, default 1 ms), the block diagram read left to right:

    cycle speed -> driver -> pedals -> controller (every controller.step_s) -> command
    command -> motor torque (limited by envelope, current and bus power) -> vehicle body
            -> motor electrical power -> APU (engine + generator shaft, derated to what the
               bus can take) -> DC bus balance -> battery -> measurement
    measurement -> driver and controller at their next update (a sampled sensor: no
                   algebraic loop between controller and plant)

The simulator never sleeps or reads a clock; the real-time runner decides when to call
`step()`. Every power is integrated to an energy in the block that produces it, and
`energy_ledger()` closes the balance fuel + battery = road work + losses + stored change.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from .blocks.battery import Battery, battery_step, infeasible_power_text
from .blocks.controller import VehicleController
from .blocks.driver import PIDriver
from .blocks.engine import _CRANKING, _IDLE, _OFF, _ON, Engine, engine_book, engine_update
from .blocks.generator import GeneratorShaft, generator_load_torque, shaft_step
from .blocks.motor import Motor, motor_deliver, motor_limit_torque
from .blocks.vehicle import VehicleBody, vehicle_step
from .cycles import Cycle
from .errors import ModelError, ParameterError
from .history import History
from .kernel import RecordSpec, TableBank, as_array, kernel_function
from .params import Params, field_of
from .signals import COMMAND, ControlCommand, Controller, DriverOutput, PlantMeasurement
from .units import KMH_PER_MPS

DRIVER_MODES = ("pi", "manual", "assist")
KERNELS = ("compiled", "python")
DEFAULT_KERNEL = "compiled"
PLANT_SECTIONS = {"vehicle", "driver", "battery"}
PLANT_STEP_MIN_S, PLANT_STEP_MAX_S = 1e-5, 0.1
# where the energy from fuel and battery goes (`energy_ledger`): road loads, losses, stored change
LEDGER_SINKS = ("aero", "rolling", "grade", "friction_brake", "accessories", "engine_loss", "generator_loss",
                "shaft_damping", "motor_loss", "gear_loss", "battery_loss", "vehicle_kinetic_delta",
                "shaft_kinetic_delta")  # parameter sections the plant and driver read


def check_plant_step(dt_s, name: str = "dt_s") -> float:
    """The one rule for a plant step: a finite number of seconds in [PLANT_STEP_MIN_S, PLANT_STEP_MAX_S]."""
    if isinstance(dt_s, bool) or not isinstance(dt_s, (int, float)) or not (math.isfinite(dt_s)
                                                                           and PLANT_STEP_MIN_S <= dt_s <= PLANT_STEP_MAX_S):
        raise ParameterError(name, f"plant step must be between {PLANT_STEP_MIN_S} and {PLANT_STEP_MAX_S} s, got {dt_s!r}")
    return float(dt_s)


BUS = RecordSpec("BusRecord", ("accessory_power_w", "motor_per_wheel_speed", "accessory_j", "battery_power_w"))


@kernel_function
def plant_step(veh, kv, mot, km, bat, kb, gen, kg, eng, ke, tables, bus, cmd, grade_pct, dt_s):
    """One plant step of the block diagram (module docstring) at a fixed command; False when
    the battery cannot deliver what the bus needs (nothing of the battery changed then)."""
    acc_w = bus.accessory_power_w

    # Motor torque within the envelope and what the bus can supply or absorb now.
    v0 = veh.speed_mps
    w0 = v0 * bus.motor_per_wheel_speed
    gen_w = gen.electrical_power_w
    torque, motor_loss_w = motor_limit_torque(km, tables, cmd.mot_trq_cmd_nm, w0, bat.voltage_v,
                                              bat.discharge_limit_w + gen_w - acc_w,
                                              bat.charge_limit_w - gen_w + acc_w)

    # Vehicle body, then the motor's electrical power over the same step.
    vehicle_step(veh, kv, torque, cmd.brk_frc_cmd_n, grade_pct, dt_s)
    w_mean = veh.distance_step_m / dt_s * bus.motor_per_wheel_speed
    motor_w = motor_deliver(mot, torque, motor_loss_w, w0, w_mean, dt_s)

    # APU: engine state and torque, generator load from its speed loop, shaft dynamics.
    # Off and at rest it does nothing at all (every torque, power and energy is zero).
    w_shaft = gen.speed_radps
    if cmd.eng_on or w_shaft > 0.0 or eng.state != _OFF:
        engine_torque = engine_update(eng, ke, tables, cmd.eng_on, cmd.eng_trq_cmd_nm, w_shaft)
        state = int(eng.state)
        gen_room_w = bat.charge_limit_w + motor_w + acc_w
        load, gen_eff = generator_load_torque(gen, kg, tables, engine_torque, state == _ON or state == _IDLE,
                                              state == _CRANKING, cmd.gen_spd_cmd_radps, gen_room_w)
        engine_torque = shaft_step(gen, kg, engine_torque, load, gen_eff, dt_s)
        engine_book(eng, ke, engine_torque, 0.5 * (w_shaft + gen.speed_radps), dt_s)

    # DC bus: the battery supplies whatever the motor and accessories need beyond the APU.
    battery_w = motor_w + acc_w - gen.electrical_power_w
    bus.battery_power_w = battery_w
    if not battery_step(bat, kb, tables, battery_w, dt_s):
        return False
    bus.accessory_j += acc_w * dt_s
    return True


@dataclass
class RunStats:
    """Running statistics sampled at every controller update."""

    samples: int = 0
    speed_error_sq_sum: float = 0.0
    speed_error_max_kmh: float = 0.0
    soc_min: float = 1.0
    soc_max: float = 0.0


class Simulator:
    def __init__(self, params: Params, cycle: Cycle | None = None, soc0: float = 0.7, dt_s: float = 0.001,
                 driver_mode: str = "pi", history: "History | None" = None, controller: Controller | None = None,
                 kernel: str = DEFAULT_KERNEL):
        """`controller`: any `signals.Controller` (default: the built-in `VehicleController`
        built from `params`); it is called every `controller.step_s`. `kernel`: "compiled"
        (numba) or "python" (the same functions interpreted, for debugging)."""
        check_plant_step(dt_s)
        if kernel not in KERNELS:
            raise ParameterError("kernel", f"must be one of {', '.join(KERNELS)}, got {kernel!r}")
        self.kernel = kernel
        if driver_mode not in DRIVER_MODES:
            raise ParameterError("driver", f"must be one of {', '.join(DRIVER_MODES)}, got {driver_mode!r}")
        if cycle is None and driver_mode != "manual":
            raise ParameterError("cycle", f"driver mode {driver_mode!r} needs a cycle")
        self.controller = controller if controller is not None else VehicleController(params)
        ratio = self.controller.step_s / dt_s
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise ParameterError("controller.step_s", f"must be a whole multiple of the plant step {dt_s} s")
        self.params = params
        self.cycle = cycle
        self.dt_s = float(dt_s)
        self.driver_mode = driver_mode
        self.steps_per_control = int(round(ratio))
        self.soc0 = soc0
        self.history = history
        self._build(soc0)

    def _build(self, soc0: float) -> None:
        p = self.params
        compiled = self.kernel == "compiled"
        bank = TableBank()  # every table of the plant, in one bank
        self.engine = Engine(p.engine, p.map_data("engine"), compiled, bank)
        self.generator = GeneratorShaft(p.generator, p.engine.inertia_kg_m2, p.map_data("generator"), compiled, bank)
        self.motor = Motor(p.motor, p.map_data("motor"), compiled, bank)
        self.battery = Battery(p.battery, soc0, p.map_data("battery"), compiled, bank)
        self.vehicle = VehicleBody(p.vehicle, p.motor.inertia_kg_m2, compiled, bank)
        self.bank = bank
        self.bus = BUS.new(compiled, accessory_power_w=p.vehicle.accessory_power_w,
                           motor_per_wheel_speed=self.vehicle.overall_ratio / p.vehicle.wheel_radius_m)
        blocks = (self.vehicle, self.motor, self.battery, self.generator, self.engine)
        if compiled:
            from . import compiled as compiled_kernel  # numba and its compilation only when asked for
            self._compiled = compiled_kernel
            self._cmd_record = COMMAND.new(True)
            self._tables = bank.array()
            records = [as_array(r) for b in blocks for r in (b.s, b.k)]
            self._plant_arrays = (*records, self._tables, as_array(self.bus), as_array(self._cmd_record))
            self._plant = self._plant_compiled
        else:
            self._plant_args = (*[r for b in blocks for r in (b.s, b.k)], bank.values, self.bus)
            self._plant = self._plant_python
        self.diagnostics = self.controller.diagnostics
        self.driver = PIDriver(p.driver)
        self.pedals = DriverOutput()
        self.manual_pedals = DriverOutput()
        self.meas = PlantMeasurement()
        self.cmd = ControlCommand()  # all actuators idle until the first control step
        self.speed_ref = self.cycle.speed_table_mps() if self.cycle else None
        self.grade_ref = self.cycle.grade_table_pct() if self.cycle else None
        self.step_count = 0
        self.time_s = 0.0
        self.cycle_speed_mps = 0.0
        self.grade_pct = 0.0
        self.stats = RunStats()
        self.kinetic0_j = 0.0
        self.stored0_j = self.battery.stored_energy_j(soc0)
        self._measure()

    @property
    def accessory_power_w(self) -> float:
        return float(self.bus.accessory_power_w)

    @property
    def finished(self) -> bool:
        return self.cycle is not None and self.time_s >= self.cycle.duration_s - 1e-9

    def set_pedals(self, accel: float, brake: float) -> None:
        """Pedals for manual and assist driving (validated by the caller's edge, clamped here)."""
        self.manual_pedals.accel_pedal = min(max(float(accel), 0.0), 1.0)
        self.manual_pedals.brake_pedal = min(max(float(brake), 0.0), 1.0)

    def _measure(self) -> None:
        m, v, mot, bat, gen = self.meas, self.vehicle, self.motor, self.battery, self.generator
        bat.refresh_limits()
        m.veh_spd_mps = v.speed_mps
        w = v.motor_speed_radps(v.speed_mps)
        m.mot_spd_radps = w
        m.mot_trq_min_nm, m.mot_trq_max_nm = mot.torque_limits_nm(w)
        m.batt_soc = bat.soc
        m.batt_volt_v = bat.voltage_v
        m.batt_pwr_dis_max_w = bat.discharge_limit_w
        m.batt_pwr_chg_max_w = bat.charge_limit_w
        m.eng_state = self.engine.state
        m.eng_spd_radps = gen.speed_radps
        m.gen_pwr_w = gen.electrical_power_w
        m.acc_pwr_w = self.params.vehicle.accessory_power_w

    def _control(self) -> None:
        self._measure()
        t = self.time_s
        v = self.vehicle.speed_mps
        if self.cycle is not None:
            self.cycle_speed_mps = self.speed_ref(t)
            self.grade_pct = self.grade_ref(t)
        if self.driver_mode == "pi":
            accel, brake = self.driver.update(self.cycle_speed_mps, v, self.params.controller.step_s)
            self.pedals.accel_pedal, self.pedals.brake_pedal = accel, brake
        else:
            self.pedals.accel_pedal = self.manual_pedals.accel_pedal
            self.pedals.brake_pedal = self.manual_pedals.brake_pedal
        self.cmd = self.controller.update(t, self.pedals, self.meas)
        st = self.stats
        soc = self.battery.soc
        st.soc_min = min(st.soc_min, soc)
        st.soc_max = max(st.soc_max, soc)
        if self.cycle is not None:
            err_kmh = (self.cycle_speed_mps - v) * KMH_PER_MPS
            st.samples += 1
            st.speed_error_sq_sum += err_kmh * err_kmh
            if abs(err_kmh) > st.speed_error_max_kmh:
                st.speed_error_max_kmh = abs(err_kmh)

    def step(self) -> None:
        """Advance the whole vehicle by one plant step."""
        self.advance(1)

    def advance(self, steps: int) -> int:
        """Advance by `steps` plant steps (fewer at the end of the cycle); returns the steps
        done. The controller runs at every control-period boundary; the plant steps between
        are the kernel's, interpreted or compiled."""
        done = 0
        dt, per = self.dt_s, self.steps_per_control
        end_step = int(round(self.cycle.duration_s / dt)) if self.cycle is not None else None
        while done < steps:
            if end_step is not None and self.step_count >= end_step:
                break
            phase = self.step_count % per
            if phase == 0:
                self._control()
                # recorded after the first plant step of a control period: the command and
                # the plant's answer to it stand in the same row
                chunk = 1 if self.history is not None else min(per, steps - done)
            else:
                chunk = min(per - phase, steps - done)
            if end_step is not None:
                chunk = min(chunk, end_step - self.step_count)
            ran = self._plant(chunk)
            self.step_count += ran
            self.time_s = self.step_count * dt
            done += ran
            if ran < chunk:
                raise ModelError(f"t={self.time_s:.3f} s: {infeasible_power_text(self.battery.s, self.bus.battery_power_w)}")
            if phase == 0 and self.history is not None:
                self.history.sample(self)
        return done

    def _plant_python(self, steps: int) -> int:
        args = self._plant_args
        cmd, grade, dt = self.cmd, self.grade_pct, self.dt_s
        for n in range(steps):
            if not plant_step(*args, cmd, grade, dt):
                return n
        return steps

    def _plant_compiled(self, steps: int) -> int:
        COMMAND.copy_into(self.cmd, self._cmd_record)
        return self._compiled.run_plant(*self._plant_arrays, self.grade_pct, self.dt_s, steps)

    def run(self, until_s: float | None = None) -> None:
        """Step until `until_s` (default: the end of the cycle)."""
        end = until_s if until_s is not None else (self.cycle.duration_s if self.cycle else 0.0)
        self.advance(max(0, int(round((end - self.time_s) / self.dt_s))))

    def prepare_params(self, new: Params) -> Callable[[], list[str]]:
        """Check a changed parameter set for a running simulation and do the slow part of
        applying it now (a new fuzzy surface takes seconds); returns the quick part, to call
        between two steps, which applies it and returns the `section.key` names it changed.
        Only parameters marked live may change (ParameterError names any other)."""
        old_d, new_d = self.params.to_dict(), new.to_dict()
        changed = [(sec, key) for sec in new_d for key in new_d[sec] if new_d[sec][key] != old_d[sec][key]]
        for sec, key in changed:
            if not field_of(f"{sec}.{key}").metadata.get("live"):
                raise ParameterError(f"{sec}.{key}", "cannot change during a run (not a live parameter); reset the run to change it")
        sections = {sec for sec, _ in changed}
        retune_controller = getattr(self.controller, "prepare_params", None)
        controller_keys = [f"{sec}.{key}" for sec, key in changed if sec not in PLANT_SECTIONS]
        if retune_controller is None and controller_keys:
            raise ParameterError(controller_keys[0], "the controller in use takes no live parameter changes")
        apply_controller = retune_controller(new, sections) if retune_controller and sections - {"driver"} else None

        def apply() -> list[str]:
            self.params = new
            if "vehicle" in sections:
                self.vehicle.configure(new.vehicle)
                self.bus.accessory_power_w = new.vehicle.accessory_power_w
            if "driver" in sections:
                self.driver.p = new.driver
            if "battery" in sections:
                self.battery.configure(new.battery)
                if self.kernel == "compiled":
                    self._tables[:] = self.bank.values
            if apply_controller is not None:
                apply_controller()
            return [f"{sec}.{key}" for sec, key in changed]

        return apply

    def energy_ledger(self) -> dict[str, float]:
        """Energies in J since the start. Sources on the left of the balance, sinks on the
        right; `residual` is what the books fail to explain."""
        v, mot, gen, eng, bat = self.vehicle, self.motor, self.generator, self.engine, self.battery
        e = {
            "fuel": eng.fuel_j,
            "battery_out": bat.chemical_j,
            "aero": v.aero_j,
            "rolling": v.rolling_j,
            "grade": v.grade_j,
            "friction_brake": v.friction_brake_j,
            "accessories": self.bus.accessory_j,
            "engine_loss": eng.fuel_j - eng.brake_work_j,
            "generator_loss": gen.loss_j,
            "shaft_damping": gen.damping_j,
            "motor_loss": mot.loss_j,
            "gear_loss": v.gear_loss_j,
            "battery_loss": bat.ohmic_loss_j + bat.coulombic_loss_j,
            "vehicle_kinetic_delta": v.kinetic_energy_j() - self.kinetic0_j,
            "shaft_kinetic_delta": gen.kinetic_energy_j(),
            "regen": mot.regen_j,
            "apu_electrical": gen.electrical_j,
            "traction_wheel_work": v.wheel_work_j,
        }
        e["battery_delta"] = -bat.chemical_j
        e["residual"] = e["fuel"] + e["battery_out"] - sum(e[k] for k in LEDGER_SINKS)
        return e

"""The one place where the blocks are wired together: a fixed-step forward-facing SHEV.

Signal flow of one plant step (dt, default 1 ms), the block diagram read left to right:

    cycle speed -> driver -> pedals -> controller (every controller.step_s) -> command
    command -> motor torque (limited by envelope, current and bus power) -> vehicle body
            -> motor electrical power -> APU (engine + generator shaft, derated to what the
               bus can take) -> DC bus balance -> battery -> measurement
    measurement -> driver and controller at their next update (a sampled sensor: no
                   algebraic loop between controller and plant)

The simulator never sleeps or reads a clock; the real-time runner decides when to call
`advance(steps)`. Every power is integrated to an energy in the block that produces it, and
`energy_ledger()` closes the balance fuel + battery (+ what a live change of the mass added,
`retuned`) = road work + losses + stored change.

The wiring is written once, as kernel functions (`sim_core.kernel`): `plant_step` (one plant
step at a fixed command) and `drive`, the one control sequence: at each control period the
sensors, cycle and driver (`open_control_period`), the statistics and the controller, then
the plant steps and the clock (`advance_clock`). The controller is the built-in one,
compiled in, or any other (`signals.Controller`, a Python strategy, an ECU behind CAN), which
`drive` hands back to at each control period (`CONTROLLER_DUE`) and resumes after. They take
the model's records in two groups declared once below: `PLANT` (the blocks, the DC bus, the
command) and `CONTROL` (clock, statistics, driver, measurement, the controller's records).
The interpreted kernel calls these functions as they are; `sim_core.compiled` runs them
compiled by numba.
"""

from __future__ import annotations

import math
from typing import Callable

from .blocks.battery import (BATTERY_CONSTANTS, BATTERY_STATE, Battery, battery_fan_power_w, battery_refresh_limits,
                             battery_step, infeasible_power_text)
from .blocks.controller import CONTROLLER_RECORDS, VehicleController, controller_update
from .blocks.driver import DRIVER_CONSTANTS, DRIVER_STATE, PIDriver, pi_driver_update
from .blocks.engine import (ENGINE_CONSTANTS, ENGINE_CRANKING, ENGINE_OFF, ENGINE_STATE, Engine, engine_book,
                            engine_heat_step, engine_update, is_firing)
from .blocks.generator import SHAFT_CONSTANTS, SHAFT_STATE, GeneratorShaft, generator_load_torque, shaft_step
from .blocks.motor import MOTOR_CONSTANTS, MOTOR_STATE, Motor, max_torque_nm, motor_deliver, motor_limit_torque
from .blocks.thermal import start_temperatures_c
from .blocks.vehicle import VEHICLE_CONSTANTS, VEHICLE_STATE, VehicleBody, vehicle_step
from .cycles import Cycle
from .errors import ModelError, ParameterError
from .history import History
from .kernel import RecordGroup, RecordSpec, TableBank, field_property, kernel_function, lookup1
from .params import SECTIONS, Params, field_of
from .paramspec import record_to_dict
from .signals import COMMAND, DRIVER_OUTPUT, MEASUREMENT, Controller
from .units import KMH_PER_MPS

DRIVER_MODES = ("pi", "manual", "assist")
KERNELS = ("compiled", "python")
DEFAULT_KERNEL = "compiled"
PLANT_SECTIONS = {"vehicle", "driver", "battery", "environment"}
PLANT_STEP_MIN_S, PLANT_STEP_MAX_S = 1e-5, 0.1
# where the energy from fuel and battery goes (`energy_ledger`): road loads, losses, stored
# change; the engine's and the pack's losses by where their heat went (to the air, out of the
# exhaust, still held), each booked where it happened
LEDGER_SINKS = ("aero", "rolling", "grade", "friction_brake", "accessories", "engine_exhaust_heat",
                "engine_heat_to_air", "engine_heat_stored_delta", "generator_loss", "shaft_damping", "motor_loss",
                "gear_loss", "battery_heat_to_air", "battery_heat_stored_delta", "vehicle_kinetic_delta",
                "shaft_kinetic_delta")
LEDGER_SOURCES = ("fuel", "battery_out", "retuned")
# every item of `energy_ledger` but the residual: sources, sinks, and totals and flows for display
LEDGER_ITEMS = LEDGER_SOURCES + LEDGER_SINKS + ("engine_loss", "battery_loss", "regen", "apu_electrical",
                                                "traction_wheel_work", "battery_delta")


def check_plant_step(dt_s, name: str = "dt_s") -> float:
    """The one rule for a plant step: a finite number of seconds in [PLANT_STEP_MIN_S, PLANT_STEP_MAX_S]."""
    if isinstance(dt_s, bool) or not isinstance(dt_s, (int, float)) or not (math.isfinite(dt_s)
                                                                           and PLANT_STEP_MIN_S <= dt_s <= PLANT_STEP_MAX_S):
        raise ParameterError(name, f"plant step must be between {PLANT_STEP_MIN_S} and {PLANT_STEP_MAX_S} s, got {dt_s!r}")
    return float(dt_s)


BUS = RecordSpec("BusRecord", ("accessory_power_w", "motor_per_wheel_speed", "accessory_j", "battery_power_w"))
# the plant's records: each block's state and constants, the DC bus, and the command it is given
PLANT = RecordGroup("Plant", {"vehicle": VEHICLE_STATE, "vehicle_constants": VEHICLE_CONSTANTS, "motor": MOTOR_STATE,
                              "motor_constants": MOTOR_CONSTANTS, "battery": BATTERY_STATE,
                              "battery_constants": BATTERY_CONSTANTS, "generator": SHAFT_STATE,
                              "generator_constants": SHAFT_CONSTANTS, "engine": ENGINE_STATE,
                              "engine_constants": ENGINE_CONSTANTS, "bus": BUS, "command": COMMAND})


@kernel_function
def plant_step(plant, tables, grade_pct, dt_s):
    """One plant step of the block diagram (module docstring) at the plant's command; False
    when the battery cannot deliver what the bus needs (nothing of the battery changed then)."""
    veh, kv, mot, km = plant.vehicle, plant.vehicle_constants, plant.motor, plant.motor_constants
    bat, kb, gen, kg = plant.battery, plant.battery_constants, plant.generator, plant.generator_constants
    eng, ke, bus, cmd = plant.engine, plant.engine_constants, plant.bus, plant.command
    acc_w = bus.accessory_power_w + battery_fan_power_w(bat, kb)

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
    # Off and at rest it does nothing at all (every torque, power and energy is zero) but cool.
    w_shaft = gen.speed_radps
    coolant_heat_w = 0.0
    if cmd.eng_on or w_shaft > 0.0 or eng.state != ENGINE_OFF:
        engine_torque = engine_update(eng, ke, tables, cmd.eng_on, cmd.eng_trq_cmd_nm, w_shaft)
        state = int(eng.state)
        gen_room_w = bat.charge_limit_w + motor_w + acc_w
        load, gen_eff = generator_load_torque(gen, kg, tables, engine_torque, is_firing(state),
                                              state == ENGINE_CRANKING, cmd.gen_spd_cmd_radps, gen_room_w)
        engine_torque = shaft_step(gen, kg, engine_torque, load, gen_eff, dt_s)
        coolant_heat_w = engine_book(eng, ke, engine_torque, 0.5 * (w_shaft + gen.speed_radps), dt_s)
    engine_heat_step(eng, ke, coolant_heat_w, dt_s)

    # DC bus: the battery supplies whatever the motor and accessories need beyond the APU.
    battery_w = motor_w + acc_w - gen.electrical_power_w
    bus.battery_power_w = battery_w
    if not battery_step(bat, kb, tables, battery_w, dt_s):
        return False
    bus.accessory_j += acc_w * dt_s
    return True


# The simulation's own records: where it is in time (and the step whose control period was
# opened last), the cycle's tables, what it counts.
CLOCK = RecordSpec("Clock", ("step_count", "time_s", "cycle_speed_mps", "grade_pct", "opened_step"))
CLOCK_CONSTANTS = RecordSpec("ClockConstants", ("dt_s", "control_step_s", "steps_per_control", "end_step",
                                                "speed_table", "grade_table", "pi_driver"))  # end_step < 0: no cycle
RUN_STATS = RecordSpec("RunStats", ("samples", "speed_error_sq_sum", "speed_error_max_kmh", "soc_min", "soc_max",
                                    "control_steps", "pack_temperature_sum_c"))
# the control side's records: the simulation's own, the driver's, the signals the plant and
# the driver send, and the built-in controller's (blank while another controller drives)
CONTROL = RecordGroup("Control", {"clock": CLOCK, "clock_constants": CLOCK_CONSTANTS, "run_stats": RUN_STATS,
                                  "measurement": MEASUREMENT, "pedals": DRIVER_OUTPUT, "manual_pedals": DRIVER_OUTPUT,
                                  "driver": DRIVER_STATE, "driver_constants": DRIVER_CONSTANTS, **CONTROLLER_RECORDS})
# why `drive` returned
DONE, SAMPLE, END_OF_CYCLE, BATTERY_FAILED, CONTROLLER_DUE = 0, 1, 2, 3, 4


@kernel_function
def measure(m, plant):
    """The plant's sensors at the end of the last plant step (the BMS refreshes its limits)."""
    veh, mot_k, bat, bat_k = plant.vehicle, plant.motor_constants, plant.battery, plant.battery_constants
    eng, gen, bus = plant.engine, plant.generator, plant.bus
    battery_refresh_limits(bat, bat_k)
    m.veh_spd_mps = veh.speed_mps
    w = veh.speed_mps * bus.motor_per_wheel_speed
    m.mot_spd_radps = w
    t_max = max_torque_nm(mot_k, w)
    m.mot_trq_min_nm, m.mot_trq_max_nm = -t_max, t_max
    m.batt_soc = bat.soc
    m.batt_volt_v = bat.voltage_v
    m.batt_pwr_dis_max_w = bat.discharge_limit_w
    m.batt_pwr_chg_max_w = bat.charge_limit_w
    m.eng_state = eng.state
    m.eng_spd_radps = gen.speed_radps
    m.gen_pwr_w = gen.electrical_power_w
    m.acc_pwr_w = bus.accessory_power_w
    m.batt_temp_c = bat.temperature_c
    m.eng_clnt_temp_c = eng.coolant_c
    m.amb_temp_c = bat_k.ambient_c


@kernel_function
def cycle_ended(clock, clock_k):
    """Whether the cycle (if there is one) has been driven to its end."""
    return clock_k.end_step >= 0.0 and clock.step_count >= clock_k.end_step


@kernel_function
def open_control_period(control, plant, tables):
    """What a control period starts with, before the controller: the plant's sensors, the
    cycle's speed and grade now, and the pedals (the PI driver's, or the manual ones)."""
    clock, clock_k, pedals = control.clock, control.clock_constants, control.pedals
    measure(control.measurement, plant)
    if clock_k.end_step >= 0.0:
        clock.cycle_speed_mps = lookup1(tables, int(clock_k.speed_table), clock.time_s)
        clock.grade_pct = lookup1(tables, int(clock_k.grade_table), clock.time_s)
    if clock_k.pi_driver:
        pedals.accel_pedal, pedals.brake_pedal = pi_driver_update(control.driver, control.driver_constants,
                                                                  clock.cycle_speed_mps, plant.vehicle.speed_mps,
                                                                  clock_k.control_step_s)
    else:
        pedals.accel_pedal, pedals.brake_pedal = control.manual_pedals.accel_pedal, control.manual_pedals.brake_pedal


@kernel_function
def advance_clock(clock, clock_k, steps):
    """The clock after `steps` plant steps (time counted in whole steps: no drift of sums)."""
    clock.step_count += steps
    clock.time_s = clock.step_count * clock_k.dt_s


@kernel_function
def count_stats(stats, clock, clock_k, soc, speed_mps, pack_c):
    """SOC extremes, the pack's mean temperature, and the speed error against the cycle (RMS
    and maximum, in km/h)."""
    stats.soc_min = min(stats.soc_min, soc)
    stats.soc_max = max(stats.soc_max, soc)
    stats.control_steps += 1.0
    stats.pack_temperature_sum_c += pack_c
    if clock_k.end_step >= 0.0:
        err_kmh = (clock.cycle_speed_mps - speed_mps) * KMH_PER_MPS
        stats.samples += 1.0
        stats.speed_error_sq_sum += err_kmh * err_kmh
        if abs(err_kmh) > stats.speed_error_max_kmh:
            stats.speed_error_max_kmh = abs(err_kmh)


@kernel_function
def drive(plant, control, tables, controller_tables, steps, stop_to_sample, controller_outside):
    """The whole vehicle for up to `steps` plant steps: at each control period the sensors,
    the driver, the statistics and the controller, then the plant. The built-in controller
    runs here; with `controller_outside`, `drive` returns CONTROLLER_DUE once the period is
    open (pedals and measurement ready), and the next call, with the command answered,
    carries on from there. Returns (steps done, why it returned: DONE, SAMPLE after the first
    plant step of a control period when `stop_to_sample`, END_OF_CYCLE, BATTERY_FAILED or
    CONTROLLER_DUE)."""
    clock, clock_k = control.clock, control.clock_constants
    per = int(clock_k.steps_per_control)
    for n in range(steps):
        if cycle_ended(clock, clock_k):
            return n, END_OF_CYCLE
        first_of_period = int(clock.step_count) % per == 0
        if first_of_period and clock.opened_step != clock.step_count:
            clock.opened_step = clock.step_count
            open_control_period(control, plant, tables)
            count_stats(control.run_stats, clock, clock_k, plant.battery.soc, plant.vehicle.speed_mps,
                        plant.battery.temperature_c)
            if controller_outside:
                return n, CONTROLLER_DUE
            controller_update(control, plant.command, controller_tables, clock.time_s)
        if not plant_step(plant, tables, clock.grade_pct, clock_k.dt_s):
            return n, BATTERY_FAILED
        advance_clock(clock, clock_k, 1.0)
        if first_of_period and stop_to_sample:
            return n + 1, SAMPLE
    return steps, DONE


class Simulator:
    def __init__(self, params: Params, cycle: Cycle | None = None, soc0: float = 0.7, dt_s: float = 0.001,
                 driver_mode: str = "pi", history: "History | None" = None, controller: Controller | None = None,
                 kernel: str = DEFAULT_KERNEL):
        """`controller`: any `signals.Controller` (default: the built-in `VehicleController`
        built from `params`); it is called every `controller.step_s`. `kernel`: "compiled"
        (numba) or "python" (the same functions interpreted, for debugging). The built-in
        controller with a built-in strategy runs inside the kernel; any other controller is
        called from Python between the kernel's plant steps."""
        check_plant_step(dt_s)
        if kernel not in KERNELS:
            raise ParameterError("kernel", f"must be one of {', '.join(KERNELS)}, got {kernel!r}")
        if driver_mode not in DRIVER_MODES:
            raise ParameterError("driver", f"must be one of {', '.join(DRIVER_MODES)}, got {driver_mode!r}")
        if cycle is None and driver_mode != "manual":
            raise ParameterError("cycle", f"driver mode {driver_mode!r} needs a cycle")
        self.kernel = kernel
        self.controller = controller if controller is not None else VehicleController(params, kernel == "compiled")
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
        bank = TableBank()  # every table of the plant and the cycle, in one bank
        ambient_c = p.environment.ambient_c
        self.engine = Engine(p.engine, p.map_data("engine"), compiled, bank, ambient_c)
        self.generator = GeneratorShaft(p.generator, p.engine.inertia_kg_m2, p.map_data("generator"), compiled, bank)
        self.motor = Motor(p.motor, p.map_data("motor"), compiled, bank)
        self.battery = Battery(p.battery, soc0, p.map_data("battery"), compiled, bank, ambient_c)
        pack_c, coolant_c = start_temperatures_c(p.environment, p.battery.temperature_c, p.engine.thermostat_c)
        self.battery.set_temperature(pack_c)
        self.engine.set_coolant(coolant_c)
        self.pack0_c, self.coolant0_c = pack_c, coolant_c  # where the ledger's stored heat counts from
        self.vehicle = VehicleBody(p.vehicle, p.motor.inertia_kg_m2, compiled, bank)
        self.driver = PIDriver(p.driver, compiled)
        self.bank = bank
        self.bus = BUS.new(compiled, accessory_power_w=p.vehicle.accessory_power_w,
                           motor_per_wheel_speed=self.vehicle.overall_ratio / p.vehicle.wheel_radius_m)
        self.clock = CLOCK.new(compiled, opened_step=-1.0)
        self.clock_k = CLOCK_CONSTANTS.new(compiled, dt_s=self.dt_s, control_step_s=self.controller.step_s,
                                           steps_per_control=self.steps_per_control,
                                           pi_driver=float(self.driver_mode == "pi"), end_step=-1.0)
        self.speed_ref = self.cycle.speed_table_mps() if self.cycle is not None else None  # for previews
        if self.cycle is not None:
            self.clock_k.end_step = int(round(self.cycle.duration_s / self.dt_s))
            self.clock_k.speed_table = self.speed_ref.add_to(bank)
            self.clock_k.grade_table = self.cycle.grade_table_pct().add_to(bank)
        self.stats = RUN_STATS.new(compiled, soc_min=1.0, soc_max=0.0)
        self.pedals = DRIVER_OUTPUT.new(compiled)
        self.manual_pedals = DRIVER_OUTPUT.new(compiled)
        self.meas = MEASUREMENT.new(compiled)
        inside = isinstance(self.controller, VehicleController) and self.controller.builtin_strategy
        # the command the plant reads: the built-in controller's own, or a copy of any other's
        self.cmd = self.controller.cmd if inside else COMMAND.new(compiled)
        self.diagnostics = self.controller.diagnostics
        self._controller_inside = inside
        self._bind_kernel()
        self.kinetic0_j = 0.0
        self.retuned_j = 0.0  # stored energy that live parameter changes added (see prepare_params)
        self.stored0_j = self.battery.stored_energy_j(soc0)
        self.measurement()

    def _bind_kernel(self) -> None:
        """The records the kernel is handed, in their two groups (again after a parameter
        change: a rebuilt strategy brings new records, a new table grows a bank)."""
        compiled = self.kernel == "compiled"
        v, m, b, g, e = self.vehicle, self.motor, self.battery, self.generator, self.engine
        self._plant, plant = PLANT.assemble(
            compiled, vehicle=v.s, vehicle_constants=v.k, motor=m.s, motor_constants=m.k, battery=b.s,
            battery_constants=b.k, generator=g.s, generator_constants=g.k, engine=e.s, engine_constants=e.k,
            bus=self.bus, command=self.cmd)
        own = self.controller.kernel_records() if self._controller_inside else {}
        _, control = CONTROL.assemble(compiled, clock=self.clock, clock_constants=self.clock_k, run_stats=self.stats,
                                      measurement=self.meas, pedals=self.pedals, manual_pedals=self.manual_pedals,
                                      driver=self.driver.s, driver_constants=self.driver.k, **own)
        banks = [self.bank, self.controller.bank] if self._controller_inside else [self.bank, TableBank()]
        if compiled:
            from . import compiled as compiled_kernel  # numba and its compilation only when asked for
            self._kernel_args = (compiled_kernel.kernel_array(plant), compiled_kernel.kernel_array(control),
                                 *(bank.array() for bank in banks))
            # compile (or load from the disk cache) now, in the caller's thread, not in the first
            # step; then call that machine code directly, without numba's dispatch typing the
            # arguments again at every call
            compiled_kernel.drive(*self._kernel_args, 0, False, False)
            self._drive = compiled_kernel.entry_point(compiled_kernel.drive)
        else:
            self._kernel_args = (plant, control, *(bank.values for bank in banks))
            self._drive = drive

    # ----- time, as the clock record keeps it -----------------------------------------------

    step_count = field_property("clock", "step_count", int)

    time_s = field_property("clock", "time_s")

    cycle_speed_mps = field_property("clock", "cycle_speed_mps")

    grade_pct = field_property("clock", "grade_pct")

    accessory_power_w = field_property("bus", "accessory_power_w")

    @property
    def finished(self) -> bool:
        return self.cycle is not None and self.time_s >= self.cycle.duration_s - 1e-9

    def set_pedals(self, accel: float, brake: float) -> None:
        """Pedals for manual and assist driving (validated by the caller's edge, clamped here)."""
        self.manual_pedals.accel_pedal = min(max(float(accel), 0.0), 1.0)
        self.manual_pedals.brake_pedal = min(max(float(brake), 0.0), 1.0)

    # ----- stepping ---------------------------------------------------------------------------

    def step(self) -> None:
        """Advance the whole vehicle by one plant step."""
        self.advance(1)

    def advance(self, steps: int) -> int:
        """Advance by `steps` plant steps (fewer at the end of the cycle); returns the steps
        done. A history is sampled after the first plant step of each control period: the
        command and the plant's answer to it stand in the same row. A controller outside the
        kernel is called here, in Python, when `drive` says it is due."""
        outside = not self._controller_inside
        sample = self.history is not None
        done = 0
        while done < steps:
            ran, why = self._drive(*self._kernel_args, steps - done, sample, outside)
            done += ran
            if why == CONTROLLER_DUE:
                COMMAND.copy_into(self.controller.update(self.time_s, self.pedals, self.meas), self.cmd)
            elif why == BATTERY_FAILED:
                raise ModelError(f"t={self.time_s:.3f} s: {infeasible_power_text(self.battery.s, self.bus.battery_power_w)}")
            elif why == SAMPLE:
                self.history.sample(self)
            elif why == END_OF_CYCLE:
                break
        return done

    def measurement(self):
        """The plant's sensors now (what a controller would read at a control step here)."""
        measure(self.meas, self._plant)
        return self.meas

    def run(self, until_s: float | None = None) -> None:
        """Step until `until_s` (default: the end of the cycle)."""
        end = until_s if until_s is not None else (self.cycle.duration_s if self.cycle else 0.0)
        self.advance(max(0, int(round((end - self.time_s) / self.dt_s))))

    def prepare_params(self, new: Params) -> Callable[[], list[str]]:
        """Check a changed parameter set for a running simulation and do the slow part of
        applying it now (a new fuzzy surface, a few milliseconds); returns the quick part, to call
        between two steps, which applies it and returns the `section.key` names it changed.
        Only parameters marked live may change (ParameterError names any other)."""
        changed = []
        for sec in SECTIONS:
            before, after = getattr(self.params, sec), getattr(new, sec)
            if after != before:  # a section a change left alone is the same record (0.4 ms a whole set)
                before_d, after_d = record_to_dict(before), record_to_dict(after)
                changed += [(sec, key) for key in after_d if after_d[key] != before_d[key]]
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
                # a heavier car at the same speed holds more kinetic energy, which no flow paid
                # for: the books take it as a source of its own, `retuned`
                before_j = self.vehicle.kinetic_energy_j()
                self.vehicle.configure(new.vehicle)
                self.retuned_j += self.vehicle.kinetic_energy_j() - before_j
                self.bus.accessory_power_w = new.vehicle.accessory_power_w
            if "driver" in sections:
                self.driver.configure(new.driver)
            if "battery" in sections:
                self.battery.configure(new.battery)
                if ("battery", "temperature_c") in changed:
                    # the pack placed at the new temperature holds heat no flow brought
                    before_j = self.battery.heat_stored_j(self.pack0_c)
                    self.battery.set_temperature(new.battery.temperature_c)
                    self.retuned_j += self.battery.heat_stored_j(self.pack0_c) - before_j
            if "environment" in sections:
                self.battery.set_ambient(new.environment.ambient_c)
                self.engine.set_ambient(new.environment.ambient_c)
            if apply_controller is not None:
                apply_controller()
            self._bind_kernel()
            return [f"{sec}.{key}" for sec, key in changed]

        return apply

    def energy_ledger(self) -> dict[str, float]:
        """Energies in J since the start. Sources on the left of the balance (fuel, the
        battery's chemical energy out, and `retuned`: what live parameter changes put in or
        took out, the kinetic energy of a changed mass at its speed and the heat of a pack
        placed at a new temperature), sinks on the right (`LEDGER_SINKS`); `residual` is what
        the books fail to explain. The engine's and the pack's losses are split by where their
        heat went, each part booked as it happened: the balance closes only if the heat that
        left and the heat still held add up to the losses that made it."""
        v, mot, gen, eng, bat = self.vehicle, self.motor, self.generator, self.engine, self.battery
        e = {
            "fuel": eng.fuel_j,
            "battery_out": bat.chemical_j,
            "retuned": self.retuned_j,
            "aero": v.aero_j,
            "rolling": v.rolling_j,
            "grade": v.grade_j,
            "friction_brake": v.friction_brake_j,
            "accessories": self.bus.accessory_j,
            "engine_exhaust_heat": eng.fuel_j - eng.brake_work_j - eng.coolant_heat_j,
            "engine_heat_to_air": eng.heat_to_air_j,
            "engine_heat_stored_delta": eng.heat_stored_j(self.coolant0_c),
            "generator_loss": gen.loss_j,
            "shaft_damping": gen.damping_j,
            "motor_loss": mot.loss_j,
            "gear_loss": v.gear_loss_j,
            "battery_heat_to_air": bat.heat_to_air_j,
            "battery_heat_stored_delta": bat.heat_stored_j(self.pack0_c),
            "vehicle_kinetic_delta": v.kinetic_energy_j() - self.kinetic0_j,
            "shaft_kinetic_delta": gen.kinetic_energy_j(),
            "engine_loss": eng.fuel_j - eng.brake_work_j,
            "battery_loss": bat.ohmic_loss_j + bat.coulombic_loss_j,
            "regen": mot.regen_j,
            "apu_electrical": gen.electrical_j,
            "traction_wheel_work": v.wheel_work_j,
            "battery_delta": -bat.chemical_j,
        }
        e["residual"] = sum(e[k] for k in LEDGER_SOURCES) - sum(e[k] for k in LEDGER_SINKS)
        return e

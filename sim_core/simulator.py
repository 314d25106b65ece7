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

The wiring is written once, as kernel functions in `sim_core.loop` (`plant_step`, the
sensors, `drive`: the one control sequence) on the model's records in two groups declared
there (`PLANT`, `CONTROL`). This object builds the blocks and those records, and runs `drive`
interpreted or compiled by numba (`sim_core.compiled`).
"""

from __future__ import annotations

import math
import time
from typing import Callable

import numpy as np

from .blocks.battery import Battery, infeasible_power_text
from .blocks.controller import VehicleController
from .blocks.driver import PIDriver
from .blocks.engine import Engine
from .blocks.generator import GeneratorShaft
from .blocks.motor import Motor
from .blocks.thermal import start_temperatures_c
from .blocks.vehicle import VehicleBody
from .cycles import Cycle
from .errors import ModelError, ParameterError
from .history import History
from .kernel import TableBank, field_property
from .params import SECTIONS, Params, field_of
from .paramspec import record_to_dict
from .loop import (BATTERY_FAILED, BUS, CLOCK, CLOCK_CONSTANTS, CONTROL, CONTROL_SAMPLES, CONTROLLER_DUE, END_OF_CYCLE,
                   NO_SAMPLES, PLANT, PLANT_STEP, RUN_STATS, SAMPLE, STEP_SAMPLES, TRACE_FULL, drive, measure)
from .signals import COMMAND, DRIVER_OUTPUT, MEASUREMENT, Controller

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


def check_control_step(control_step_s: float, dt_s: float) -> int:
    """The plant steps in a control period: `controller.step_s` must be a whole multiple of
    the plant step (the controller runs on the plant's clock)."""
    ratio = control_step_s / check_plant_step(dt_s)
    if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
        raise ParameterError("controller.step_s", f"must be a whole multiple of the plant step {dt_s} s, got {control_step_s} s")
    return int(round(ratio))


# where a path on the simulator (a signal's source, `catalogue.field`) lies in the kernel's groups:
# a block or record of it by its attribute, a value of the simulator's own by its name
GROUP_OF_ATTRIBUTE = {"vehicle": ("plant", "vehicle"), "motor": ("plant", "motor"), "battery": ("plant", "battery"),
                      "generator": ("plant", "generator"), "engine": ("plant", "engine"), "cmd": ("plant", "command"),
                      "driver": ("control", "driver"), "pedals": ("control", "pedals"),
                      "meas": ("control", "measurement"), "diagnostics": ("control", "diagnostics")}
GROUP_OF_VALUE = {"time_s": ("control", "clock", "time_s"), "cycle_speed_mps": ("control", "clock", "cycle_speed_mps"),
                  "accessory_power_w": ("plant", "bus", "accessory_power_w")}


class Simulator:
    def __init__(self, params: Params, cycle: Cycle | None = None, soc0: float = 0.7, dt_s: float = 0.001,
                 driver_mode: str = "pi", history: "History | None" = None, controller: Controller | None = None,
                 kernel: str = DEFAULT_KERNEL, paced: bool = False, strategy=None):
        """`controller`: any `signals.Controller` (default: the built-in `VehicleController`
        built from `params`, with `strategy` instead of the one `params` name if given: a
        replayed schedule); it is called every `controller.step_s`. `kernel`: "compiled"
        (numba) or "python" (the same functions interpreted, for debugging). The built-in
        controller with a built-in strategy runs inside the kernel; any other controller is
        called from Python between the kernel's plant steps. `paced`: a real-time loop's
        simulator, whose compiled kernel keeps the interpreter lock while it drives (see
        `compiled.drive_holding_the_lock`); any other lets it go, so threads drive side by side."""
        if kernel not in KERNELS:
            raise ParameterError("kernel", f"must be one of {', '.join(KERNELS)}, got {kernel!r}")
        if driver_mode not in DRIVER_MODES:
            raise ParameterError("driver", f"must be one of {', '.join(DRIVER_MODES)}, got {driver_mode!r}")
        if cycle is None and driver_mode != "manual":
            raise ParameterError("cycle", f"driver mode {driver_mode!r} needs a cycle")
        self.kernel = kernel
        self.paced = paced
        if controller is not None and strategy is not None:
            raise ParameterError("strategy", "is the built-in controller's: not with a controller of its own")
        self.controller = (controller if controller is not None
                           else VehicleController(params, kernel == "compiled", strategy=strategy))
        self.steps_per_control = check_control_step(self.controller.step_s, dt_s)
        self.params = params
        self.cycle = cycle
        self.dt_s = float(dt_s)
        self.driver_mode = driver_mode
        self.soc0 = soc0
        self.history = history
        self.step_history: History | None = None  # a recorder of every plant step (XCP's 1 ms event), when set
        self._trace = np.empty((0, 3))  # the kernel's speed trace (`watch_speed_trace`): no rows, none kept
        self._trace_watcher: Callable | None = None
        self.binding = 0  # how often the kernel's records were bound: which ones `record_field` answers of
        self.kernel_time_s = 0.0  # wall time spent inside the kernel (`advance`), for the run's summary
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
        inside = (isinstance(self.controller, VehicleController) and self.controller.builtin_strategy
                  and self.controller.compiled == compiled)  # its records made for this kernel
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
        self.binding += 1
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
            dispatcher = compiled_kernel.drive_holding_the_lock if self.paced else compiled_kernel.drive
            dispatcher(*self._kernel_args, 0, NO_SAMPLES, False, self._trace)
            self._drive = compiled_kernel.entry_point(dispatcher)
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
        command and the plant's answer to it stand in the same row; a `step_history` after every
        plant step. A controller outside the kernel is called here, in Python, when `drive`
        says it is due."""
        outside = not self._controller_inside
        history, step_history = self.history, self.step_history
        sample = STEP_SAMPLES if step_history is not None else CONTROL_SAMPLES if history is not None else NO_SAMPLES
        done = 0
        while done < steps:
            entered = time.perf_counter()
            ran, why = self._drive(*self._kernel_args, steps - done, sample, outside, self._trace)
            self.kernel_time_s += time.perf_counter() - entered
            done += ran
            if why == CONTROLLER_DUE:
                COMMAND.copy_into(self.controller.update(self.time_s, self.pedals, self.meas), self.cmd)
            elif why == BATTERY_FAILED:
                raise ModelError(f"t={self.time_s:.3f} s: {infeasible_power_text(self.battery.s, self.bus.battery_power_w)}")
            elif why == SAMPLE:
                if history is not None:
                    history.sample(self)
                if step_history is not None:
                    step_history.sample(self)
            elif why == PLANT_STEP:
                step_history.sample(self)
            elif why == TRACE_FULL:
                self.flush_speed_trace()
            elif why == END_OF_CYCLE:
                break
        return done

    def record_field(self, source: str) -> tuple[int, int] | None:
        """Where the value at `source` (a path such as "vehicle.speed_mps") lies in the
        compiled kernel's records now: (0 for the plant's group or 1 for the control side's,
        its index in `record_values()[group]`); None where it is no record field there (the
        interpreted kernel, a controller outside the kernel, a value computed in Python).
        Good until the records are bound again (`binding` changes)."""
        if self.kernel != "compiled" or not self._controller_inside:
            return None
        head, _, field = source.partition(".")
        place = (*GROUP_OF_ATTRIBUTE[head], field) if field and "." not in field and head in GROUP_OF_ATTRIBUTE \
            else GROUP_OF_VALUE.get(source)
        if place is None:
            return None
        group, member, name = place
        index = (PLANT if group == "plant" else CONTROL).flat_index(member, name)
        return None if index is None else (0 if group == "plant" else 1, index)

    def record_values(self) -> tuple[np.ndarray, np.ndarray]:
        """The plant's and the control side's records, each group as one array of float64s
        (views: they read what the kernel wrote last)."""
        return tuple(np.asarray(group).view(np.float64) for group in self._kernel_args[:2])

    def watch_speed_trace(self, watcher: Callable, rows: int = 65_536) -> None:
        """Hand `watcher(time_s, driven_mps, target_mps)` the speed trace the kernel keeps at
        each control period (`loop.keep_trace`: the rows a recorder of the drive-quality signals
        takes, without a recorder), `rows` at a time and at `flush_speed_trace`."""
        self._trace = np.empty((rows, 3))
        self._trace_watcher = watcher

    def flush_speed_trace(self) -> None:
        """The trace's rows kept since the last call, to its watcher."""
        kept = int(self.stats.trace_rows)
        if kept and self._trace_watcher is not None:
            rows = self._trace[:kept]
            self._trace_watcher(rows[:, 0].copy(), rows[:, 1].copy(), rows[:, 2].copy())
        self.stats.trace_rows = 0.0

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

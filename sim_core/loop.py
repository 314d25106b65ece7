"""The block diagram's wiring as kernel functions (`sim_core.kernel`), written once: the plant's
records and the control side's in two groups declared once (`PLANT`: the blocks, the DC bus,
the command; `CONTROL`: clock, statistics, driver, measurement, the controller's records),
`plant_step` (one plant step at a fixed command), the sensors (`measure`), and `drive`, the
one control sequence: at each control period the sensors, cycle and driver
(`open_control_period`), the statistics and the controller, then the plant steps and the
clock (`advance_clock`). The built-in controller is compiled in; any other (`signals.Controller`,
a Python strategy, an ECU behind CAN) is handed back to at each control period
(`CONTROLLER_DUE`) and resumed after.

`simulator.Simulator` calls these functions as they are (the interpreted kernel) or compiled
by numba (`sim_core.compiled`); this module imports neither.
"""

from __future__ import annotations


from .blocks.battery import BATTERY_CONSTANTS, BATTERY_STATE, battery_fan_power_w, battery_refresh_limits, battery_step
from .blocks.controller import CONTROLLER_RECORDS, controller_update
from .blocks.driver import DRIVER_CONSTANTS, DRIVER_STATE, pi_driver_update
from .blocks.engine import (ENGINE_CONSTANTS, ENGINE_CRANKING, ENGINE_OFF, ENGINE_STATE, engine_book, engine_heat_step,
                            engine_update, is_firing)
from .blocks.generator import SHAFT_CONSTANTS, SHAFT_STATE, generator_load_torque, shaft_step
from .blocks.motor import MOTOR_CONSTANTS, MOTOR_STATE, max_torque_nm, motor_deliver, motor_limit_torque
from .blocks.vehicle import VEHICLE_CONSTANTS, VEHICLE_STATE, vehicle_step
from .kernel import RecordGroup, RecordSpec, kernel_function, lookup1
from .signals import COMMAND, DRIVER_OUTPUT, MEASUREMENT
from .units import KMH_PER_MPS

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
    torque, motor_loss_w = motor_limit_torque(km, tables, cmd.motor_torque_cmd_nm, w0, bat.voltage_v,
                                              bat.discharge_limit_w + gen_w - acc_w,
                                              bat.charge_limit_w - gen_w + acc_w)

    # Vehicle body, then the motor's electrical power over the same step.
    vehicle_step(veh, kv, torque, cmd.friction_brake_force_cmd_n, grade_pct, dt_s)
    w_mean = veh.distance_step_m / dt_s * bus.motor_per_wheel_speed
    motor_w = motor_deliver(mot, torque, motor_loss_w, w0, w_mean, dt_s)

    # APU: engine state and torque, generator load from its speed loop, shaft dynamics.
    # Off and at rest it does nothing at all (every torque, power and energy is zero) but cool.
    w_shaft = gen.speed_radps
    coolant_heat_w = 0.0
    if cmd.engine_on or w_shaft > 0.0 or eng.state != ENGINE_OFF:
        engine_torque = engine_update(eng, ke, tables, cmd.engine_on, cmd.engine_torque_cmd_nm, w_shaft)
        state = int(eng.state)
        gen_room_w = bat.charge_limit_w + motor_w + acc_w
        load, gen_eff = generator_load_torque(gen, kg, tables, engine_torque, is_firing(state),
                                              state == ENGINE_CRANKING, cmd.engine_speed_cmd_radps, gen_room_w)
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
                                    "control_steps", "pack_temperature_sum_c", "trace_rows"))
# the control side's records: the simulation's own, the driver's, the signals the plant and
# the driver send, and the built-in controller's (blank while another controller drives)
CONTROL = RecordGroup("Control", {"clock": CLOCK, "clock_constants": CLOCK_CONSTANTS, "run_stats": RUN_STATS,
                                  "measurement": MEASUREMENT, "pedals": DRIVER_OUTPUT, "manual_pedals": DRIVER_OUTPUT,
                                  "driver": DRIVER_STATE, "driver_constants": DRIVER_CONSTANTS, **CONTROLLER_RECORDS})
# why `drive` returned
DONE, SAMPLE, END_OF_CYCLE, BATTERY_FAILED, CONTROLLER_DUE, PLANT_STEP, TRACE_FULL = 0, 1, 2, 3, 4, 5, 6
# when `drive` stops for a recorder: never, after the first plant step of each control period,
# or after every plant step (the first of a period still answered SAMPLE)
NO_SAMPLES, CONTROL_SAMPLES, STEP_SAMPLES = 0, 1, 2


@kernel_function
def measure(m, plant):
    """The plant's sensors at the end of the last plant step (the BMS refreshes its limits)."""
    veh, mot_k, bat, bat_k = plant.vehicle, plant.motor_constants, plant.battery, plant.battery_constants
    eng, gen, bus = plant.engine, plant.generator, plant.bus
    battery_refresh_limits(bat, bat_k)
    m.vehicle_speed_mps = veh.speed_mps
    w = veh.speed_mps * bus.motor_per_wheel_speed
    m.motor_speed_radps = w
    t_max = max_torque_nm(mot_k, w)
    m.motor_torque_min_nm, m.motor_torque_max_nm = -t_max, t_max
    m.soc = bat.soc
    m.battery_voltage_v = bat.voltage_v
    m.battery_discharge_limit_w = bat.discharge_limit_w
    m.battery_charge_limit_w = bat.charge_limit_w
    m.engine_state = eng.state
    m.engine_speed_radps = gen.speed_radps
    m.apu_power_w = gen.electrical_power_w
    m.accessory_power_w = bus.accessory_power_w
    m.battery_temperature_c = bat.temperature_c
    m.engine_coolant_c = eng.coolant_c
    m.ambient_c = bat_k.ambient_c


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
def keep_trace(trace, stats, clock, vehicle):
    """The speed trace a drive-quality account judges (time, driven and cycle speed in m/s),
    one row per control period as the recorder samples it: after the period's first plant step,
    the car's speed then and the cycle's at the period's start."""
    k = int(stats.trace_rows)
    trace[k, 0] = clock.time_s
    trace[k, 1] = vehicle.speed_mps
    trace[k, 2] = clock.cycle_speed_mps
    stats.trace_rows = k + 1.0


@kernel_function
def drive(plant, control, tables, controller_tables, steps, samples, controller_outside, trace):
    """The whole vehicle for up to `steps` plant steps: at each control period the sensors,
    the driver, the statistics and the controller, then the plant. The built-in controller
    runs here; with `controller_outside`, `drive` returns CONTROLLER_DUE once the period is
    open (pedals and measurement ready), and the next call, with the command answered,
    carries on from there. Returns (steps done, why it returned: DONE, SAMPLE after the first
    plant step of a control period unless `samples` is NO_SAMPLES, PLANT_STEP after any other
    plant step when it is STEP_SAMPLES, END_OF_CYCLE, BATTERY_FAILED, CONTROLLER_DUE, or
    TRACE_FULL before a control period when the speed trace `trace` (rows x 3; no rows: none
    kept) has no room for its row: the caller empties it, `run_stats.trace_rows` to 0)."""
    clock, clock_k = control.clock, control.clock_constants
    per = int(clock_k.steps_per_control)
    for n in range(steps):
        if cycle_ended(clock, clock_k):
            return n, END_OF_CYCLE
        first_of_period = int(clock.step_count) % per == 0
        if first_of_period and clock.opened_step != clock.step_count:
            if trace.shape[0] and control.run_stats.trace_rows >= trace.shape[0]:
                return n, TRACE_FULL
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
        if first_of_period and trace.shape[0]:
            keep_trace(trace, control.run_stats, clock, plant.vehicle)
        if samples != NO_SAMPLES:
            if first_of_period:
                return n + 1, SAMPLE
            if samples == STEP_SAMPLES:
                return n + 1, PLANT_STEP
    return steps, DONE

"""`shev-dash bench blocks`: where the nanoseconds of a plant step go. Each block's kernel
function is called on its own in a compiled loop, on the records of a run stopped with its
engine firing (the costliest case), and the loop's other parts beside them: the control period
(sensors, driver, statistics, the strategy), the recorder's row (Python) and a plant step's
row for XCP's 1 ms event (Python). Medians of several loops, printed (never a timed test).

A block called alone is not free of its neighbours' costs in the whole step (what stays in
registers, what is loaded twice), so the sum of the parts and the measured step differ; both
are printed."""

from __future__ import annotations

import json
import statistics
import time

import numpy as np
from numba import njit

from sim_core import loop
from sim_core.blocks.battery import battery_state_maps, battery_step
from sim_core.blocks.controller import controller_update
from sim_core.blocks.engine import engine_book, engine_heat_step, engine_update
from sim_core.blocks.generator import generator_load_torque, shaft_step
from sim_core.blocks.motor import motor_deliver, motor_limit_torque
from sim_core.blocks.vehicle import vehicle_step
from sim_core.compiled import borrowed
from sim_core.cycles import load_cycle
from sim_core.history import History
from sim_core.params import load_params
from sim_core.simulator import Simulator

CALLS = 200_000


@njit
def _whole_step(plant, tables, n):
    p, t = plant[0], borrowed(tables)
    for _ in range(n):
        loop.plant_step(p, t, p.vehicle.grade_seen_pct, 0.001)


@njit
def _driven(plant, control, tables, controller_tables, no_trace, n):
    loop.drive(plant[0], control[0], borrowed(tables), borrowed(controller_tables), n, loop.NO_SAMPLES, False, no_trace)


@njit
def _vehicle(plant, tables, n):
    p = plant[0]
    speed = p.vehicle.speed_mps
    for _ in range(n):
        p.vehicle.speed_mps = speed
        vehicle_step(p.vehicle, p.vehicle_constants, 60.0, 0.0, p.vehicle.grade_seen_pct, 0.001)


@njit
def _motor(plant, tables, n):
    p, t = plant[0], borrowed(tables)
    w = p.vehicle.speed_mps * p.bus.motor_per_wheel_speed
    for i in range(n):
        torque, loss = motor_limit_torque(p.motor_constants, t, 60.0 + (i & 7), w, p.battery.voltage_v,
                                          p.battery.discharge_limit_w, p.battery.charge_limit_w)
        motor_deliver(p.motor, torque, loss, w, w, 0.001)


@njit
def _engine(plant, tables, n):
    p, t = plant[0], borrowed(tables)
    w = p.generator.speed_radps
    for _ in range(n):
        torque = engine_update(p.engine, p.engine_constants, t, 1.0, p.command.engine_torque_cmd_nm, w)
        engine_book(p.engine, p.engine_constants, torque, w, 0.001)


@njit
def _engine_heat(plant, tables, n):
    p = plant[0]
    for _ in range(n):
        engine_heat_step(p.engine, p.engine_constants, 2000.0, 0.001)


@njit
def _generator(plant, tables, n):
    p, t = plant[0], borrowed(tables)
    speed = p.generator.speed_radps
    for _ in range(n):
        p.generator.speed_radps = speed
        load, efficiency = generator_load_torque(p.generator, p.generator_constants, t, 60.0, True, False,
                                                 p.command.engine_speed_cmd_radps, 1e5)
        shaft_step(p.generator, p.generator_constants, 60.0, load, efficiency, 0.001)


@njit
def _battery(plant, tables, n):
    p, t = plant[0], borrowed(tables)
    soc = p.battery.soc
    for _ in range(n):
        p.battery.soc = soc
        battery_step(p.battery, p.battery_constants, t, 8000.0, 0.001)


@njit
def _battery_maps(plant, tables, n):
    p, t = plant[0], borrowed(tables)
    for _ in range(n):
        battery_state_maps(p.battery, p.battery_constants, t)


@njit
def _control_period(plant, control, tables, controller_tables, n):
    p, c, t, ct = plant[0], control[0], borrowed(tables), borrowed(controller_tables)
    for _ in range(n):
        loop.open_control_period(c, p, t)
        loop.count_stats(c.run_stats, c.clock, c.clock_constants, p.battery.soc, p.vehicle.speed_mps,
                         p.battery.temperature_c)
        controller_update(c, p.command, ct, c.clock.time_s)


PARTS = (("vehicle body", _vehicle), ("motor: limit and deliver", _motor), ("engine: state, torque, fuel", _engine),
         ("engine: coolant heat", _engine_heat), ("generator and shaft", _generator),
         ("battery: Rint, SOC, heat, maps", _battery), ("  of which the maps over SOC, T", _battery_maps))


def _median_ns(fn, args: tuple, calls: int, rounds: int = 5) -> float:
    fn(*(a.copy() for a in args), 10)  # compiled here, not timed
    times = []
    for _ in range(rounds):
        fresh = tuple(a.copy() for a in args)  # every round from the same records
        t = time.perf_counter()
        fn(*fresh, calls)
        times.append(time.perf_counter() - t)
    return statistics.median(times) / calls * 1e9


def _firing_run(strategy: str, cycle: str) -> Simulator:
    """A run on `cycle` stopped at the first control period past 100 s with its engine firing and the car moving."""
    sim = Simulator(load_params().with_overrides({"controller.strategy": strategy}), load_cycle(cycle))
    while not sim.finished:
        sim.run(sim.time_s + 1.0)
        if sim.time_s > 100.0 and sim.engine.s.state >= 2.0 and sim.vehicle.s.speed_mps > 3.0:
            return sim
    raise SystemExit(f"bench blocks: the engine never fired with the car moving on {cycle} ({strategy})")


def _python_row_us(history: History, sim: Simulator, rows: int = 2000) -> float:
    t = time.perf_counter()
    for _ in range(rows):
        history.sample(sim)
    return (time.perf_counter() - t) / rows * 1e6


def bench_blocks(as_json: bool = False, cycle: str = "arterial", strategy: str = "fuzzy") -> int:
    sim = _firing_run(strategy, cycle)
    plant, control, tables, controller_tables = sim._kernel_args
    plant_args = (plant, tables)
    parts = {name: _median_ns(fn, plant_args, CALLS) for name, fn in PARTS}
    whole = _median_ns(_whole_step, plant_args, CALLS)
    period = _median_ns(_control_period, (plant, control, tables, controller_tables), CALLS // 10)
    driven = _median_ns(_driven, (plant, control, tables, controller_tables, np.empty((0, 3))), CALLS)
    recorder = History(sim.controller.step_s, 0.01, block_rows=1000, window_rows=100, sink=lambda block: None)
    steps = History(sim.dt_s, sim.dt_s, block_rows=1000, window_rows=100, sink=lambda block: None)
    out = {"cycle": cycle, "strategy": strategy, "at_s": sim.time_s, "engine_state": sim.engine.s.state,
           "parts_ns": parts, "plant_step_ns": whole,
           "parts_sum_ns": sum(v for k, v in parts.items() if not k.startswith(" ")),
           "control_period_ns": period, "control_period_per_step_ns": period / sim.steps_per_control,
           "drive_per_step_ns": driven,
           "recorder_row_us": _python_row_us(recorder, sim), "plant_step_row_us": _python_row_us(steps, sim)}
    out["recorder_per_step_ns"] = out["recorder_row_us"] * 1e3 / sim.steps_per_control
    if as_json:
        print(json.dumps(out))
        return 0
    print(f"where a plant step's time goes: {strategy} on {cycle} at {sim.time_s:.2f} s, the engine firing, "
          f"each part alone in a compiled loop ({CALLS} calls, median of 5)")
    for name, ns in parts.items():
        print(f"  {name:34s} {ns:7.1f} ns")
    print(f"  {'sum of the blocks':34s} {out['parts_sum_ns']:7.1f} ns")
    print(f"  {'one whole plant step':34s} {whole:7.1f} ns")
    print(f"  {'control period (sensors, driver,':34s} {period:7.1f} ns, {out['control_period_per_step_ns']:.1f} ns "
          f"a plant step at {sim.steps_per_control} steps a period")
    print("    statistics, the strategy)")
    print(f"  {'the kernel from here (1 ms steps)':34s} {driven:7.1f} ns a step")
    print(f"  {'the recorder (a row, Python)':34s} {out['recorder_row_us']:7.1f} us a row, "
          f"{out['recorder_per_step_ns']:.0f} ns a plant step at the 10 ms raster")
    print(f"  {'XCP 1 ms event (a row, Python)':34s} {out['plant_step_row_us']:7.1f} us a step, while a list on it runs")
    return 0

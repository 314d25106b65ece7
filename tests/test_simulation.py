"""Whole-vehicle runs on ARTERIAL: energy balance, driver tracking, step convergence."""

import pytest

from sim_core.cycles import load_cycle
from sim_core.params import load_params
from sim_core.simulator import Simulator
from sim_core.summary import run_summary


def test_energy_balance_on_arterial(arterial_run):
    e = arterial_run.energy_ledger()
    assert e["fuel"] > 1e6  # the engine ran
    assert e["regen"] > 0 and e["friction_brake"] > 0 and e["aero"] > 0 and e["rolling"] > 0
    summary = run_summary(arterial_run, "thermostat")
    assert summary["energy_balance_error_pct"] < 1e-9  # the README's figure: the books close to rounding
    # every loss is a loss, and the battery's books agree with its state of charge
    for key in ("engine_loss", "generator_loss", "motor_loss", "gear_loss", "battery_loss", "shaft_damping"):
        assert e[key] > 0, key
    bat = arterial_run.battery
    assert e["battery_delta"] == pytest.approx(bat.stored_energy_j(bat.soc) - arterial_run.stored0_j, rel=0.002)


@pytest.mark.parametrize("kernel", ["compiled", "python"])
def test_the_books_close_when_the_mass_and_the_battery_are_tuned_live(default_params, kernel):
    """A PI run on ARTERIAL with the mass tuned 1373 -> 2500 kg at speed and the battery
    cooled 25 -> -10 C, then both set back, as a user does on the dashboard: the kinetic energy
    each mass change adds or takes away at that speed, and the heat the pack is given or
    loses by being placed at the new temperature, are booked as `retuned`, by hand:
    (m_eq after - m_eq before) v^2 / 2 + C_pack (T_new - T_then); the books close as an
    untuned run's."""
    sim = Simulator(default_params, load_cycle("arterial"), soc0=0.7, dt_s=0.005, kernel=kernel)
    c_pack = default_params.battery.heat_capacity_j_per_k_per_module * default_params.battery.module_count
    sim.run(60.0)
    v1, m1, t1 = sim.vehicle.speed_mps, sim.vehicle.equivalent_mass_kg, sim.battery.temperature_c
    assert v1 > 5.0 and t1 > 25.0  # the pack has warmed a little from its losses
    sim.prepare_params(sim.params.with_overrides({"vehicle.mass_kg": 2500.0, "battery.temperature_c": -10.0}))()
    assert sim.battery.temperature_c == -10.0
    added_j = 0.5 * (sim.vehicle.equivalent_mass_kg - m1) * v1 * v1 + c_pack * (-10.0 - t1)
    assert sim.vehicle.equivalent_mass_kg - m1 == pytest.approx(2500.0 - 1373.0)  # the rotating parts stay
    sim.run(150.0)
    v2, m2, t2 = sim.vehicle.speed_mps, sim.vehicle.equivalent_mass_kg, sim.battery.temperature_c
    sim.prepare_params(sim.params.with_overrides({"vehicle.mass_kg": 1373.0, "battery.temperature_c": 25.0}))()
    added_j += 0.5 * (sim.vehicle.equivalent_mass_kg - m2) * v2 * v2 + c_pack * (25.0 - t2)
    sim.run()
    e = sim.energy_ledger()
    assert e["retuned"] == pytest.approx(added_j, rel=1e-12) and abs(e["retuned"]) > 1e4  # not a rounding
    assert run_summary(sim, "fuzzy")["energy_balance_error_pct"] < 1e-9


def test_pi_driver_follows_arterial(arterial_run):
    s = run_summary(arterial_run, "thermostat")
    assert s["speed_error_rms_kmh"] < 1.0
    assert s["speed_error_max_kmh"] < 3.0
    assert s["distance_km"] == pytest.approx(load_cycle("arterial").distance_km(), rel=0.01)


def test_braking_split_sums_to_demand(arterial_run):
    h = arterial_run.history.columns()
    checked = 0
    for k in range(1, len(h["time_s"])):
        if h["brake_pedal"][k] > 0 and h["vehicle_speed_kmh"][k] > 5:
            demand = h["brake_pedal"][k] * arterial_run.params.vehicle.brake_force_max_n
            assert h["friction_brake_force_n"][k] + h["regen_brake_force_n"][k] == pytest.approx(demand, rel=0.02, abs=20)
            checked += 1
        if h["vehicle_speed_kmh"][k] == 0:
            assert h["regen_brake_force_n"][k] == 0.0
    assert checked > 50


def test_step_convergence_fuel(default_params):
    cycle = load_cycle("arterial")
    fuel = []
    for dt in (0.001, 0.0005):
        sim = Simulator(default_params, cycle, soc0=0.35, dt_s=dt)
        sim.run()
        fuel.append(sim.engine.fuel_g)
    assert fuel[0] > 100
    assert fuel[1] == pytest.approx(fuel[0], rel=0.01)


def test_manual_mode_runs_without_cycle(default_params):
    sim = Simulator(default_params, None, soc0=0.7, driver_mode="manual")
    sim.set_pedals(0.5, 0.0)
    sim.run(5.0)
    assert sim.vehicle.speed_mps > 3.0
    sim.set_pedals(0.0, 1.0)
    sim.run(15.0)
    assert sim.vehicle.speed_mps == 0.0


def test_bad_simulator_inputs(default_params):
    from sim_core.errors import ParameterError
    with pytest.raises(ParameterError, match="dt_s"):
        Simulator(default_params, load_cycle("arterial"), dt_s=float("nan"))
    with pytest.raises(ParameterError, match="cycle"):
        Simulator(default_params, None, driver_mode="pi")
    with pytest.raises(ParameterError, match="controller.step_s"):
        Simulator(default_params, load_cycle("arterial"), dt_s=0.003)


def test_the_recorder_reads_the_kernels_records_as_the_readers_do_across_a_live_change():
    """A recorder takes most signals straight off the compiled kernel's records (one gather per
    group): its rows are those of the signals' own readers to the bit, before and after a live
    change that binds new records (the strategy rebuilt, a heavier car on a grade)."""
    import numpy as np
    from sim_core.catalogue import SIGNALS
    from sim_core.history import History
    columns = []
    for fast in (True, False):
        history = History(0.01, 0.01)
        sim = Simulator(load_params(), load_cycle("arterial"), history=history)
        if not fast:
            sim.record_field = lambda source: None  # every signal by its reader
        sim.run(60.0)
        binding = sim.binding
        sim.prepare_params(sim.params.with_overrides({"vehicle.mass_kg": 1800.0, "fuzzy.soc_target": 0.65,
                                                      "vehicle.grade_offset_pct": 2.0}))()
        assert sim.binding > binding
        sim.run(120.0)
        columns.append(history.columns())
    assert sum(1 for sig in SIGNALS if sig.source) >= 40
    for sig in SIGNALS:
        assert np.array_equal(columns[0][sig.name], columns[1][sig.name], equal_nan=True), sig.name

"""Whole-vehicle runs on ARTERIAL: energy balance, driver tracking, step convergence."""

import pytest

from sim_core.cycles import load_cycle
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

"""Heat: the pack and the engine as lumped thermal masses, held to their closed forms, and a
cold start against a warm one with the books closed."""

import math

import pytest

from sim_core.blocks.battery import Battery, BatteryParams
from sim_core.blocks.engine import Engine, EngineParams, cold_fuel_factor, radiator_opening
from sim_core.cycles import load_cycle
from sim_core.params import Params
from sim_core.simulator import Simulator


def flat_pack_maps(ocv_v_per_module: float, r_ohm_per_module: float) -> dict:
    """Maps with one Voc and one resistance everywhere: a constant power is a constant current."""
    soc, temps = [0.0, 1.0], [-20.0, 60.0]
    flat = lambda v: [[v, v], [v, v]]  # noqa: E731
    return {"soc": soc, "temperature_c": temps, "ocv_v": flat(ocv_v_per_module),
            "r_discharge_ohm": flat(r_ohm_per_module), "r_charge_ohm": flat(r_ohm_per_module)}


def closed_form_c(t_s, start_c, ambient_c, heat_w, conductance_w_per_k, capacity_j_per_k):
    """C dT/dt = Q - G (T - T_air) from T(0) = start: T_air + Q/G + (start - T_air - Q/G) e^(-G t / C)."""
    settle = ambient_c + heat_w / conductance_w_per_k
    return settle + (start_c - settle) * math.exp(-conductance_w_per_k * t_s / capacity_j_per_k)


def test_a_constant_current_heats_the_pack_on_the_exponential_its_own_c_and_g_predict():
    # a conductance large enough to see the exponential bend in five minutes, the fan never on
    p = BatteryParams(conductance_natural_w_per_k_per_module=20.0, fan_on_c=70.0, temperature_c=10.0)
    bat = Battery(p, 0.6, flat_pack_maps(12.0, 0.02), ambient_c=10.0)
    power_w, dt_s = 30000.0, 0.01
    n = p.module_count
    ocv, r = 12.0 * n, 0.02 * n
    current = (ocv - math.sqrt(ocv * ocv - 4 * r * power_w)) / (2 * r)
    heat_w = r * current * current  # a discharge: ohmic loss only
    c, g = p.heat_capacity_j_per_k_per_module * n, 20.0 * n
    for step in range(1, 30001):
        bat.step(power_w, dt_s)
        if step % 6000 == 0:
            t = step * dt_s
            assert bat.current_a == pytest.approx(current, rel=1e-12)
            assert bat.temperature_c == pytest.approx(closed_form_c(t, 10.0, 10.0, heat_w, g, c), abs=2e-3), t
    assert bat.temperature_c - 10.0 > 0.5 * heat_w / g  # well up the exponential, not a straight line's start
    # and the books: the heat made is the heat that left plus the heat held
    assert bat.ohmic_loss_j == pytest.approx(bat.heat_to_air_j + bat.heat_stored_j(10.0), rel=1e-9)


def test_the_fan_runs_above_its_temperature_and_stops_below_its_hysteresis():
    p = BatteryParams(temperature_c=40.0)  # ADVISOR's ESS_PB25: fan on above 35 C
    bat = Battery(p, 0.6, flat_pack_maps(12.0, 0.02), ambient_c=20.0)
    n, c = p.module_count, p.heat_capacity_j_per_k_per_module * p.module_count
    g_fan, g_natural = p.conductance_fan_w_per_k_per_module * n, p.conductance_natural_w_per_k_per_module * n
    bat.step(0.0, 1.0)
    assert bat.fan_on == 1.0
    t0 = bat.temperature_c
    bat.step(0.0, 1.0)
    assert (t0 - bat.temperature_c) == pytest.approx(g_fan * (t0 - 20.0) / c, rel=1e-9)  # the fan's conductance
    while bat.temperature_c >= p.fan_on_c - p.fan_hysteresis_k:
        bat.step(0.0, 10.0)
        assert bat.fan_on == 1.0  # runs on through the band
    bat.step(0.0, 10.0)
    assert bat.fan_on == 0.0
    t1 = bat.temperature_c
    bat.step(0.0, 10.0)
    assert (t1 - bat.temperature_c) == pytest.approx(g_natural * (t1 - 20.0) * 10.0 / c, rel=1e-9)


def test_the_pack_resistance_follows_its_temperature():
    bat = Battery(BatteryParams(temperature_c=25.0), 0.6)
    warm = bat.r_discharge_ohm
    bat.set_temperature(-10.0)
    assert bat.r_discharge_ohm > 1.5 * warm  # Arrhenius: a cold pack's resistance is higher
    assert bat.discharge_limit_w < Battery(BatteryParams(temperature_c=25.0), 0.6).discharge_limit_w


def test_the_cold_engine_burns_more_by_the_ratio_it_is_given():
    p = EngineParams()
    assert cold_fuel_factor(p.cold_reference_c, p.thermostat_c, p.cold_reference_c, 1.2) == pytest.approx(1.2)
    assert cold_fuel_factor(p.thermostat_c, p.thermostat_c, p.cold_reference_c, 1.2) == 1.0
    assert cold_fuel_factor(p.thermostat_c + 10, p.thermostat_c, p.cold_reference_c, 1.2) == 1.0
    middle = 0.5 * (p.cold_reference_c + p.thermostat_c)
    assert cold_fuel_factor(middle, p.thermostat_c, p.cold_reference_c, 1.2) == pytest.approx(1.1)
    eng = Engine(p)
    speed = 300.0
    eng.update(True, 0.0, speed)  # cranking -> on
    eng.update(True, 50.0, speed)
    warm = eng.fuel_rate_g_per_s
    assert warm > 0.0
    eng.set_coolant(p.cold_reference_c)
    eng.update(True, 50.0, speed)
    assert eng.fuel_rate_g_per_s == pytest.approx(warm * p.cold_fuel_ratio, rel=1e-12)


def test_the_coolant_warms_on_its_exponential_and_the_thermostat_holds_it():
    p = EngineParams()
    eng = Engine(p, ambient_c=20.0)
    eng.set_coolant(20.0)
    heat_w, dt_s = 8000.0, 0.01
    for step in range(1, 20001):
        eng.heat_step(heat_w, dt_s)
        if step % 5000 == 0 and eng.coolant_c < p.thermostat_c:
            t = step * dt_s
            assert eng.coolant_c == pytest.approx(
                closed_form_c(t, 20.0, 20.0, heat_w, p.conductance_to_air_w_per_k, p.heat_capacity_j_per_k), abs=1e-3)
    for _ in range(100000):  # on to a steady state with the thermostat open
        eng.heat_step(heat_w, 0.1)
    x = radiator_opening(eng.coolant_c, p.thermostat_c, p.thermostat_band_k)
    assert 0.0 < x < 1.0  # the thermostat holds it inside its band
    g = p.conductance_to_air_w_per_k + p.radiator_conductance_w_per_k * x
    assert g * (eng.coolant_c - 20.0) == pytest.approx(heat_w, rel=1e-6)  # what comes in goes out
    assert eng.coolant_heat_j == 0.0  # heat_step alone books no heat in; heat_to_air_j has all that left
    assert eng.heat_to_air_j == pytest.approx(heat_w * (200.0 + 10000.0) - eng.heat_stored_j(20.0), rel=1e-9)


@pytest.fixture(scope="module")
def udds_runs():
    runs = {}
    for start in ("warm", "cold"):
        params = Params().with_overrides({"environment.start": start})
        sim = Simulator(params, load_cycle("udds"), soc0=0.7, dt_s=0.002)
        sim.run()
        runs[start] = sim
    return runs


def test_a_cold_start_on_udds_burns_more_than_a_warm_one_with_the_books_closed(udds_runs):
    warm, cold = udds_runs["warm"], udds_runs["cold"]
    assert cold.engine.fuel_g > 1.03 * warm.engine.fuel_g  # the figure (6 % at 25 C) is on the docs' model page
    assert cold.engine.fuel_g < 1.15 * warm.engine.fuel_g
    for sim in (warm, cold):
        e = sim.energy_ledger()
        assert abs(e["residual"]) < 1e-9 * e["fuel"]
        # the thermal split is booked where it happened and adds up to the losses that made it
        assert e["battery_heat_to_air"] + e["battery_heat_stored_delta"] == pytest.approx(e["battery_loss"], rel=1e-9)
        assert sim.engine.heat_to_air_j + e["engine_heat_stored_delta"] == pytest.approx(sim.engine.coolant_heat_j, rel=1e-9)
        assert e["engine_exhaust_heat"] > 0.0 and e["battery_heat_to_air"] > 0.0
    # the cold engine's warm-up is held in it: about C (T_end - T_air)
    e_cold = cold.energy_ledger()
    assert e_cold["engine_heat_stored_delta"] == pytest.approx(cold.params.engine.heat_capacity_j_per_k * (cold.engine.coolant_c - 25.0))
    assert cold.engine.coolant_c > 80.0  # warm by the end of the cycle
    assert warm.energy_ledger()["engine_heat_stored_delta"] < 0.05 * e_cold["engine_heat_stored_delta"]


def test_the_temperatures_are_on_the_bus_and_in_the_log(udds_runs):
    from sim_core.catalogue import UNITS
    cold = udds_runs["cold"]
    m = cold.measurement()
    assert m.battery_temperature_c == cold.battery.temperature_c and m.engine_coolant_c == cold.engine.coolant_c
    assert m.ambient_c == 25.0
    assert UNITS["battery_temperature_c"] == UNITS["engine_coolant_c"] == UNITS["ambient_c"] == "degC"


def test_a_live_change_of_the_air_cools_faster_and_books_nothing_as_retuned():
    sim = Simulator(Params(), load_cycle("arterial"), dt_s=0.005, kernel="python")
    sim.run(100.0)
    sim.prepare_params(sim.params.with_overrides({"environment.ambient_c": -10.0}))()
    assert sim.battery.k.ambient_c == sim.engine.k.ambient_c == sim.measurement().ambient_c == -10.0
    before = sim.battery.temperature_c
    sim.run()
    assert sim.battery.temperature_c < before  # the pack gives more heat to colder air than its losses make
    e = sim.energy_ledger()
    assert e["retuned"] == 0.0 and abs(e["residual"]) < 1e-9 * e["fuel"]


@pytest.mark.parametrize("start", ["cold", "warm"])
def test_both_kernels_agree_through_a_cold_morning(start):
    params = Params().with_overrides({"environment.start": start, "environment.ambient_c": -7.0,
                                      "battery.temperature_c": -7.0})
    runs = {k: Simulator(params, load_cycle("arterial"), dt_s=0.005, kernel=k) for k in ("python", "compiled")}
    for sim in runs.values():
        sim.run()
    a, b = runs["python"], runs["compiled"]
    for name in ("fuel_g", "coolant_c"):
        assert getattr(a.engine, name) == pytest.approx(getattr(b.engine, name), rel=1e-9), name
    for name in ("temperature_c", "soc", "heat_to_air_j"):
        assert getattr(a.battery, name) == pytest.approx(getattr(b.battery, name), rel=1e-9), name
    assert a.battery.temperature_c > -7.0  # the losses warm the pack a little on a cold morning

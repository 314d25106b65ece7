"""Long runs: ARTERIAL repeated, each strategy's SOC behaviour (the slow tests of the suite).

The fuzzy strategy runs at the default 1 ms step; the baselines at 2 ms to keep the suite
short (fuel at 1 ms and 0.5 ms agree within 1 %, see test_simulation)."""

import statistics

import pytest

from sim_core.cycles import load_cycle
from sim_core.history import History
from sim_core.simulator import Simulator

pytestmark = pytest.mark.slow  # servers, browsers, clusters or long runs: not in the quick subset

ARTERIAL = load_cycle("arterial")


def run(params, strategy, repeats, soc0, dt_s=0.002, history=False):
    p = params.with_overrides({"controller.strategy": strategy})
    sim = Simulator(p, ARTERIAL.repeated(repeats), soc0=soc0, dt_s=dt_s,
                    history=History(p.controller.step_s) if history else None)
    ends = []
    for k in range(repeats):
        sim.run((k + 1) * ARTERIAL.duration_s)
        ends.append(sim.battery.soc)
    return sim, ends


@pytest.fixture(scope="module")
def fuzzy_ten(default_params):
    return run(default_params, "fuzzy", 10, 0.7, dt_s=0.001, history=True)


def test_fuzzy_holds_soc_near_target_over_ten_arterials(fuzzy_ten):
    sim, ends = fuzzy_ten
    assert 0.65 <= sim.stats.soc_min and sim.stats.soc_max <= 0.75
    assert abs(ends[-1] - 0.7) <= 0.02
    assert sim.engine.fuel_g > 0 and abs(sim.energy_ledger()["residual"]) < 1e-11 * sim.engine.fuel_j


def test_fuzzy_apu_follows_demand(fuzzy_ten):
    sim, _ = fuzzy_ten
    h = sim.history.columns()
    rows = list(zip(h["demand_power_w"], h["apu_power_w"], h["battery_power_w"], h["engine_state"]))
    running = [r for r in rows if r[3] >= 2]
    assert statistics.correlation([r[0] for r in running], [r[1] for r in running]) > 0.8
    top = sorted(r[0] for r in rows)[int(0.9 * len(rows))]
    high = [r for r in rows if r[0] >= top]
    assert statistics.mean(r[1] for r in high) > 0.5 * top  # the APU carries most of a high demand
    assert statistics.mean(r[2] for r in high) > 0.0  # ... and the battery helps
    low_running = [r for r in running if 0.0 < r[0] < 4000.0]
    assert statistics.mean(r[1] for r in low_running) < 0.5 * statistics.mean(r[1] for r in high)  # backs off
    assert statistics.mean(r[2] for r in low_running) < 0.0  # the battery charges


@pytest.mark.parametrize("soc0", [0.55, 0.85])
def test_fuzzy_returns_to_target(default_params, soc0):
    _, ends = run(default_params, "fuzzy", 3, soc0)
    distances = [abs(e - 0.7) for e in [soc0] + ends]
    assert all(b < a for a, b in zip(distances, distances[1:3]))
    assert distances[-1] < 0.03


def test_thermostat_swings_across_its_band(default_params):
    sim, _ = run(default_params, "thermostat", 10, 0.7)
    assert sim.stats.soc_min < 0.41 and sim.stats.soc_max >= 0.79


@pytest.mark.parametrize("strategy, band", [("power-follower", (0.5, 0.75)), ("ecms", (0.65, 0.75))])
def test_baselines_are_charge_sustaining(default_params, strategy, band):
    sim, ends = run(default_params, strategy, 8, 0.7)
    assert band[0] <= sim.stats.soc_min and sim.stats.soc_max <= band[1]
    assert abs(ends[-1] - ends[-3]) < 0.01  # settled: little change over the last repeats
    assert sim.engine.fuel_g > 0

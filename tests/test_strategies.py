"""Strategies and the working-mode switch: unit checks (the long runs are in test_charge_sustaining)."""

import random

import pytest

from sim_core.errors import ParameterError
from sim_core.strategies.base import StrategyInputs
from sim_core.strategies.fuzzy import (DEFAULT_RULE_FILE, FuzzyParams, FuzzyStrategy, NoRuleFires, build_controller,
                                       evaluate_exact, mamdani, parse_rules)
from sim_core.strategies.power_follower import PowerFollower, PowerFollowerParams
from sim_core.strategies.thermostat import Thermostat, ThermostatParams


def inputs(soc=0.7, demand_w=10000.0, t=0.0, dt=0.01, apu_max=38000.0):
    u = StrategyInputs()
    u.soc, u.demand_power_w, u.time_s, u.dt_s, u.apu_power_max_w = soc, demand_w, t, dt, apu_max
    u.battery_discharge_limit_w, u.battery_charge_limit_w = 60000.0, 40000.0
    return u


@pytest.fixture(scope="module")
def fuzzy():
    return FuzzyStrategy(FuzzyParams())


def test_fuzzy_surface_matches_compute_at_random_points(fuzzy):
    system = build_controller(fuzzy.rule_base)
    rng = random.Random(7)
    worst = 0.0
    for _ in range(40):
        soc, demand = rng.uniform(0.3, 1.0), rng.uniform(-50.0, 70.0)
        exact = float(evaluate_exact(system, soc, demand))
        worst = max(worst, abs(fuzzy.surface(soc, demand) - exact))
    assert worst < 0.02 * 38.0  # within 2 % of the output range


@pytest.mark.parametrize("target, scale, demand_scale, output_scale", [(0.7, 1.0, 1.0, 1.0), (0.62, 2.3, 0.7, 1.4), (0.75, 1.5, 1.8, 0.8)])
def test_the_whole_grid_inference_is_scikit_fuzzys(target, scale, demand_scale, output_scale):
    """`mamdani` (the surface's inference, all points at once) against scikit-fuzzy's own
    compute(), point by point, at random inputs and at the universes' edges and beyond
    (clipped), for the default rule base and two others stretched every way."""
    rule_base = parse_rules(DEFAULT_RULE_FILE.read_text(), "rules", target, scale, demand_scale, output_scale)
    system = build_controller(rule_base)
    rng = random.Random(11)
    soc = [rng.uniform(0.0, 1.0) for _ in range(60)] + [0.0, 1.0, -0.2, 1.3, target]
    demand = [rng.uniform(-60.0, 80.0) * demand_scale for _ in range(60)] + [-60.0 * demand_scale, 80.0 * demand_scale, -500.0, 500.0, 0.0]
    fast = mamdani(rule_base, soc, demand)
    exact = [float(evaluate_exact(system, s, d)) for s, d in zip(soc, demand)]
    assert max(abs(a - b) for a, b in zip(fast, exact)) < 1e-9


def test_an_input_no_rule_covers_is_named():
    """SOC terms narrowed to 0.6 around 0.75: the lowest begins at SOC 0.15, so below it no rule
    fires (scikit-fuzzy has no output there either); the strategy names the parameter."""
    rule_base = parse_rules(DEFAULT_RULE_FILE.read_text(), "rules", 0.75, 0.6)
    with pytest.raises(NoRuleFires, match="SOC 0.094, demand 32.9 kW"):
        mamdani(rule_base, [0.5, 0.094], [8.0, 32.9])
    with pytest.raises(KeyError, match="apu_power_kw"):  # scikit-fuzzy has no output to give
        evaluate_exact(build_controller(rule_base), 0.094, 32.9)
    with pytest.raises(ParameterError) as refused:
        FuzzyStrategy(FuzzyParams(soc_target=0.75, membership_scale=0.6))
    assert refused.value.field == "fuzzy.membership_scale"


def test_fuzzy_holds_target_and_orders_soc_rows(fuzzy):
    at_target = fuzzy.apu_power_w(inputs(0.7, 16000.0))
    assert at_target == pytest.approx(15000.0, rel=0.15)  # the target row follows the demand
    assert fuzzy.apu_power_w(inputs(0.6, 16000.0)) > at_target > fuzzy.apu_power_w(inputs(0.8, 16000.0))
    assert fuzzy.apu_power_w(inputs(0.7, -20000.0)) < 2000.0  # regenerating at target: APU (nearly) off
    assert fuzzy.apu_power_w(inputs(0.4, -20000.0)) > 10000.0  # very low SOC: charge even while braking


def test_fuzzy_target_is_a_parameter():
    moved = FuzzyStrategy(FuzzyParams(soc_target=0.6))
    assert moved.apu_power_w(inputs(0.6, 16000.0)) == pytest.approx(FuzzyStrategy(FuzzyParams()).apu_power_w(inputs(0.7,
                                                                                                                    16000.0)), rel=0.05)


def _rules_with(old: str, new: str) -> str:
    text = DEFAULT_RULE_FILE.read_text()
    assert old in text
    return text.replace(old, new)


@pytest.mark.parametrize("old, new, where, why", [
    ('VL = ["M", "M", "H", "VH", "VH"]', 'VL = ["M", "M", "HUGE", "VH", "VH"]', "rules.VL", "unknown term 'HUGE'"),
    ('L  = ["L", "L", "M", "H", "VH"]', 'LOW = ["L", "L", "M", "H", "VH"]', "rules.LOW", "unknown term 'LOW' of soc"),
    ('columns = ["N", "Z", "S", "M", "B"]', 'columns = ["N", "Z", "S", "M", "X"]', "rules.columns", "unknown term 'X'"),
    ('B = ["trapmf", [16.0, 24.0, 80.0, 80.0]]', 'B = ["trapmf", [16.0, 24.0, 80.0, 95.0]]', "demand_power_kw.terms.B",
     "outside the universe"),
    ("[inputs.demand_power_kw", "[inputs.speed_kmh", "inputs.demand_power_kw", "missing input"),
    ('Z  = ["trimf",  [-8.0, 0.0, 8.0]]', 'Z  = ["gaussmf",  [0.0, 1.0]]', "apu_power_kw.terms.Z", "trimf"),
])
def test_bad_rule_file_is_named(old, new, where, why):
    with pytest.raises(ParameterError) as err:
        parse_rules(_rules_with(old, new), "rules.toml", 0.7, 1.0)
    assert where in str(err.value) and why in str(err.value)


def test_rule_file_loaded_from_path(tmp_path):
    (tmp_path / "r.toml").write_text(_rules_with('M  = ["Z", "Z", "L", "M", "H"]', 'M  = ["Z", "Z", "M", "M", "H"]'))
    s = FuzzyStrategy(FuzzyParams(rule_file="r.toml"), base_dir=str(tmp_path))
    assert s.apu_power_w(inputs(0.7, 6000.0)) > FuzzyStrategy(FuzzyParams()).apu_power_w(inputs(0.7, 6000.0))
    with pytest.raises(ParameterError, match="fuzzy.rule_file"):
        FuzzyStrategy(FuzzyParams(rule_file="absent.toml"), base_dir=str(tmp_path))


def test_thermostat_band():
    t = Thermostat(ThermostatParams(), 41000.0, 0.95)
    assert t.apu_power_w(inputs(0.6)) == 0.0
    assert t.apu_power_w(inputs(0.39)) == pytest.approx(0.5 * 41000.0 * 0.95)
    assert t.apu_power_w(inputs(0.6)) > 0.0  # stays on inside the band
    assert t.apu_power_w(inputs(0.8)) == 0.0


def test_power_follower_follows_with_rate_limits_and_clamps():
    pf = PowerFollower(PowerFollowerParams(light_load_off=False), 41000.0)  # ADVISOR's rules
    first = pf.apu_power_w(inputs(0.6, 15000.0))
    assert first == pytest.approx(2000.0 * 0.01)  # rate limited from 0
    for k in range(2000):
        out = pf.apu_power_w(inputs(0.6, 15000.0, t=k * 0.01))
    assert out == pytest.approx(15000.0, rel=1e-6)  # SOC at mid-band: no correction
    for k in range(2000):
        out = pf.apu_power_w(inputs(0.7, 0.0, t=k * 0.01))
    assert out == pytest.approx(0.15 * 41000.0)  # clamped to the minimum share
    assert pf.apu_power_w(inputs(0.85, 0.0, t=100.0)) == 0.0
    assert pf.apu_power_w(inputs(0.5, 20000.0, t=150.0)) == 0.0  # minimum off time of 90 s
    assert pf.apu_power_w(inputs(0.39, 20000.0, t=150.0)) > 0.0  # below soc_lo: on at once


def test_power_follower_light_load_off():
    pf = PowerFollower(PowerFollowerParams(), 41000.0)
    assert pf.apu_power_w(inputs(0.7, 0.0, t=0.0)) == 0.0  # above mid-band, target below the minimum
    assert pf.apu_power_w(inputs(0.7, 20000.0, t=50.0)) == 0.0  # minimum off time
    assert pf.apu_power_w(inputs(0.7, 20000.0, t=91.0)) > 0.0  # target above the minimum again
    pf = PowerFollower(PowerFollowerParams(), 41000.0)
    pf.apu_power_w(inputs(0.7, 0.0, t=0.0))
    assert pf.apu_power_w(inputs(0.58, 0.0, t=100.0)) > 0.0  # below mid-band


def test_power_follower_rejects_inverted_band():
    from sim_core.params import params_from_dict
    with pytest.raises(ParameterError, match="power_follower.soc_lo"):
        params_from_dict({"power_follower": {"soc_lo": 0.9}})


def test_ecms_trades_fuel_against_battery(default_params):
    from sim_core.blocks.controller import VehicleController
    ecms = VehicleController(default_params.with_overrides({"controller.strategy": "ecms"})).strategy
    low = ecms.apu_power_w(inputs(0.55, 15000.0))
    high = ecms.apu_power_w(inputs(0.85, 15000.0))
    assert low > high
    assert high == 0.0
    assert ecms.chemical_power_w(10000.0) > 10000.0 > ecms.chemical_power_w(-10000.0) * -1


def test_mode_hysteresis(default_params):
    from sim_core.blocks.controller import VehicleController, switch_engine
    from sim_core.signals import EngineReason
    c = VehicleController(default_params)
    switch_engine(c.s, c.k, c.diagnostics, 0.0, 5000.0, 0.7)
    assert c.engine_on and c.diagnostics.engine_reason == EngineReason.DEMAND
    switch_engine(c.s, c.k, c.diagnostics, 2.0, 0.0, 0.7)
    assert c.engine_on and c.diagnostics.engine_reason == EngineReason.MIN_ON_TIME
    switch_engine(c.s, c.k, c.diagnostics, 11.0, 2000.0, 0.7)
    assert c.engine_on  # between the thresholds it keeps running
    switch_engine(c.s, c.k, c.diagnostics, 12.0, 1000.0, 0.7)
    assert not c.engine_on
    switch_engine(c.s, c.k, c.diagnostics, 14.0, 5000.0, 0.7)
    assert not c.engine_on  # minimum off time
    switch_engine(c.s, c.k, c.diagnostics, 17.5, 5000.0, 0.7)
    assert c.engine_on
    switch_engine(c.s, c.k, c.diagnostics, 40.0, 0.0, 0.25)
    assert c.engine_on and c.diagnostics.engine_reason == EngineReason.LOW_SOC


@pytest.mark.parametrize("kernel", ["compiled", "python"])
def test_live_retunes_reuse_the_tables_they_replace_and_the_kernel_reads_the_new_ones(kernel):
    """A fuzzy slider dragged (a new surface each move) or the regen table retuned again and
    again: the controller's bank keeps its size (each new table takes the replaced one's
    place), and the kernel drives with the newest."""
    from sim_core.cycles import load_cycle
    from sim_core.params import Params
    from sim_core.simulator import Simulator
    sim = Simulator(Params(), load_cycle("arterial"), dt_s=0.005, kernel=kernel)
    sim.run(30.0)
    bank = sim.controller.bank
    sizes = []
    for i in range(6):
        scale = 1.0 + 0.05 * (i + 1)
        regen = [0.0, 0.5 - 0.02 * i, 0.8, 0.8]
        sim.prepare_params(sim.params.with_overrides({"fuzzy.membership_scale": scale,
                                                      "controller.regen_fraction": regen}))()
        sizes.append(len(bank.values))
        sim.run(sim.time_s + 5.0)
    assert len(set(sizes[1:])) == 1 and sizes[1] - sizes[0] <= 0, sizes  # bounded: at most two surfaces alive
    fuzzy = sim.controller.strategy
    fresh = FuzzyStrategy(FuzzyParams(membership_scale=1.3))
    u = StrategyInputs()
    u.soc, u.demand_power_w = 0.55, 12000.0
    assert fuzzy.apu_power_w(u) == pytest.approx(fresh.apu_power_w(u), rel=1e-12)  # the newest surface is read
    regen_at = int(sim.controller.k.regen_share)
    assert bank.values[regen_at + 2 + 4 + 1] == pytest.approx(0.5 - 0.02 * 5)  # the newest regen table


def test_distinct_rows_are_numpys_unique_rows():
    """The surface's grouping of equal strengths (`distinct_rows`, rows hashed in a compiled
    pass) is `np.unique(axis=0)`'s, but for the order of the groups: the same groups, each row
    in its own, on rows with many repeats, a single row, and -0.0 beside 0.0."""
    import numpy as np
    from sim_core.strategies.fuzzy import distinct_rows
    rng = np.random.default_rng(7)
    cases = [rng.integers(0, 3, size=(n, 4)).astype(float) for n in (1, 2, 50, 3000)]
    cases.append(np.array([[0.0, 1.0], [-0.0, 1.0], [0.5, 0.25], [0.0, 1.0]]))
    cases.append(rng.random((500, 5)).round(1))
    for rows in cases:
        distinct, each = distinct_rows(rows)
        unique, inverse = np.unique(rows, axis=0, return_inverse=True)
        assert np.array_equal(distinct[each], rows)  # each row stands for itself
        assert len(distinct) == len(unique)  # and no group twice
        order = np.lexsort(distinct.T[::-1])
        assert np.array_equal(distinct[order], unique)
        assert np.array_equal(np.argsort(order)[each], inverse.ravel())

"""The DP optimum: on a cycle small enough to enumerate, DP finds what brute force finds; its
path keeps every limit; its schedule replays in the forward model."""

import itertools

import numpy as np
import pytest

from sim_core.runspec import RunSpec
from sim_core.optimum import SwitchRules, _next_soc_exact, Battery1D, held_car, optimum, replay_strategy, solve
from sim_core.params import load_params

REPLAY_TOLERANCE = 0.005  # the replay's figure against the DP's (measured: +0.36 % on ARTERIAL)


def brute_force(params, demand, soc0, soc_final, levels, window):
    """Every control sequence of the DP's own controls, with its rules and battery model."""
    from sim_core.operating_line import OperatingLine
    line = OperatingLine.from_params(params)
    on = np.linspace(0.0, min(line.power_max_w, params.controller.apu_power_max_w), levels)
    powers = np.concatenate(([0.0], on))
    fuel = np.concatenate(([0.0], [line.fuel_rate_g_per_s(float(p)) for p in on]))
    engine = np.concatenate(([0], np.ones(levels, dtype=int)))
    grid = np.arange(round(window[0] / 0.001), round(window[1] / 0.001) + 1) * 0.001
    battery = Battery1D.from_params(params, grid)
    rules = SwitchRules(powers, engine, 1, 1.0, params.controller, np.zeros(len(powers)))
    best = np.inf
    for sequence in itertools.product(range(len(powers)), repeat=len(demand)):
        soc, e, tau, total = soc0, 0, 1, 0.0
        for t, c in enumerate(sequence):
            allowed = {move[0]: move[1] for move in rules.moves(e, tau)}
            if c not in allowed:
                break
            soc = float(_next_soc_exact(battery, soc, np.array([demand[t] - powers[c]]), 1.0)[0])
            if not (window[0] <= soc <= window[1]):
                break
            e, tau, total = int(engine[c]), allowed[c], total + fuel[c]
        else:
            if soc >= soc_final:
                best = min(best, total)
    return best


def test_dp_finds_the_brute_force_optimum_on_a_cycle_small_enough_to_enumerate():
    params = load_params().with_overrides({"controller.engine_min_on_s": 0.0, "controller.engine_min_off_s": 0.0})
    demand = np.array([30000.0, 25000.0, -15000.0, 20000.0, 35000.0])  # W on the bus, five 1 s stages
    soc0, soc_final, window = 0.7, 0.7, (0.69, 0.71)
    exact = brute_force(params, demand, soc0, soc_final, 4, window)
    assert np.isfinite(exact)
    dp = solve(params, demand, soc0=soc0, soc_final=soc_final, soc_window=window, soc_step=0.001, apu_levels=4,
               start_cost_g=0.0)
    assert dp["fuel_g"] == pytest.approx(exact, rel=1e-9), (dp["fuel_g"], exact)
    assert dp["soc_final"] >= soc_final


@pytest.mark.slow
def test_the_optimum_keeps_every_limit_and_beats_the_builtin_strategies():
    from shev_dash.studies.batch import run_batch
    from sim_core.cycles import load_cycle
    params = load_params()
    arterial = load_cycle("arterial")
    result = optimum(params, RunSpec(cycle=arterial))
    lo, hi = result["soc_window"]
    assert min(result["soc"]) >= lo and max(result["soc"]) <= hi and result["soc_final"] >= 0.7
    assert max(result["apu_power_w"]) <= params.controller.apu_power_max_w
    assert all(p == 0.0 for p, on in zip(result["apu_power_w"], result["engine_on"]) if not on)
    # the schedule replayed in the forward model: the controller's own switching, the shaft's
    # run-up at each level change and the 1 ms plant make it dearer than the DP's own figure,
    # by less than REPLAY_TOLERANCE
    replay = run_batch(RunSpec(), params, strategy=replay_strategy(result))
    assert result["fuel_g"] <= replay["fuel_corrected_g"] <= result["fuel_g"] * (1 + REPLAY_TOLERANCE)
    # every built-in strategy: the optimum from the same start to the same final SOC burns no
    # more than it does (the thermostat's engine stays off: both burn nothing); and at the
    # start's SOC (fuel corrected for the change of stored energy) the optimum's replay is no
    # worse, within the replay's tolerance; each optimum with the pack held at the run's mean
    # temperature (a run warms its pack a little: at 25 C the DP's battery would be worse)
    for strategy in ("fuzzy", "ecms", "power-follower", "thermostat"):
        run = run_batch(RunSpec(strategy=strategy), params)
        at_its_end = optimum(held_car(params, run["battery_temperature_mean_c"]), RunSpec(cycle=arterial), soc_final=run["soc_final"])
        assert at_its_end["fuel_g"] <= run["fuel_g"] and at_its_end["soc_final"] >= run["soc_final"], strategy
        assert replay["fuel_corrected_g"] <= run["fuel_corrected_g"] * (1 + REPLAY_TOLERANCE), strategy


@pytest.mark.slow
def test_a_written_schedule_replays_from_the_command_line(tmp_path, capsys):
    import json
    from shev_dash.cli import main
    schedule = tmp_path / "schedule.json"
    assert main(["optimum", "--cycle", "cbd", "--soc-window", "0.5,0.9", "--soc-step", "0.001", "--out", str(schedule),
                 "--json", "--no-cache"]) == 0  # a coarse grid: the replay path is under test, not the DP's precision
    # (--no-cache: solved here, whatever an earlier run left in the cache, so its parts can be timed)
    figures = json.loads(capsys.readouterr().out)
    took = figures["wall_time_s"]  # the wall time, with its parts: the optimum's includes its DP solve
    assert took["optimum"] >= figures["solve_s"] > 0.0 and took["replay"] > 0.0 and took["total"] >= took["optimum"]
    assert figures["soc_final"] >= 0.7 and figures["stages"] == len(json.loads(schedule.read_text())["apu_power_w"])
    assert main(["run", "--cycle", "cbd", "--strategy", f"optimum:{schedule}", "--json"]) == 0
    replay = json.loads(capsys.readouterr().out)
    assert replay["strategy"] == "schedule"
    assert replay["fuel_g"] == pytest.approx(figures["replay"]["fuel_g"], rel=1e-12)  # the same forward run
    assert main(["optimum", "--soc-window", "0.9,0.4"]) == 2 and "soc_window" in capsys.readouterr().err


@pytest.mark.slow
def test_a_tighter_soc_window_can_only_raise_the_optimum():
    """Nested windows share the grid's points (multiples of the SOC step): the tighter one
    only takes paths away. The loosest here does not bind, the tighter ones do. The DP is exact
    only to its grid (the cost-to-go is interpolated between SOC points, and the boundary
    lines move with the window): at the default step, 0.00025, a window that does not bind
    came out lower by 0.002 g (0.0015 %), inside the grid's own error (0.08 % from halving the
    step); this test runs at 0.0005 (half the time) and allows 0.01 %."""
    from sim_core.cycles import load_cycle
    from sim_core.optimum import bus_demand_w
    params = load_params()
    demand, _ = bus_demand_w(params, load_cycle("arterial"))
    fuel = [solve(params, demand, soc_window=window, soc_step=0.0005)["fuel_g"]
            for window in ((0.6, 0.8), (0.69, 0.71), (0.695, 0.705), (0.698, 0.702))]
    grid_resolution = 1e-4  # relative
    assert all(a <= b * (1 + grid_resolution) for a, b in zip(fuel, fuel[1:])), fuel
    assert fuel[3] > fuel[0] + 1.0  # a window of +-0.002 costs more than a gram on ARTERIAL
    with pytest.raises(Exception) as squeezed:  # +-0.001: a braking's regeneration alone leaves it
        solve(params, demand, soc_window=(0.699, 0.701))
    assert "no APU schedule" in str(squeezed.value)


@pytest.mark.slow
def test_the_optimum_belongs_to_the_car_is_cached_and_a_gap_has_its_sign(tmp_path, monkeypatch):
    """One optimum per car and cycle whatever strategy the set chooses; kept on disk, solved
    again when the car changes or the entry is damaged."""
    from sim_core.cycles import Cycle, load_cycle
    from sim_core.optimum import gap_to_optimum_pct
    monkeypatch.setenv("SHEV_DASH_CACHE_DIR", str(tmp_path))
    arterial = load_cycle("arterial")
    short = Cycle("first-80-s", arterial.time_s[:81], arterial.speed_kmh[:81], arterial.grade_pct[:81])
    params = load_params()
    first = optimum(params, RunSpec(cycle=short))
    assert first["cached"] is False and first["fuel_g"] > 0
    other_strategy = params.with_overrides({"controller.strategy": "thermostat", "thermostat.soc_on": 0.3})
    again = optimum(other_strategy, RunSpec(cycle=short))
    assert again["cached"] is True and again["fuel_g"] == first["fuel_g"]
    heavier = optimum(params, RunSpec(cycle=short, overrides={"vehicle.mass_kg": params.vehicle.mass_kg + 400.0}))
    assert heavier["cached"] is False and heavier["fuel_g"] > first["fuel_g"]
    for entry in (tmp_path / "optimum").glob("*.json"):
        entry.write_text("{not json")
    mended = optimum(params, RunSpec(cycle=short))
    assert mended["cached"] is False and mended["fuel_g"] == first["fuel_g"]
    assert gap_to_optimum_pct(101.0, 100.0) == pytest.approx(1.0)
    assert gap_to_optimum_pct(99.0, 100.0) == pytest.approx(-1.0)
    assert gap_to_optimum_pct(5.0, 0.0) is None


def test_the_dp_battery_is_the_battery_block_on_a_grid_of_soc_power_and_temperature():
    """`Battery1D.next_soc` (the DP's stage) and `Battery.step` (the forward model) agree to
    rounding at every grid point, discharge and charge, cold and warm; where the block cannot
    deliver the power, or the BMS limits forbid it, the DP says NaN."""
    from dataclasses import replace
    from sim_core.blocks.battery import Battery
    base = load_params()
    soc_grid = np.linspace(0.3, 0.9, 7)
    powers_w = np.array([-40000.0, -12000.0, -500.0, 0.0, 800.0, 15000.0, 45000.0, 400000.0])
    checked = forbidden = 0
    for temperature_c in (-10.0, 25.0, 45.0):
        params = replace(base, battery=replace(base.battery, temperature_c=temperature_c))
        dp = Battery1D.from_params(params, soc_grid)
        for i, soc in enumerate(soc_grid):
            got = dp.next_soc(np.full(len(powers_w), i), powers_w, 1.0)
            for power_w, dp_soc in zip(powers_w, got):
                block = Battery(params.battery, float(soc), params.map_data("battery"))
                block.refresh_limits()
                allowed = -block.s.charge_limit_w <= power_w <= block.s.discharge_limit_w
                if not allowed:
                    assert np.isnan(dp_soc), (temperature_c, soc, power_w)
                    forbidden += 1
                    continue
                block.step(float(power_w), 1.0)
                assert dp_soc == pytest.approx(block.s.soc, rel=0, abs=1e-15), (temperature_c, soc, power_w)
                checked += 1
    assert checked > 100 and forbidden > 0  # both branches were exercised


def test_the_dp_switching_rules_are_the_controllers_switch_engine():
    """The DP's moves come from the controller's own `switch_engine`; they are its rules as the
    controller's docstring states them, from every engine state and time since the last switch:
    a running engine runs at any level while its minimum on time lasts, then at a level at or
    above the stop threshold, or stops; a stopped engine stays stopped for its minimum off time,
    then starts at a level at or above the start threshold, paying its start."""
    import math
    params = load_params()
    p = params.controller
    step_s = 1.0
    levels = np.array([500.0, 1000.0, 1499.0, 1500.0, 2999.0, 3000.0, 12000.0, 38000.0])
    assert p.engine_off_power_w in levels and p.engine_on_power_w in levels  # both thresholds met exactly
    powers = np.concatenate(([0.0], levels))
    engine = np.concatenate(([0], np.ones(len(levels), dtype=int)))
    start_g = np.concatenate(([0.0], np.arange(1.0, len(levels) + 1)))
    min_on, min_off = (int(math.ceil(s / step_s - 1e-9)) for s in (p.engine_min_on_s, p.engine_min_off_s))
    rules = SwitchRules(powers, engine, max(min_on, min_off, 1), step_s, p, start_g)
    on_levels = set(range(1, len(powers)))
    for tau in range(rules.cap + 1):
        running = {c: (after, extra) for c, after, extra in rules.moves(1, tau)}
        stopped = {c: (after, extra) for c, after, extra in rules.moves(0, tau)}
        later = min(tau + 1, rules.cap)
        if tau < min_on:
            assert running == {c: (later, 0.0) for c in on_levels}, tau
        else:
            kept = {c for c in on_levels if powers[c] >= p.engine_off_power_w}
            assert running == {**{c: (later, 0.0) for c in kept}, 0: (1, 0.0)}, tau
        if tau < min_off:
            assert stopped == {0: (later, 0.0)}, tau
        else:
            starts = {c for c in on_levels if powers[c] >= p.engine_on_power_w}
            assert stopped == {0: (later, 0.0), **{c: (1, start_g[c]) for c in starts}}, tau
    assert rules.cap >= 5 and min_on >= 1 and min_off >= 1  # the minimum on and off times were crossed


def test_the_dp_refuses_a_window_where_the_controller_would_force_the_engine_on():
    from sim_core.errors import ParameterError
    params = load_params()
    low = params.controller.soc_force_on - 0.05
    with pytest.raises(ParameterError) as refused:
        solve(params, np.array([10000.0] * 5), soc0=0.5, soc_final=0.5, soc_window=(low, 0.9))
    assert refused.value.field == "soc_window"

"""The compiled kernel and the interpreted one are the same model: same answers, same books,
the same live changes; and a strategy written in Python still drives a compiled plant."""

import math
from pathlib import Path

import pytest

from sim_core.cycles import load_cycle
from sim_core.errors import ParameterError
from sim_core.params import load_params
from sim_core.simulator import Simulator
from sim_core.strategies import names

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

STRATEGIES = ("fuzzy", "thermostat", "power-follower", "ecms")


def finish(params, cycle, kernel, **kw):
    sim = Simulator(params, cycle, kernel=kernel, **kw)
    sim.run()
    return sim


def figures(sim):
    e = sim.energy_ledger()
    return {"fuel_g": sim.engine.fuel_g, "soc": sim.battery.soc, "distance_m": sim.vehicle.distance_m,
            "residual_share": abs(e["residual"]) / (e["fuel"] + max(e["battery_out"], 0.0))}


def test_every_built_in_strategy_is_compiled():
    assert set(STRATEGIES) <= set(names())
    for name in STRATEGIES:
        sim = Simulator(load_params().with_overrides({"controller.strategy": name}), load_cycle("arterial"))
        assert sim._controller_inside, name  # the controller runs inside the compiled loop


@pytest.mark.slow
@pytest.mark.parametrize("cycle, dt_s", [("arterial", 0.001), ("cbd", 0.005), ("commuter", 0.005)])
def test_compiled_and_interpreted_kernels_agree(cycle, dt_s):
    """Every built-in strategy on each SAE J1376 phase; ARTERIAL at the 1 ms plant step the
    figures are quoted at, the other two at 5 ms (the interpreted kernel's time cut to a fifth;
    the two kernels are compared step for step at whichever step they share)."""
    drive = load_cycle(cycle)
    for name in STRATEGIES:
        params = load_params().with_overrides({"controller.strategy": name})
        compiled, python = (figures(finish(params, drive, k, dt_s=dt_s)) for k in ("compiled", "python"))
        for key in ("fuel_g", "soc", "distance_m"):
            assert compiled[key] == pytest.approx(python[key], rel=1e-6, abs=1e-9), (cycle, name, key)
        assert compiled["residual_share"] < 1e-9 and python["residual_share"] < 1e-9, (cycle, name)
        assert compiled["distance_m"] > 1000.0  # the car drove the cycle


def test_live_changes_and_manual_pedals_act_the_same_on_both_kernels():
    base = load_params().with_overrides({"controller.strategy": "thermostat"})
    runs = {}
    for kernel in ("compiled", "python"):
        sim = Simulator(base, None, driver_mode="manual", kernel=kernel, soc0=0.45)
        sim.set_pedals(0.3, 0.0)
        sim.run(40.0)
        changed = base.with_overrides({"vehicle.mass_kg": 1800.0, "thermostat.soc_on": 0.5,
                                       "vehicle.grade_offset_pct": 3.0, "battery.temperature_c": 0.0})
        sim.prepare_params(changed)()
        sim.set_pedals(0.0, 0.4)
        sim.run(60.0)
        runs[kernel] = (figures(sim), sim.engine.starts, sim.params.vehicle.mass_kg)
    compiled, python = runs["compiled"], runs["python"]
    assert compiled[1] == python[1] >= 1 and compiled[2] == 1800.0
    for key in ("fuel_g", "soc", "distance_m"):
        assert compiled[0][key] == pytest.approx(python[0][key], rel=1e-9), key
    assert compiled[0]["fuel_g"] > 0.0  # the lower soc_on started the engine


@pytest.mark.slow
def test_a_python_strategy_drives_the_compiled_plant():
    from sim_core.strategies import registry
    saved = dict(registry._REGISTRY)
    try:
        registry.load_file(f"{EXAMPLES}/strategies/soc_hold.py:SocHold")  # wherever pytest is run from
        params = load_params().with_overrides({"controller.strategy": "soc-hold"})
        sims = {k: finish(params, load_cycle("arterial"), k) for k in ("compiled", "python")}
    finally:
        registry._REGISTRY.clear()
        registry._REGISTRY.update(saved)
    assert not sims["compiled"]._controller_inside  # called from Python at each control step
    a, b = figures(sims["compiled"]), figures(sims["python"])
    assert a["fuel_g"] == pytest.approx(b["fuel_g"], rel=1e-9) and a["fuel_g"] > 0.0
    assert math.isclose(a["soc"], b["soc"], rel_tol=1e-9) and a["residual_share"] < 1e-9


def test_a_replayed_schedule_runs_inside_the_compiled_controller_as_interpreted():
    """A schedule (the optimum's replay) is a strategy object given to the built-in controller:
    compiled in, on either kernel the same run; the same object handed to a controller built
    for the other kernel is called from Python, and drives the same car."""
    from sim_core.blocks.controller import VehicleController
    from sim_core.strategies.schedule import ScheduleStrategy
    params = load_params()
    schedule = ScheduleStrategy(1.0, [0.0] * 5 + [9000.0] * 40 + [0.0] * 20 + [16000.0] * 60)
    drive = load_cycle("arterial")
    sims = {k: finish(params, drive, k, strategy=schedule, soc0=0.5, dt_s=0.01) for k in ("compiled", "python")}
    outside = finish(params, drive, "compiled", soc0=0.5, dt_s=0.01, controller=VehicleController(params, strategy=schedule))
    assert sims["compiled"]._controller_inside and not outside._controller_inside
    assert sims["compiled"].controller.strategy.name == "schedule"
    a, b, c = (figures(s) for s in (sims["compiled"], sims["python"], outside))
    for key in ("fuel_g", "soc", "distance_m"):
        assert a[key] == pytest.approx(b[key], rel=1e-9) and a[key] == pytest.approx(c[key], rel=1e-9), key
    assert a["fuel_g"] > 10.0 and a["residual_share"] < 1e-9  # the schedule ran the engine
    with pytest.raises(ParameterError, match="strategy"):
        Simulator(params, drive, strategy=schedule, controller=VehicleController(params))


@pytest.mark.slow
def test_the_compiled_loop_runs_interpreted_for_a_debugger():
    """NUMBA_DISABLE_JIT=1: the compiled kernel's own loop, in Python (slow; a few seconds here)."""
    import json
    import os
    import subprocess
    import sys
    code = ("import json; from sim_core.params import load_params; from sim_core.cycles import load_cycle; "
            "from sim_core.simulator import Simulator; "
            "s = Simulator(load_params().with_overrides({'controller.strategy': 'thermostat'}), load_cycle('arterial'), "
            "soc0=0.35, dt_s=0.01); s.run(20.0); print(json.dumps([s.engine.fuel_g, s.battery.soc, s.vehicle.distance_m]))")
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300, check=True)
    interpreted = json.loads(out.stdout)
    sim = Simulator(load_params().with_overrides({"controller.strategy": "thermostat"}), load_cycle("arterial"),
                    soc0=0.35, dt_s=0.01)
    sim.run(20.0)
    assert interpreted == pytest.approx([sim.engine.fuel_g, sim.battery.soc, sim.vehicle.distance_m], rel=1e-9)
    assert interpreted[0] > 0.0  # the engine ran (SOC below soc_on): the loop stepped the whole model


def test_the_first_build_on_a_machine_is_announced(tmp_path, monkeypatch, default_params):
    """An empty cache: a notice naming where the code will be kept; once the kernel is built
    (compiled or loaded from the cache), none."""
    import numba
    from sim_core.compiled import first_build_notice
    Simulator(default_params, load_cycle("arterial"), kernel="compiled").run(1.0)
    assert first_build_notice() is None
    monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path))
    assert str(tmp_path) in first_build_notice() and "compiling the model" in first_build_notice()


@pytest.mark.parametrize("strategy", ["fuzzy", "ecms"])
def test_the_control_sequence_is_the_same_inside_the_loop_and_out(strategy):
    """One sequence (`simulator.drive`): the same strategy compiled in, or handed back to Python
    at each control period (CONTROLLER_DUE: a strategy object given to the controller runs in
    Python), drives the same run to the last digits."""
    from sim_core.blocks.controller import VehicleController
    params = load_params().with_overrides({"controller.strategy": strategy})
    inside = Simulator(params, load_cycle("arterial"))
    controller = VehicleController(params, True)
    outside = Simulator(params, load_cycle("arterial"),
                        controller=VehicleController(params, True, strategy=controller.strategy))
    assert inside._controller_inside and not outside._controller_inside
    for sim in (inside, outside):
        sim.run(120.0)
    a, b = figures(inside), figures(outside)
    assert a["fuel_g"] > 0.0 and a["distance_m"] > 500.0
    for key in ("fuel_g", "soc", "distance_m"):
        assert b[key] == pytest.approx(a[key], rel=1e-12, abs=1e-12), key
    assert outside.stats.control_steps == inside.stats.control_steps == 12000.0  # each period opened once


def test_a_compiled_strategy_is_called_by_its_declaration():
    """A built-in strategy's registration names its kernel; that gives it its code, its members
    of the control group and its branch of the dispatch, which hands it what its parameters name."""
    from sim_core.loop import CONTROL
    from sim_core.strategies import get
    from sim_core.strategies.kernels import COMPILED_STRATEGIES, _dispatch_source
    from sim_core.strategies.schedule import SCHEDULE_KERNEL
    # the named ones in the order registered, then the schedule (given to a controller as an object)
    assert COMPILED_STRATEGIES == tuple(get(name).kernel for name in STRATEGIES) + (SCHEDULE_KERNEL,)
    for code, kernel in enumerate(COMPILED_STRATEGIES[:-1]):
        sim = Simulator(load_params().with_overrides({"controller.strategy": kernel.slot.replace("_", "-")}),
                        load_cycle("arterial"))
        assert sim.controller.k.strategy_code == code and sim._controller_inside
        assert f"{kernel.slot}_constants" in CONTROL.members
        assert (f"{kernel.slot}_state" in CONTROL.members) == (kernel.state is not None)
    source, _ = _dispatch_source(COMPILED_STRATEGIES)
    assert "apu_power_w_3(control.ecms_state, control.ecms_constants, control.battery_model," in source

    def wrong(s, k, soc):
        return 0.0
    from sim_core.strategies.base import StrategyKernel
    with pytest.raises(TypeError, match="soc"):
        _dispatch_source(COMPILED_STRATEGIES + (StrategyKernel("wrong", None, COMPILED_STRATEGIES[0].constants, wrong),))


def test_a_record_moved_into_its_group_shares_the_kernels_memory():
    from sim_core.kernel import RecordGroup, RecordSpec
    a, b = RecordSpec("A", ("x", "y")), RecordSpec("B", ("z",))
    group = RecordGroup("G", {"first": a, "second": b})
    record = a.new(True, x=1.5, y=2.5)
    view, array = group.assemble(True, first=record)
    assert array.dtype.names == ("first", "second") and array[0]["first"]["y"] == 2.5  # the values came along
    record.x = 7.0
    assert array[0]["first"]["x"] == 7.0  # the block's record writes the kernel's memory
    array[0]["first"]["y"] = -1.0
    assert record.y == -1.0 and view.first is record and view.second.z == 0.0  # and reads it; a blank for the other
    interpreted, same = group.assemble(False, first=a.new(False))
    assert interpreted is same and interpreted.second.z == 0.0
    with pytest.raises(TypeError, match="third"):
        group.assemble(False, third=b.new(False))

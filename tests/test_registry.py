"""The open strategy registry and the controller interface: a strategy or a whole controller
from outside the package takes the built-in one's place without an edit to the package."""

import json
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from sim_core.blocks.controller import VehicleController
from sim_core.cycles import load_cycle
from sim_core.errors import ModelError, ParameterError
from sim_core.params import SECTIONS, params_from_dict
from sim_core.signals import COMMAND, ControlCommand, ControlDiagnostics, Mode
from sim_core.simulator import Simulator
from sim_core.strategies import names, registry

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "strategies" / "soc_hold.py"


@pytest.fixture
def clean_registry():
    """Strategies a test registers are gone after it (the table is process-wide)."""
    saved = dict(registry._REGISTRY)
    yield
    registry._REGISTRY.clear()
    registry._REGISTRY.update(saved)


def shev(*args, env=None, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "shev_dash", *args], capture_output=True, text=True, cwd=cwd, env=env)


@pytest.mark.slow
def test_a_strategy_from_a_file_drives_the_car_without_editing_the_package():
    proc = shev("run", "--strategy", f"{EXAMPLE}:SocHold", "--set", "soc_hold.soc_target=0.65", "--soc0", "0.7",
                "--json")
    assert proc.returncode == 0, proc.stderr
    s = json.loads(proc.stdout)
    assert s["strategy"] == "soc-hold"
    assert s["params"]["soc_hold"] == {"soc_target": 0.65, "gain_w": 200000.0, "min_power_w": 4000.0}
    assert s["soc_final"] == pytest.approx(0.65, abs=0.02)  # it holds its own target, not the fuzzy one's 0.7
    assert s["energy_balance_error_pct"] < 1e-9
    listing = shev("params", "--strategy", f"{EXAMPLE}:SocHold")
    assert "[soc_hold]" in listing.stdout and "APU power per unit of SOC error" in listing.stdout


@pytest.mark.parametrize("source, where, what", [
    ("class Broken:\n    name = 'broken'\n    def apu_power_w(self, u)\n        return 0.0\n", ":3", "SyntaxError"),
    ("import no_such_module_here\n", ":1", "ModuleNotFoundError"),
    ("class Broken:\n    name = 'broken'\n    def apu_power_w(self, u):\n        return 0.0\n", "", "needs a method reset()"),
])
def test_a_broken_file_is_named_with_its_line(tmp_path, source, where, what):
    path = tmp_path / "broken.py"
    path.write_text(source)
    proc = shev("run", "--strategy", f"{path}:Broken")
    assert proc.returncode == 2
    assert f"{path}{where}" in proc.stderr and what in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.slow
def test_a_strategy_that_fails_mid_run_stops_the_run_naming_its_line(tmp_path):
    path = tmp_path / "late.py"
    path.write_text(textwrap.dedent("""\
        class Late:
            name = "late"
            def reset(self):
                pass
            def apu_power_w(self, u):
                if u.time_s > 20.0:
                    return 1.0 / 0.0
                return 0.0
        """))
    log = tmp_path / "late.csv"
    proc = shev("run", "--strategy", f"{path}:Late", "--log", str(log))
    assert proc.returncode == 1
    assert f"{path}:7: ZeroDivisionError" in proc.stderr and "Traceback" not in proc.stderr
    assert log.exists()  # stopped cleanly, the log so far kept


def test_a_strategy_answering_nan_is_refused_by_name(clean_registry, tmp_path):
    path = tmp_path / "nan.py"
    path.write_text("class NotANumber:\n    name = 'nan-rule'\n    def reset(self): pass\n"
                    "    def apu_power_w(self, u): return float('nan')\n")
    registry.load_file(f"{path}:NotANumber")
    params = params_from_dict({"controller": {"strategy": "nan-rule"}})
    sim = Simulator(params, load_cycle("arterial"))
    with pytest.raises(ModelError, match=r"nan-rule .*apu_power_w returned nan"):
        sim.run(1.0)


@pytest.mark.slow
def test_an_installed_package_adds_a_strategy_by_entry_point(tmp_path):
    (tmp_path / "my_rules.py").write_text(EXAMPLE.read_text().replace('name = "soc-hold"', 'name = "packaged-hold"'))
    dist = tmp_path / "my_rules-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: my-rules\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text("[shev_dash.strategies]\npackaged-hold = my_rules:SocHold\n")
    env = {"PATH": "/usr/bin:/bin", "PYTHONPATH": f"{tmp_path}:{ROOT}"}
    proc = shev("run", "--strategy", "packaged-hold", "--dt", "0.01", "--json", env=env)
    assert proc.returncode == 0, proc.stderr
    s = json.loads(proc.stdout)
    assert s["strategy"] == "packaged-hold" and "packaged_hold" in s["params"]


def test_a_registered_strategy_brings_its_section_and_takes_live_changes(clean_registry):
    info = registry.load_file(f"{EXAMPLE}:SocHold")
    assert "soc_hold" in SECTIONS and "soc-hold" in names() and info.tuning  # sliders from its live fields
    params = params_from_dict({"controller": {"strategy": "soc-hold"}, "soc_hold": {"gain_w": 1e5}})
    sim = Simulator(params, load_cycle("arterial"))
    sim.run(30.0)
    strategy = sim.controller.strategy
    sim.prepare_params(params.with_overrides({"soc_hold.soc_target": 0.6}))()
    assert sim.controller.strategy is strategy  # retuned in place (it has `retune`), not rebuilt
    assert strategy.inner.p.soc_target == 0.6 and strategy.inner.p.gain_w == 1e5
    with pytest.raises(ParameterError, match="soc_hold.gain_w: must be <= 2000000.0"):
        params.with_overrides({"soc_hold.gain_w": 5e6})


class CruiseController:
    """A controller that is not the built-in one: constant motor torque, APU always off."""

    step_s = 0.01

    def __init__(self, torque_nm: float):
        self.torque_nm = torque_nm
        self.cmd = ControlCommand()
        self.diagnostics = ControlDiagnostics()
        self.seen = []

    def update(self, time_s, driver, measurement):
        self.seen.append((time_s, measurement.vehicle_speed_mps, measurement.soc))
        self.cmd.motor_torque_cmd_nm = self.torque_nm
        return self.cmd

    def reset(self):
        pass


def test_any_controller_can_drive_the_plant_through_the_bus(default_params):
    controller = CruiseController(40.0)
    sim = Simulator(default_params, None, driver_mode="manual", controller=controller)
    sim.run(20.0)
    times = [t for t, _, _ in controller.seen]
    assert len(times) == 2000 and times[1] - times[0] == pytest.approx(0.01)  # called at its own step
    assert controller.seen[-1][1] > 5.0 and sim.engine.fuel_g == 0.0  # it drives, on the battery alone
    assert controller.seen[-1][2] < 0.7
    e = sim.energy_ledger()
    assert abs(e["residual"]) < 1e-9 * e["battery_out"]  # the books close whoever controls
    with pytest.raises(ParameterError, match="controller.apu_power_max_w: the controller in use takes no live"):
        sim.prepare_params(default_params.with_overrides({"controller.apu_power_max_w": 20000.0}))


def test_the_built_in_controller_uses_its_own_models_never_the_plants(default_params):
    sim = Simulator(default_params.with_overrides({"controller.strategy": "ecms"}), load_cycle("arterial"))
    c = sim.controller
    assert isinstance(c, VehicleController)
    assert c.motor_model is not sim.motor and c.battery_model is not sim.battery
    assert c.strategy.battery is c.battery_model
    sim.run(60.0)
    assert c.battery_model.soc == pytest.approx(sim.battery.soc, abs=1e-3)  # placed at the measured SOC
    assert sim.diagnostics.mode in tuple(Mode) and type(sim.cmd) in (COMMAND.python_type, COMMAND.array_type)
    assert not hasattr(sim.cmd, "mode") and math.isfinite(sim.diagnostics.demand_power_w)

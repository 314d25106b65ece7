import json

import pytest

from sim_core.errors import ParameterError
from sim_core.params import Params, dump_toml, load_params, params_from_dict, parse_override


def test_default_file_equals_documented_defaults():
    assert load_params().to_dict() == Params().to_dict()


def test_round_trip_and_idempotence(tmp_path):
    p = load_params()
    path = tmp_path / "car.toml"
    path.write_text(dump_toml(p))
    again = load_params(path)
    assert again.to_dict() == p.to_dict()
    assert load_params(path).to_dict() == again.to_dict()


@pytest.mark.parametrize("data, field, why", [
    ({"vehicle": {"mass_kg": -3}}, "vehicle.mass_kg", "must be > 0"),
    ({"vehicle": {"mass_kg": "heavy"}}, "vehicle.mass_kg", "must be a number"),
    ({"vehicle": {"mass_kg": float("nan")}}, "vehicle.mass_kg", "finite"),
    ({"vehicle": {"mass": 1}}, "vehicle.mass", "unknown parameter"),
    ({"wheels": {}}, "wheels", "unknown section"),
    ({"battery": {"module_count": 2.5}}, "battery.module_count", "whole number"),
    ({"controller": {"strategy": "magic"}}, "controller.strategy", "must be one of"),
    ({"controller": {"regen_fraction": [0, 0.5]}}, "controller.regen_fraction", "has 2 values"),
    ({"controller": {"regen_speed_kmh": [0, 20, 10, 30]}}, "controller.regen_speed_kmh[2]", "increase"),
    ({"thermostat": {"soc_on": 0.9}}, "thermostat.soc_on", "below soc_off"),
    ({"engine": {"friction_mep_kpa": [1, 2]}}, "engine.friction_mep_kpa", "three"),
])
def test_bad_values_name_the_field(data, field, why):
    with pytest.raises(ParameterError) as err:
        params_from_dict(data)
    assert err.value.field.startswith(field) and why in str(err.value)


def test_overrides():
    p = load_params().with_overrides(dict([parse_override("vehicle.mass_kg=1500"), parse_override("controller.strategy=thermostat")]))
    assert p.vehicle.mass_kg == 1500.0
    with pytest.raises(ParameterError, match="vehicle.mass_kg"):
        parse_override("vehicle.mass_kg=-1")
    with pytest.raises(ParameterError, match="nope.x"):
        parse_override("nope.x=1")
    with pytest.raises(ParameterError, match="section.key=value"):
        parse_override("vehicle.mass_kg")


def test_bad_toml_and_missing_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[vehicle\nmass_kg = 1")
    with pytest.raises(ParameterError, match="not valid TOML"):
        load_params(bad)
    with pytest.raises(ParameterError, match="file not found"):
        load_params(tmp_path / "missing.toml")


def test_measured_motor_map_loads_from_file(tmp_path):
    from sim_core.blocks.motor import Motor
    speeds = [0.0, 500.0, 1000.0]
    torques = [-200.0, 0.0, 200.0]
    (tmp_path / "mot.json").write_text(json.dumps({"speed_radps": speeds, "torque_nm": torques,
                                                   "efficiency": [[0.9] * 3] * 3}))
    (tmp_path / "car.toml").write_text('[motor]\nmap_file = "mot.json"\n')
    p = load_params(tmp_path / "car.toml")
    mot = Motor(p.motor, p.map_data("motor"))
    assert mot.loss_map(500.0, 200.0) == pytest.approx(500 * 200 * (1 / 0.9 - 1))
    assert mot.loss_map(0.0, 200.0) == pytest.approx(mot.loss_map(500.0, 200.0))


def test_bad_map_file_named(tmp_path):
    (tmp_path / "mot.json").write_text(json.dumps({"speed_radps": [0, 1], "torque_nm": [0, 1]}))
    (tmp_path / "car.toml").write_text('[motor]\nmap_file = "mot.json"\n')
    with pytest.raises(ParameterError, match="motor.map_file: efficiency"):
        load_params(tmp_path / "car.toml").map_data("motor")
    (tmp_path / "car2.toml").write_text('[motor]\nmap_file = "absent.json"\n')
    with pytest.raises(ParameterError, match="file not found"):
        load_params(tmp_path / "car2.toml").map_data("motor")

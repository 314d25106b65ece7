"""The parametric default maps against ADVISOR's series-hybrid components (skips without them)."""

import json

import pytest

from sim_core.blocks.battery import Battery
from sim_core.blocks.engine import Engine
from sim_core.blocks.generator import GeneratorShaft
from sim_core.blocks.motor import Motor, max_torque_nm
from sim_core.operating_line import OperatingLine


def load(reference_dir, name):
    return json.loads((reference_dir / "components" / f"{name}.json").read_text())


def test_engine_against_reference(reference_dir, default_params):
    fc = load(reference_dir, "fc")
    eng = Engine(default_params.engine)
    ref_best = max(max(row) for row in fc["fc_eff_map_derived"])
    ours_best = max(eng.efficiency(t, w) for w in range(105, 597, 5) for t in range(1, 82) if t <= eng.max_torque_nm(w))
    assert ours_best == pytest.approx(ref_best, abs=0.01)
    peak = max(eng.max_torque_nm(w) * w for w in range(105, 597))
    assert peak == pytest.approx(fc["fc_max_pwr_kW_derived"] * 1000, rel=0.02)
    for w, t in zip(fc["fc_map_spd_rad_s"], fc["fc_max_trq_Nm"]):
        assert eng.max_torque_nm(w) == pytest.approx(t, rel=0.10), f"full-load torque at {w} rad/s"


def test_motor_against_reference(reference_dir, default_params):
    mc = load(reference_dir, "mc")
    mot = Motor(default_params.motor)

    def eff(w, t):
        return t * w / (t * w + mot.loss_map(w, t))

    ours_best = max(eff(w, t) for w in range(10, 1047, 10) for t in range(2, 272, 2) if t <= max_torque_nm(default_params.motor, w))
    assert ours_best == pytest.approx(max(max(r) for r in mc["mc_eff_map"]), abs=0.02)
    for w, t in zip(mc["mc_map_spd_rad_s"], mc["mc_max_trq_Nm"]):
        assert max_torque_nm(default_params.motor, w) == pytest.approx(t, rel=0.02)
    diffs = [abs(eff(w, t) - mc["mc_eff_map"][i][j]) for i, w in enumerate(mc["mc_map_spd_rad_s"])
             for j, t in enumerate(mc["mc_map_trq_Nm"]) if w > 0 and 0 < t <= mc["mc_max_trq_Nm"][i]]
    assert sum(diffs) / len(diffs) < 0.05


def test_battery_against_reference(reference_dir, default_params):
    ess = load(reference_dir, "ess")
    for soc, ocv, r_dis in zip(ess["ess_soc"], ess["pack_voc_V_derived"], ess["pack_r_dis_ohm_derived"]):
        bat = Battery(default_params.battery, soc)
        assert bat.ocv_v == pytest.approx(ocv, abs=0.05 * 25)  # 0.05 V per module
        if soc >= 0.3:
            assert bat.r_discharge_ohm == pytest.approx(r_dis, rel=0.25)


def test_operating_line_reaches_peak_power(reference_dir, default_params):
    locus = load(reference_dir, "control_locus_derived")
    eng = Engine(default_params.engine)
    line = OperatingLine(eng, GeneratorShaft(default_params.generator, default_params.engine.inertia_kg_m2))
    assert line.power_max_w == pytest.approx(locus["genset_max_pwr_W"] * default_params.generator.efficiency, rel=0.02)
    speeds = [line.speed(p) for p in line.powers_w]
    assert all(b >= a for a, b in zip(speeds, speeds[1:]))

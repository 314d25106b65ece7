import math

import pytest

from sim_core.blocks.battery import (Battery, BatteryParams, arrhenius_factor, charge_power_limit_w,
                                     discharge_power_limit_w, rint_current_a)
from sim_core.errors import ParameterError


def test_rint_current_solves_power_equation():
    ocv, r = 300.0, 0.3
    for power in (20000.0, -15000.0, 0.0):
        i = rint_current_a(ocv, r, power)
        assert (ocv - r * i) * i == pytest.approx(power, rel=1e-9, abs=1e-9)
    assert rint_current_a(300.0, 0.3, 20000.0) > 0.0 > rint_current_a(300.0, 0.3, -20000.0)


def test_rint_beyond_matched_load_has_no_current_and_the_battery_refuses_it():
    assert math.isnan(rint_current_a(300.0, 0.3, 300.0 ** 2 / (4 * 0.3) * 1.01))
    assert rint_current_a(300.0, 0.3, 300.0 ** 2 / (4 * 0.3)) == pytest.approx(500.0)  # matched load: I = Voc / 2R
    bat = Battery(BatteryParams(), 0.7)
    with pytest.raises(ValueError, match="cannot deliver"):
        bat.step(bat.ocv_v ** 2 / (4 * bat.r_discharge_ohm) * 1.01, 0.001)


def test_power_limits_at_voltage_bounds():
    assert discharge_power_limit_w(300.0, 0.3, 240.0) == pytest.approx(240.0 * 60.0 / 0.3)
    assert discharge_power_limit_w(300.0, 0.3, 100.0) == pytest.approx(150.0 * 150.0 / 0.3)  # Voc/2 floor
    assert charge_power_limit_w(300.0, 0.5, 400.0) == pytest.approx(400.0 * 100.0 / 0.5)


def test_soc_counts_charge_with_coulombic_efficiency():
    p = BatteryParams()
    bat = Battery(p, 0.6)
    ocv = bat.ocv_v
    # Discharge at about 10 A for 360 s: 1 Ah of 25 Ah.
    for _ in range(3600):
        bat.step(ocv * 10.0 - bat.r_discharge_ohm * 100.0, 0.1)
    assert bat.soc == pytest.approx(0.6 - 1.0 / 25.0, abs=2e-4)
    soc_low = bat.soc
    for _ in range(3600):
        bat.step(-(bat.ocv_v * 10.0 + bat.r_charge_ohm * 100.0), 0.1)
    assert bat.soc == pytest.approx(soc_low + 0.9 / 25.0, abs=2e-4)


def test_chemical_energy_matches_stored_energy_change():
    bat = Battery(BatteryParams(), 0.7)
    e0 = bat.stored_energy_j(0.7)
    for k in range(20000):
        bat.step(20000.0 if k % 2000 < 1200 else -15000.0, 0.01)
    change = bat.stored_energy_j(bat.soc) - e0
    assert -bat.chemical_j == pytest.approx(change, rel=1e-3)


def test_losses_and_terminal_energy_balance():
    bat = Battery(BatteryParams(), 0.5)
    for k in range(5000):
        bat.step(15000.0 if k < 2500 else -12000.0, 0.01)
    assert bat.ohmic_loss_j > 0 and bat.coulombic_loss_j > 0
    assert bat.terminal_j == pytest.approx(75000.0, rel=1e-9)
    assert bat.terminal_j == pytest.approx(bat.chemical_j - bat.ohmic_loss_j - bat.coulombic_loss_j, rel=1e-9)


def test_ocv_rises_with_soc_and_resistance_with_cold():
    p = BatteryParams()
    low, high = Battery(p, 0.2), Battery(p, 0.9)
    assert low.ocv_v < high.ocv_v
    # by hand at SOC 0.2: 11.70 + 0.2 x 1.19 + 4 x 0.075 x 0.2 x 0.8 = 11.986 V a module, 25 modules
    assert low.ocv_v == pytest.approx(299.65, rel=1e-9)
    assert arrhenius_factor(p, 0.0) > 1.0 > arrhenius_factor(p, 40.0)
    cold = Battery(BatteryParams(temperature_c=0.0), 0.5)
    warm = Battery(BatteryParams(temperature_c=25.0), 0.5)
    assert cold.r_discharge_ohm == pytest.approx(warm.r_discharge_ohm * arrhenius_factor(p, 0.0), rel=1e-3)
    assert cold.discharge_limit_w < warm.discharge_limit_w


def test_charge_and_discharge_resistance_by_hand_and_used_by_direction():
    """At SOC 0.7 and 25 C, from the documented per-module values (vehicle file), by hand:
    R_dis = 25 (0.0118 + 0.030 e^(-0.7/0.25)) = 25 x 0.013624 = 0.3406 ohm,
    R_chg = 25 (0.026 + 0.021 e^(-0.3/0.07)) = 25 x 0.026289 = 0.6572 ohm: charging a
    lead-acid pack meets about twice the resistance. A step in each direction must use its
    own: V = Voc - R I, so the charging voltage rise is R_chg |I|, the discharging sag R_dis I."""
    bat = Battery(BatteryParams(), 0.7)
    assert bat.r_discharge_ohm == pytest.approx(0.3406, abs=2e-4)
    assert bat.r_charge_ohm == pytest.approx(0.6572, abs=2e-4)
    ocv = bat.ocv_v
    bat.step(10000.0, 1e-6)
    assert ocv - bat.voltage_v == pytest.approx(0.3406 * bat.current_a, rel=1e-3) and bat.current_a > 0
    bat = Battery(BatteryParams(), 0.7)
    bat.step(-10000.0, 1e-6)
    assert bat.voltage_v - ocv == pytest.approx(0.6572 * -bat.current_a, rel=1e-3) and bat.current_a < 0


@pytest.mark.parametrize("soc", [-0.1, 1.5, float("nan"), "0.5"])
def test_bad_initial_soc_named(soc):
    with pytest.raises(ParameterError, match="soc0"):
        Battery(BatteryParams(), soc)


def test_inconsistent_voltages_rejected():
    from sim_core.paramspec import check_record
    with pytest.raises(ParameterError, match="voltage_min_v_per_module"):
        check_record("battery", BatteryParams(voltage_min_v_per_module=12.0))
    assert math.isfinite(Battery(BatteryParams(), 0.0).ocv_v)

"""Engine, generator shaft, motor, driver: hand-checked values and signs."""

import math

import pytest

from sim_core.blocks.driver import DriverParams, PIDriver
from sim_core.signals import EngineState
from sim_core.blocks.engine import (Engine, EngineParams, friction_torque_nm,
                                    full_load_torque_nm, willans_fuel_rate_g_per_s)
from sim_core.blocks.generator import GeneratorParams, GeneratorShaft, electrical_power_w
from sim_core.blocks.motor import Motor, MotorParams, loss_from_efficiency_w, loss_model_w, max_torque_nm


# Engine ---------------------------------------------------------------------------------

def test_heywood_friction_at_1000_rpm():
    # fmep = 97 + 15 + 5 = 117 kPa; T = 117e3 Pa * 1e-3 m^3 / (4 pi) = 9.31 Nm
    assert friction_torque_nm(EngineParams(), 1000 / 60 * 2 * math.pi) == pytest.approx(9.3107, rel=1e-4)


def test_full_load_curve_passes_through_its_peaks():
    p = EngineParams()
    assert full_load_torque_nm(p, p.speed_at_torque_peak_radps) == pytest.approx(p.torque_peak_nm)
    assert full_load_torque_nm(p, p.speed_at_power_max_radps) * p.speed_at_power_max_radps == pytest.approx(p.power_max_w)


def test_willans_fuel_rises_with_torque_and_cuts_when_motored():
    p = EngineParams()
    w = 300.0
    rates = [willans_fuel_rate_g_per_s(p, t, w) for t in (0.0, 20.0, 40.0, 60.0)]
    assert all(b > a for a, b in zip(rates, rates[1:]))
    assert rates[0] > 0.0  # idling burns fuel
    assert willans_fuel_rate_g_per_s(p, -friction_torque_nm(p, w) - 1.0, w) == 0.0
    # slope: d(fuel power)/d(brake power) = 1/eta_ind(w) below enrichment
    slope = (rates[2] - rates[1]) * p.fuel_lhv_j_per_g / (20.0 * w)
    assert slope == pytest.approx((w + p.heat_loss_speed_radps) / (w * p.indicated_efficiency), rel=1e-9)


def test_engine_states_and_fuel_cut():
    eng = Engine(EngineParams())
    assert eng.update(False, 0.0, 0.0) < 0.0 and eng.state == EngineState.OFF and eng.fuel_rate_g_per_s == 0.0
    eng.update(True, 50.0, 20.0)
    assert eng.state == EngineState.CRANKING and eng.fuel_rate_g_per_s == 0.0 and eng.starts == 1
    torque = eng.update(True, 50.0, 300.0)
    assert eng.state == EngineState.ON and torque == pytest.approx(50.0) and eng.fuel_rate_g_per_s > 0.0
    eng.update(True, 0.0, 300.0)
    assert eng.state == EngineState.IDLE
    assert eng.update(True, 500.0, 300.0) == pytest.approx(eng.max_torque_nm(300.0))
    assert 0.99 < eng.throttle <= 1.0


def test_engine_throttle_inverts_torque_map():
    eng = Engine(EngineParams())
    for w, t in ((200.0, 30.0), (450.0, 60.0), (331.7, -5.0), (612.0, 60.0)):
        u = eng.throttle_for_torque(t, w)
        assert 0.0 < u < 1.0 and eng.torque_map(w, u) == pytest.approx(t, rel=1e-9)
    assert eng.throttle_for_torque(eng.max_torque_nm(450.0) + 1.0, 450.0) == 1.0  # saturates at the ends
    assert eng.throttle_for_torque(eng.torque_map(450.0, 0.0) - 1.0, 450.0) == 0.0


# Generator and shaft ----------------------------------------------------------------------

def test_shaft_equation_with_engine_torque_only():
    """J dw/dt = T_e - T_L - c w with T_L = 0: w(t) = T_e/c (1 - exp(-c t / J))."""
    gp = GeneratorParams(viscous_damping_nm_s=0.01)
    shaft = GeneratorShaft(gp, engine_inertia_kg_m2=0.1)
    for _ in range(2000):
        shaft.step(10.0, 0.0, 1.0, 0.001)
    j, c = 0.11, 0.01
    assert shaft.speed_radps == pytest.approx(10.0 / c * (1 - math.exp(-c * 2.0 / j)), rel=1e-3)
    assert shaft.electrical_power_w == 0.0


def test_generator_power_sign_and_efficiency():
    assert electrical_power_w(10000.0, 0.95) == pytest.approx(9500.0)
    assert electrical_power_w(-1000.0, 0.95) == pytest.approx(-1000.0 / 0.95)
    shaft = GeneratorShaft(GeneratorParams(), 0.1)
    shaft.speed_radps = 300.0  # at the requested speed the loop takes the engine torque less damping
    load, eff = shaft.load_torque_for(50.0, True, False, 300.0, 1e9)
    assert (load, eff) == (pytest.approx(49.4), 0.95)  # 50 Nm - 0.002 Nm s/rad x 300 rad/s
    shaft.step(50.0, load, eff, 0.001)
    assert shaft.speed_radps == pytest.approx(300.0, abs=1e-9)  # balanced: the speed holds
    assert shaft.electrical_power_w == pytest.approx(14079.0, rel=1e-9)  # 0.95 x 49.4 Nm x 300 rad/s, by hand


def test_speed_loop_settles_at_requested_speed():
    shaft = GeneratorShaft(GeneratorParams(), 0.1)
    shaft.speed_radps = 200.0
    for _ in range(3000):
        load, eff = shaft.load_torque_for(50.0, True, False, 300.0, 1e9)
        shaft.step(50.0, load, eff, 0.001)
    assert shaft.speed_radps == pytest.approx(300.0, rel=0.01)


def test_generator_derates_to_bus_room():
    shaft = GeneratorShaft(GeneratorParams(), 0.1)
    shaft.speed_radps = 300.0
    load, _ = shaft.load_torque_for(60.0, True, False, 300.0, 5000.0)
    assert load == pytest.approx(17.5438596, rel=1e-7)  # 5000 W / (300 rad/s x 0.95), by hand


# Motor --------------------------------------------------------------------------------------

def test_motor_envelope():
    p = MotorParams()
    assert max_torque_nm(p, 100.0) == 271.0  # below base speed (75 kW / 271 Nm = 276.8 rad/s): the peak torque
    assert max_torque_nm(p, 600.0) == pytest.approx(125.0)  # above it, constant power: 75 000 W / 600 rad/s


def test_motor_loss_model_hand_value():
    p = MotorParams()
    # by hand at 400 rad/s, 100 Nm: copper 0.15 x 100^2 = 1500, iron 4.5 x 400 = 1800,
    # windage 1.5e-6 x 400^3 = 96, constant 300: 3696 W
    assert loss_model_w(p, 400.0, 100.0) == pytest.approx(3696.0, rel=1e-12)
    assert loss_model_w(p, -400.0, -100.0) == pytest.approx(3696.0, rel=1e-12)  # losses never change sign
    mot = Motor(p)
    assert mot.loss_map(400.0, 100.0) == pytest.approx(3696.0, rel=0.01)


def test_motoring_draws_more_and_regen_returns_less_than_shaft_power():
    mot = Motor(MotorParams())
    w = 400.0
    assert mot.electrical_power_at(w, 100.0) > 100.0 * w
    regen = mot.electrical_power_at(w, -100.0)
    assert -100.0 * w < regen < 0.0


def test_no_regenerative_torque_at_standstill():
    mot = Motor(MotorParams())
    assert mot.limit_torque_nm(-200.0, 0.0, 300.0, 1e6, 1e6) == (0.0, 0.0)


def test_motor_limits_current_and_bus_power():
    mot = Motor(MotorParams(current_max_a=100.0))
    w = 300.0
    torque, loss = mot.limit_torque_nm(271.0, w, 300.0, 1e9, 1e9)
    assert loss == mot.loss_map(w, torque)  # the loss returned is the delivered torque's
    assert 0.999 * 30000.0 <= torque * w + loss <= 30000.0  # 300 V x 100 A: at the limit, never over
    torque, loss = mot.limit_torque_nm(-271.0, w, 300.0, 1e9, 5000.0)
    assert 0.999 * 5000.0 <= -(torque * w + loss) <= 5000.0  # the bus's room (below the 30 kW of current), no more


def test_efficiency_map_loss_conversion():
    # 10 kW at the shaft, 80 %: motoring draws 12.5 kW (2.5 kW lost), generating gives 8 kW (2 kW lost)
    assert loss_from_efficiency_w(100.0, 100.0, 0.8) == pytest.approx(2500.0)
    assert loss_from_efficiency_w(100.0, -100.0, 0.8) == pytest.approx(2000.0)


# Driver ---------------------------------------------------------------------------------------

def test_pi_driver_law_and_pedal_split():
    d = PIDriver(DriverParams(kp_per_mps=0.5, ki_per_m=0.1))
    accel, brake = d.update(10.0, 9.0, 0.01)
    assert accel == pytest.approx(0.5 * 1.0 + 0.1 * 0.01) and brake == 0.0
    d = PIDriver(DriverParams(kp_per_mps=0.5, ki_per_m=0.1))
    accel, brake = d.update(9.0, 10.0, 0.01)
    assert accel == 0.0 and brake == pytest.approx(0.5 + 0.1 * 0.01)


def test_pi_driver_anti_windup():
    d = PIDriver(DriverParams(kp_per_mps=1.0, ki_per_m=1.0))
    for _ in range(1000):
        accel, _ = d.update(30.0, 0.0, 0.01)
    assert accel == 1.0
    assert d.integral_m == 0.0  # saturated from the first step: nothing accumulated
    accel, brake = d.update(0.0 + 1.0, 2.0, 0.01)
    assert brake > 0.0  # responds at once when the error reverses


def test_driver_holds_brake_at_rest():
    d = PIDriver(DriverParams())
    assert d.update(0.0, 0.0, 0.01) == (0.0, DriverParams().hold_brake_pedal)


def test_a_point_of_the_operating_line_delivers_its_power_and_burns_its_fuel():
    """Steady state of J dw/dt = T_e - T_L - c w: the line's engine torque for P_el must pay for
    the shaft's damping c w too, or the generator delivers less than P_el (0.5-0.9 % here)."""
    from sim_core.catalogue import SIGNALS
    from sim_core.cycles import Cycle
    from sim_core.operating_line import OperatingLine
    from sim_core.params import load_params
    from sim_core.simulator import Simulator
    from sim_core.strategies.schedule import ScheduleStrategy
    read = {s.name: s.read for s in SIGNALS}
    params = load_params()
    line = OperatingLine.from_params(params)
    for power_w in (6000.0, 12000.0, 20000.0):
        schedule = ScheduleStrategy(1.0, [power_w] * 30)
        sim = Simulator(params, Cycle("rest", (0.0, 30.0), (0.0, 0.0), (0.0, 0.0)), soc0=0.7, strategy=schedule)
        sim.run()
        # within the line's interpolation between its 41 points (0.11 % at most; without the
        # damping term the power fell 0.5-0.9 % short)
        assert read["apu_power_w"](sim) == pytest.approx(power_w, rel=2.5e-3)
        assert read["fuel_rate_g_per_s"](sim) == pytest.approx(line.fuel_rate_g_per_s(power_w), rel=2.5e-3)


def test_the_parametric_maps_are_built_once_per_parameter_set_and_follow_a_change():
    """A sweep of the mass builds the engine's, the battery's and the motor's maps once (they
    are kept per frozen parameter set); a changed engine, pack or motor gets maps of its own."""
    from sim_core.blocks.battery import module_maps
    from sim_core.blocks.engine import default_maps
    from sim_core.blocks.motor import parametric_loss_map
    from sim_core.params import load_params
    base = load_params()
    heavier = base.with_overrides({"vehicle.mass_kg": 1800.0})
    for build, section in ((default_maps, "engine"), (module_maps, "battery"), (parametric_loss_map, "motor")):
        assert build(getattr(heavier, section)) is build(getattr(base, section)), section
    bigger = base.with_overrides({"engine.indicated_efficiency": 0.9 * base.engine.indicated_efficiency,
                                  "battery.r_discharge_ohm_per_module": 2.0 * base.battery.r_discharge_ohm_per_module,
                                  "motor.copper_loss_w_per_nm2": 2.0 * base.motor.copper_loss_w_per_nm2})
    assert default_maps(bigger.engine)["fuel_g_per_s"][10][10] > default_maps(base.engine)["fuel_g_per_s"][10][10]
    assert module_maps(bigger.battery)["r_discharge_ohm"][10][13] > module_maps(base.battery)["r_discharge_ohm"][10][13]
    assert parametric_loss_map(bigger.motor).z[20][0] > parametric_loss_map(base.motor).z[20][0]

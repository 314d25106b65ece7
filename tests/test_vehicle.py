import math

import pytest

from sim_core.blocks.vehicle import (VehicleBody, VehicleParams, aero_drag_n, coastdown_params, road_load_power_w,
                                    rotating_mass_kg)


def coast(params: VehicleParams, v0: float, seconds: float, dt: float = 0.001) -> VehicleBody:
    body = VehicleBody(params, motor_inertia_kg_m2=0.05)
    body.speed_mps = v0
    for _ in range(int(round(seconds / dt))):
        body.step(0.0, 0.0, 0.0, dt)
    return body


def test_coast_down_matches_closed_form():
    """m_eq dv/dt = -(F_r + k v^2): v(t) = sqrt(F_r/k) tan(atan(v0 sqrt(k/F_r)) - sqrt(F_r k) t / m_eq)."""
    p = VehicleParams()
    body = coast(p, 25.0, 20.0)
    f_r = p.rolling_coefficient * p.mass_kg * p.gravity_mps2
    k = 0.5 * p.air_density_kg_m3 * p.drag_coefficient * p.frontal_area_m2
    m_eq = body.equivalent_mass_kg
    expected = math.sqrt(f_r / k) * math.tan(math.atan(25.0 * math.sqrt(k / f_r)) - math.sqrt(f_r * k) * 20.0 / m_eq)
    assert body.speed_mps == pytest.approx(expected, rel=2e-4)
    assert 20.0 < body.speed_mps < 25.0


def test_coast_down_without_aero_is_linear():
    # no drag and no rotating inertia: dv/dt = -f g = -0.009 x 9.81 = -0.08829 m/s^2, whatever
    # the mass; after 5 s from 10 m/s: 10 - 0.44145 = 9.55855 m/s
    p = VehicleParams(drag_coefficient=0.0, wheel_inertia_kg_m2=0.0)
    body = VehicleBody(p, motor_inertia_kg_m2=0.0)
    body.speed_mps = 10.0
    for _ in range(5000):
        body.step(0.0, 0.0, 0.0, 0.001)
    assert body.speed_mps == pytest.approx(9.55855, rel=1e-9)


def test_road_load_power_hand_calculation():
    # 20 m/s: aero 0.5*1.2*0.335*2.0*20^3 = 3216 W; rolling 0.009*1373*9.81*20 = 2424.4 W
    assert road_load_power_w(VehicleParams(), 20.0) == pytest.approx(3216.0 + 2424.4434, rel=1e-6)


def test_a_car_given_by_its_coast_down_coefficients():
    """EPA's Test Car List gives A = 30 lbf, B = 0.2 lbf/mph, C = 0.018 lbf/mph^2, by hand:
    A = 133.447 N, B = 1.990 N/(m/s), C = 0.40065 N/(m/s)^2; at 20 m/s F = 133.447 + 39.80 +
    160.26 = 333.51 N. A coasting car (no rotating inertia) decelerates at F / m, and the
    rolling and aero books take A + B v and C v^2."""
    coast = coastdown_params(30.0, 0.2, 0.018)
    assert (coast["road_load_a_n"], coast["road_load_b_n_per_mps"], coast["road_load_c_n_per_mps2"]) == pytest.approx(
        (133.4466, 1.990078, 0.400651), rel=1e-5)
    p = VehicleParams(**coast, wheel_inertia_kg_m2=0.0)
    force_n = 133.4466 + 1.990078 * 20.0 + 0.400651 * 400.0
    assert road_load_power_w(p, 20.0) == pytest.approx(force_n * 20.0, rel=1e-5)
    body = VehicleBody(p, motor_inertia_kg_m2=0.0)
    body.speed_mps = 20.0
    body.step(0.0, 0.0, 0.0, 0.001)
    assert body.accel_mps2 == pytest.approx(-force_n / 1373.0, rel=1e-5)
    assert body.rolling_force_n == pytest.approx(133.4466 + 1.990078 * 20.0, rel=1e-5)
    assert body.aero_force_n == pytest.approx(0.400651 * 400.0, rel=1e-5)
    # added to the physical terms: the default car with a 50 N A term needs 50 N x 20 m/s more
    assert road_load_power_w(VehicleParams(road_load_a_n=50.0), 20.0) - road_load_power_w(VehicleParams(), 20.0) == pytest.approx(1000.0)


def test_grade_adds_m_g_sin_theta_v():
    # by hand, 5 % at 15 m/s: m g = 1373 x 9.81 = 13469.13 N; sin(atan 0.05) = 0.0499376, so
    # m g sin(theta) v = 10089.24 W; the rolling force shrinks by f m g (1 - cos theta) v = 2.27 W
    extra = road_load_power_w(VehicleParams(), 15.0, 5.0) - road_load_power_w(VehicleParams(), 15.0, 0.0)
    assert extra == pytest.approx(10089.24 - 2.27, rel=1e-5)
    downhill = road_load_power_w(VehicleParams(), 15.0, -5.0) - road_load_power_w(VehicleParams(), 15.0, 0.0)
    assert downhill == pytest.approx(-10089.24 - 2.27, rel=1e-5)  # the sign follows the grade, the rolling term not


def test_constant_speed_needs_road_load_torque():
    """The motor torque that supplies the road load (through the gear) holds the speed."""
    p = VehicleParams()
    body = VehicleBody(p, 0.05)
    v = 20.0
    body.speed_mps = v
    # by hand: road load 5640.44 W / 20 m/s = 282.02 N at the wheels; through r = 0.282 m,
    # i = 6.673 and eta = 0.97 the motor gives 282.02 x 0.282 / (6.673 x 0.97) = 12.287 Nm
    torque = 12.2868
    for _ in range(1000):
        body.step(torque, 0.0, 0.0, 0.001)
    assert body.speed_mps == pytest.approx(v, abs=1e-3)
    assert body.aero_force_n == pytest.approx(aero_drag_n(v, 1.2, 0.335, 2.0), rel=1e-3)


def test_uphill_without_drive_does_not_roll_back():
    body = VehicleBody(VehicleParams(), 0.05)
    for _ in range(2000):
        body.step(0.0, 0.0, 10.0, 0.001)
    assert body.speed_mps == 0.0
    assert body.distance_m == 0.0


def test_brakes_stop_and_hold_and_book_the_kinetic_energy():
    p = VehicleParams(drag_coefficient=0.0, rolling_coefficient=0.0)
    body = VehicleBody(p, 0.05)
    body.speed_mps = 10.0
    ke0 = body.kinetic_energy_j()
    for _ in range(5000):
        body.step(0.0, 5000.0, 0.0, 0.001)
    assert body.speed_mps == 0.0
    assert body.friction_brake_j == pytest.approx(ke0, rel=1e-9)


def test_rotating_mass_factor():
    p = VehicleParams()
    body = VehicleBody(p, 0.05)
    expected = 1.0 + (3.26 + 0.05 * 6.673 ** 2) / (1373.0 * 0.282 ** 2)
    assert body.rotating_mass_factor == pytest.approx(expected, rel=1e-12)
    assert rotating_mass_kg(0.0, 0.0, 6.0, 0.3) == 0.0


def test_driving_torque_accelerates_forward():
    body = VehicleBody(VehicleParams(), 0.05)
    for _ in range(1000):
        body.step(100.0, 0.0, 0.0, 0.001)
    assert body.speed_mps > 1.0
    assert body.gear_loss_j > 0.0

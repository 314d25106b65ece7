"""Vehicle body: longitudinal dynamics with grade, rotating masses, wheel and friction brakes.

Effects modelled: rolling resistance, aerodynamic drag, grade, inertia of the car and of
the rotating parts (wheels, motor rotor through the gear), friction brakes, a single-ratio
gear with final drive and a constant mesh efficiency. The car never rolls backwards.

Source: the longitudinal equation of motion (Guzzella & Sciarretta, *Vehicle Propulsion
Systems*, 3rd ed., eq. 2.1-2.15; Ehsani et al., *Modern Electric, Hybrid Electric and Fuel
Cell Vehicles*, eq. 2.1-2.22):

    F_t = f m g cos(th) + 0.5 rho Cd A v^2 + m g sin(th) + delta m dv/dt

How a step advances the speed: the forces are evaluated at the speed at the start of the
step, v1 = v0 + a dt (explicit Euler) and the distance advances by the trapezoid
ds = (v0 + v1)/2 dt. With that pair, 0.5 delta m (v1^2 - v0^2) = (sum of forces) * ds holds
exactly, so every force's work is booked as F * ds and the energy ledger closes to rounding.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..integrate import step_nonnegative
from ..units import MPS_PER_MPH, N_PER_LBF
from ..kernel import RecordSpec, field_property, kernel_function
from ..paramspec import spec
from .block import Block


@dataclass(frozen=True)
class VehicleParams:
    mass_kg: float = spec(1373.0, "kg", "test mass: glider, powertrain, battery, cargo", gt=0, le=60000, live=True,
                          search=(800.0, 3000.0), label="mass")
    drag_coefficient: float = spec(0.335, "-", "aerodynamic drag coefficient Cd", ge=0, le=3, live=True, search=(0.15, 0.8), label="Cd")
    frontal_area_m2: float = spec(2.0, "m^2", "frontal area A", gt=0, le=15)
    rolling_coefficient: float = spec(0.009, "-", "rolling resistance coefficient f", ge=0, le=0.1, live=True)
    air_density_kg_m3: float = spec(1.2, "kg/m^3", "air density rho", gt=0, le=2)
    gravity_mps2: float = spec(9.81, "m/s^2", "gravitational acceleration g", gt=0, le=20)
    wheel_radius_m: float = spec(0.282, "m", "rolling radius of the driven wheels", gt=0.05, le=1.5)
    wheel_inertia_kg_m2: float = spec(3.26, "kg m^2", "inertia of all wheels together", ge=0, le=200)
    gear_ratio: float = spec(6.673, "-", "single-speed gear ratio, motor to final drive", gt=0, le=40)
    final_drive_ratio: float = spec(1.0, "-", "final-drive ratio", gt=0, le=20)
    gear_efficiency: float = spec(0.97, "-", "mesh efficiency of gear and final drive, both directions", gt=0.5, le=1)
    brake_force_max_n: float = spec(12000.0, "N", "friction brake force at full brake pedal (all wheels)", gt=0, le=500000)
    accessory_power_w: float = spec(700.0, "W", "electrical accessory load on the DC bus", ge=0, le=100000, live=True,
                                    search=(0.0, 5000.0), label="accessories")
    grade_offset_pct: float = spec(0.0, "%", "road grade added to the cycle's grade (tunable live)", ge=-30, le=30, live=True,
                                   search=(-10.0, 10.0), label="grade")
    # A car's measured road load as a chassis dynamometer is set with it, F = A + B v + C v^2 (SAE
    # J2263 coast-down; the EPA Test Car List gives them in lbf, lbf/mph, lbf/mph^2: see
    # `coastdown_params`): each term adds to the physical ones above, so a car given by its
    # coefficients alone has rolling_coefficient = drag_coefficient = 0
    road_load_a_n: float = spec(0.0, "N", "coast-down term A, added to the rolling resistance (scaled by cos grade as it is)",
                                ge=0, le=5000)
    road_load_b_n_per_mps: float = spec(0.0, "N/(m/s)", "coast-down term B, the road load's part proportional to speed "
                                        "(may be negative, as fitted)", ge=-200, le=200)
    road_load_c_n_per_mps2: float = spec(0.0, "N/(m/s)^2", "coast-down term C, added to the aerodynamic drag", ge=0, le=20)


VEHICLE_STATE = RecordSpec("VehicleState", (
    "speed_mps", "distance_m", "accel_mps2", "wheel_force_n", "brake_force_n", "aero_force_n", "rolling_force_n",
    "grade_force_n", "wheel_work_j", "aero_j", "rolling_j", "grade_j", "friction_brake_j", "gear_loss_j",
    "distance_step_m",
    "grade_seen_pct", "cos_grade", "sin_grade"))  # the last grade's angle, kept while the grade holds
VEHICLE_CONSTANTS = RecordSpec("VehicleConstants", (
    "mass_kg", "equivalent_mass_kg", "overall_ratio", "wheel_radius_m", "gear_efficiency", "rolling_coefficient",
    "air_density_kg_m3", "drag_coefficient", "frontal_area_m2", "gravity_mps2", "grade_offset_pct",
    "road_load_a_n", "road_load_b_n_per_mps", "road_load_c_n_per_mps2"))


@kernel_function
def vehicle_step(s, k, motor_torque_nm, brake_force_cmd_n, grade_pct, dt_s):
    """One step of the longitudinal equation of motion (module docstring) at a motor shaft
    torque and a friction-brake force command; books every force's work over the step."""
    if s.grade_seen_pct != grade_pct:  # NaN after a change of parameters: never equal
        theta = math.atan((grade_pct + k.grade_offset_pct) / 100.0)
        s.grade_seen_pct, s.cos_grade, s.sin_grade = grade_pct, math.cos(theta), math.sin(theta)
    v0 = s.speed_mps
    mg = k.mass_kg * k.gravity_mps2
    shaft_force = motor_torque_nm * k.overall_ratio / k.wheel_radius_m
    wheel_force = wheel_force_from_shaft_n(shaft_force, k.gear_efficiency)  # = wheel_force_n(T, ...)
    moving = v0 > 0.0
    rolling = (rolling_force_n(v0, mg, s.cos_grade, k.rolling_coefficient, k.road_load_a_n, k.road_load_b_n_per_mps)
               if (moving or wheel_force > 0.0) else 0.0)
    aero = drag_force_n(v0, k.air_density_kg_m3, k.drag_coefficient, k.frontal_area_m2, k.road_load_c_n_per_mps2)
    grade = mg * s.sin_grade
    brake = brake_force_cmd_n if brake_force_cmd_n > 0.0 else 0.0
    net = wheel_force - brake - rolling - aero - grade
    v1, accel = step_nonnegative(v0, net / k.equivalent_mass_kg, dt_s)
    if v1 == 0.0:
        # The car stops within the step and is held: the brakes (or static friction) take
        # whatever force is needed to end the step at rest instead of rolling back.
        brake -= k.equivalent_mass_kg * accel - net
    ds = 0.5 * (v0 + v1) * dt_s
    s.speed_mps = v1
    s.accel_mps2 = accel
    s.distance_m += ds
    s.distance_step_m = ds
    s.wheel_force_n = wheel_force
    s.brake_force_n = brake
    s.aero_force_n = aero
    s.rolling_force_n = rolling
    s.grade_force_n = grade
    s.wheel_work_j += wheel_force * ds
    s.gear_loss_j += (shaft_force - wheel_force) * ds
    s.aero_j += aero * ds
    s.rolling_j += rolling * ds
    s.grade_j += grade * ds
    s.friction_brake_j += brake * ds


class VehicleBody(Block):
    """Longitudinal dynamics. Inputs each step: motor shaft torque and friction-brake force.
    State in `s` (VEHICLE_STATE), constants in `k` (VEHICLE_CONSTANTS)."""

    state_spec, constants_spec = VEHICLE_STATE, VEHICLE_CONSTANTS

    def __init__(self, p: VehicleParams, motor_inertia_kg_m2: float, compiled: bool = False, bank=None):
        super().__init__(compiled, bank)
        self.motor_inertia_kg_m2 = motor_inertia_kg_m2
        self.configure(p)

    def configure(self, p: VehicleParams) -> None:
        """Apply parameters (also live, between steps): derived constants are recomputed."""
        self.p = p
        k = self.k
        for name in ("mass_kg", "wheel_radius_m", "gear_efficiency", "rolling_coefficient", "air_density_kg_m3",
                     "drag_coefficient", "frontal_area_m2", "gravity_mps2", "grade_offset_pct", "road_load_a_n",
                     "road_load_b_n_per_mps", "road_load_c_n_per_mps2"):
            setattr(k, name, getattr(p, name))
        k.overall_ratio = p.gear_ratio * p.final_drive_ratio
        k.equivalent_mass_kg = p.mass_kg + rotating_mass_kg(
            p.wheel_inertia_kg_m2, self.motor_inertia_kg_m2, k.overall_ratio, p.wheel_radius_m)
        self.s.grade_seen_pct = math.nan

    overall_ratio = field_property("k", "overall_ratio")

    equivalent_mass_kg = field_property("k", "equivalent_mass_kg")

    @property
    def rotating_mass_factor(self) -> float:
        """delta = m_eq / m (Guzzella & Sciarretta eq. 2.14)."""
        return self.equivalent_mass_kg / self.p.mass_kg

    def kinetic_energy_j(self) -> float:
        """0.5 delta m v^2: translation plus wheels and rotor."""
        return 0.5 * self.equivalent_mass_kg * self.speed_mps * self.speed_mps

    def step(self, motor_torque_nm: float, brake_force_cmd_n: float, grade_pct: float, dt_s: float) -> None:
        vehicle_step(self.s, self.k, motor_torque_nm, brake_force_cmd_n, grade_pct, dt_s)


@kernel_function
def rotating_mass_kg(wheel_inertia_kg_m2: float, motor_inertia_kg_m2: float,
                     overall_ratio: float, wheel_radius_m: float) -> float:
    """Mass equivalent of the rotating parts, (J_w + J_m i^2) / r^2 (Guzzella & Sciarretta eq. 2.14)."""
    return (wheel_inertia_kg_m2 + motor_inertia_kg_m2 * overall_ratio ** 2) / wheel_radius_m ** 2


@kernel_function
def aero_drag_n(speed_mps: float, air_density_kg_m3: float, drag_coefficient: float, frontal_area_m2: float) -> float:
    """F_a = 0.5 rho Cd A v^2 (Guzzella & Sciarretta eq. 2.5)."""
    return 0.5 * air_density_kg_m3 * drag_coefficient * frontal_area_m2 * speed_mps * speed_mps


@kernel_function
def rolling_force_n(speed_mps: float, weight_n: float, cos_grade: float, rolling_coefficient: float,
                    road_load_a_n: float, road_load_b_n_per_mps: float) -> float:
    """F_r = (f m g + A) cos th + B v: the tyres' rolling resistance (Guzzella & Sciarretta
    eq. 2.8) with a coast-down's A and B terms (SAE J2263: F = A + B v + C v^2)."""
    return (rolling_coefficient * weight_n + road_load_a_n) * cos_grade + road_load_b_n_per_mps * speed_mps


@kernel_function
def drag_force_n(speed_mps: float, air_density_kg_m3: float, drag_coefficient: float, frontal_area_m2: float,
                 road_load_c_n_per_mps2: float) -> float:
    """F_a = (0.5 rho Cd A + C) v^2: aerodynamic drag (eq. 2.5) with a coast-down's C term."""
    return aero_drag_n(speed_mps, air_density_kg_m3, drag_coefficient, frontal_area_m2) + road_load_c_n_per_mps2 * speed_mps * speed_mps


@kernel_function
def wheel_force_from_shaft_n(shaft_force_n: float, gear_efficiency: float) -> float:
    """Gear losses always reduce the power that arrives: x eta when driving, / eta when braking."""
    return shaft_force_n * gear_efficiency if shaft_force_n >= 0.0 else shaft_force_n / gear_efficiency


@kernel_function
def wheel_force_n(motor_torque_nm: float, overall_ratio: float, wheel_radius_m: float, gear_efficiency: float) -> float:
    """Force at the wheels from the motor's torque through the gears: F = eta^(+-1) T i / r."""
    return wheel_force_from_shaft_n(motor_torque_nm * overall_ratio / wheel_radius_m, gear_efficiency)


@kernel_function
def motor_torque_for_wheel_force_nm(force_n: float, overall_ratio: float, wheel_radius_m: float,
                                    gear_efficiency: float) -> float:
    """The inverse of `wheel_force_n`: T = F r / (i eta) driving, F r eta / i braking."""
    shaft_force = force_n / gear_efficiency if force_n >= 0.0 else force_n * gear_efficiency
    return shaft_force * wheel_radius_m / overall_ratio


def road_load_power_w(p: VehicleParams, speed_mps: float, grade_pct: float = 0.0) -> float:
    """Steady road-load power (F_r + F_a + m g sin th) v at constant speed."""
    theta = math.atan(grade_pct / 100.0)
    mg = p.mass_kg * p.gravity_mps2
    force = (rolling_force_n(speed_mps, mg, math.cos(theta), p.rolling_coefficient, p.road_load_a_n, p.road_load_b_n_per_mps)
             + mg * math.sin(theta)
             + drag_force_n(speed_mps, p.air_density_kg_m3, p.drag_coefficient, p.frontal_area_m2, p.road_load_c_n_per_mps2))
    return force * speed_mps


def coastdown_params(a_lbf: float, b_lbf_per_mph: float, c_lbf_per_mph2: float) -> dict[str, float]:
    """The vehicle parameters for a car given by its coast-down coefficients in the EPA Test
    Car List's units (target A lbf, B lbf/mph, C lbf/mph^2): the three terms in SI, and the
    physical rolling and drag coefficients at 0 so that the coefficients alone are the road load."""
    return {"road_load_a_n": a_lbf * N_PER_LBF, "road_load_b_n_per_mps": b_lbf_per_mph * N_PER_LBF / MPS_PER_MPH,
            "road_load_c_n_per_mps2": c_lbf_per_mph2 * N_PER_LBF / MPS_PER_MPH ** 2,
            "rolling_coefficient": 0.0, "drag_coefficient": 0.0}

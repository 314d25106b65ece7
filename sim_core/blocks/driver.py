"""Driver: senses the requested (cycle) speed and answers with pedal positions.

PI law on the speed error (the reference work's driver model):
    u = Kp (v_ref - v) + Ki integral(v_ref - v) dt,   u in [-1, 1]
u > 0 is the accelerator, u < 0 the brake. Anti-windup by conditional integration: the
integral is frozen while the output is saturated and the error would push it further.
At a standstill with the cycle at rest the driver holds the brake and clears the integral,
as a person waiting at a light does.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..kernel import RecordSpec, field_property, kernel_function
from ..paramspec import spec


@dataclass(frozen=True)
class DriverParams:
    kp_per_mps: float = spec(0.8, "1/(m/s)", "proportional gain on the speed error", ge=0, le=100, live=True, search=(0.0, 5.0), label="Kp")
    ki_per_m: float = spec(0.4, "1/m", "integral gain on the speed error", ge=0, le=100, live=True, search=(0.0, 2.0), label="Ki")
    hold_brake_pedal: float = spec(0.3, "-", "brake pedal held at a standstill when the cycle is at rest", ge=0, le=1, live=True)


DRIVER_STATE = RecordSpec("DriverState", ("integral_m", "p_term", "i_term", "output"))
DRIVER_CONSTANTS = RecordSpec("DriverConstants", ("kp_per_mps", "ki_per_m", "hold_brake_pedal"))


@kernel_function
def pi_driver_update(s, k, speed_ref_mps, speed_mps, dt_s):
    """The PI law of the module docstring; returns (accelerator, brake), each 0..1."""
    if speed_ref_mps <= 0.0 and speed_mps < 0.5:
        s.integral_m = 0.0
        s.p_term = s.i_term = 0.0
        s.output = -k.hold_brake_pedal
        return 0.0, k.hold_brake_pedal
    error = speed_ref_mps - speed_mps
    p_term = k.kp_per_mps * error
    trial = p_term + k.ki_per_m * (s.integral_m + error * dt_s)
    if -1.0 < trial < 1.0 or (trial >= 1.0 and error < 0.0) or (trial <= -1.0 and error > 0.0):
        s.integral_m += error * dt_s
    i_term = k.ki_per_m * s.integral_m
    u = p_term + i_term
    u = 1.0 if u > 1.0 else -1.0 if u < -1.0 else u
    s.p_term, s.i_term, s.output = p_term, i_term, u
    if u >= 0.0:
        return u, 0.0
    return 0.0, -u


class PIDriver:
    """Inputs: requested and actual speed. Outputs: accelerator and brake pedal (0..1).
    The P and I terms are exposed for plotting."""

    def __init__(self, p: DriverParams, compiled: bool = False):
        self.s = DRIVER_STATE.new(compiled)
        self.k = DRIVER_CONSTANTS.new(compiled)
        self.configure(p)

    def configure(self, p: DriverParams) -> None:
        self.p = p
        self.k.kp_per_mps, self.k.ki_per_m, self.k.hold_brake_pedal = p.kp_per_mps, p.ki_per_m, p.hold_brake_pedal

    p_term = field_property("s", "p_term")

    i_term = field_property("s", "i_term")

    integral_m = field_property("s", "integral_m")

    output = field_property("s", "output")

    def update(self, speed_ref_mps: float, speed_mps: float, dt_s: float) -> tuple[float, float]:
        return pi_driver_update(self.s, self.k, speed_ref_mps, speed_mps, dt_s)

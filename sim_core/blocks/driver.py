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

from ..paramspec import spec


@dataclass(frozen=True)
class DriverParams:
    kp_per_mps: float = spec(0.8, "1/(m/s)", "proportional gain on the speed error", ge=0, le=100, live=True)
    ki_per_m: float = spec(0.4, "1/m", "integral gain on the speed error", ge=0, le=100, live=True)
    hold_brake_pedal: float = spec(0.3, "-", "brake pedal held at a standstill when the cycle is at rest", ge=0, le=1, live=True)


class PIDriver:
    """Inputs: requested and actual speed. Outputs: accelerator and brake pedal (0..1).
    The P and I terms are exposed for plotting."""

    __slots__ = ("p", "integral_m", "p_term", "i_term", "output")

    def __init__(self, p: DriverParams):
        self.p = p
        self.integral_m = 0.0
        self.p_term = self.i_term = self.output = 0.0

    def update(self, speed_ref_mps: float, speed_mps: float, dt_s: float) -> tuple[float, float]:
        p = self.p
        if speed_ref_mps <= 0.0 and speed_mps < 0.5:
            self.integral_m = 0.0
            self.p_term = self.i_term = 0.0
            self.output = -p.hold_brake_pedal
            return 0.0, p.hold_brake_pedal
        error = speed_ref_mps - speed_mps
        p_term = p.kp_per_mps * error
        trial = p_term + p.ki_per_m * (self.integral_m + error * dt_s)
        if -1.0 < trial < 1.0 or (trial >= 1.0 and error < 0.0) or (trial <= -1.0 and error > 0.0):
            self.integral_m += error * dt_s
        i_term = p.ki_per_m * self.integral_m
        u = p_term + i_term
        u = 1.0 if u > 1.0 else -1.0 if u < -1.0 else u
        self.p_term, self.i_term, self.output = p_term, i_term, u
        return (u, 0.0) if u >= 0.0 else (0.0, -u)

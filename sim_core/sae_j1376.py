"""The three phases of SAE J1376 (transit coach duty cycle), built from their structure.

Each phase is a string of identical micro-trips: accelerate from rest to a cruise speed,
cruise, brake at a constant rate (4.45 mph/s, about 2.0 m/s^2) to rest, dwell. The
acceleration falls linearly with speed from 2.4 to 0.64 mph/s at V_ref,
a = a0 - (a0 - a1) v / V_ref, so v(t) = (a0 / c)(1 - exp(-c t)) with c = (a0 - a1) / V_ref
(what a power-limited vehicle does).
Sampled at 1 Hz.

The phase timings are read off the published structure (ADVISOR's CYC_ARTERIAL): motion
starts half-way between the last sample at rest and the first moving one.

- Arterial: 4 trips to 40 mph (22 s cruise) every 68 s from t = 19.5 s: 291 s.
- CBD: 14 trips to 20 mph (18 s cruise) every 40 s: 560 s; Arterial's acceleration law.
- Commuter: one trip to 55 mph covering 4 miles from t = 19.5 s, at rest until 329 s.
"""

from __future__ import annotations

import math
from typing import Callable

from .cycles import Cycle
from .units import KMH_PER_MPH, MPS_PER_MPH

ACCEL_START_MPHPS = 2.4
ACCEL_END_MPHPS = 0.64
BRAKE_MPHPS = 4.45   # about 2.0 m/s^2


def trip_speed_mph(v_cruise_mph: float, v_ref_mph: float, cruise_s: float) -> tuple[Callable[[float], float], float]:
    """Speed (mph) from the start of motion, and the time in motion."""
    a0, a1 = ACCEL_START_MPHPS, ACCEL_END_MPHPS
    c = (a0 - a1) / v_ref_mph
    t_acc = math.log(a0 / (a0 - c * v_cruise_mph)) / c
    t_brake = v_cruise_mph / BRAKE_MPHPS

    def speed(t: float) -> float:
        if t <= 0.0:
            return 0.0
        if t <= t_acc:
            return (a0 / c) * (1.0 - math.exp(-c * t))
        if t <= t_acc + cruise_s:
            return v_cruise_mph
        return max(0.0, v_cruise_mph - BRAKE_MPHPS * (t - t_acc - cruise_s))

    return speed, t_acc + cruise_s + t_brake


def cruise_for_distance_s(v_cruise_mph: float, v_ref_mph: float, distance_m: float) -> float:
    """Cruise time that makes one trip cover `distance_m`."""
    a0, a1 = ACCEL_START_MPHPS, ACCEL_END_MPHPS
    c = (a0 - a1) / v_ref_mph
    t_acc = math.log(a0 / (a0 - c * v_cruise_mph)) / c
    acc_m = (a0 / c) * (t_acc - (1.0 - math.exp(-c * t_acc)) / c) * MPS_PER_MPH
    brake_m = 0.5 * v_cruise_mph * MPS_PER_MPH * v_cruise_mph / BRAKE_MPHPS
    return (distance_m - acc_m - brake_m) / (v_cruise_mph * MPS_PER_MPH)


def build_phase(name: str, lead_s: float, trips: int, period_s: float, v_cruise_mph: float,
                v_ref_mph: float, cruise_s: float, total_s: float | None = None) -> Cycle:
    """Trips start moving every `period_s` from `lead_s`; the rest of each period is dwell."""
    speed, moving_s = trip_speed_mph(v_cruise_mph, v_ref_mph, cruise_s)
    if moving_s > period_s:
        raise ValueError(f"{name}: the trip needs {moving_s:.1f} s, the period is {period_s} s")
    end = total_s if total_s is not None else math.floor(lead_s + trips * period_s)
    times, speeds = [], []
    for t in range(int(end) + 1):
        local = t - lead_s
        v = 0.0
        if 0.0 <= local < trips * period_s:
            v = speed(local - int(local // period_s) * period_s)
        times.append(float(t))
        speeds.append(round(v * KMH_PER_MPH, 2))
    return Cycle(name, tuple(times), tuple(speeds), tuple(0.0 for _ in times))


def arterial() -> Cycle:
    return build_phase("arterial", 19.5, 4, 68.0, 40.0, 40.0, 22.0)


def cbd() -> Cycle:
    return build_phase("cbd", 0.5, 14, 40.0, 20.0, 40.0, 18.0)


def commuter() -> Cycle:
    cruise = cruise_for_distance_s(55.0, 55.0, 4 * 1609.344)
    return build_phase("commuter", 19.5, 1, 329.0, 55.0, 55.0, cruise, total_s=329)


PHASES = {"arterial": arterial, "cbd": cbd, "commuter": commuter}

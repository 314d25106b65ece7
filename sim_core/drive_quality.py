"""How well a driven speed trace follows its schedule, as a chassis-dynamometer lab grades a
driver: the drive-quality ratings of SAE J2951 (2014) and the count of excursions beyond
EPA's speed tolerance (40 CFR 1066.425(b)).

SAE J2951, from the driven trace `v_d` and the schedule `v_t`, both at 10 Hz:
- each is smoothed by two passes of a centred 5-point moving average, and speeds of
  0.03 m/s or less are taken as 0;
- acceleration by central difference, a_i = (v_{i+1} - v_{i-1}) / 0.2 s;
- road-load force F_rl = A + B v + C v^2 (the dynamometer's target coefficients), inertia
  force F_i = M_e a with M_e = 1.015 ETW (the equivalent test weight plus 1.5 % for the
  rotating parts), distance d_i = v_i * 0.1 s;
- cycle energy CE = sum of max(0, F_rl + F_i) d_i (positive tractive work), distance
  D = sum of d_i, absolute speed change ASC = sum of |a_i| 0.1 s, inertial work
  IW = sum of max(0, F_i) d_i;
- the ratings are the driven value against the schedule's, in %: ER (CE), DR (D), ASCR
  (ASC), IWR (IW), and EER = (1 - (DR + 1) / (ER + 1)) (with DR, ER as fractions);
- RMSSE = sqrt(mean((v_d - v_t)^2)) of the smoothed traces.
The sums run over the samples whose smoothing and central difference have their whole
window (all but the first 5 and the last 5): a cycle starts and ends at rest, so the edges
carry no work.

EPA's tolerance, on the unsmoothed 10 Hz traces: the driven speed at time t must lie within
2 mph of the schedule's highest point within 1 s of t (above) and of its lowest point within
1 s of t (below). Each run of samples outside is one violation; EPA accepts a violation
shorter than 1 s, so those of 1 s or more are counted apart.

The car's own road load gives A, B and C: A = f m g (rolling resistance), B = 0, C = rho Cd
A_f / 2 (aerodynamic drag), each plus the car's coast-down term where it has one
(`vehicle.road_load_*`), and ETW is the car's test mass.
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass

import numpy as np

from .units import KMH_PER_MPS, MPS_PER_MPH

SAMPLE_S = 0.1  # J2951 works on 10 Hz traces
ROTATING_ALLOWANCE = 1.015  # M_e = 1.015 ETW (J2951)
STANDSTILL_MPS = 0.03  # smoothed speeds up to this are 0 (J2951)
SMOOTHING_REACH = 4  # two passes of a centred 5-point average reach 4 samples each way
EVALUATION_REACH = SMOOTHING_REACH + 1  # and the central difference one more
TOLERANCE_MPS = 2.0 * MPS_PER_MPH  # EPA: 2 mph
TOLERANCE_REACH = 10  # EPA: within 1 s of the point, 10 samples at 10 Hz
LONG_VIOLATION_SAMPLES = 10  # EPA accepts excursions shorter than 1 s
RATINGS = ("er_pct", "dr_pct", "eer_pct", "ascr_pct", "iwr_pct", "rmsse_kmh")
# every figure `DriveQuality.figures()` gives, with its type (a rating is None until there is one)
FIGURES = {**{name: float for name in RATINGS}, "cycle_energy_driven_j": float, "cycle_energy_target_j": float,
           "distance_driven_m": float, "distance_target_m": float, "tolerance_violations": int,
           "tolerance_violations_1s": int, "tolerance_outside_s": float, "samples_10hz": int}


@dataclass(frozen=True)
class RoadLoad:
    """Dynamometer road-load coefficients: F = A + B v + C v^2 (N, v in m/s), and the test mass."""
    a_n: float
    b_n_per_mps: float
    c_n_per_mps2: float
    test_mass_kg: float

    @classmethod
    def of_vehicle(cls, vehicle) -> "RoadLoad":
        """The car's own road load on the flat (module docstring): A = f m g + its coast-down A,
        B = its coast-down B, C = rho Cd A_f / 2 + its coast-down C."""
        return cls(a_n=vehicle.rolling_coefficient * vehicle.mass_kg * vehicle.gravity_mps2 + vehicle.road_load_a_n,
                   b_n_per_mps=vehicle.road_load_b_n_per_mps,
                   c_n_per_mps2=0.5 * vehicle.air_density_kg_m3 * vehicle.drag_coefficient * vehicle.frontal_area_m2
                   + vehicle.road_load_c_n_per_mps2,
                   test_mass_kg=vehicle.mass_kg)


def _smoothed(speeds_mps: np.ndarray) -> np.ndarray:
    """J2951's two passes of a centred 5-point moving average (4 fewer samples at each end),
    with standstill speeds set to 0."""
    window = np.full(5, 0.2)
    out = np.convolve(np.convolve(speeds_mps, window, "valid"), window, "valid")
    out[out <= STANDSTILL_MPS] = 0.0
    return out


def _trace_sums(smoothed_mps: np.ndarray, road: RoadLoad) -> np.ndarray:
    """(CE J, D m, ASC m/s, IW J) of the samples inside a smoothed stretch (one fewer at each
    end, for the central difference)."""
    v = smoothed_mps[1:-1]
    accel_mps2 = (smoothed_mps[2:] - smoothed_mps[:-2]) / (2.0 * SAMPLE_S)
    distance_m = v * SAMPLE_S
    inertia_n = ROTATING_ALLOWANCE * road.test_mass_kg * accel_mps2
    road_n = road.a_n + road.b_n_per_mps * v + road.c_n_per_mps2 * v * v
    return np.array([np.maximum(road_n + inertia_n, 0.0) @ distance_m, distance_m.sum(),
                     np.abs(accel_mps2).sum() * SAMPLE_S, np.maximum(inertia_n, 0.0) @ distance_m])


def _band_mps(target_mps: np.ndarray, first: int, stop: int) -> tuple[np.ndarray, np.ndarray]:
    """EPA's band for samples [first, stop) of a 10 Hz schedule: the schedule's lowest and
    highest point within 1 s of each, less and plus 2 mph (the window cut at the ends of the
    data, which repeating the end value does)."""
    reach, n = TOLERANCE_REACH, len(target_mps)
    if stop <= first:
        return np.empty(0), np.empty(0)
    lo, hi = max(0, first - reach), min(n, stop + reach)
    part = np.pad(np.asarray(target_mps[lo:hi], dtype=float), (reach - (first - lo), reach - (hi - stop)), mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(part, 2 * reach + 1)
    return windows.min(axis=1) - TOLERANCE_MPS, windows.max(axis=1) + TOLERANCE_MPS


def tolerance_band_kmh(schedule_kmh) -> tuple[np.ndarray, np.ndarray]:
    """EPA's band around a whole 10 Hz schedule in km/h: (lower, upper), the lower never below 0."""
    schedule_mps = np.asarray(schedule_kmh, dtype=float) / KMH_PER_MPS
    lower, upper = _band_mps(schedule_mps, 0, len(schedule_mps))
    return np.maximum(lower, 0.0) * KMH_PER_MPS, upper * KMH_PER_MPS


class DriveQuality:
    """The ratings of one run, kept up to date as its trace arrives (from the run's recorder,
    a block of rows at a time): the finished part of every sum is kept, so a reading costs
    the last few samples only. Rows come at any raster; the trace is resampled to 10 Hz by
    linear interpolation."""

    def __init__(self, road: RoadLoad):
        self.road = road
        self.driven = array("d")  # 10 Hz, m/s
        self.target = array("d")
        self._last_row: tuple[float, float, float] | None = None
        self._start_s = 0.0  # the time of the first 10 Hz sample
        self._sums_driven = np.zeros(4)
        self._sums_target = np.zeros(4)
        self._squares = 0.0
        self._evaluated = 0  # samples whose ratings terms are in the sums
        self._checked = 0  # samples checked against the tolerance for good
        self._violations = 0
        self._long_violations = 0
        self._outside_s = 0.0
        self._run = 0  # samples in the violation running at `_checked`
        self._figures: dict | None = None  # the last reading, until more rows come
        self.revision = 0  # one more each time rows come: a reader's copy of the figures is stale

    def add_rows(self, time_s, driven_mps, target_mps) -> None:
        """Rows of the trace (time in s, both speeds in m/s), in time order. Rows without a
        schedule (NaN) are not a trace to judge and are left out."""
        time_s, driven_mps, target_mps = (np.asarray(x, dtype=float) for x in (time_s, driven_mps, target_mps))
        keep = np.isfinite(target_mps) & np.isfinite(driven_mps)
        time_s, driven_mps, target_mps = time_s[keep], driven_mps[keep], target_mps[keep]
        if not len(time_s):
            return
        if self._last_row is not None:
            time_s = np.concatenate(([self._last_row[0]], time_s))
            driven_mps = np.concatenate(([self._last_row[1]], driven_mps))
            target_mps = np.concatenate(([self._last_row[2]], target_mps))
        if not self.driven:
            self._start_s = math.ceil(time_s[0] / SAMPLE_S - 1e-9) * SAMPLE_S
        last = math.floor((time_s[-1] - self._start_s) / SAMPLE_S + 1e-9)
        grid = self._start_s + SAMPLE_S * np.arange(len(self.driven), last + 1)
        self.driven.extend(np.interp(grid, time_s, driven_mps))
        self.target.extend(np.interp(grid, time_s, target_mps))
        self._last_row = (float(time_s[-1]), float(driven_mps[-1]), float(target_mps[-1]))
        self._figures = None
        self.revision += 1
        self._settle()

    def _settle(self) -> None:
        """Add to the kept sums every sample whose windows are now whole."""
        n = len(self.driven)
        stop = n - EVALUATION_REACH
        first = max(self._evaluated, EVALUATION_REACH)
        if stop > first:
            reach = EVALUATION_REACH
            driven = _smoothed(np.frombuffer(self.driven, dtype=float)[first - reach:stop + reach])
            target = _smoothed(np.frombuffer(self.target, dtype=float)[first - reach:stop + reach])
            self._sums_driven += _trace_sums(driven, self.road)
            self._sums_target += _trace_sums(target, self.road)
            self._squares += float(((driven[1:-1] - target[1:-1]) ** 2).sum())
            self._evaluated = stop
        checked_stop = n - TOLERANCE_REACH
        if checked_stop > self._checked:
            self._count_violations(self._checked, checked_stop, keep=True)
            self._checked = checked_stop

    def _count_violations(self, first: int, stop: int, keep: bool) -> tuple[int, int, float]:
        """Violations (all, of 1 s or more) and seconds outside, counting samples [first, stop)
        after those already counted; kept, or only returned."""
        driven = np.frombuffer(self.driven, dtype=float)[first:stop]
        lower, upper = _band_mps(np.frombuffer(self.target, dtype=float), first, stop)
        outside = (driven < lower) | (driven > upper)
        violations, long_violations, run = self._violations, self._long_violations, self._run
        for out in outside.tolist():
            run = run + 1 if out else 0
            violations += run == 1
            long_violations += run == LONG_VIOLATION_SAMPLES
        outside_s = self._outside_s + float(outside.sum()) * SAMPLE_S
        if keep:
            self._violations, self._long_violations, self._run, self._outside_s = violations, long_violations, run, outside_s
        return violations, long_violations, outside_s

    def figures(self) -> dict:
        """The ratings so far (None until the schedule has done work and moved), with the
        tolerance count; the last samples, whose windows are not yet whole, are judged on
        what there is for the tolerance and left out of the ratings."""
        if self._figures is None:
            self._figures = self._reading()
        return dict(self._figures)

    def _reading(self) -> dict:
        n = len(self.driven)
        violations, long_violations, outside_s = self._count_violations(self._checked, n, keep=False) if n else (0, 0, 0.0)
        outside_s = float(outside_s)
        driven, target = self._sums_driven, self._sums_target
        samples = max(self._evaluated - EVALUATION_REACH, 0)
        ce_d, d_d, asc_d, iw_d = (float(x) for x in driven)
        ce_t, d_t, asc_t, iw_t = (float(x) for x in target)

        def rating(d: float, t: float) -> float | None:
            return 100.0 * (d - t) / t if t > 0 else None

        er, dr = rating(ce_d, ce_t), rating(d_d, d_t)
        # EER is distance per energy against the schedule's: none for a car that did no work
        eer = 100.0 * (1.0 - (d_d / d_t) / (ce_d / ce_t)) if er is not None and dr is not None and ce_d > 0 else None
        return {
            "er_pct": er, "dr_pct": dr, "eer_pct": eer,
            "ascr_pct": rating(asc_d, asc_t), "iwr_pct": rating(iw_d, iw_t),
            "rmsse_kmh": math.sqrt(self._squares / samples) * KMH_PER_MPS if samples else None,
            "cycle_energy_driven_j": ce_d, "cycle_energy_target_j": ce_t,
            "distance_driven_m": d_d, "distance_target_m": d_t,
            "tolerance_violations": violations, "tolerance_violations_1s": long_violations,
            "tolerance_outside_s": outside_s, "samples_10hz": n,
        }


def drive_quality(time_s, driven_mps, target_mps, road: RoadLoad) -> dict:
    """The ratings of a whole trace (see the module docstring)."""
    dq = DriveQuality(road)
    dq.add_rows(time_s, driven_mps, target_mps)
    return dq.figures()

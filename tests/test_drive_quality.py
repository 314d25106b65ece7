"""SAE J2951's ratings and EPA's tolerance count, against hand values."""

import math

import numpy as np
import pytest

from sim_core.runspec import RunSpec
from sim_core.drive_quality import DriveQuality, RoadLoad, drive_quality, tolerance_band_kmh
from sim_core.params import load_params

ROAD = RoadLoad(a_n=120.0, b_n_per_mps=0.0, c_n_per_mps2=0.4, test_mass_kg=1400.0)
MPH = 0.44704


def _times(duration_s: float, raster_s: float = 0.1) -> np.ndarray:
    return np.round(np.arange(0.0, duration_s + 1e-9, raster_s), 9)


def _wave_mps(t):
    """Two smooth trips from rest to 20 m/s and back, 60 s each."""
    return 10.0 * (1.0 - np.cos(2.0 * math.pi * t / 60.0))


def test_the_schedule_itself_scores_zero_on_every_rating():
    t = _times(120.0)
    q = drive_quality(t, _wave_mps(t), _wave_mps(t), ROAD)
    for key in ("er_pct", "dr_pct", "eer_pct", "ascr_pct", "iwr_pct", "rmsse_kmh"):
        assert q[key] == pytest.approx(0.0, abs=1e-12), key
    assert q["tolerance_violations"] == 0 and q["tolerance_outside_s"] == 0.0


def test_a_cruise_5_percent_faster_scores_the_hand_values():
    """Constant 20 m/s against 21 m/s for 100 s: no acceleration, so CE = (A + C v^2) v * time."""
    t = _times(100.0)
    q = drive_quality(t, np.full(len(t), 21.0), np.full(len(t), 20.0), ROAD)
    er = ((120.0 + 0.4 * 21.0 ** 2) * 21.0) / ((120.0 + 0.4 * 20.0 ** 2) * 20.0) - 1.0  # 0.0929...
    assert q["dr_pct"] == pytest.approx(5.0, rel=1e-12)
    assert q["er_pct"] == pytest.approx(100.0 * er, rel=1e-12)
    assert q["eer_pct"] == pytest.approx(100.0 * (1.0 - 1.05 / (1.0 + er)), rel=1e-12)
    assert q["rmsse_kmh"] == pytest.approx(3.6, rel=1e-12)  # 1 m/s
    assert q["distance_target_m"] == pytest.approx(20.0 * 0.1 * (1001 - 10))  # all samples but 5 at each end
    assert q["ascr_pct"] is None and q["iwr_pct"] is None  # no speed change on either: nothing to rate
    # 1 m/s above the schedule is beyond 2 mph (0.894 m/s) the whole time: one violation, 100.1 s outside
    assert (q["tolerance_violations"], q["tolerance_violations_1s"]) == (1, 1)
    assert q["tolerance_outside_s"] == pytest.approx(100.1)


def test_a_trace_5_percent_faster_everywhere_scales_as_the_formulas_say():
    """Speeds x 1.05: distance and speed change scale by 1.05, inertial work (force x distance)
    by 1.05^2; RMSSE is 5 % of the schedule's RMS speed."""
    t = _times(120.0)
    q = drive_quality(t, 1.05 * _wave_mps(t), _wave_mps(t), ROAD)
    # to 0.01 points: J2951 takes speeds up to 0.03 m/s as 0, which cuts a few more samples of
    # the slower trace as it leaves and reaches rest
    assert q["dr_pct"] == pytest.approx(5.0, abs=0.01)
    assert q["ascr_pct"] == pytest.approx(5.0, abs=0.01)
    assert q["iwr_pct"] == pytest.approx(10.25, abs=0.01)
    # RMSSE: 5 % of the schedule's RMS over the rated samples (all but 5 at each end); the
    # smoothing leaves a 60 s wave as it is to 1e-3
    assert q["rmsse_kmh"] == pytest.approx(0.05 * np.sqrt(np.mean(_wave_mps(t)[5:-5] ** 2)) * 3.6, rel=1e-3)
    assert q["rmsse_kmh"] == pytest.approx(0.05 * 10.0 * math.sqrt(1.5) * 3.6, rel=1e-2)  # and of the wave's 10 sqrt(3/2) m/s
    assert q["er_pct"] > 5.0  # more speed: more drag and more inertial work per metre
    slower = drive_quality(t, 0.95 * _wave_mps(t), _wave_mps(t), ROAD)
    assert slower["dr_pct"] == pytest.approx(-5.0, abs=0.01) and slower["er_pct"] < -5.0 and slower["iwr_pct"] < 0


def test_tolerance_excursions_are_counted_and_those_of_a_second_apart():
    t = _times(80.0)
    target = np.full(len(t), 10.0)
    driven = target.copy()
    driven[(t >= 20.0) & (t < 20.45)] += 1.5  # 5 samples: 0.5 s outside, accepted by EPA
    driven[(t >= 50.0) & (t < 51.95)] -= 1.5  # 20 samples: 2 s below
    driven[(t >= 60.0) & (t < 65.0)] += 0.8  # within 2 mph: not a violation
    q = drive_quality(t, driven, target, ROAD)
    assert (q["tolerance_violations"], q["tolerance_violations_1s"]) == (2, 1)
    assert q["tolerance_outside_s"] == pytest.approx(2.5)


def test_a_trace_2_s_late_is_outside_the_band_where_the_hand_count_says():
    """A trip (rest, 1 m/s^2 to 10 m/s at t = 10..20 s, cruise, 1 m/s^2 down at t = 40..50 s)
    driven 2 s late. On the ramp up the band's lower edge is the schedule 1 s before, less
    2 mph: (t - 11) - 0.894, above the late trace's t - 12 from t = 11.894 s (where the edge
    passes 0) to t = 21.106 s (where the trace reaches 10 - 0.894): samples 11.9 .. 21.1 s,
    93 of them. On the way down the upper edge is (51 - t) + 0.894 under the late 52 - t, from
    41.894 s to 51.106 s: 93 samples again. Two violations, both over a second, 18.6 s outside."""
    t = _times(70.0)
    knots_s, knots_mps = [0.0, 10.0, 20.0, 40.0, 50.0, 70.0], [0.0, 0.0, 10.0, 10.0, 0.0, 0.0]
    target = np.interp(t, knots_s, knots_mps)
    late = np.interp(t - 2.0, knots_s, knots_mps)
    q = drive_quality(t, late, target, ROAD)
    assert (q["tolerance_violations"], q["tolerance_violations_1s"]) == (2, 2)
    assert q["tolerance_outside_s"] == pytest.approx(18.6)
    early = drive_quality(t, np.interp(t + 2.0, knots_s, knots_mps), target, ROAD)  # 2 s early: the mirror image
    assert (early["tolerance_violations"], early["tolerance_outside_s"]) == (2, pytest.approx(18.6))
    within = drive_quality(t, np.interp(t - 0.5, knots_s, knots_mps), target, ROAD)  # half a second late: inside
    assert within["tolerance_violations"] == 0


def test_the_band_takes_the_schedules_extremes_within_a_second():
    schedule = np.r_[np.zeros(20), np.full(20, 36.0)]  # a step from 0 to 36 km/h at sample 20 (t = 2 s)
    lower, upper = tolerance_band_kmh(schedule)
    width = 2.0 * MPH * 3.6  # 3.2187 km/h
    assert upper[9] == pytest.approx(width) and upper[10] == pytest.approx(36.0 + width)  # 1 s before the step
    assert lower[29] == 0.0 and lower[30] == pytest.approx(36.0 - width)  # 1 s after it, never below 0


def test_arriving_in_blocks_at_any_raster_gives_the_same_ratings():
    """The live reading (rows a block at a time, at the recorder's 10 ms raster) ends where the
    whole trace at 10 Hz does."""
    t_fine = _times(120.0, 0.01)
    live = DriveQuality(ROAD)
    for start in range(0, len(t_fine), 37):
        part = slice(start, start + 37)
        live.add_rows(t_fine[part], 1.03 * _wave_mps(t_fine[part]) + 0.2, _wave_mps(t_fine[part]))
        if start == 37 * 100:  # mid-run, a reading is the trace so far
            t_so_far = t_fine[:start + 37]
            assert live.figures()["distance_driven_m"] == pytest.approx(
                drive_quality(t_so_far, 1.03 * _wave_mps(t_so_far) + 0.2, _wave_mps(t_so_far), ROAD)["distance_driven_m"])
    t = _times(120.0)
    whole = drive_quality(t, 1.03 * _wave_mps(t) + 0.2, _wave_mps(t), ROAD)
    got = live.figures()
    for key, value in whole.items():
        assert got[key] == pytest.approx(value, rel=1e-9, abs=1e-9), key


def test_the_cars_road_load_is_rolling_and_drag():
    road = RoadLoad.of_vehicle(load_params().vehicle)
    assert road.a_n == pytest.approx(0.009 * 1373.0 * 9.81)  # f m g = 121.2 N
    assert road.b_n_per_mps == 0.0
    assert road.c_n_per_mps2 == pytest.approx(0.5 * 1.2 * 0.335 * 2.0)  # rho Cd A / 2 = 0.402 kg/m
    assert road.test_mass_kg == 1373.0


def test_a_recorded_run_is_judged_against_its_cycle(tmp_path):
    """The PI driver on ARTERIAL, judged from the recorded trace: the distances agree with the
    simulator's own and the cycle's, and the driver follows as a good dyno driver does."""
    from shev_dash.studies.batch import run_batch
    from sim_core.cycles import load_cycle
    summary = run_batch(RunSpec(dt_s=0.005), log_path=tmp_path / "run.parquet")
    q = summary["drive_quality"]
    assert q["distance_driven_m"] == pytest.approx(summary["distance_km"] * 1000.0, rel=0.005)
    assert q["distance_target_m"] == pytest.approx(load_cycle("arterial").distance_km() * 1000.0, rel=0.005)
    assert q["samples_10hz"] == pytest.approx(291 * 10, abs=2)
    assert abs(q["dr_pct"]) < 0.5 and abs(q["iwr_pct"]) < 3.0 and q["rmsse_kmh"] < 1.0 and q["tolerance_violations"] == 0
    assert q["eer_pct"] == pytest.approx(100.0 * (1.0 - (1.0 + q["dr_pct"] / 100.0) / (1.0 + q["er_pct"] / 100.0)))


def test_a_car_given_by_its_coast_down_coefficients_is_judged_with_them():
    from sim_core.blocks.vehicle import VehicleParams, coastdown_params
    road = RoadLoad.of_vehicle(VehicleParams(**coastdown_params(30.0, 0.2, 0.018)))
    assert (road.a_n, road.b_n_per_mps, road.c_n_per_mps2) == pytest.approx((133.4466, 1.990078, 0.400651), rel=1e-5)


def test_a_car_that_never_moves_has_no_energy_economy_rating():
    """Standing still through a cycle: ER and DR -100 %, EER undefined (no work done), the
    whole moving part outside the band."""
    t = _times(120.0)
    q = drive_quality(t, np.zeros(len(t)), _wave_mps(t), ROAD)
    assert q["er_pct"] == pytest.approx(-100.0) and q["dr_pct"] == pytest.approx(-100.0) and q["eer_pct"] is None
    assert q["tolerance_violations"] == 2 and q["tolerance_outside_s"] > 60.0  # one excursion per trip of the wave


def test_every_batch_run_is_judged_log_or_not_as_its_log_would_be(tmp_path):
    """The summary's ratings come from the speed trace the kernel keeps at each control period:
    a run without a log has them, equal to the logged run's, and both equal the ratings made
    from the log's own recorded rows (time, speed and cycle speed, at the 10 ms raster)."""
    import pyarrow.parquet as pq
    from shev_dash.studies.batch import run_batch
    spec = RunSpec(dt_s=0.005)
    logged = run_batch(spec, log_path=tmp_path / "run.parquet")["drive_quality"]
    unlogged = run_batch(spec)["drive_quality"]
    table = pq.read_table(tmp_path / "run.parquet").to_pydict()
    column = {name.split(" [")[0]: np.asarray(values, dtype=float) for name, values in table.items()}
    from_log = DriveQuality(RoadLoad.of_vehicle(load_params().vehicle))
    from_log.add_rows(column["time_s"], column["vehicle_speed_kmh"] / 3.6, column["cycle_speed_kmh"] / 3.6)
    assert unlogged == logged and unlogged["samples_10hz"] > 2900
    for key, value in from_log.figures().items():
        assert unlogged[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key


@pytest.mark.parametrize("kernel", ["compiled", "python"])
def test_the_kernels_speed_trace_is_whole_however_often_its_buffer_fills(kernel):
    """The trace handed on in pieces of 7 rows (its buffer full every 7 control periods) is the
    one handed on whole, row for row, in both kernels: one row a control period, none lost or twice."""
    from sim_core.cycles import load_cycle
    from sim_core.simulator import Simulator
    pieces = {}
    for rows in (7, 10_000):
        sim = Simulator(load_params(), load_cycle("arterial"), dt_s=0.005, kernel=kernel)
        kept: list = []
        sim.watch_speed_trace(lambda *columns, kept=kept: kept.append(np.column_stack(columns)), rows=rows)
        sim.run(30.0 if kernel == "python" else 120.0)
        sim.flush_speed_trace()
        pieces[rows] = np.concatenate(kept)
    assert len(pieces[7]) == len(pieces[10_000]) == round(sim.time_s / sim.params.controller.step_s)
    assert np.array_equal(pieces[7], pieces[10_000])
    assert np.allclose(np.diff(pieces[7][:, 0]), sim.params.controller.step_s)

"""Sweeps and calibrations: the design, the constraint grammar, and studies run on a real
two-worker Dask LocalCluster (with physics checks that fail if the model or the bookkeeping
of the points is wrong)."""

import json
import math
import os
import signal

import pytest
from helpers import need

from sim_core.runspec import RunSpec
from sim_core.cycles import load_cycle
from sim_core.errors import InputError, ParameterError
from sim_core.params import load_params
from shev_dash.studies.design import design_points, parse_constraint, parse_variation
from shev_dash.studies.sweep import StudyTable, figure_keys, run_sweep

pytestmark = pytest.mark.slow  # servers, browsers, clusters or long runs: not in the quick subset

distributed = need("distributed")


def test_a_variation_is_a_list_or_an_evenly_spaced_range_and_names_what_is_wrong():
    assert parse_variation("vehicle.mass_kg=1200:1600:3").grid_values() == (1200.0, 1400.0, 1600.0)
    assert parse_variation("engine.power_max_w=30000, 45000").grid_values() == (30000.0, 45000.0)
    assert parse_variation("battery.module_count=20:30:3").grid_values() == (20, 25, 30)  # a whole-number field stays whole
    assert parse_variation("controller.strategy=fuzzy").values == ("fuzzy",)
    with pytest.raises(ParameterError) as bad:
        parse_variation("vehicle.mass_kg=1200,-5")
    assert bad.value.field == "vehicle.mass_kg"
    with pytest.raises(ParameterError) as bad:
        parse_variation("vehicle.weight=1,2")
    assert bad.value.field == "vehicle.weight"
    with pytest.raises(ParameterError) as bad:
        parse_variation("vehicle.mass_kg=1200:1600:0")
    assert "count" in str(bad.value)


def test_designs_cross_the_points_with_the_strategies():
    mass = parse_variation("vehicle.mass_kg=1200,1400,1600")
    power = parse_variation("engine.power_max_w=30000:60000:7")
    grid = design_points([mass, power], ["fuzzy", "ecms"])
    assert len(grid) == 3 * 7 * 2
    assert {p["controller.strategy"] for p in grid} == {"fuzzy", "ecms"}
    assert len({json.dumps(p, sort_keys=True) for p in grid}) == len(grid)
    drawn = design_points([mass, power], ["fuzzy"], design="random", count=50, seed=3)
    assert len(drawn) == 50 and drawn == design_points([mass, power], ["fuzzy"], design="random", count=50, seed=3)
    assert {p["vehicle.mass_kg"] for p in drawn} <= {1200.0, 1400.0, 1600.0}  # a list is drawn from
    powers = [p["engine.power_max_w"] for p in drawn]
    assert all(30000 <= w <= 60000 for w in powers) and len(set(powers)) == 50  # a range uniformly
    with pytest.raises(ParameterError) as twice:
        design_points([mass, mass], ["fuzzy"])
    assert twice.value.field == "vehicle.mass_kg"


def test_constraints_are_parsed_by_the_grammar_and_never_run_as_python():
    keys = figure_keys()
    balance = parse_constraint("abs(soc_final-soc_initial)<=0.02", keys)
    assert balance.violation({"soc_final": 0.71, "soc_initial": 0.7}) == pytest.approx(-0.01)
    assert balance.violation({"soc_final": 0.65, "soc_initial": 0.7}) == pytest.approx(0.03)
    floor = parse_constraint("soc_min >= 0.6", keys)
    assert floor.violation({"soc_min": 0.55}) == pytest.approx(0.05) and floor.violation({"soc_min": 0.65}) < 0
    assert floor.violation({}) == math.inf  # a missing figure never passes
    ratio = parse_constraint("-fuel_g / distance_km * 2 + 1 < -(3 - 1)", keys)
    assert ratio.violation({"fuel_g": 10.0, "distance_km": 2.0}) == pytest.approx(-9.0 + 2.0)
    assert parse_constraint("soc_max < 0.5", keys).violation({"soc_max": 0.5}) > 0  # strict: equality fails
    for text in ("__import__('os').system('true') >= 0", "soc_min >= 0.6; soc_max", "soc_min", "soc_min >= ",
                 "open(1) <= 2", "fuel_g ** 2 <= 1", "soc_minimum >= 0.1"):
        with pytest.raises(InputError) as bad:
            parse_constraint(text, keys)
        assert bad.value.field == "constraint"


@pytest.fixture(scope="module")
def processes():
    """A private Dask cluster of two worker processes."""
    from shev_dash.studies.cluster import ClusterSpec, study_workers
    with study_workers(ClusterSpec(workers=2, local="processes")) as workers:
        yield workers


@pytest.fixture(scope="module")
def threads():
    """Two threads of this process."""
    from shev_dash.studies.cluster import ClusterSpec, study_workers
    with study_workers(ClusterSpec(workers=2, local="threads")) as workers:
        yield workers


@pytest.fixture(scope="module")
def arterial():
    return load_cycle("arterial")


def _rows(path):
    return {(r["vehicle.mass_kg"] if "vehicle.mass_kg" in r else None, r["controller.strategy"]): r
            for r in StudyTable(path).rows}


def test_a_sweep_on_two_workers_writes_one_row_per_point_and_resumes(processes, arterial, tmp_path):
    out = tmp_path / "study.parquet"
    mass = parse_variation("vehicle.mass_kg=1200:1600:3")
    params = load_params()
    result = run_sweep(processes, params, RunSpec(cycle=arterial, dt_s=0.01), [mass], ["fuzzy", "thermostat"], out)
    assert result == {"points": 6, "skipped": 0, "ran": 6, "failed": 0, "out": str(out)}
    rows = _rows(out)
    assert len(rows) == 6 and all(r["error"] is None for r in rows.values())
    for strategy in ("fuzzy", "thermostat"):
        fuel = [rows[(m, strategy)]["fuel_corrected_l_per_100km"] for m in (1200.0, 1400.0, 1600.0)]
        assert fuel[0] < fuel[1] < fuel[2], (strategy, fuel)  # a heavier car burns more, corrected for SOC
        for m in (1200.0, 1400.0, 1600.0):
            assert rows[(m, strategy)]["energy_balance_error_pct"] < 1e-6
    # the point's own figure is what a single run of the same car gives
    from shev_dash.studies.batch import run_batch
    single = run_batch(RunSpec(cycle=arterial, dt_s=0.01, strategy="fuzzy", overrides={"vehicle.mass_kg": 1400.0}), params)
    assert rows[(1400.0, "fuzzy")]["fuel_g"] == single["fuel_g"]
    # run again with one more mass: only the new points run
    more = parse_variation("vehicle.mass_kg=1200:1800:4")
    again = run_sweep(processes, params, RunSpec(cycle=arterial, dt_s=0.01), [more], ["fuzzy", "thermostat"], out)
    assert again["skipped"] == 3 * 2 and again["ran"] == 2  # 1200, 1400 and 1600 are held; 1800 is new
    assert len(StudyTable(out).rows) == 8


def test_a_bigger_battery_narrows_the_thermostat_soc_swing_and_a_bad_point_fails_alone(threads, arterial, tmp_path):
    out = tmp_path / "battery.parquet"
    params = load_params().with_overrides({"thermostat.soc_off": 0.75})
    capacity = parse_variation("battery.capacity_ah=15,25,40")
    on = parse_variation("thermostat.soc_on=0.5,0.8")  # 0.8 is above soc_off: that point cannot be built
    result = run_sweep(threads, params, RunSpec(cycle=arterial, repeat=2, dt_s=0.01), [capacity, on], ["thermostat"], out)
    assert result["failed"] == 3 and result["ran"] == 6
    rows = StudyTable(out).rows
    bad = [r for r in rows if r["thermostat.soc_on"] == 0.8]
    assert all("thermostat.soc_on" in r["error"] and r["fuel_g"] is None for r in bad)
    swing = {r["battery.capacity_ah"]: r["soc_swing"] for r in rows if r["error"] is None}
    assert swing[15.0] > swing[25.0] > swing[40.0] > 0, swing
    # resume: the failed points run again (and fail again), the good ones are skipped
    again = run_sweep(threads, params, RunSpec(cycle=arterial, repeat=2, dt_s=0.01), [capacity, on], ["thermostat"], out)
    assert again["skipped"] == 3 and again["failed"] == 3


def test_a_sweep_with_the_optimum_gives_each_point_its_gap(threads, arterial, tmp_path):
    from sim_core.optimum import held_car, optimum
    out = tmp_path / "gap.parquet"
    charge = parse_variation("power_follower.charge_power_w=2000,8000")
    result = run_sweep(threads, load_params(), RunSpec(cycle=arterial, dt_s=0.01), [charge], ["power-follower"], out, optimum=True)
    assert result["ran"] == 2 and result["failed"] == 0
    rows = StudyTable(out).rows
    for row in rows:  # each point against the optimum to its own final SOC: above it
        held = held_car(load_params(), row["battery_temperature_mean_c"])  # the pack at the run's mean temperature
        best_possible = optimum(held, RunSpec(cycle=arterial), soc_final=row["soc_final"])["fuel_g"]
        assert row["optimum_fuel_g"] == pytest.approx(best_possible, rel=1e-12)
        assert row["gap_to_optimum_pct"] == pytest.approx(100.0 * (row["fuel_g"] / best_possible - 1.0))
        assert row["gap_to_optimum_pct"] > 0.0


def test_points_run_side_by_side_in_threads_give_each_points_own_run(threads, arterial, tmp_path):
    """Two threads drive two cars at once (the kernel releases the interpreter lock, and nothing
    of one run is shared with the other): every point's figures are those of the same point
    run alone, to the bit."""
    from shev_dash.studies.design import design_points
    from shev_dash.studies.sweep import make_tasks, run_point
    mass = parse_variation("vehicle.mass_kg=1150:1750:6")
    spec, params = RunSpec(cycle=arterial, dt_s=0.01), load_params()
    result = run_sweep(threads, params, spec, [mass], ["fuzzy", "ecms"], tmp_path / "threads.parquet")
    assert result["ran"] == 12 and result["failed"] == 0 and threads.count == 2
    rows = {r["point_id"]: r for r in StudyTable(tmp_path / "threads.parquet").rows}
    for task in make_tasks(params, spec, design_points([mass], ["fuzzy", "ecms"], "grid", 0, 0)):
        alone = run_point(task)
        for key in ("fuel_g", "soc_final", "speed_error_rms_kmh", "energy_kwh.battery_loss", "engine_starts"):
            assert rows[task.point_id][key] == alone[key], (task.values, key)


def test_a_killed_worker_costs_only_its_points(processes, arterial, tmp_path):
    out = tmp_path / "killed.parquet"
    mass = parse_variation("vehicle.mass_kg=1100:1700:8")
    pids = list(processes.client.run(os.getpid).values())
    killed = []

    def kill_one(row, done, total):
        if not killed:
            os.kill(pids[0], signal.SIGKILL)  # mid-sweep: the other points are running or waiting
            killed.append(pids[0])

    result = run_sweep(processes, load_params(), RunSpec(cycle=arterial, repeat=2, dt_s=0.01), [mass], ["ecms"], out,
                       on_row=kill_one)
    assert killed and result["ran"] == 8 and result["failed"] == 0
    rows = StudyTable(out).rows
    assert sorted(r["vehicle.mass_kg"] for r in rows) == pytest.approx([1100 + 600 * i / 7 for i in range(8)])
    processes.client.wait_for_workers(2, timeout=60)  # the nanny restarted it


def test_a_calibration_beats_its_baseline_resumes_and_its_file_reproduces_the_figure(threads, arterial, tmp_path):
    from shev_dash.studies.calibrate import calibrate, default_storage, search_space, vehicle_file_text
    from shev_dash.studies.batch import run_batch
    params = load_params()
    constraints = [parse_constraint("soc_min >= 0.45", figure_keys())]
    storage = default_storage(tmp_path)
    dims = search_space("power-follower")
    assert {d.key for d in dims} == {f"power_follower.{k}" for k in (
        "soc_lo", "soc_hi", "charge_power_w", "min_fraction", "max_fraction", "rate_up_w_per_s", "rate_down_w_per_s",
        "min_off_s")}
    spec = RunSpec(cycle=arterial, repeat=2, dt_s=0.01, strategy="power-follower")
    first = calibrate(threads, params, spec, "fuel_corrected_l_per_100km", constraints, 30, storage, dims, seed=1)
    assert first["trials"] == 30 and first["baseline_feasible"]
    assert first["best_value"] < first["baseline_value"], first
    # how much of the gap to the DP optimum the calibration closed: the baseline against the
    # optimum to its own final SOC, the best trial against the optimum to its own
    from sim_core.optimum import held_car, optimum
    baseline = run_batch(spec, params)
    base_possible = optimum(held_car(params, baseline["battery_temperature_mean_c"]), RunSpec(cycle=arterial, repeat=2),
                            soc_final=baseline["soc_final"])["fuel_g"]
    assert first["baseline_optimum_fuel_g"] == pytest.approx(base_possible, rel=1e-12)
    assert first["baseline_gap_pct"] == pytest.approx(100.0 * (baseline["fuel_g"] / base_possible - 1.0))
    assert first["best_gap_pct"] is not None and first["best_optimum_fuel_g"] > 0.0
    if first["baseline_gap_pct"] > 0:
        assert first["gap_closed_pct"] == pytest.approx(
            100.0 * (first["baseline_gap_pct"] - first["best_gap_pct"]) / first["baseline_gap_pct"])
    resumed = calibrate(threads, params, spec, "fuel_corrected_l_per_100km", constraints, 36, storage, dims, seed=1,
                        optimum=False)
    assert resumed["study"] == first["study"] and resumed["trials"] == 36 and resumed["best_value"] <= first["best_value"]
    best_file = tmp_path / "best.toml"
    best_file.write_text(vehicle_file_text(resumed["best_params_full"]))
    again = run_batch(RunSpec(cycle=arterial, repeat=2, dt_s=0.01), load_params(best_file))
    assert again["strategy"] == "power-follower"
    assert again["fuel_corrected_l_per_100km"] == pytest.approx(resumed["best_value"], rel=1e-6)
    assert again["soc_min"] >= 0.45


def test_an_idle_private_cluster_is_closed_and_the_next_study_starts_it_again(tmp_path, monkeypatch, arterial):
    """The private cluster took a tenth of a core between studies, for good: idle for
    IDLE_CLOSE_S it is closed (its processes gone), and the next study starts it again."""
    import psutil
    from helpers import wait_until
    from shev_dash.studies import study_jobs
    from shev_dash.studies.cluster import ClusterSpec
    from shev_dash.studies.design import parse_variation
    monkeypatch.setattr(study_jobs, "IDLE_CLOSE_S", 1.0)
    jobs = study_jobs.StudyJobs(tmp_path / "studies", ClusterSpec(workers=1))
    params = load_params()
    try:
        def sweep() -> str:
            work = ("sweep", params, RunSpec(cycle=arterial, dt_s=0.01), [parse_variation("vehicle.mass_kg=1300")],
                    ["thermostat"], {"design": "grid", "count": 1, "seed": 0, "optimum": False})
            study = jobs.submit("sweep", {"cycle": "arterial"}, 1, work)
            assert wait_until(lambda: jobs.get(study["id"])["status"] == "done", timeout=120), jobs.get(study["id"])
            return study["id"]

        before = {p.pid for p in psutil.Process().children(recursive=True)}  # (the module's own cluster among them)
        sweep()
        cluster = [p for p in psutil.Process().children(recursive=True) if p.pid not in before]
        assert cluster, "the study ran on a cluster of processes"
        assert wait_until(lambda: jobs._workers is None, timeout=10)
        assert wait_until(lambda: not any(p.is_running() and p.status() != psutil.STATUS_ZOMBIE for p in cluster), timeout=10)
        sweep()  # again, on a cluster started anew
    finally:
        jobs.shutdown()


def test_a_servers_study_on_threads_runs_beside_it_and_its_threads_end_when_idle(tmp_path, monkeypatch, arterial):
    """`serve --local threads`: a sweep submitted as a job runs on threads of the server's
    process (no process started), its rows are the points' own, and the idle pool is closed."""
    import threading
    import psutil
    from helpers import wait_until
    from shev_dash.studies import study_jobs
    from shev_dash.studies.cluster import ClusterSpec
    monkeypatch.setattr(study_jobs, "IDLE_CLOSE_S", 0.5)
    jobs = study_jobs.StudyJobs(tmp_path / "studies", ClusterSpec(workers=2, local="threads"))
    children = {p.pid for p in psutil.Process().children(recursive=True)}
    threads_before = set(threading.enumerate())  # (the module's own pool among them)
    try:
        work = ("sweep", load_params(), RunSpec(cycle=arterial, dt_s=0.01), [parse_variation("vehicle.mass_kg=1300,1500")],
                ["thermostat"], {"design": "grid", "count": 2, "seed": 0, "optimum": False})
        study = jobs.submit("sweep", {"cycle": "arterial"}, 2, work)
        assert wait_until(lambda: jobs.get(study["id"])["status"] == "done", timeout=120), jobs.get(study["id"])
        rows = StudyTable(jobs.table_path(study["id"])).rows
        assert sorted(r["vehicle.mass_kg"] for r in rows) == [1300.0, 1500.0] and all(r["error"] is None for r in rows)
        assert {p.pid for p in psutil.Process().children(recursive=True)} == children
        assert wait_until(lambda: jobs._workers is None, timeout=10)
        assert wait_until(lambda: not any(t.name.startswith("shev-study") for t in set(threading.enumerate()) - threads_before),
                          timeout=10)
    finally:
        jobs.shutdown()

"""A recorded run replayed in the instruments and plots: what it shows is the journal's rows."""

import numpy as np
import pytest
from helpers import free_port, wait_until

from shev_dash.service.rig import Rig

from shev_dash.io.export import MappedJournal, read_journal
from shev_dash.io.store import RunStore
from shev_dash.live.realtime import RealtimeRunner
from shev_dash.server.dashboard import Dashboard
from shev_dash.server.replay import Recording, Replay
from shev_dash.access import AccessPolicy


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A finished PI run on ARTERIAL in a run store, and its journal's rows."""
    store = RunStore(tmp_path_factory.mktemp("data"))
    runner = RealtimeRunner(store=store)
    run_id = runner.start(cycle="arterial", time_scale="max")
    assert runner.wait(timeout=120) and runner.status == "finished"
    runner.stop()
    table = read_journal(store.journal(run_id))
    return store, run_id, {name: table.column(name).to_numpy() for name in table.column_names}


def test_the_recording_at_a_time_is_the_journals_row_then(recorded):
    store, run_id, rows = recorded
    recording = Recording.from_store(store, run_id)
    k = int((rows["time_s"] <= 100.0).sum()) - 1  # the last row recorded by t = 100 s
    snap = recording.snapshot_at(100.0)
    assert snap.sim_time_s == rows["time_s"][k] <= 100.0 < rows["time_s"][k + 1]
    for name in ("vehicle_speed_kmh", "soc", "apu_power_w", "battery_power_w", "engine_speed_rpm"):
        assert snap.signals[name] == rows[name][k], name
    assert snap.label("mode") in ("electric", "hybrid", "braking") and snap.label("engine_state") in ("off", "cranking", "idle", "on")
    newest, traces = recording.plot_traces(100.0, ("time_s", "soc"), 60.0, 300)
    assert traces["time_s"][-1] <= 100.0 and traces["soc"][-1] == rows["soc"][rows["time_s"] == traces["time_s"][-1]][0]
    speed, lower, upper = recording.cycle_preview([0.0, 5.0], 100.0)
    assert speed[0] == pytest.approx(rows["cycle_speed_kmh"][k], abs=0.5) and lower[0] <= speed[0] <= upper[0]


def test_the_journal_read_in_place_gives_its_rows_across_batches_and_ends_where_it_was_cut(recorded, tmp_path):
    """`MappedJournal` holds only the columns asked for and decodes the batches a range spans:
    the same rows as the whole table, across batch edges, clipped at the ends; a journal cut
    mid-batch (a crash) ends at its last whole batch, as `read_journal` reads it."""
    store, run_id, rows = recorded
    mapped = MappedJournal(store.journal(run_id), held=("time_s", "soc"))
    assert mapped.num_rows == len(rows["time_s"]) and set(mapped.held) == {"time_s", "soc"}
    np.testing.assert_array_equal(mapped.held["soc"], rows["soc"])
    part = mapped.rows(("vehicle_speed_kmh", "mode"), 95, 305)  # the writer's batches are 1 s: 100 rows
    for name in ("vehicle_speed_kmh", "mode"):
        np.testing.assert_array_equal(part[name], rows[name][95:305])
    assert len(mapped.rows(("soc",), mapped.num_rows - 3, mapped.num_rows + 50)["soc"]) == 3
    assert len(mapped.rows(("soc",), 10, 10)["soc"]) == 0
    journal = store.journal(run_id).read_bytes()
    cut = tmp_path / "cut.arrows"
    cut.write_bytes(journal[: len(journal) * 2 // 3])
    whole_batches = read_journal(cut).num_rows
    assert 0 < whole_batches < mapped.num_rows and MappedJournal(cut).num_rows == whole_batches
    np.testing.assert_array_equal(MappedJournal(cut).held["time_s"], rows["time_s"][:whole_batches])


def test_a_sample_for_scripts_is_the_replays_row(recorded):
    """`GET /api/runs/{id}/sample?t=` reads one row: the one the replay shows at that time."""
    from shev_dash.io.export import sample_at
    store, run_id, rows = recorded
    one = sample_at(store.journal(run_id), 100.0)
    shown = Recording.from_store(store, run_id).snapshot_at(100.0)
    assert one["time_s"] == shown.sim_time_s
    for name in ("vehicle_speed_kmh", "soc", "apu_power_w", "fuel_g"):
        assert one[name] == shown.signals[name], name
    assert sample_at(store.journal(run_id), 0.0)["time_s"] == rows["time_s"][0]  # before the first row: the first


def test_the_drive_quality_at_the_end_is_the_runs_own(recorded):
    """The replay judges the rows up to its cursor; at the end that is the run's summary."""
    store, run_id, rows = recorded
    recording = Recording.from_store(store, run_id)
    own = store.get(run_id)["summary"]["drive_quality"]
    halfway = recording.snapshot_at(recording.duration_s / 2).quality_figures()
    assert halfway["distance_target_m"] < own["distance_target_m"] / 1.5
    at_end = recording.snapshot_at(recording.duration_s).quality_figures()
    for key in ("iwr_pct", "er_pct", "rmsse_kmh", "distance_driven_m", "tolerance_violations"):
        assert at_end[key] == pytest.approx(own[key], rel=1e-9), key
    assert recording.snapshot_at(10.0).quality_figures()["samples_10hz"] < halfway["samples_10hz"]  # back again: remade


def test_the_cursor_runs_at_its_speed_pauses_seeks_and_stops_at_the_end(recorded):
    store, run_id, _ = recorded
    now = [0.0]
    replay = Replay(Recording.from_store(store, run_id), speed=2.0, clock=lambda: now[0])
    now[0] = 10.0
    assert replay.position_s() == pytest.approx(20.0)
    replay.play(False)
    now[0] = 30.0
    assert replay.position_s() == pytest.approx(20.0)
    replay.seek(250.0)
    replay.set_speed(10.0)
    replay.play(True)
    now[0] = 40.0  # 100 s of recording: past its end
    assert replay.position_s() == pytest.approx(replay.recording.duration_s) and not replay.playing
    replay.play(True)  # again, from the start
    assert replay.position_s() == 0.0


def test_the_dashboard_shows_the_replay_while_the_car_waits(recorded):
    store, run_id, rows = recorded
    runner = RealtimeRunner(store=store)
    dash = Dashboard(Rig(runner), AccessPolicy("replay-token"), port=free_port())
    try:
        assert dash.replay.recordings()[0].startswith(f"{run_id} · arterial")
        now = [0.0]
        dash.replay.replay = Replay(Recording.from_store(store, run_id), clock=lambda: now[0])
        dash.replay.replay.seek(120.0)
        dash.replay.replay.play(False)
        dash.instruments._drawn_at = 0.0
        dash.refresh()
        assert f"replay of run {run_id} at 120.0 of" in dash.instruments.text and "the car: ready" in dash.instruments.text
        (minute,) = dash.instruments.plot_feed.window.groups
        assert minute.time_s[-1] == pytest.approx(120.0, abs=0.05)
        assert minute.traces["vehicle_speed_kmh"][-1] == pytest.approx(rows["vehicle_speed_kmh"][rows["time_s"] <= 120.0][-1], abs=0.05)
        dash.replay.replay = None  # Live
        dash.instruments._drawn_at = 0.0
        dash.refresh()
        assert "replay of run" not in dash.instruments.text and wait_until(lambda: runner.status == "ready")
    finally:
        runner.stop()
        dash.stop()


def test_the_replayed_drive_quality_is_the_live_runs_at_the_same_time(tmp_path):
    """A driven run (manual, pedals from a follower of the trace) watched as it goes: at each
    moment read, the replay at the same simulated time shows the same J2951 ratings and EPA
    count, to the digit shown and far beyond, and at the end the run's summary's. (A replay
    once showed IWR +695917 % where the live run had shown a few percent.)"""
    import time
    store = RunStore(tmp_path / "data")
    runner = RealtimeRunner(store=store)
    run_id = runner.start(cycle="arterial", driver="manual", time_scale=10.0)
    seen = []
    began = time.monotonic()
    while runner.status == "running" and time.monotonic() - began < 5.0:
        snap = runner.snapshot()
        error_kmh = snap.signals.cycle_speed_kmh - snap.signals.vehicle_speed_kmh
        runner.set_pedals(min(1.0, max(0.0, 0.1 * error_kmh)), min(1.0, max(0.0, -0.1 * error_kmh)))
        quality = snap.quality_figures()
        if quality and quality["iwr_pct"] is not None:
            seen.append((snap.sim_time_s, quality))
        time.sleep(0.05)
    runner.stop()
    final = runner.snapshot().quality_figures()
    assert len(seen) > 20, len(seen)
    recording = Recording.from_store(store, run_id)
    keys = ("iwr_pct", "er_pct", "dr_pct", "eer_pct", "ascr_pct", "rmsse_kmh", "tolerance_violations", "tolerance_outside_s")
    for at_s, live in seen + [(recording.duration_s, final), (recording.duration_s, store.get(run_id)["summary"]["drive_quality"])]:
        replayed = recording.snapshot_at(at_s).quality_figures()
        for key in keys:
            if live[key] is None:  # (EER is none until the car has done work)
                assert replayed[key] is None, (at_s, key)
                continue
            assert f"{replayed[key]:+.2f}" == f"{live[key]:+.2f}", (at_s, key)  # what the displays show
            assert replayed[key] == pytest.approx(live[key], rel=1e-9, abs=1e-9), (at_s, key)


def test_the_change_log_is_replayed_with_the_run(tmp_path):
    """A change made during a run is in its recording's change log from its own time on, with
    the old value and who made it, and not before."""
    store = RunStore(tmp_path / "data")
    runner = RealtimeRunner(store=store)
    try:
        old_kg = runner.params.vehicle.mass_kg
        run_id = runner.start(cycle="arterial", time_scale=10.0)
        assert wait_until(lambda: runner.snapshot().sim_time_s > 5.0, timeout=30)
        runner.set_params({"vehicle.mass_kg": 1500.0}, "dashboard browser 7")
        at_s = next(e["sim_time_s"] for e in runner.events if e.get("kind") == "params")
        assert wait_until(lambda: runner.snapshot().sim_time_s > at_s + 2.0, timeout=30)
        runner.stop()
    finally:
        runner.stop()
    recording = Recording.from_store(store, run_id)
    assert recording.changes_by(at_s - 0.5) == []
    (change,) = recording.changes_by(at_s + 1.0)
    assert (change["key"], change["old"], change["new"], change["by"]) == ("vehicle.mass_kg", old_kg, 1500.0,
                                                                          "dashboard browser 7")

"""The board: the real-time loop in a process of its own, driven from this one as the servers
drive it (commands over the pipe, state, pedals and the plot window over shared memory), and
faults on either side contained."""

import json
import os
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from helpers import free_port, wait_until

from shev_dash.service.rig import Rig

from shev_dash.live.board import BoardRunner
from shev_dash.io.export import read_journal
from shev_dash.io.library import CycleLibrary
from shev_dash.io.store import RunStore
from sim_core.errors import InputError

pytestmark = pytest.mark.slow  # servers, browsers, clusters or long runs: not in the quick subset

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def board(tmp_path):
    store = RunStore(tmp_path / "data")
    runner = BoardRunner(store=store, cycles=CycleLibrary(store.root / "cycles"), rt_priority=0)
    yield runner, store
    runner.close("test over")


def test_the_board_runs_in_a_process_of_its_own_and_answers_as_the_runner_does(board):
    from shev_dash.live.runner import Runner
    from shev_dash.live.snapshot import Snapshot
    runner, store = board
    assert isinstance(runner, Runner) and isinstance(runner.snapshot(), Snapshot)
    assert runner.process.pid != os.getpid() and runner.process.is_alive() and runner.status == "ready"
    run_id = runner.start(cycle="arterial", time_scale=10.0)
    assert runner.status == "running" and runner.run_id == run_id  # the command's answer, before a frame is published
    assert wait_until(lambda: runner.snapshot().signals.vehicle_speed_kmh > 10.0, timeout=30)
    with pytest.raises(InputError) as pi_holds:  # checked here, as in one process
        runner.set_pedals(0.5, 0.0)
    assert pi_holds.value.field == "driver"
    with pytest.raises(InputError) as bad:  # the child's refusal crosses the pipe whole, naming its field
        runner.set_params({"vehicle.mass_kg": -5.0})
    assert bad.value.field == "vehicle.mass_kg"
    assert runner.set_params({"vehicle.mass_kg": 1500.0}) == ["vehicle.mass_kg"]
    assert runner.params.vehicle.mass_kg == 1500.0 and runner.base_params.vehicle.mass_kg == 1500.0  # applied when answered
    _, traces = runner.plot_traces(("vehicle_speed_kmh", "soc"), 60.0, 300)  # the recorder's window, from shared memory
    speeds = traces["vehicle_speed_kmh"]
    assert len(speeds) == 300 and speeds[-1] > 10.0 and 0.6 < traces["soc"][-1] < 0.8
    speed, lower, upper = runner.cycle_preview([0.0, 5.0])
    assert all(0.0 <= low <= v < up for v, low, up in zip(speed, lower, upper))
    assert runner.realtime_figures()["scheduling"].endswith("(real-time priority off)")
    runner.pause()
    assert runner.status == "paused"
    paused_at = runner.snapshot().sim_time_s
    time.sleep(0.3)
    assert runner.snapshot().sim_time_s == paused_at
    runner.resume()
    runner.stop()
    assert runner.status == "stopped" and store.get(run_id)["status"] == "stopped"
    # by hand: the pedals go over the shared page, taken at the next frame
    runner.start(cycle=None, driver="manual", time_scale=1.0)
    runner.set_pedals(0.6, 0.0, source="drive page")
    assert wait_until(lambda: runner.snapshot().signals.accel_pedal == 0.6, timeout=5)
    assert runner.snapshot().pedal_source == "drive page"
    assert wait_until(lambda: runner.snapshot().signals.vehicle_speed_kmh > 3.0, timeout=20)
    runner.set_pedals(0.0, 1.0, source="dashboard sliders")
    assert wait_until(lambda: runner.snapshot().signals.vehicle_speed_kmh == 0.0, timeout=20)


def test_a_board_that_dies_fails_its_run_with_the_reason_and_a_new_one_takes_over(board):
    runner, store = board
    runner.set_params({"vehicle.mass_kg": 1450.0})
    run_id = runner.start(cycle="arterial", time_scale=5.0)
    assert wait_until(lambda: runner.snapshot().sim_time_s > 3.0, timeout=30)
    dead = runner.process.pid
    os.kill(dead, signal.SIGKILL)
    assert wait_until(lambda: runner.status == "failed", timeout=30)
    assert "real-time process died (signal 9)" in runner.reason and runner.run_id == run_id
    row = store.get(run_id)
    assert row["status"] == "failed" and "died" in row["reason"]
    journal = read_journal(store.journal(run_id))
    assert journal.num_rows > 100  # readable up to its last block
    assert row["sim_time_s"] == journal.column("time_s")[-1].as_py()  # the record says what the journal holds
    assert wait_until(lambda: runner.process.pid != dead and runner.process.is_alive(), timeout=60)
    assert runner.snapshot().status == "failed"  # shown until the next start
    assert runner.base_params.vehicle.mass_kg == 1450.0  # the new board keeps what was tuned
    again = runner.start(cycle="arterial", time_scale="max")
    assert again != run_id and runner.wait(timeout=60) and runner.status == "finished"


def test_a_board_whose_server_is_killed_stops_within_a_second_with_its_log_whole(tmp_path):
    """kill -9 of the server: the child's end of the pipe closes, it stops the run, writes
    the summary and exits; nothing is left behind."""
    import psutil
    data, port, api_port, token = tmp_path / "d", free_port(), free_port(), "board-test-token-0123"
    server = subprocess.Popen([sys.executable, "-m", "shev_dash", "serve", "--data-dir", str(data), "--port", str(port),
                               "--api-port", str(api_port), "--token", token, "--rt-priority", "0"],
                              cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        def up():
            try:
                return urllib.request.urlopen(f"http://127.0.0.1:{api_port}/api/health", timeout=2).status == 200
            except OSError:
                return False
        assert wait_until(up, timeout=90)
        start = urllib.request.Request(f"http://127.0.0.1:{api_port}/api/run", method="POST",
                                       data=json.dumps({"cycle": "arterial", "time_scale": 5}).encode(),
                                       headers={"Authorization": f"Bearer {token}", "Content-Type": "application/json"})
        run_id = json.loads(urllib.request.urlopen(start, timeout=30).read())["run_id"]
        boards = [c for c in psutil.Process(server.pid).children() if "resource_tracker" not in " ".join(c.cmdline())]
        assert len(boards) == 1
        board = boards[0]
        time.sleep(3.0)
        server.send_signal(signal.SIGKILL)
        server.wait()
        killed = time.monotonic()

        def gone():
            try:
                return board.status() == psutil.STATUS_ZOMBIE  # exited (its new parent reaps it)
            except psutil.NoSuchProcess:
                return True
        assert wait_until(gone, timeout=10, poll_s=0.01)
        assert time.monotonic() - killed < 1.0
    finally:
        if server.poll() is None:
            server.kill()
    row = RunStore(data, read_only=True).get(run_id)
    assert row["status"] == "stopped" and row["reason"] == "the server stopped", row
    table = read_journal(RunStore(data).journal(run_id))
    assert table.num_rows == pytest.approx(row["sim_time_s"] / 0.01, abs=2)  # every sample up to the stop


def test_the_dashboard_draws_a_board_run_from_the_shared_page(board):
    """The live plots, the coming cycle trace and the displays come from the shared page."""
    import math
    from shev_dash.server.dashboard import Dashboard
    from shev_dash.access import AccessPolicy
    runner, _ = board
    dash = Dashboard(Rig(runner), AccessPolicy("board-dashboard-token"), port=free_port())
    try:
        runner.start(cycle="arterial", time_scale=10.0)
        assert wait_until(lambda: runner.snapshot().signals.vehicle_speed_kmh > 10.0, timeout=30)

        def plotted() -> bool:  # the measurement hub reads the board's recorder in its own thread
            dash.refresh()
            return any(v > 10.0 for v in dash.instruments.plot_feed.window.groups[0].traces["vehicle_speed_kmh"])
        assert wait_until(plotted, timeout=10)  # the past window, from the ring
        window = dash.instruments.plot_feed.window
        ahead = window.cycle_time_s > window.groups[0].time_s[-1]
        assert ahead.sum() >= 39 and not any(math.isnan(v) for v in window.cycle_kmh[ahead])  # the trace ahead, from the cycle
        assert "km/h" in dash.instruments.text and "running" in dash.instruments.text
        assert dash.feed_priority == 0  # its threads share no lock with the loop
    finally:
        dash.stop()


def test_the_change_log_and_bookmarks_of_a_run_on_the_board(board):
    """The board keeps its events in its own process: the change log and the bookmarks come
    from the run's record, as under `serve` (they once read a list only the runner in this
    process has, and were empty there)."""
    runner, store = board
    rig = Rig(runner, store)
    try:
        runner.start(cycle="arterial", time_scale=10.0)
        rig.tune({"vehicle.mass_kg": 1500.0}, "dashboard browser 4")
        rig.measure.bookmark("look here", "api")
        assert wait_until(lambda: rig.measure.change_log() and rig.measure.bookmarks(), timeout=10)
        (change,) = rig.measure.change_log()
        assert (change["key"], change["new"], change["by"]) == ("vehicle.mass_kg", 1500.0, "dashboard browser 4")
        assert [b["note"] for b in rig.measure.bookmarks()] == ["look here"]
    finally:
        runner.stop()
        rig.shutdown()

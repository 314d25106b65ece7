"""The dashboard without a browser: its tuning keys, refresh and who may drive."""

import socket
import threading

import pytest

from shev_dash.dashboard import TUNING, Dashboard
from shev_dash.realtime import RealtimeRunner


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def dash():
    runner = RealtimeRunner()
    d = Dashboard(runner, port=free_port(), api_url="http://127.0.0.1:9")
    yield d
    runner.stop()
    d.stop()


def test_every_tuning_key_is_a_live_parameter(dash):
    for _, rows in TUNING:
        for key, _, lo, hi, _ in rows:
            value = dash._param_value(key)
            assert lo <= value <= hi, key
            dash.runner.set_params(dash._change(key, value))  # accepted: live and in range


def test_table_entries_tune_one_value(dash):
    change = dash._change("controller.regen_fraction[2]", 0.6)
    assert change == {"controller.regen_fraction": [0.0, 0.5, 0.6, 0.8]}
    dash.runner.set_params(change)
    assert dash._param_value("controller.regen_fraction[2]") == 0.6


def test_refresh_shows_the_figures(dash):
    dash.runner.start(cycle="arterial", time_scale="max")
    dash.runner.wait(timeout=0.5)
    dash._refresh()
    assert "Speed" in dash.displays.content and "km/h" in dash.displays.content
    assert "running" in dash.displays.content or "finished" in dash.displays.content
    assert len(dash.speed_plot.data) == 3 and all(len(col) == len(dash.speed_plot.data[0]) for col in dash.speed_plot.data)
    assert "/api/runs/" in dash.log_links.content or "No run" in dash.log_links.content


def test_only_the_driver_may_act(dash):
    class Client:
        def __init__(self, cid):
            self.client_id = cid
            self.notes = []

        def add_notification(self, title, body, color=None):
            self.notes.append(title)

    watcher, driver = Client(1), Client(2)
    dash.driver_id = 2
    assert dash._allowed(driver) and not dash._allowed(watcher)
    assert watcher.notes == ["Take control first"]


def test_feed_threads_run_just_below_the_simulation_thread(dash):
    """viser's loop and the refresh thread hold the interpreter lock in bursts: they must not
    wait for a core behind other programs while the simulation thread waits for that lock."""
    import os
    from helpers import wait_until
    if not dash._feed_priority or not hasattr(os, "sched_getscheduler"):
        pytest.skip("no real-time priority asked for")
    loop_thread = []
    dash.server.get_event_loop().call_soon_threadsafe(lambda: loop_thread.append(threading.get_native_id()))
    assert wait_until(lambda: loop_thread)
    wait_until(lambda: os.sched_getscheduler(dash._thread.native_id) == os.SCHED_FIFO, timeout=2.0)
    policies = {os.sched_getscheduler(tid) for tid in (loop_thread[0], dash._thread.native_id)}
    if policies == {os.SCHED_OTHER}:
        pytest.skip("this machine does not allow SCHED_FIFO")
    assert policies == {os.SCHED_FIFO}
    assert os.sched_getparam(dash._thread.native_id).sched_priority == dash.runner.rt_priority - 1

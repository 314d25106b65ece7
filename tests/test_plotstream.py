"""The live plots' own stream: a keyframe, then only the points a browser has not had; the
dashboard's gate in front of its socket."""

import json
import struct

import numpy as np
import pytest
from helpers import free_port, wait_until
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from shev_dash.live.realtime import RealtimeRunner
from shev_dash.server.dashboard import PLOT_SOCKET, STREAMED_SIGNALS, Dashboard
from shev_dash.server.plotstream import CYCLE_STEP_S, PlotFeed, PlotWindow, cycle_grid_s
from shev_dash.server.security import AccessPolicy

SIGNALS = ("soc", "vehicle_speed_kmh")


def decode(frame: bytes) -> tuple[dict, np.ndarray, dict, dict]:
    """The wire format as plotstream's docstring states it, read independently of its encoder."""
    (length,) = struct.unpack_from("<I", frame)
    assert (4 + length) % 8 == 0  # the float64 columns start aligned
    header = json.loads(frame[4:4 + length])
    at = 4 + length
    n, m = header["points"], header["cycle_points"]

    def take(dtype, count):
        nonlocal at
        out = np.frombuffer(frame, dtype, count, at)
        at += out.nbytes
        return out

    times = take("<f8", n)
    series = {name: take("<f4", n) for name in header["signals"]}
    cycle = {"t": take("<f8", m), **{key: take("<f4", m) for key in ("v", "lo", "hi")}}
    assert at == len(frame)
    return header, times, series, cycle


def window(picture, newest: int, stride_s: float = 0.05, points: int = 1200) -> PlotWindow:
    """The points a dashboard would publish at point `newest`: point k at k * stride_s, soc = k."""
    first = max(0, newest - points + 1)
    numbers = np.arange(first, newest + 1)
    time_s = numbers * stride_s
    cycle_s = cycle_grid_s(time_s[-1] - 60.0, time_s[-1] + 20.0)
    return PlotWindow(picture, newest, time_s, {"soc": numbers.astype(float), "vehicle_speed_kmh": numbers * 0.5},
                      cycle_s, cycle_s * 2.0, cycle_s * 2.0 - 3.0, cycle_s * 2.0 + 3.0)


def test_a_browser_gets_a_keyframe_then_only_the_new_points():
    feed = PlotFeed(SIGNALS, {"plots": "as the dashboard lays them out"})
    frame, had = feed.message(None)  # before the first point: the axes, empty
    header, times, _, _ = decode(frame)
    assert header["kind"] == "keyframe" and header["layout"] == {"plots": "as the dashboard lays them out"} and len(times) == 0
    assert feed.message(had) == (None, had)  # nothing new: nothing sent
    run = ("live", "run-1")
    feed.publish(window(run, 1999))
    frame, had = feed.message(had)
    header, times, series, cycle = decode(frame)
    assert header["kind"] == "keyframe" and len(times) == 1200  # the first point of a picture: the whole window
    feed.publish(window(run, 2002))
    frame, had = feed.message(had)
    header, times, series, cycle = decode(frame)
    assert header["kind"] == "delta" and "layout" not in header
    assert times.tolist() == pytest.approx([100.0, 100.05, 100.1])  # points 2000..2002, nothing else
    assert series["soc"].tolist() == [2000.0, 2001.0, 2002.0] and series["vehicle_speed_kmh"].tolist() == [1000.0, 1000.5, 1001.0]
    # the cycle trace: the step that came into the preview (it reached 99.95 + 20 s before)
    assert cycle["t"].tolist() == [120.0] and cycle["v"].tolist() == [240.0]
    assert cycle["lo"].tolist() == [237.0] and cycle["hi"].tolist() == [243.0]
    assert feed.message(had) == (None, had)


def test_a_new_picture_a_cursor_moved_back_or_a_browser_a_window_behind_gets_a_keyframe():
    feed = PlotFeed(SIGNALS, {})
    feed.publish(window(("live", "run-1"), 5000))
    _, had = feed.message(None)
    for moved in (window(("live", "run-2"), 5001),  # another run
                  window(("replay", "run-1"), 4000),  # a replay, its cursor behind
                  window(("replay", "run-1"), 3000),  # the cursor moved back
                  window(("replay", "run-1"), 4201)):  # more than a window ahead (1200 points)
        feed.publish(moved)
        frame, had = feed.message(had)
        header, times, series, _ = decode(frame)
        assert header["kind"] == "keyframe" and series["soc"][-1] == moved.newest and len(times) == 1200
    feed.publish(window(("replay", "run-1"), 5401))  # a window on, nothing in it had: a delta of all of it
    header, times, _, _ = decode(feed.message(had)[0])
    assert header["kind"] == "delta" and len(times) == 1200


def test_the_cycle_grid_is_the_same_in_every_window():
    assert cycle_grid_s(-0.2, 1.2).tolist() == [-0.5, 0.0, 0.5, 1.0]
    assert set(cycle_grid_s(10.3, 31.0)) <= set(np.arange(0, 100, CYCLE_STEP_S))


@pytest.fixture
def dashboard():
    runner = RealtimeRunner()
    dash = Dashboard(runner, AccessPolicy("plot-socket-token", view_token="plot-view-token"), port=free_port())
    yield dash
    runner.stop()
    dash.stop()


def socket_url(dash, token="plot-socket-token") -> str:
    return f"ws://127.0.0.1:{dash.port}{PLOT_SOCKET}" + (f"?token={token}" if token else "")


def test_the_plot_socket_sends_what_the_car_recorded(dashboard):
    """A run at 10x: what a watcher's socket receives, keyframe and deltas put together, is
    the recorder's own samples at every fifth row (0.05 s), each once."""
    runner = dashboard.runner
    with connect(socket_url(dashboard, "plot-view-token"), origin=f"http://127.0.0.1:{dashboard.port}") as ws:
        header, times, _, _ = decode(ws.recv(timeout=10))
        assert header["kind"] == "keyframe" and header["signals"] == list(STREAMED_SIGNALS)
        assert [plot["title"].split(":")[0] for plot in header["layout"]["plots"]] == [
            "Speed", "Powers (kW)", "SOC", "Engine", "Pedals and mode"]
        runner.start(cycle="arterial", time_scale=10.0)  # a new picture: a keyframe, empty till the first point
        received_t, received_v, kinds = [], [], []
        while not received_t or received_t[-1] < 30.0:
            header, times, series, cycle = decode(ws.recv(timeout=10))
            if header["kind"] == "keyframe":  # the run's first point is a new picture
                received_t, received_v = [], []
            kinds.append(header["kind"])
            received_t += times.tolist()
            received_v += series["vehicle_speed_kmh"].tolist()
        runner.stop()
    assert kinds.count("keyframe") == 1 and len(kinds) > 20  # 3 s at 20 Hz: deltas, one keyframe
    t = np.array(received_t)
    assert np.allclose(np.diff(t), 0.05) and t[0] == pytest.approx(0.0, abs=0.05)  # every point once, none missing
    history = runner.history
    recorded_t, recorded_v = (history.tail_array(name, len(history)) for name in ("time_s", "vehicle_speed_kmh"))  # from row 0
    rows = np.round(t / 0.01).astype(int)
    assert np.allclose(recorded_t[rows], t) and np.allclose(recorded_v[rows], received_v, rtol=1e-6, atol=1e-5)
    assert max(received_v) > 10.0


def test_the_plot_socket_is_behind_the_dashboards_gate(dashboard):
    here = f"http://127.0.0.1:{dashboard.port}"
    for url, origin, status in ((socket_url(dashboard, token=None), here, 401),  # no token
                                (socket_url(dashboard, token="guess"), here, 401),
                                (socket_url(dashboard), "http://evil.example", 403)):  # a foreign page
        with pytest.raises(InvalidStatus) as refused:
            connect(url, origin=origin)
        assert refused.value.response.status_code == status
    with connect(socket_url(dashboard), origin=here) as ws:
        ws.recv(timeout=10)
        ws.send("anything")  # it only sends: a message closes it
        assert wait_until(lambda: ws.protocol.close_rcvd is not None, timeout=5)
        assert ws.protocol.close_rcvd.code == 1003

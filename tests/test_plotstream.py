"""The live plots' own stream: a keyframe, then only the points a browser has not had; the
dashboard's gate in front of its socket."""

import json
import struct

import numpy as np
import pytest
from helpers import free_port, wait_until
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from shev_dash.service.rig import Rig

from shev_dash.live.realtime import RealtimeRunner
from shev_dash.server.dashboard import Dashboard
from shev_dash.mc.layouts import DEFAULT_LAYOUT
from shev_dash.server.dashboard.layout import PLOT_SOCKET
from shev_dash.server.plotstream import CYCLE_STEP_S, Group, PlotFeed, PlotWindow, cycle_grid_s
from shev_dash.access import AccessPolicy

SIGNALS = ("soc", "vehicle_speed_kmh")
GROUPS = {60.0: SIGNALS, 600.0: ("soc",)}  # two window lengths


def decode(frame: bytes) -> tuple[dict, list[tuple[np.ndarray, dict]], dict]:
    """The wire format as plotstream's docstring states it, read independently of its encoder:
    the header, each group's (times, series) and the cycle."""
    (length,) = struct.unpack_from("<I", frame)
    assert (4 + length) % 8 == 0  # padded: the first float64 column starts aligned
    header = json.loads(frame[4:4 + length])
    at = 4 + length

    def take(dtype, count):
        nonlocal at
        out = np.frombuffer(frame[at:at + np.dtype(dtype).itemsize * count], dtype)
        at += out.nbytes
        return out

    groups = []
    for g in header["groups"]:
        times = take("<f8", g["points"])
        groups.append((times, {name: take("<f4", g["points"]) for name in g["signals"]}))
    m = header["cycle_points"]
    cycle = {"t": take("<f8", m), **{key: take("<f4", m) for key in ("v", "lo", "hi")}}
    assert at == len(frame)
    return header, groups, cycle


def window(picture, newest: int, stride_s: float = 0.05, points: int = 1200, marks=()) -> PlotWindow:
    """What a dashboard would publish at point `newest`: the 60 s group's point k at k * stride_s
    (soc = k); the 10 min group at ten times the stride, its own numbering."""
    groups = []
    for window_s, names in GROUPS.items():
        step = stride_s * window_s / 60.0
        last = newest if window_s == 60.0 else newest // 10
        numbers = np.arange(max(0, last - points + 1), last + 1)
        traces = {"soc": numbers.astype(float), "vehicle_speed_kmh": numbers * 0.5}
        groups.append(Group(window_s, last, numbers * step, {n: traces[n] for n in names}))
    end_s = newest * stride_s
    cycle_s = cycle_grid_s(end_s - 600.0, end_s + 20.0)
    return PlotWindow(picture, tuple(groups), cycle_s, cycle_s * 2.0, cycle_s * 2.0 - 3.0, cycle_s * 2.0 + 3.0, marks)


def test_a_browser_gets_a_keyframe_then_only_the_new_points():
    feed = PlotFeed(GROUPS, {"plots": "as the dashboard lays them out"})
    frame, had = feed.message(None)  # before the first point: the axes, empty
    header, groups, _ = decode(frame)
    assert header["kind"] == "keyframe" and header["layout"] == {"plots": "as the dashboard lays them out"}
    assert [len(times) for times, _ in groups] == [0, 0] and [g["window_s"] for g in header["groups"]] == [60.0, 600.0]
    assert feed.message(had) == (None, had)  # nothing new: nothing sent
    run = ("live", "run-1")
    feed.publish(window(run, 1999))
    frame, had = feed.message(had)
    header, groups, _ = decode(frame)
    assert header["kind"] == "keyframe" and [len(t) for t, _ in groups] == [1200, 200]  # the whole window
    feed.publish(window(run, 2012, marks=((100.3, "look"),)))
    frame, had = feed.message(had)
    header, groups, cycle = decode(frame)
    assert header["kind"] == "delta" and "layout" not in header and header["marks"] == [[100.3, "look"]]
    (minute, minute_series), (ten, ten_series) = groups
    assert minute.tolist() == pytest.approx([100.0 + 0.05 * k for k in range(13)])  # points 2000..2012, nothing else
    assert minute_series["soc"].tolist() == list(range(2000, 2013)) and minute_series["vehicle_speed_kmh"][0] == 1000.0
    assert ten.tolist() == pytest.approx([100.0, 100.5]) and ten_series["soc"].tolist() == [200.0, 201.0]  # its own 200, 201
    # the cycle trace: the steps that came into the preview (it reached 99.95 + 20 s before)
    assert cycle["t"].tolist() == [120.0, 120.5] and cycle["v"].tolist() == [240.0, 241.0]
    assert cycle["lo"].tolist() == [237.0, 238.0] and cycle["hi"].tolist() == [243.0, 244.0]
    assert feed.message(had) == (None, had)
    feed.publish(window(run, 2013, marks=((100.3, "look"),)))
    header, _, _ = decode(feed.message(had)[0])
    assert header["marks"] == []  # a bookmark is sent once


def test_a_new_picture_a_cursor_moved_back_or_a_browser_a_window_behind_gets_a_keyframe():
    feed = PlotFeed(GROUPS, {})
    feed.publish(window(("live", "run-1"), 5000))
    _, had = feed.message(None)
    for moved in (window(("live", "run-2"), 5001),  # another run
                  window(("replay", "run-1"), 4000),  # a replay, its cursor behind
                  window(("replay", "run-1"), 3000),  # the cursor moved back
                  window(("replay", "run-1"), 4201)):  # more than a window ahead (1200 points)
        feed.publish(moved)
        frame, had = feed.message(had)
        header, groups, _ = decode(frame)
        assert header["kind"] == "keyframe" and groups[0][1]["soc"][-1] == moved.groups[0].newest
        assert len(groups[0][0]) == 1200
    feed.publish(window(("replay", "run-1"), 5401))  # a window on, nothing in it had: a delta of all of it
    header, groups, _ = decode(feed.message(had)[0])
    assert header["kind"] == "delta" and len(groups[0][0]) == 1200


def test_the_cycle_grid_is_the_same_in_every_window():
    assert cycle_grid_s(-0.2, 1.2).tolist() == [-0.5, 0.0, 0.5, 1.0]
    assert set(cycle_grid_s(10.3, 31.0)) <= set(np.arange(0, 100, CYCLE_STEP_S))


@pytest.fixture
def dashboard():
    runner = RealtimeRunner()
    dash = Dashboard(Rig(runner), AccessPolicy("plot-socket-token", view_token="plot-view-token"), port=free_port())
    yield dash
    runner.stop()
    dash.stop()


def socket_url(dash, token="plot-socket-token", feed=None) -> str:
    feed = dash.instruments.plot_feed.id if feed is None else feed
    return f"ws://127.0.0.1:{dash.port}{PLOT_SOCKET}?feed={feed}" + (f"&token={token}" if token else "")


def test_the_plot_socket_sends_what_the_car_recorded(dashboard):
    """A run at 10x: what a watcher's socket receives, keyframe and deltas put together, is
    the recorder's own samples at every fifth row (0.05 s), each once."""
    runner = dashboard.rig.runner
    with connect(socket_url(dashboard, "plot-view-token"), origin=f"http://127.0.0.1:{dashboard.port}") as ws:
        header, groups, _ = decode(ws.recv(timeout=10))
        assert header["kind"] == "keyframe" and header["groups"][0]["signals"] == list(DEFAULT_LAYOUT.signals())
        assert [plot["title"].split(":")[0] for plot in header["layout"]["plots"]] == [p.title.split(":")[0] for p in DEFAULT_LAYOUT.plots]
        runner.start(cycle="arterial", time_scale=10.0)  # a new picture: a keyframe, empty till the first point
        received_t, received_v, kinds = [], [], []
        while not received_t or received_t[-1] < 30.0:
            header, groups, _ = decode(ws.recv(timeout=10))
            if header["kind"] == "keyframe":  # the run's first point is a new picture
                received_t, received_v = [], []
            kinds.append(header["kind"])
            ((times, series),) = groups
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
    with connect(socket_url(dashboard, feed="not-a-feed"), origin=here) as ws:  # a feed nobody has
        assert wait_until(lambda: ws.protocol.close_rcvd is not None, timeout=5)
        assert ws.protocol.close_rcvd.code == 1008

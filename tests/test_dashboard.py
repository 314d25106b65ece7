"""The dashboard without a browser: its tuning keys, refresh and who may drive."""

import socket
import threading
import time

import numpy as np
import pytest
from helpers import free_port, wait_until

from shev_dash.service.rig import Rig

from shev_dash.server.dashboard import Dashboard
from shev_dash.server.dashboard.tune_panel import tuning_groups
from shev_dash.live.realtime import RealtimeRunner
from shev_dash.access import AccessPolicy

TOKEN = "dashboard-test-token"
VIEW = "dashboard-view-token"


@pytest.fixture
def dash():
    runner = RealtimeRunner()
    d = Dashboard(Rig(runner), AccessPolicy(TOKEN, view_token=VIEW), port=free_port(), api_url="http://127.0.0.1:9")
    yield d
    runner.stop()
    d.stop()


def test_every_tuning_key_is_a_live_parameter(dash):
    for _, rows in tuning_groups(dash.rig.runner.params):
        for s in rows:
            value = dash.tune.param_value(s.key)
            assert s.low <= value <= s.high, s.key
            dash.rig.runner.set_params(dash.tune.change(s.key, value))  # accepted: live and in range
            assert dash.tune.tuners[s.key].max == s.high and dash.tune.tuners[s.key].label == s.label


def test_slider_ranges_and_labels_come_from_the_parameter_declarations():
    from sim_core.params import field_of, load_params
    groups = dict(tuning_groups(load_params()))
    mass = next(s for s in groups["Vehicle"] if s.key == "vehicle.mass_kg")
    assert (mass.label, mass.low, mass.high) == ("mass (kg)", *field_of("vehicle.mass_kg").metadata["search"])
    assert mass.step == 20.0  # the largest 1-2-5 step within a hundredth of 800..3000 kg
    regen = groups["Regen share alpha(v)"]
    assert [s.label for s in regen] == ["at 16.1 km/h", "at 96.6 km/h", "at 300 km/h"]  # the default car's axis
    assert [s.key for s in regen] == [f"controller.regen_fraction[{i}]" for i in (1, 2, 3)]


def test_a_vehicle_with_a_three_point_regen_table_loads_and_its_sliders_follow(tmp_path):
    """Another vehicle file (a regen table of 3 points, not 4) builds the Tune folder from its own
    axis, and loading the default set afterwards rebuilds the regen sliders again."""
    from dataclasses import replace
    from sim_core.params import dump_toml, load_params
    base = load_params()
    three = replace(base, controller=replace(base.controller, regen_speed_kmh=(0.0, 40.0, 200.0), regen_fraction=(0.0, 0.6, 0.7)))
    runner = RealtimeRunner(params=three)
    d = Dashboard(Rig(runner), AccessPolicy(TOKEN), port=free_port())
    try:
        regen = {k: h for k, h in d.tune.tuners.items() if k.startswith("controller.regen_fraction[")}
        assert sorted(regen) == ["controller.regen_fraction[1]", "controller.regen_fraction[2]"]
        assert regen["controller.regen_fraction[1]"].label == "at 40 km/h" and regen["controller.regen_fraction[2]"].value == 0.7
        assert load_as_driver(d, "default.toml", dump_toml(base).encode()).notes == ["Parameters loaded"]
        regen = {k: h for k, h in d.tune.tuners.items() if k.startswith("controller.regen_fraction[")}
        assert [regen[k].label for k in sorted(regen)] == ["at 16.1 km/h", "at 96.6 km/h", "at 300 km/h"]
        assert [regen[k].value for k in sorted(regen)] == [0.5, 0.8, 0.8]
    finally:
        runner.stop()
        d.stop()


def test_table_entries_tune_one_value(dash):
    change = dash.tune.change("controller.regen_fraction[2]", 0.6)
    assert change == {"controller.regen_fraction": [0.0, 0.5, 0.6, 0.8]}
    dash.rig.runner.set_params(change)
    assert dash.tune.param_value("controller.regen_fraction[2]") == 0.6


def test_refresh_shows_the_figures(dash):
    dash.rig.runner.start(cycle="arterial", time_scale="max")
    assert dash.rig.runner.wait(timeout=60) and dash.rig.runner.status == "finished"
    dash.refresh()
    assert "Speed" in dash.instruments.text and "km/h" in dash.instruments.text
    assert wait_until(lambda: "finished" in dash.instruments.text, timeout=10)  # the 10 Hz instrument refresh shows it
    end_s = dash.rig.runner.sim.time_s

    def caught_up() -> bool:
        dash.refresh()
        times = dash.instruments.plot_feed.window.groups[0].time_s
        return len(times) == 1200 and abs(times[-1] - end_s) <= 0.05
    assert wait_until(caught_up, timeout=10)  # the measurement hub has read the recorder to its end
    window = dash.instruments.plot_feed.window  # the last minute, with EPA's band around the cycle
    (minute,) = window.groups  # the default layout: every plot over 60 s
    assert minute.window_s == 60.0 and minute.time_s[-1] == pytest.approx(dash.rig.runner.sim.time_s, abs=0.05)
    assert minute.time_s[-1] - minute.time_s[0] == pytest.approx(60.0, abs=0.1)
    assert set(minute.traces) == set(dash.instruments.layout_of(-1).signals())
    cycle, lower, upper = window.cycle_kmh, window.cycle_low_kmh, window.cycle_high_kmh
    shown = np.isfinite(cycle)
    assert shown.sum() > 100 and np.all(lower[shown] <= cycle[shown]) and np.all(cycle[shown] < upper[shown])
    assert "RMS speed error (J2951)" in dash.instruments.text and "Outside 2 mph / 1 s (EPA)" in dash.instruments.text
    dash.refresh()  # nothing new since: the same picture is not published again
    assert dash.instruments.plot_feed.window is window
    assert dash.run.log_links.content == "No run started yet.\n\nPast runs: [run history](http://127.0.0.1:9/)"  # no store: no log


class Client:
    def __init__(self, cid):
        self.client_id = cid
        self.notes = []

    def add_notification(self, title, body, color=None, **options):
        self.notes.append(title)


class Event:
    def __init__(self, client):
        self.client = client


def test_only_the_driver_may_act(dash):
    watcher, driver = Client(1), Client(2)
    dash.driver_id = 2
    assert dash.allowed(driver) and not dash.allowed(watcher)
    assert watcher.notes == ["Take control first"]


def _callbacks(handle):
    return [cb for cb in handle._impl.update_cb]


def test_a_watcher_changes_no_shared_setting_and_names_are_checked(dash):
    """Driver mode, cycle, SOC and time scale are shared: a watcher's change is put back; the
    driver's is taken only when the name is on its list (a client can send any string)."""
    import asyncio
    watcher, driver = Client(1), Client(2)
    dash.driver_id = 2

    def change(handle, value, client):
        handle._impl.value = value  # what viser does with a client's message, before the callbacks
        for cb in _callbacks(handle):
            asyncio.run(cb(Event(client)))

    for handle, value in ((dash.run.cycle_in, "/etc/shadow"), (dash.run.mode_in, "manual"), (dash.run.soc_in, 0.2),
                          (dash.run.scale_in, "max")):
        before = dash.run.setting(handle)
        change(handle, value, watcher)
        assert handle.value == before and dash.run.setting(handle) == before, handle.label
    change(dash.run.cycle_in, "/etc/shadow", driver)
    assert dash.run.setting(dash.run.cycle_in) == "arterial" and dash.run.cycle_in.value == "arterial"
    change(dash.run.cycle_in, "cbd", driver)
    change(dash.run.mode_in, "manual", driver)
    assert dash.run.setting(dash.run.cycle_in) == "cbd" and dash.run.setting(dash.run.mode_in) == "manual"
    # viser calls back a server-side assignment later, with no client (a put-back): it judges
    # nothing, so it can never undo the driver's newer choice (the race a loaded CI machine lost)
    dash.run.cycle_in._impl.value = "commuter"  # the driver's next choice arrives ...
    for cb in _callbacks(dash.run.cycle_in):
        asyncio.run(cb(Event(None)))  # ... a stale server-side callback runs first ...
    for cb in _callbacks(dash.run.cycle_in):
        asyncio.run(cb(Event(driver)))  # ... then the driver's own
    assert dash.run.setting(dash.run.cycle_in) == "commuter" and dash.run.cycle_in.value == "commuter"
    mass = dash.tune.param_value("vehicle.mass_kg")
    tuner = dash.tune.tuners["vehicle.mass_kg"]
    change(tuner, 2500.0, watcher)
    assert tuner.value == mass and dash.rig.runner.params.vehicle.mass_kg == mass


def test_feed_threads_run_just_below_the_simulation_thread(dash):
    """viser's loop and the refresh thread hold the interpreter lock in bursts: they must not
    wait for a core behind other programs while the simulation thread waits for that lock."""
    import os
    from helpers import fifo_allowed, wait_until
    assert dash.feed_priority == dash.rig.runner.rt_priority - 1  # the fixture's runner shares this interpreter
    if not fifo_allowed(dash.feed_priority):
        pytest.skip("this user may not enter SCHED_FIFO (no rtprio limit, no CAP_SYS_NICE)")
    loop_thread = []
    dash.server.get_event_loop().call_soon_threadsafe(lambda: loop_thread.append(threading.get_native_id()))
    assert wait_until(lambda: loop_thread)
    wait_until(lambda: os.sched_getscheduler(dash.thread.native_id) == os.SCHED_FIFO, timeout=2.0)
    policies = {os.sched_getscheduler(tid) for tid in (loop_thread[0], dash.thread.native_id)}
    assert policies == {os.SCHED_FIFO}
    assert os.sched_getparam(dash.thread.native_id).sched_priority == dash.rig.runner.rt_priority - 1


def test_the_websocket_refuses_foreign_origins_and_hosts_and_marks_token_handshakes(dash):
    """Any web page the user visits could open a websocket to the dashboard: a foreign Origin
    (another site, or another port here) or an unknown Host (DNS rebinding) is refused at the
    handshake; a handshake with the session token (`?token=`, as web/dashboard.js sends the
    page's) is marked as a driver's; no answer leaves a cookie, and a cookie opens nothing."""
    import urllib.request
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect
    url = f"ws://127.0.0.1:{dash.port}"
    protocol = [f"viser-v{__import__('viser').__version__}"]
    for headers in ({"Origin": "http://evil.example"}, {"Origin": "http://127.0.0.1:9"}):
        with pytest.raises(InvalidStatus) as refused:
            connect(url, additional_headers=headers, subprotocols=protocol, open_timeout=5).close()
        assert refused.value.response.status_code == 403, headers
    with socket.create_connection(("127.0.0.1", dash.port)) as rebound:  # a foreign name that resolved to us
        with pytest.raises(InvalidStatus) as refused:
            connect(f"ws://evil.example:{dash.port}", sock=rebound, subprotocols=protocol, open_timeout=5,
                    additional_headers={"Origin": f"http://evil.example:{dash.port}"}).close()
    assert refused.value.response.status_code == 403
    own = {"Origin": f"http://127.0.0.1:{dash.port}"}
    with pytest.raises(InvalidStatus) as refused:  # no token: not even to watch
        connect(url, additional_headers=own, subprotocols=protocol, open_timeout=5).close()
    assert refused.value.response.status_code == 401
    with pytest.raises(InvalidStatus) as refused:  # a cookie is no token (every port of the host gets one)
        connect(url, additional_headers={**own, "Cookie": f"shev_dash_token={TOKEN}"}, subprotocols=protocol,
                open_timeout=5).close()
    assert refused.value.response.status_code == 401
    connect(f"{url}/?token={VIEW}", additional_headers=own, subprotocols=protocol, open_timeout=5).close()  # the view token watches
    assert len(dash._token_connections) == 0
    with urllib.request.urlopen(f"http://127.0.0.1:{dash.port}/?token={TOKEN}") as page:
        assert "Set-Cookie" not in page.headers
        assert page.headers["X-Frame-Options"] == "DENY" and page.headers["X-Content-Type-Options"] == "nosniff"
        assert "frame-ancestors 'none'" in page.headers["Content-Security-Policy"]
        assert page.headers["Referrer-Policy"] == "no-referrer"
    with connect(f"{url}/?token={TOKEN}", additional_headers=own, subprotocols=protocol, open_timeout=5):
        assert len(dash._token_connections) == 1
    for headers in ({"Host": "rebound.example"}, {"Host": f"localhost:{dash.port}@evil.com"}):
        bad = urllib.request.Request(f"http://127.0.0.1:{dash.port}/?token={TOKEN}", headers=headers)
        with pytest.raises(urllib.error.HTTPError) as page_refused:
            urllib.request.urlopen(bad)
        assert page_refused.value.code == 403
        page_refused.value.close()
    with pytest.raises(urllib.error.HTTPError) as no_token:  # a browser without the token is told how to get in
        urllib.request.urlopen(f"http://127.0.0.1:{dash.port}/")
    assert no_token.value.code == 401 and "a token is needed" in no_token.value.read().decode()
    no_token.value.close()


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * __import__("os").sysconf("SC_PAGE_SIZE") / 1e6


def test_an_upload_from_a_watcher_or_over_the_limit_is_refused_before_any_part_is_kept(dash):
    """The attack: a watcher's websocket announces a 1 TiB parameter set and streams parts.
    Nothing is buffered (the announcement is refused), a part over the message limit closes
    the socket, and the server's memory stays where it was."""
    import msgspec
    from viser._messages import FileTransferStartUpload
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect
    from shev_dash.server.api_types import MAX_UPLOAD_BYTES
    from shev_dash.server.dashboard.layout import MAX_MESSAGE_BYTES
    button = next(uuid for uuid, h in dash.server.gui._gui_input_handle_from_uuid.items()
                  if h.label == "Load parameter set (TOML)")
    states = dash.server.gui._current_file_upload_states
    before = _rss_mb()
    own = {"Origin": f"http://127.0.0.1:{dash.port}"}
    with connect(f"ws://127.0.0.1:{dash.port}/?token={VIEW}", additional_headers=own, open_timeout=5,
                 subprotocols=[f"viser-v{__import__('viser').__version__}"]) as ws:
        ws.send(msgspec.msgpack.encode({"type": "FileTransferStartUpload", "source_component_uuid": button,
                                        "transfer_uuid": "attack", "filename": "huge.toml", "mime_type": "",
                                        "part_count": 2 ** 21, "size_bytes": 2 ** 40}))
        part = b"x" * (MAX_MESSAGE_BYTES // 2)
        for index in range(40):  # 40 MiB in parts of 1 MiB
            ws.send(msgspec.msgpack.encode({"type": "FileTransferPart", "source_component_uuid": button,
                                            "transfer_uuid": "attack", "part_index": index, "content": part}))
        ws.send(msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": "x", "updates": {}}))  # still served
        with pytest.raises(ConnectionClosed) as closed:
            ws.send(b"y" * (MAX_MESSAGE_BYTES + 1))  # one frame over the limit
            deadline = time.monotonic() + 10.0
            while True:  # the server's own messages (the GUI's state) may come first; then the close
                ws.recv(timeout=max(0.01, deadline - time.monotonic()))
        assert closed.value.rcvd.code == 1009  # message too big, said in the close frame
    assert states == {}
    assert _rss_mb() - before < 20.0
    # the driver may upload, within MAX_UPLOAD_BYTES
    announce = dash.server._websock_server._incoming_handlers[FileTransferStartUpload][0]
    dash.driver_id = 7
    common = dict(source_component_uuid=button, filename="p.toml", mime_type="", part_count=1)
    announce(7, FileTransferStartUpload(transfer_uuid="big", size_bytes=MAX_UPLOAD_BYTES + 1, **common))
    announce(8, FileTransferStartUpload(transfer_uuid="watcher", size_bytes=100, **common))
    assert states == {}
    announce(7, FileTransferStartUpload(transfer_uuid="fine", size_bytes=100, **common))
    assert list(states) == ["fine"]


def load_as_driver(dash, name: str, content: bytes) -> "Client":
    """The driving browser uploads a parameter file through the Tune folder's button; returns
    that browser, with the notifications it was shown."""
    import asyncio
    from types import SimpleNamespace
    driver = Client(2)
    dash.driver_id = 2
    event = Event(driver)
    event.target = SimpleNamespace(value=SimpleNamespace(name=name, content=content))
    asyncio.run(dash.tune.load_params(event))
    return driver


def test_a_deeply_nested_parameter_file_is_rejected_with_a_notification(dash):
    assert load_as_driver(dash, "deep.toml", ("a = " + "[" * 20000 + "]" * 20000).encode()).notes == ["Rejected"]


def test_a_calibrations_best_set_is_offered_and_applied_by_the_driver_only(tmp_path):
    """A finished calibration's best set is a data set of the Sets tab (`best-<id>`, listed as
    the dashboard runs, a chosen entry stays); the driver applies it to the car, a watcher's
    choice is put back and its Apply refused."""
    import asyncio
    from sim_core.params import dump_toml, load_params
    from shev_dash.io.store import RunStore
    best = tmp_path / "c00001.toml"
    best.write_text(dump_toml(load_params().with_overrides({"controller.strategy": "ecms", "ecms.soc_gain": 55.0})))

    class Studies:
        done = []

        def list(self):
            return list(self.done)

        def best_file(self, study_id):
            if study_id != "c00001":
                raise KeyError(study_id)
            return best

        def shutdown(self):
            pass

    runner = RealtimeRunner()
    d = Dashboard(Rig(runner, RunStore(tmp_path / "data"), studies=Studies()), AccessPolicy(TOKEN), port=free_port())
    try:
        assert d.sets.set_in.options == ("live",)
        Studies.done = [{"id": "c00001", "kind": "calibration", "status": "done", "request": {"strategy": "ecms"},
                         "result": {"best_value": 5.9123}},
                        {"id": "s00002", "kind": "sweep", "status": "done", "request": {}, "result": {}}]
        d.sets._listed_at = 0.0
        d.sets.refresh()
        assert d.sets.set_in.options == ("live", "best-c00001") and d.sets.set_in.value == "live"
        watcher, driver = Client(1), Client(2)
        d.driver_id = 2
        d.sets.set_in._impl.value = "best-c00001"  # a watcher picks the best set: put back
        for cb in _callbacks(d.sets.set_in):
            asyncio.run(cb(Event(watcher)))
        assert d.sets.set_in.value == "live" and d.sets.chosen.value == "live"
        d.sets.set_in._impl.value = "best-c00001"  # the driver picks it
        for cb in _callbacks(d.sets.set_in):
            asyncio.run(cb(Event(driver)))
        asyncio.run(d.sets._apply(Event(watcher)))
        assert watcher.notes == ["Take control first"] * 2 and runner.base_params.controller.strategy == "fuzzy"
        asyncio.run(d.sets._apply(Event(driver)))
        assert driver.notes == ["Data set applied"]
        assert runner.base_params.controller.strategy == "ecms" and runner.base_params.ecms.soc_gain == 55.0
        assert d.tune.tuners["vehicle.mass_kg"].value == runner.params.vehicle.mass_kg  # the sliders show the set
    finally:
        runner.stop()
        d.stop()
        d.rig.shutdown()


def test_the_pedal_line_says_who_holds_the_pedals_and_how_to_take_them():
    from shev_dash.server.dashboard.pedals_panel import pedal_hint

    # a fresh serve: the PI driver, no run; the keys do nothing until manual and Start
    assert "Driver mode" in pedal_hint(True, "pi", "ready", None) and "Start" in pedal_hint(True, "pi", "ready", None)
    assert "Take control" in pedal_hint(False, "manual", "running", None)
    assert "Press **Start**" in pedal_hint(True, "manual", "ready", None)
    assert "Press **Start**" in pedal_hint(True, "assist", "finished", None)
    assert "api holds" in pedal_hint(True, "manual", "running", "api")
    assert "You hold the pedals" in pedal_hint(True, "manual", "paused", None)
    texts = {pedal_hint(*case) for case in ((False, "pi", "ready", None), (True, "pi", "ready", None),
                                          (True, "manual", "ready", None), (True, "manual", "running", "api"),
                                          (True, "manual", "running", None))}
    assert len(texts) == 5


def test_the_driver_chooses_a_cold_start_and_the_next_run_starts_cold(dash):
    import asyncio
    watcher, driver = Client(1), Client(2)
    dash.driver_id = 2

    def change(handle, value, client):
        handle._impl.value = value
        for cb in _callbacks(handle):
            asyncio.run(cb(Event(client)))

    change(dash.run.start_in, "cold", watcher)
    assert dash.run.setting(dash.run.start_in) == "warm"  # a watcher's choice is put back
    change(dash.run.start_in, "lukewarm", driver)
    assert dash.run.setting(dash.run.start_in) == "warm"  # not on the list
    change(dash.run.start_in, "cold", driver)
    change(dash.run.cycle_in, "arterial", driver)
    dash.run.start()
    try:
        assert dash.rig.runner.params.environment.start == "cold"
        assert wait_until(lambda: dash.rig.runner.snapshot().signals.engine_coolant_c < 30.0)  # soaked at 25 C, not at 96
    finally:
        dash.rig.runner.stop("test over")
    assert "environment.ambient_c" in dash.tune.tuners  # the air is tuned live, under Air


def test_a_failing_refresh_is_told_once_and_the_next_refresh_goes_on(dash, capsys):
    """A fault in one refresh (CI once saw one kill the refresh thread: its handler wrote to a
    read-only property) is counted and told once with its traceback; the thread keeps refreshing."""
    faults = {"left": 5, "after": 0}
    refresh = dash.replay.refresh

    def failing() -> None:
        if faults["left"]:
            faults["left"] -= 1
            raise RuntimeError("a panel's fault")
        faults["after"] += 1
        refresh()
    dash.replay.refresh = failing
    assert wait_until(lambda: faults["after"] >= 3, timeout=10)  # refreshes go on after the faults
    assert dash.refresh_errors == 5 and dash.thread.is_alive()
    dash.rig.runner.start(cycle=None, driver="manual", time_scale=1.0)
    assert wait_until(lambda: "running" in dash.instruments.text, timeout=10)  # and they show what the car does
    told = capsys.readouterr().err
    assert told.count("a dashboard refresh failed") == 1 and "RuntimeError: a panel's fault" in told and "Traceback" in told

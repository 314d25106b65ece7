"""The instrument panel over the API: every signal searchable, calculated signals, layouts, data
sets with DCM and comparison, the triggered recorder, bookmarks and the change log."""

import numpy as np
import pytest
from fastapi.testclient import TestClient
from helpers import wait_until

from shev_dash.access import AccessPolicy
from shev_dash.io.export import read_journal
from shev_dash.io.library import CycleLibrary
from shev_dash.io.store import RunStore
from shev_dash.live.realtime import RealtimeRunner
from shev_dash.server.api import create_app
from shev_dash.service.rig import Rig

TOKEN, VIEW = "test-token-0123456789", "view-token-0123456789"
BASE = "http://127.0.0.1:8000"


@pytest.fixture
def api(tmp_path):
    store = RunStore(tmp_path / "d")
    library = CycleLibrary(store.root / "cycles")
    runner = RealtimeRunner(store=store, cycles=library)
    rig = Rig(runner, store, library=library)
    with TestClient(create_app(rig, AccessPolicy(TOKEN, view_token=VIEW)), base_url=BASE,
                    headers={"Authorization": f"Bearer {TOKEN}"}) as client:
        yield client, rig, store
    runner.stop()


def test_every_signal_is_listed_with_its_unit_and_found_by_a_word(api):
    client, rig, _ = api
    every = client.get("/api/signals").json()
    names = {s["name"]: s for s in every}
    assert {"battery_ocv_v", "driver_i_term", "apu_power_request_w", "rt_drift_ms", "dq_iwr_pct", "energy_fuel_kwh"} <= set(names)
    assert names["battery_ocv_v"]["unit"] == "V" and names["dq_iwr_pct"]["kind"] == "drive quality"
    found = client.get("/api/signals", params={"search": "ocv"}).json()
    assert [s["name"] for s in found] == ["battery_ocv_v"]
    assert {s["name"] for s in client.get("/api/signals", params={"search": "charge limit"}).json()} >= {"battery_charge_limit_w"}


def test_a_calculated_signal_is_defined_listed_and_refused_at_its_fault(api):
    client, rig, _ = api
    made = client.put("/api/calculated/fuel_lph", json={"expression": "fuel_rate_g_per_s * 3.6 / 0.745", "unit": "L/h"})
    assert made.status_code == 200 and made.json()["unit"] == "L/h"
    assert {"name": "fuel_lph", "unit": "L/h", "kind": "calculated", "expression": "fuel_rate_g_per_s * 3.6 / 0.745",
            "description": "= fuel_rate_g_per_s * 3.6 / 0.745"} in client.get("/api/signals").json()
    bad = client.put("/api/calculated/broken", json={"expression": "soc + __import__('os')", "unit": ""})
    assert bad.status_code == 422 and "column 7" in bad.text and bad.json()["detail"][0]["loc"] == ["calculated.expression"]
    assert client.put("/api/calculated/soc", json={"expression": "soc * 2"}).status_code == 422  # a signal's name
    watcher = client.put("/api/calculated/x", json={"expression": "soc"}, headers={"Authorization": f"Bearer {VIEW}"})
    assert watcher.status_code in (401, 403)  # the view token reads, never changes
    assert client.delete("/api/calculated/fuel_lph").status_code == 200
    assert client.delete("/api/calculated/fuel_lph").status_code == 404


def test_a_layout_is_saved_listed_loaded_and_says_which_signals_are_missing(api):
    client, rig, _ = api
    default = client.get("/api/layouts/default").json()
    assert len(default["plots"]) == 6 and default["missing"] == []
    mine = {"plots": [{"title": "OCV", "signals": ["battery_ocv_v", "no_such_signal"], "window_s": 120,
                       "ranges": {"V": [250, 450]}}],
            "displays": ["battery_ocv_v", {"name": "soc", "label": "SOC"}],
            "calculated": [{"name": "battery_kw", "expression": "battery_power_w / 1000", "unit": "kW"}]}
    saved = client.put("/api/layouts/ocv-study", json=mine)
    assert saved.status_code == 200 and saved.json()["missing"] == ["no_such_signal"]
    assert client.get("/api/layouts").json() == ["default", "ocv-study"]
    again = client.get("/api/layouts/ocv-study").json()
    assert again["plots"][0]["signals"] == ["battery_ocv_v"] and again["plots"][0]["ranges"] == {"V": [250.0, 450.0]}
    assert "battery_kw" in rig.measure.calculated.names()  # a layout brings its calculated signals
    three_units = {"plots": [{"title": "x", "signals": ["soc", "battery_voltage_v", "motor_torque_nm"]}]}
    assert client.put("/api/layouts/too-many", json=three_units).status_code == 422
    assert client.put("/api/layouts/default", json=mine).status_code == 422  # built in
    assert client.put("/api/layouts/../x", json=mine).status_code in (404, 422)
    assert client.delete("/api/layouts/ocv-study").status_code == 200 and client.get("/api/layouts/ocv-study").status_code == 404


def test_data_sets_go_to_dcm_and_back_to_the_last_digit_and_differences_are_exact(api):
    client, rig, _ = api
    dcm = client.get("/api/datasets/live", params={"format": "dcm"})
    assert dcm.status_code == 200 and dcm.text.startswith("* shev-dash data set live\nKONSERVIERUNG_FORMAT 2.0")
    assert "KENNLINIE controller.regen_fraction 4" in dcm.text and "ST/X 0.0 16.1 96.6 300.0" in dcm.text
    assert client.put("/api/datasets/from-dcm", params={"format": "dcm"}, content=dcm.text).status_code == 200
    assert client.get("/api/datasets/compare", params={"a": "live", "b": "from-dcm"}).json()["differences"] == []
    heavier = dcm.text.replace("WERT 1373.0", "WERT 1480.5").replace("ST/X 0.0 16.1 96.6 300.0", "ST/X 0.0 20.0 96.6 300.0")
    assert client.put("/api/datasets/heavier", params={"format": "dcm"}, content=heavier).status_code == 200
    differ = client.get("/api/datasets/compare", params={"a": "live", "b": "heavier"}).json()["differences"]
    assert [(d["key"], d["a"], d["b"]) for d in differ] == [("vehicle.mass_kg", 1373.0, 1480.5),
                                                            ("controller.regen_speed_kmh", [0.0, 16.1, 96.6, 300.0],
                                                             [0.0, 20.0, 96.6, 300.0])]
    within = client.get("/api/datasets/compare", params={"a": "live", "b": "heavier", "rtol": 0.3}).json()["differences"]
    assert within == []  # 8 % and 24 % apart: within 30 %
    assert {d["name"] for d in client.get("/api/datasets").json()} == {"live", "from-dcm", "heavier"}
    negative = "KONSERVIERUNG_FORMAT 2.0\nFESTWERT vehicle.mass_kg\n   WERT -5\nEND\n"
    bad = client.put("/api/datasets/bad", params={"format": "dcm"}, content=negative)
    assert bad.status_code == 422 and "vehicle.mass_kg" in bad.text
    assert client.put("/api/datasets/bad", params={"format": "dcm"},
                      content="KONSERVIERUNG_FORMAT 2.0\nFESTWERT fuzzy.rule_file\n   TEXT \"/etc/passwd\"\nEND\n").status_code == 422
    assert client.post("/api/datasets/heavier/apply").status_code == 200 and rig.runner.params.vehicle.mass_kg == 1480.5
    toml = client.get("/api/datasets/live").text
    assert "mass_kg = 1480.5" in toml


def test_parameter_changes_are_logged_with_old_value_and_who_and_bookmarks_are_events(api):
    client, rig, store = api
    run_id = client.post("/api/run", json={"cycle": "arterial", "time_scale": 10.0}).json()["run_id"]
    assert client.patch("/api/params", json={"vehicle.mass_kg": 1500.0}).status_code == 200
    marked = client.post("/api/bookmarks", json={"note": "overtaking"})
    assert marked.status_code == 201 and marked.json()["note"] == "overtaking"
    assert wait_until(lambda: client.get("/api/params/log").json())  # from the run's record, as its log writer writes it
    log = client.get("/api/params/log").json()
    assert [(c["key"], c["old"], c["new"]) for c in log] == [("vehicle.mass_kg", 1373.0, 1500.0)]
    assert wait_until(lambda: [b["note"] for b in rig.measure.bookmarks()] == ["overtaking"])
    assert log[0]["by"].startswith("api")
    client.post("/api/run/stop")
    assert wait_until(lambda: store.row(run_id)["status"] != "running")
    events = client.get(f"/api/runs/{run_id}/events").json()
    kinds = [e["kind"] for e in events]
    assert "params" in kinds and "bookmark" in kinds
    assert "overtaking" in client.get(f"/api/runs/{run_id}/events", params={"format": "csv"}).text
    mf4 = client.get(f"/api/runs/{run_id}/log", params={"format": "mf4"})
    assert mf4.status_code == 200
    from asammdf import MDF
    import io
    with MDF(io.BytesIO(mf4.content)) as mdf:
        names = [e.name for e in mdf.events]
    assert "bookmark" in names and "params" in names


@pytest.mark.slow
def test_a_capture_holds_every_sample_from_its_pre_trigger_to_its_stop_and_its_trigger_is_the_crossing(api):
    """`vehicle_speed_kmh > 40` with 5 s before, on ARTERIAL: the capture's rows are every 10 ms
    row of the full log from 5 s before the crossing to the end of its duration, and its
    trigger is the first row of the full log above 40 km/h."""
    client, rig, store = api
    client.put("/api/calculated/battery_kw", json={"expression": "battery_power_w / 1000", "unit": "kW"})
    armed = client.post("/api/captures", json={"start": "vehicle_speed_kmh > 40", "pre_s": 5, "duration_s": 8})
    assert armed.status_code == 201, armed.text
    capture_id = armed.json()["id"]
    run_id = client.post("/api/run", json={"cycle": "arterial", "time_scale": 10.0}).json()["run_id"]
    assert wait_until(lambda: client.get(f"/api/captures/{capture_id}").json()["state"] == "done", timeout=120)
    client.post("/api/run/stop")
    assert wait_until(lambda: store.row(run_id)["status"] != "running", timeout=30)
    made = client.get(f"/api/captures/{capture_id}").json()["captures"]
    assert len(made) == 1 and store.row(made[0])["kind"] == "capture"
    captured = read_journal(store.journal(made[0]))
    full = read_journal(store.journal(run_id))
    t, speed = full.column("time_s").to_numpy(), full.column("vehicle_speed_kmh").to_numpy()
    crossing = int(np.argmax(speed > 40.0))
    trigger_s = client.get(f"/api/captures/{capture_id}").json()["trigger_times_s"][0]
    assert abs(trigger_s - t[crossing]) <= 0.01 + 1e-9
    first, last = crossing - 500, crossing + 800
    assert captured.num_rows == last - first + 1  # 5 s before, the trigger row, 8 s after: every 10 ms row
    np.testing.assert_array_equal(captured.column("time_s").to_numpy(), t[first:last + 1])
    np.testing.assert_array_equal(captured.column("soc").to_numpy(), full.column("soc").to_numpy()[first:last + 1])
    np.testing.assert_allclose(captured.column("battery_kw").to_numpy(),
                               full.column("battery_power_w").to_numpy()[first:last + 1] / 1000)
    events = client.get(f"/api/runs/{made[0]}/events").json()
    assert events[0]["kind"] == "trigger" and events[0]["condition"] == "vehicle_speed_kmh > 40"
    csv = client.get(f"/api/runs/{made[0]}/log", params={"format": "csv"})
    assert csv.status_code == 200 and "battery_kw" in csv.text.splitlines()[0]
    assert client.post("/api/captures", json={"start": "speed > 40", "duration_s": 1}).status_code == 422
    assert client.post("/api/captures", json={"start": "soc < 0.5"}).status_code == 422  # no way to stop
    assert client.post("/api/captures", json={"start": "soc < 0.5", "duration_s": 1, "pre_s": 31}).status_code == 422



def test_the_a2l_is_served_for_the_car_as_it_is(api):
    client, rig, _ = api
    client.patch("/api/params", json={"vehicle.mass_kg": 1550.0})
    answer = client.get("/api/a2l", params={"port": 6001}, headers={"Authorization": f"Bearer {VIEW}"})  # a watcher may read it
    assert answer.status_code == 200 and answer.headers["content-type"].startswith("text/plain")
    assert "/begin MEASUREMENT battery_ocv_v " in answer.text and "XCP_ON_TCP_IP 0x0104 6001 " in answer.text
    assert client.get("/api/a2l", params={"port": 70000}).status_code == 422

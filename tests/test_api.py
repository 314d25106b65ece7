"""The REST API through FastAPI's test client: every endpoint, bad inputs included."""

import json

import pytest
from helpers import wait_until
from fastapi.testclient import TestClient

from shev_dash.api import create_app
from shev_dash.realtime import RealtimeRunner
from shev_dash.store import RunStore


@pytest.fixture
def service(tmp_path):
    store = RunStore(tmp_path / "data")
    runner = RealtimeRunner(store=store)
    client = TestClient(create_app(runner, store, dashboard_url="http://127.0.0.1:8080"))
    yield client, runner, store
    runner.stop("test over")



def field_of(response) -> list:
    return [d["loc"][-1] for d in response.json()["detail"]]


def test_health_and_state(service):
    client, runner, _ = service
    assert client.get("/api/health").json()["status"] == "ok"
    state = client.get("/api/state").json()
    for key in ("status", "sim_time_s", "vehicle_speed_kmh", "cycle_speed_kmh", "accelerator", "brake", "soc", "mode"):
        assert key in state
    assert state["realtime"]["turnaround_us"].keys() == {"p50", "p99", "max"}


def test_run_followed_on_state_and_log_downloaded_in_three_formats(service):
    client, runner, store = service
    r = client.post("/api/run", json={"cycle": "arterial", "strategy": "fuzzy", "driver": "pi", "soc0": 0.7, "time_scale": 10})
    assert r.status_code == 200
    run_id = r.json()["run_id"]
    assert wait_until(lambda: client.get("/api/state").json()["vehicle_speed_kmh"] > 20.0)
    state = client.get("/api/state").json()
    assert state["status"] == "running" and state["run_id"] == run_id and state["cycle_speed_kmh"] > 0
    live = client.get(f"/api/runs/{run_id}/log", params={"format": "csv"})  # while running: the log so far
    assert live.status_code == 200 and live.text.startswith("time_s [s]")
    assert client.post("/api/run/stop").json()["status"] == "stopped"
    for fmt, magic in (("csv", b"time_s [s]"), ("parquet", b"PAR1"), ("mf4", b"MDF     ")):
        got = client.get(f"/api/runs/{run_id}/log", params={"format": fmt})
        assert got.status_code == 200 and got.content.startswith(magic), fmt
    summary = client.get(f"/api/runs/{run_id}").json()
    assert summary["status"] == "stopped" and summary["params"]["vehicle"]["mass_kg"] == 1373.0
    assert any(e["kind"] == "start" for e in summary["events"])
    listed = client.get("/api/runs").json()
    assert listed[0]["id"] == run_id
    trace = client.get(f"/api/runs/{run_id}/trace", params={"signals": "soc,vehicle_speed_kmh", "points": 50}).json()
    assert len(trace["signals"]["soc"]) >= 50 and trace["units"]["soc"] == "-"
    assert client.delete(f"/api/runs/{run_id}").json() == {"deleted": run_id}
    assert client.get(f"/api/runs/{run_id}").status_code == 404


def test_manual_run_pedals_pause_resume(service):
    client, runner, _ = service
    assert client.post("/api/run", json={"cycle": None, "driver": "manual", "time_scale": 5}).status_code == 200
    assert client.put("/api/pedals", json={"accelerator": 0.5, "brake": 0.0}).status_code == 200
    assert wait_until(lambda: client.get("/api/state").json()["vehicle_speed_kmh"] > 10.0)
    assert client.post("/api/run/pause").json()["status"] in ("running", "paused")
    assert wait_until(lambda: runner.status == "paused")
    assert client.post("/api/run/resume").status_code == 200
    assert client.put("/api/run/time_scale", json={"time_scale": "max"}).json() == {"time_scale": "max"}
    assert client.put("/api/run/time_scale", json={"time_scale": 2}).json() == {"time_scale": 2.0}
    bad = client.put("/api/run/time_scale", json={"time_scale": 99})
    assert bad.status_code == 422 and field_of(bad) == ["time_scale"]
    assert client.post("/api/run/reset").json()["status"] == "ready"


@pytest.mark.parametrize("body, field", [
    ({"accelerator": 7, "brake": 0}, "accelerator"),
    ({"accelerator": "NaN", "brake": 0}, "accelerator"),
    ({"accelerator": 0.1}, "brake"),
    ({"accelerator": 0.1, "brake": 0.0, "clutch": 1}, "clutch"),
])
def test_bad_pedals(service, body, field):
    client, _, _ = service
    r = client.put("/api/pedals", json=body)
    assert r.status_code == 422 and field in field_of(r)


def test_pedals_refused_while_pi_drives(service):
    client, _, _ = service
    r = client.put("/api/pedals", json={"accelerator": 0.5, "brake": 0.0})
    assert r.status_code == 422 and field_of(r) == ["driver"]


@pytest.mark.parametrize("body, field", [
    ({"cycle": "nowhere"}, "cycle"), ({"cycle": "../../etc/passwd"}, "cycle"), ({"strategy": "magic"}, "strategy"),
    ({"soc0": 1.5}, "soc0"), ({"time_scale": 0}, "time_scale"), ({"driver": "pi", "cycle": None}, "cycle"),
    ({"bogus": 1}, "bogus"),
])
def test_bad_run_requests(service, body, field):
    client, _, _ = service
    r = client.post("/api/run", json=body)
    assert r.status_code == 422 and field in field_of(r), r.json()


def test_second_start_is_a_conflict(service):
    client, _, _ = service
    assert client.post("/api/run", json={"time_scale": 1}).status_code == 200
    r = client.post("/api/run", json={"time_scale": 1})
    assert r.status_code == 409 and field_of(r) == ["run"]


def test_params_get_and_patch(service):
    client, runner, _ = service
    got = client.get("/api/params").json()
    assert got["params"]["vehicle"]["mass_kg"] == 1373.0
    assert any(r["name"] == "mass_kg" and r["unit"] == "kg" for r in got["schema"]["vehicle"])
    assert client.patch("/api/params", json={"vehicle.mass_kg": 1500}).json() == {"applied": ["vehicle.mass_kg"]}
    assert client.get("/api/params").json()["params"]["vehicle"]["mass_kg"] == 1500.0
    for body, field in (({"vehicle.mass_kg": -5}, "vehicle.mass_kg"), ({"vehicle.wings": 2}, "vehicle.wings"),
                        ({}, "params"), ({"motor.inertia_kg_m2": 1.0}, "motor.inertia_kg_m2")):
        r = client.patch("/api/params", json=body)
        assert r.status_code == 422 and field in field_of(r), (body, r.json())


def test_cycles_list_and_upload(service):
    client, _, _ = service
    names = [c["name"] for c in client.get("/api/cycles").json()]
    assert {"arterial", "cbd", "commuter"} <= set(names)
    csv = "time_s,speed_kmh\n0,0\n10,30\n20,30\n30,0\n"
    r = client.post("/api/cycles", params={"name": "shuttle"}, content=csv)
    assert r.status_code == 201 and r.json()["duration_s"] == 30
    assert "shuttle" in [c["name"] for c in client.get("/api/cycles").json()]
    assert client.post("/api/run", json={"cycle": "shuttle", "time_scale": "max"}).status_code == 200
    bad = client.post("/api/cycles", params={"name": "broken"}, content="time_s,speed_kmh\n0,0\n1,-4\n")
    assert bad.status_code == 422 and "row 3, column speed_kmh" in bad.json()["detail"][0]["msg"]
    assert client.post("/api/cycles", params={"name": "../x"}, content=csv).status_code == 422
    assert client.post("/api/cycles", params={"name": "arterial"}, content=csv).status_code == 422
    huge = client.post("/api/cycles", params={"name": "huge"}, content="time_s,speed_kmh\n" + "0,0\n" * 400000)
    assert huge.status_code == 413


def test_batch_matches_the_cli_summary(service):
    client, _, _ = service
    r = client.post("/api/batch", json={"cycle": "arterial", "strategy": "thermostat", "dt_s": 0.005, "soc0": 0.5})
    assert r.status_code == 200
    s = r.json()
    for key in ("fuel_g", "fuel_l_per_100km", "soc_final", "energy_kwh", "energy_balance_error_pct", "params"):
        assert key in s
    assert s["strategy"] == "thermostat" and s["dt_s"] == 0.005
    bad = client.post("/api/batch", json={"overrides": {"vehicle.mass_kg": -1}, "dt_s": 0.005})
    assert bad.status_code == 422 and field_of(bad) == ["vehicle.mass_kg"]
    assert client.post("/api/batch", json={"repeat": 500}).status_code == 422


def test_stream_sends_state_events(service):
    client, _, _ = service
    with client.stream("GET", "/api/stream", params={"rate_hz": 20, "seconds": 0.3}) as r:
        lines = [line for line in r.iter_lines() if line.startswith("data: ")]
    assert len(lines) >= 3 and "soc" in json.loads(lines[0][6:])


def test_unknown_runs_and_formats(service):
    client, _, _ = service
    assert client.get("/api/runs/20990101-000000-000").status_code == 404
    assert client.get("/api/runs/not-an-id").status_code == 422
    assert client.get("/api/runs/20990101-000000-000/log", params={"format": "xls"}).status_code == 422


def test_pages_served(service):
    client, _, _ = service
    page = client.get("/", follow_redirects=True)
    assert page.status_code == 200 and "Run history" in page.text
    assert "showComparison" in client.get("/web/compare.html").text
    assert client.get("/api/dashboard").json()["url"] == "http://127.0.0.1:8080"


def test_token_required_off_loopback(tmp_path):
    store = RunStore(tmp_path / "d")
    runner = RealtimeRunner(store=store)
    client = TestClient(create_app(runner, store, token="s3cret"))
    assert client.get("/api/state").status_code == 200  # reads stay open
    r = client.post("/api/run", json={"time_scale": 1})
    assert r.status_code == 401 and field_of(r) == ["authorization"]
    assert client.put("/api/pedals", json={"accelerator": 0, "brake": 0}, headers={"Authorization": "Bearer wrong"}).status_code == 401
    ok = client.post("/api/run", json={"time_scale": 1}, headers={"Authorization": "Bearer s3cret"})
    assert ok.status_code == 200
    runner.stop()
    assert "access-control-allow-origin" not in {k.lower() for k in client.get("/api/state", headers={"Origin": "http://evil.example"}).headers}


def test_token_only_off_loopback():
    from shev_dash.security import control_token, is_loopback, token_matches
    for host in ("127.0.0.1", "localhost", "::1"):
        assert is_loopback(host) and control_token(host) is None
    for host in ("0.0.0.0", "", "192.168.1.20", "::"):
        assert not is_loopback(host)
        token = control_token(host)
        assert token and len(token) >= 20 and token_matches(token, token) and not token_matches(token, token[:-1])
    assert not token_matches("abc", None)

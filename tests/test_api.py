"""The REST API through FastAPI's test client: every endpoint, bad inputs included."""

import json

import pytest
from helpers import wait_until
from fastapi.testclient import TestClient

from sim_core.runspec import RunSpec
from shev_dash.service.rig import Rig

from shev_dash.server.api import create_app
from shev_dash.io.library import CycleLibrary
from shev_dash.live.realtime import RealtimeRunner
from shev_dash.access import AccessPolicy
from shev_dash.io.store import RunStore
from shev_dash.studies.batch_jobs import BatchJobs
from shev_dash.studies.study_jobs import StudyJobs

TOKEN = "test-token-0123456789"
BASE = "http://127.0.0.1:8000"


def make_service(root, token=TOKEN):
    store = RunStore(root)
    library = CycleLibrary(store.root / "cycles")
    runner = RealtimeRunner(store=store, cycles=library)
    rig = Rig(runner, store, library=library, jobs=BatchJobs(store), studies=StudyJobs(store.root / "studies"))
    app = create_app(rig, AccessPolicy(token), dashboard_url="http://127.0.0.1:8080")
    return store, runner, app


@pytest.fixture
def service(tmp_path):
    store, runner, app = make_service(tmp_path / "data")
    with TestClient(app, base_url=BASE, headers={"Authorization": f"Bearer {TOKEN}"}) as client:
        yield client, runner, store
        runner.stop("test over")



def field_of(response) -> list:
    return [d["loc"][-1] for d in response.json()["detail"]]


def test_health_and_state(service):
    client, runner, _ = service
    assert client.get("/api/health").json()["status"] == "ok"
    state = client.get("/api/state").json()
    from sim_core.catalogue import SIGNALS
    from sim_core.signals import EngineState, Mode
    assert {sig.name for sig in SIGNALS} <= state.keys()  # the live state is the catalogue, plus the run's state
    for key in ("status", "sim_time_s", "strategy", "driver"):
        assert key in state
    assert state["mode"] == Mode.ELECTRIC.label and state["engine_state"] == EngineState.OFF.label  # named at the edge
    assert state["realtime"]["turnaround_us"].keys() == {"p50", "p99", "max"}


@pytest.mark.slow
def test_run_followed_on_state_and_log_downloaded_in_three_formats(service):
    client, runner, store = service
    r = client.post("/api/run", json={"cycle": "arterial", "strategy": "fuzzy", "driver": "pi", "soc0": 0.7, "time_scale": 10})
    assert r.status_code == 200
    run_id = r.json()["run_id"]
    assert wait_until(lambda: client.get("/api/state").json()["vehicle_speed_kmh"] > 20.0)
    state = client.get("/api/state").json()
    assert state["status"] == "running" and state["run_id"] == run_id and state["cycle_speed_kmh"] > 0
    live = client.get(f"/api/runs/{run_id}/log", params={"format": "csv"})  # while running: the log so far
    assert live.status_code == 200 and live.text.startswith("time_s,")
    assert client.post("/api/run/stop").json()["status"] == "stopped"
    for fmt, magic in (("csv", b"time_s,"), ("parquet", b"PAR1"), ("mf4", b"MDF     ")):
        got = client.get(f"/api/runs/{run_id}/log", params={"format": fmt})
        assert got.status_code == 200 and got.content.startswith(magic), fmt
    summary = client.get(f"/api/runs/{run_id}").json()
    assert summary["status"] == "stopped" and summary["params"]["vehicle"]["mass_kg"] == 1373.0
    assert any(e["kind"] == "start" for e in summary["events"])
    listed = client.get("/api/runs").json()
    assert listed[0]["id"] == run_id
    trace = client.get(f"/api/runs/{run_id}/trace", params={"signals": "soc,vehicle_speed_kmh", "points": 50}).json()
    assert len(trace["signals"]["soc"]) >= 50 and trace["units"]["soc"] == "-"
    report = client.get("/api/report", params={"runs": run_id})  # a stopped run: its log so far
    assert report.status_code == 200 and report.headers["content-type"].startswith("text/html")
    assert report.text.count("<svg") == 6 and run_id in report.text
    assert client.get("/api/report", params={"runs": "20990101-000000-000"}).status_code == 404
    assert client.get("/api/report", params={"runs": "../../etc/passwd"}).status_code == 422
    assert client.delete(f"/api/runs/{run_id}").json() == {"deleted": run_id}
    assert client.get(f"/api/runs/{run_id}").status_code == 404


def test_manual_run_pedals_pause_resume(service):
    client, runner, _ = service
    assert client.post("/api/run", json={"cycle": None, "driver": "manual", "time_scale": 5}).status_code == 200
    assert client.put("/api/pedals", json={"accelerator": 0.5, "brake": 0.0}).status_code == 200
    assert wait_until(lambda: client.get("/api/state").json()["vehicle_speed_kmh"] > 10.0)
    assert client.post("/api/run/pause").json()["status"] == "paused"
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


def test_a_run_starts_cold_in_the_air_it_is_given_and_the_air_tunes_live(service):
    client, runner, _ = service
    r = client.post("/api/run", json={"time_scale": 1, "start": "cold", "ambient_c": -7})
    assert r.status_code == 200, r.json()
    assert runner.params.environment.start == "cold" and runner.params.environment.ambient_c == -7.0
    state = client.get("/api/state").json()
    assert state["engine_coolant_c"] == pytest.approx(-7.0, abs=0.5) and state["ambient_c"] == -7.0
    assert client.patch("/api/params", json={"environment.ambient_c": 5}).json() == {"applied": ["environment.ambient_c"]}
    assert client.get("/api/state").json()["ambient_c"] == 5.0
    for body, field in (({"start": "tepid"}, "start"), ({"ambient_c": 90}, "ambient_c")):
        r = client.post("/api/batch", json=body)
        assert r.status_code == 422 and field in field_of(r), (body, r.json())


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


def test_uploaded_cycles_are_bounded_and_listed_from_an_index(service, monkeypatch):
    """At most MAX_UPLOADED files and MAX_UPLOADED_BYTES in all (a replacement by name is
    always taken); the list comes from the index, and a file changed behind its back is read
    again."""
    from shev_dash.io import library as library_module
    client, runner, _ = service
    monkeypatch.setattr(library_module, "MAX_UPLOADED", 3)
    csv = "time_s,speed_kmh\n0,0\n10,30\n20,30\n30,0\n"
    for name in ("a", "b", "c"):
        assert client.post("/api/cycles", params={"name": name}, content=csv).status_code == 201
    fourth = client.post("/api/cycles", params={"name": "d"}, content=csv)
    assert fourth.status_code == 422 and field_of(fourth) == ["name"] and "at most 3" in fourth.text
    assert client.post("/api/cycles", params={"name": "c"}, content=csv.replace("30,0", "40,0")).status_code == 201
    monkeypatch.setattr(library_module, "MAX_UPLOADED_BYTES", 3 * len(csv) + 5)  # b and c, and a grown by 10
    bigger = client.post("/api/cycles", params={"name": "a"}, content=csv + "50,0\n60,0\n")
    assert bigger.status_code == 422 and field_of(bigger) == ["body"]
    library = runner.cycles
    listed = {c["name"]: c for c in client.get("/api/cycles").json()}
    assert listed["c"]["duration_s"] == 40 and (library.upload_dir / "index.json").exists()
    monkeypatch.setattr(library_module, "parse_cycle", lambda *a, **k: pytest.fail("listed by parsing every file"))
    assert {c["name"]: c for c in client.get("/api/cycles").json()} == listed
    monkeypatch.undo()
    (library.upload_dir / "b.csv").write_text(csv.replace("30,0", "90,0"))  # changed by hand
    assert {c["name"]: c for c in client.get("/api/cycles").json()}["b"]["duration_s"] == 90


def wait_for_job(client, job_id, timeout=120.0) -> dict:
    assert wait_until(lambda: client.get(f"/api/batch/{job_id}").json()["status"] not in ("queued", "running"), timeout=timeout)
    return client.get(f"/api/batch/{job_id}").json()


@pytest.mark.slow
def test_batch_job_matches_the_cli_summary_and_is_listed_with_its_log(service):
    from shev_dash.studies.batch import run_batch
    client, _, _ = service
    r = client.post("/api/batch", json={"cycle": "arterial", "strategy": "thermostat", "dt_s": 0.005, "soc0": 0.5})
    assert r.status_code == 202 and r.json()["status"] == "queued"
    job = wait_for_job(client, r.json()["id"])
    assert job["status"] == "done" and job["progress"] == 1.0, job
    cli = run_batch(RunSpec(strategy="thermostat", dt_s=0.005, soc0=0.5))
    for key in ("fuel_g", "soc_final", "distance_km", "fuel_corrected_g"):
        assert job["result"][key] == pytest.approx(cli[key], rel=1e-12), key
    listed = {row["id"]: row for row in client.get("/api/runs").json()}
    row = listed[job["run_id"]]
    assert row["kind"] == "batch" and row["status"] == "finished" and row["fuel_g"] == pytest.approx(cli["fuel_g"])
    # the history row has the run's gap to the DP optimum of the car on the cycle from the
    # same start to the same final SOC
    from sim_core.optimum import gap_to_optimum_pct, held_car, optimum
    from sim_core.params import load_params
    best = optimum(held_car(load_params(), cli["battery_temperature_mean_c"]), RunSpec(soc0=0.5), soc_final=cli["soc_final"])
    assert job["result"]["optimum_fuel_g"] == pytest.approx(best["fuel_g"], rel=1e-12)
    assert row["optimum_fuel_g"] == pytest.approx(best["fuel_g"], rel=1e-12)
    assert row["gap_to_optimum_pct"] == pytest.approx(gap_to_optimum_pct(cli["fuel_g"], best["fuel_g"]), rel=1e-9)
    log = client.get(f"/api/runs/{job['run_id']}/log", params={"format": "csv"})
    assert log.status_code == 200 and len(log.text.splitlines()) - 2 == pytest.approx(291 / 0.01, abs=2)  # names, units, rows
    sample = client.get(f"/api/runs/{job['run_id']}/sample", params={"t": 100.0}).json()
    assert sample["sample"]["time_s"] <= 100.0 < sample["sample"]["time_s"] + 0.01 + 1e-9  # the last row by t = 100 s
    assert set(sample["sample"]) >= {"vehicle_speed_kmh", "soc", "cycle_speed_kmh"}
    assert client.get(f"/api/runs/{job['run_id']}/sample", params={"t": -1}).status_code == 422


def test_bad_batch_requests_are_refused_at_once(service):
    client, _, _ = service
    for body, field in (({"overrides": {"vehicle.mass_kg": -1}, "dt_s": 0.005}, "vehicle.mass_kg"),
                        ({"repeat": 500}, "repeat"), ({"dt_s": 0.003}, "dt_s"),
                        ({"overrides": {"engine.map_file": "/dev/zero"}}, "engine.map_file"),
                        ({"overrides": {"fuzzy.rule_file": "/etc/shadow"}}, "fuzzy.rule_file"),
                        ({"cycle": "/etc/passwd"}, "cycle")):
        bad = client.post("/api/batch", json=body)
        assert bad.status_code == 422 and field in field_of(bad), (body, bad.json())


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
    compare = client.get("/web/compare.html")
    assert 'data-page="comparison"' in compare.text and "<script>" not in compare.text  # no inline script
    for response in (page, compare, client.get("/api/state"), client.get("/web/app.js")):
        headers = response.headers
        assert headers["x-frame-options"] == "DENY" and headers["x-content-type-options"] == "nosniff"
        assert headers["referrer-policy"] == "no-referrer"
        policy = headers["content-security-policy"]
        assert "frame-ancestors 'none'" in policy and "default-src 'self'" in policy and "unsafe-eval" not in policy
        assert "script-src" not in policy  # scripts from this origin only (default-src)
    docs = client.get("/docs")  # Swagger is started by a script file of ours (web/docs.js): no inline script
    assert docs.status_code == 200 and "<script>" not in docs.text and "/web/docs.js" in docs.text
    assert "script-src" not in docs.headers["content-security-policy"]
    assert client.get("/api/dashboard").json()["url"] == "http://127.0.0.1:8080"


def test_the_web_pages_put_no_server_string_into_markup():
    """Run, study and signal fields (statuses, reasons, names) are written as text, never as
    HTML: no `innerHTML` in any page script. The one exception is the dashboard's instrument
    panel, markup the server draws (instruments.py escapes every string in it:
    tests/test_instruments.py), which viser's HTML element inserted as markup before
    web/dashboard.js rebuilt it from keyframes and deltas: one parse, of that template only."""
    from shev_dash.server.api import web_dir
    for script in web_dir().glob("*.js"):
        text = script.read_text()
        allowed = ['wanted.innerHTML = parts.join("");'] if script.name == "dashboard.js" else []
        assert text.count("innerHTML") == sum(text.count(line) for line in allowed) == len(allowed), script.name


def test_every_read_needs_a_token_and_a_browser_without_one_is_told_how_to_get_in(tmp_path):
    """As Jupyter: the health check and the pages' scripts and styles are open; every other
    read needs a token, and a page asked for without one says where the token is."""
    store, runner, app = make_service(tmp_path / "d")
    with TestClient(app, base_url=BASE) as client:
        assert client.get("/api/health").status_code == 200
        assert client.get("/web/app.js").status_code == 200 and client.get("/web/style.css").status_code == 200
        for url in ("/api/state", "/api/runs", "/api/params", "/api/studies", "/api/cycles", "/api/strategies",
                    "/api/signals", "/api/batch", "/api/dashboard", "/api/stream?seconds=1", "/openapi.json",
                    "/api/runs/20990101-000000-000/log", "/api/report?runs=20990101-000000-000"):
            r = client.get(url)
            assert r.status_code == 401 and field_of(r) == ["authorization"], url
            assert client.get(url, headers={"Authorization": "Bearer wrong-token-000"}).status_code == 401
        for url in ("/", "/web/index.html", "/web/compare.html", "/web/studies.html", "/drive", "/docs"):
            r = client.get(url, follow_redirects=False)
            assert r.status_code == 401 and "a token is needed" in r.text and "?token=" in r.text, url
            assert "text/html" in r.headers["content-type"]
        assert client.get("/api/state", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200
    runner.stop()


def test_the_view_token_watches_and_never_drives(tmp_path):
    """A second screen's link: every read, no change; the token goes with each request, never as a cookie."""
    store = RunStore(tmp_path / "d")
    library = CycleLibrary(store.root / "cycles")
    runner = RealtimeRunner(store=store, cycles=library)
    view = "view-token-0123456789"
    app = create_app(Rig(runner, store, library=library), AccessPolicy(TOKEN, view_token=view))
    with TestClient(app, base_url=BASE) as client:
        first = client.get("/api/state", params={"token": view})
        assert first.status_code == 200 and "set-cookie" not in first.headers
        assert client.get("/api/runs").status_code == 401  # no cookie kept it
        assert client.get("/api/runs", headers={"Authorization": f"Bearer {view}"}).status_code == 200
        client.headers["Authorization"] = f"Bearer {view}"
        for method, url, body in (("post", "/api/run", {"time_scale": 1}), ("put", "/api/pedals", {"accelerator": 0, "brake": 0}),
                                  ("patch", "/api/params", {"vehicle.mass_kg": 1400}), ("post", "/api/sweeps", {}),
                                  ("delete", "/api/runs/20990101-000000-000", None)):
            r = client.request(method, url, json=body)
            assert r.status_code == 403 and field_of(r) == ["authorization"] and "view token" in r.text, url
        assert runner.status == "ready"
    with pytest.raises(ValueError):
        AccessPolicy(TOKEN, view_token=TOKEN)
    runner.stop()


def test_control_needs_the_token_on_loopback_too(tmp_path):
    store, runner, app = make_service(tmp_path / "d")
    with TestClient(app, base_url=BASE) as client:
        for method, url, body in (("post", "/api/run", {"time_scale": 1}), ("post", "/api/run/stop", None),
                                  ("put", "/api/pedals", {"accelerator": 0, "brake": 0}),
                                  ("patch", "/api/params", {"vehicle.mass_kg": 1400}), ("post", "/api/batch", {}),
                                  ("delete", "/api/runs/20990101-000000-000", None)):
            r = client.request(method, url, json=body)
            assert r.status_code == 401 and field_of(r) == ["authorization"], (method, url)
        wrong = client.put("/api/pedals", json={"accelerator": 0, "brake": 0}, headers={"Authorization": "Bearer wrong"})
        assert wrong.status_code == 401
        upload = client.post("/api/cycles", params={"name": "x"}, content="time_s,speed_kmh\n0,0\n1,1\n",
                             headers={"Content-Type": "text/plain"})
        assert upload.status_code == 401
        ok = client.post("/api/run", json={"time_scale": 1}, headers={"Authorization": f"Bearer {TOKEN}"})
        assert ok.status_code == 200
        # the URL's token opens the page; no cookie is left, and one sent opens nothing
        page = client.get("/", params={"token": TOKEN}, follow_redirects=False)
        assert page.status_code == 307 and page.headers["location"] == f"/web/index.html?token={TOKEN}"
        assert "set-cookie" not in page.headers
        client.cookies.set("shev_dash_token", TOKEN)
        assert client.post("/api/run/stop").status_code == 401
        client.cookies.clear()
        assert client.post("/api/run/stop", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200
        assert "access-control-allow-origin" not in {k.lower() for k in client.get("/api/state").headers}
    runner.stop()


def test_foreign_origins_and_unknown_hosts_are_refused(tmp_path):
    """A page on another site (or another port here) cannot script the API, even with the
    token; DNS rebinding (a foreign name resolving to 127.0.0.1) gets nothing."""
    store, runner, app = make_service(tmp_path / "d")
    auth = {"Authorization": f"Bearer {TOKEN}"}
    with TestClient(app, base_url=BASE) as client:
        for origin in ("http://evil.example", "http://127.0.0.1:9999", "null"):
            r = client.post("/api/run", json={"time_scale": 1}, headers={**auth, "Origin": origin})
            assert r.status_code == 403 and field_of(r) == ["origin"], origin
            simple = client.post("/api/run/stop", headers={**auth, "Origin": origin, "Content-Type": "text/plain"})
            assert simple.status_code == 403
        assert client.post("/api/run/stop", headers={**auth, "Origin": BASE}).status_code == 200
        for host in ("evil.example:8000", "attacker.test", "localhost:8000@evil.com", "127.0.0.1:8000@evil.com",
                     "localhost:8000/x", "localhost:80:80", "local host", "[::1]:8000@evil.com"):
            r = client.get("/api/state", headers={"Host": host, **auth})
            assert r.status_code == 403 and field_of(r) == ["host"], host
        assert client.get("/api/state", headers={"Host": "localhost:8000", **auth}).status_code == 200
        assert client.get("/api/state", headers={"Host": "[::1]:8000", **auth}).status_code == 200
    runner.stop()


def test_policy_and_token_helpers(tmp_path):
    import os
    import stat
    from shev_dash.access import is_loopback, new_token, resolve_token, token_matches, write_token_file
    for host in ("127.0.0.1", "localhost", "::1", "[::1]"):
        assert is_loopback(host)
    for host in ("0.0.0.0", "", "192.168.1.20", "::"):
        assert not is_loopback(host)
    token = new_token()
    assert len(token) >= 20 and token_matches(token, token) and not token_matches(token, token[:-1])
    assert not token_matches("abc", None)
    remote = AccessPolicy(token, bind_host="0.0.0.0")
    assert remote.host_ok("192.168.1.20:8000") and not AccessPolicy(token).host_ok("192.168.1.20:8000")
    assert not remote.host_ok("192.168.1.20:8000@evil.com")  # not a plain name[:port], wherever it is bound
    os.environ["SHEV_DASH_TOKEN"] = "from-the-environment"
    try:
        assert resolve_token(None) == "from-the-environment" and resolve_token("given-token") == "given-token"
    finally:
        del os.environ["SHEV_DASH_TOKEN"]
    path = write_token_file(tmp_path, token)
    assert path.read_text().strip() == token and stat.S_IMODE(path.stat().st_mode) == 0o600


@pytest.mark.parametrize("method, url, body, field", [
    ("put", "/api/pedals", {"accelerator": "0.5", "brake": 0}, "accelerator"),
    ("put", "/api/pedals", {"accelerator": True, "brake": 0}, "accelerator"),
    ("post", "/api/run", {"soc0": "0.7"}, "soc0"),
    ("post", "/api/run", {"cycle": "arterial\n"}, "cycle"),
    ("post", "/api/run", {"time_scale": "fast"}, "time_scale"),
    ("post", "/api/run", {"time_scale": True}, "time_scale"),
    ("put", "/api/run/time_scale", {"time_scale": 10 ** 400}, "time_scale"),
    ("patch", "/api/params", {"vehicle.mass_kg": 10 ** 400}, "vehicle.mass_kg"),
    ("patch", "/api/params", {"vehicle.mass_kg": "heavy"}, "vehicle.mass_kg"),
    ("patch", "/api/params", {"engine.map_file": "/etc/shadow"}, "engine.map_file"),
    ("post", "/api/batch", {"repeat": 10 ** 400}, "repeat"),
    ("post", "/api/batch", {"repeat": "2"}, "repeat"),
    ("post", "/api/batch", {"overrides": {"vehicle.mass_kg": 10 ** 400}}, "vehicle.mass_kg"),
])
def test_validation_names_the_field(service, method, url, body, field):
    client, _, _ = service
    r = client.request(method, url, json=body)
    assert r.status_code == 422 and field in field_of(r), r.json()


def test_cycle_names_and_bytes_are_checked(service):
    client, _, _ = service
    csv = "time_s,speed_kmh\n0,0\n10,30\n20,0\n"
    assert client.post("/api/cycles", params={"name": "trip\n"}, content=csv).status_code == 422
    bare_cr = client.post("/api/cycles", params={"name": "trip"}, content="time_s,speed_kmh\n0,0\r10,3\n20,0\n")
    assert bare_cr.status_code == 422 and "row 2" in bare_cr.json()["detail"][0]["msg"]
    assert client.post("/api/cycles", params={"name": "trip"}, content=csv).status_code == 201
    assert client.post("/api/run", json={"cycle": "trip", "time_scale": "max"}).status_code == 200


def test_schema_states_what_the_server_enforces(service):
    client, _, _ = service
    schemas = client.get("/openapi.json").json()["components"]["schemas"]
    pedals = schemas["Pedals"]["properties"]["accelerator"]
    assert (pedals["minimum"], pedals["maximum"]) == (0.0, 1.0)
    run = schemas["RunRequest"]["properties"]
    assert run["strategy"]["anyOf"][0]["enum"] == ["fuzzy", "thermostat", "power-follower", "ecms"]
    assert {"minimum": 0.1, "maximum": 10.0}.items() <= run["time_scale"]["anyOf"][0].items()
    assert run["soc0"]["maximum"] == 1.0 and run["cycle"]["anyOf"][0]["pattern"].endswith("$")
    batch = schemas["BatchRequest"]["properties"]
    assert batch["repeat"]["maximum"] == 50 and 0.001 in batch["dt_s"]["enum"] and 0.003 not in batch["dt_s"]["enum"]
    live = schemas["LiveParameters"]["properties"]
    assert live["vehicle.mass_kg"]["anyOf"][0]["maximum"] == 60000 and "motor.inertia_kg_m2" not in live
    assert schemas["LiveParameters"]["additionalProperties"] is False


@pytest.mark.slow
def test_batch_jobs_cancel_queue_full_and_a_dead_worker(tmp_path):
    import os
    import signal
    from shev_dash.studies.batch_jobs import BatchJobs
    store = RunStore(tmp_path / "d")
    library = CycleLibrary(store.root / "cycles")
    jobs = BatchJobs(store, workers=1, max_queued=2)
    runner = RealtimeRunner(store=store, cycles=library)
    app = create_app(Rig(runner, store, library=library, jobs=jobs), AccessPolicy(TOKEN))
    with TestClient(app, base_url=BASE, headers={"Authorization": f"Bearer {TOKEN}"}) as client:
        long = {"cycle": "arterial", "repeat": 20, "strategy": "thermostat"}
        first = client.post("/api/batch", json=long).json()["id"]
        assert wait_until(lambda: client.get(f"/api/batch/{first}").json()["progress"] > 0.0, timeout=60)
        queued = [client.post("/api/batch", json=long).json()["id"] for _ in range(2)]
        full = client.post("/api/batch", json=long)
        assert full.status_code == 429 and field_of(full) == ["batch"]
        assert client.delete(f"/api/batch/{queued[0]}").json()["status"] == "cancelled"
        # the running job's worker dies: only its job fails; the next job gets a fresh worker
        os.kill(jobs._processes[first].pid, signal.SIGKILL)
        dead = wait_for_job(client, first)
        assert dead["status"] == "failed" and "worker stopped" in dead["error"]
        assert client.get("/api/runs/" + dead["run_id"]).json()["status"] == "failed"
        assert wait_until(lambda: client.get(f"/api/batch/{queued[1]}").json()["progress"] > 0.0, timeout=60)
        cancelled = client.delete(f"/api/batch/{queued[1]}")
        assert cancelled.status_code == 200
        job = wait_for_job(client, queued[1])
        assert job["status"] == "cancelled"
        run = client.get("/api/runs/" + job["run_id"]).json()
        assert run["status"] == "cancelled" and run["sim_time_s"] > 0  # its log so far is kept
        assert client.get(f"/api/runs/{job['run_id']}/log").status_code == 200
        assert client.get("/api/batch/b99999").status_code == 404
        assert client.get("/api/batch/../x").status_code in (404, 422)
    runner.stop()


@pytest.mark.slow
def test_sigterm_with_batch_jobs_queued_cancels_them_with_logs_saved(tmp_path):
    """serve with a running and a queued job: SIGTERM cancels both instead of waiting for
    them (the running one has most of its 20 cycles to go) and the process ends;
    the running job's run is kept, cancelled, with its log, and the queued one never ran."""
    import signal
    import subprocess
    import sys
    from pathlib import Path
    import httpx2
    from helpers import free_port

    api_port, port = free_port(), free_port()
    root = Path(__file__).resolve().parents[1]
    token_file = tmp_path / "token"
    token_file.write_text(TOKEN + "\n")
    token_file.chmod(0o600)  # the token kept out of `ps`
    server = subprocess.Popen([sys.executable, "-m", "shev_dash", "serve", "--data-dir", str(tmp_path / "d"),
                               "--port", str(port), "--api-port", str(api_port), "--token-file", str(token_file),
                               "--rt-priority", "0"],
                              cwd=root, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    base = f"http://127.0.0.1:{api_port}"
    client = httpx2.Client(base_url=base, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=30)
    try:
        assert wait_until(lambda: _healthy(client), timeout=60)
        ids = [client.post("/api/batch", json={"repeat": 20, "strategy": "thermostat"}).json()["id"] for _ in range(2)]
        assert wait_until(lambda: client.get(f"/api/batch/{ids[0]}").json()["progress"] > 0.0, timeout=60)
        server.send_signal(signal.SIGTERM)
        server.wait(timeout=60)  # raises if it is still running then
    finally:
        client.close()
        if server.poll() is None:
            server.kill()
        output = server.stdout.read()
        server.stdout.close()
    store = RunStore(tmp_path / "d")
    batch_runs = [r for r in store.list() if r["kind"] == "batch"]
    assert len(batch_runs) == 1 and batch_runs[0]["status"] == "cancelled", (batch_runs, output)
    from shev_dash.io.export import read_journal
    assert read_journal(store.journal(batch_runs[0]["id"])).num_rows > 100
    assert "token  " + TOKEN in output and f"?token={TOKEN}" in output and "warning" not in output
    view = next(line for line in output.splitlines() if line.startswith("view "))
    assert "?token=" in view and TOKEN not in view  # a token of its own, for watching
    assert not (tmp_path / "d" / "token").exists() and not (tmp_path / "d" / "view-token").exists()  # removed on the way out
    import stat
    data = tmp_path / "d"
    assert stat.S_IMODE(data.stat().st_mode) == 0o700  # other users read no run
    for written in (data / "runs.sqlite", store.journal(batch_runs[0]["id"]), store.folder(batch_runs[0]["id"]) / "run.json"):
        assert stat.S_IMODE(written.stat().st_mode) == 0o600, written


def _healthy(client) -> bool:
    import httpx2
    try:
        return client.get("/api/health").status_code == 200
    except httpx2.TransportError:
        return False


@pytest.mark.slow
def test_repeated_parallel_downloads_of_a_running_run_are_each_whole(service):
    """While a run records, four clients download its log three times each in every format:
    every one of the twelve answers (as many on a loaded machine as on a quiet one) is a whole
    file of the length it declares, readable as what it says."""
    import io
    import threading
    import pyarrow.parquet as pq
    client, runner, _ = service
    run_id = client.post("/api/run", json={"cycle": "arterial", "time_scale": 10}).json()["run_id"]
    assert wait_until(lambda: client.get("/api/state").json()["sim_time_s"] > 5.0)
    problems, answers = [], []

    def downloader(fmt):
        for _ in range(3):
            r = client.get(f"/api/runs/{run_id}/log", params={"format": fmt})
            if r.status_code != 200 or int(r.headers["content-length"]) != len(r.content):
                problems.append((fmt, r.status_code))
                continue
            if fmt == "parquet":
                rows = pq.read_table(io.BytesIO(r.content)).num_rows
            elif fmt == "csv":
                rows = r.content.count(b"\n") - 2  # the names and the units lines
            else:
                rows = None
                if not r.content.startswith(b"MDF     "):
                    problems.append((fmt, "not MDF"))
            answers.append((fmt, rows))

    threads = [threading.Thread(target=downloader, args=(fmt,)) for fmt in ("csv", "parquet", "mf4", "csv")]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not problems and len(answers) == 12, problems
    assert all(rows % 100 == 0 for fmt, rows in answers if rows is not None)  # whole one-second blocks
    # run.json is replaced whole every 5 s: never read half-written
    assert wait_until(lambda: client.get(f"/api/runs/{run_id}").json().get("summary") is not None, timeout=10)
    summary = client.get(f"/api/runs/{run_id}").json()
    assert summary["status"] == "running" and summary["summary"]["sim_time_s"] > 0


@pytest.mark.slow
def test_batch_jobs_drive_the_served_vehicle(tmp_path):
    """`serve --vehicle my_car.toml`: a batch job runs that car, not the default one."""
    from sim_core.params import load_params
    store = RunStore(tmp_path / "d")
    library = CycleLibrary(store.root / "cycles")
    heavy = load_params().with_overrides({"vehicle.mass_kg": 1800.0})
    runner = RealtimeRunner(params=heavy, store=store, cycles=library)
    app = create_app(Rig(runner, store, library=library, jobs=BatchJobs(store)), AccessPolicy(TOKEN))
    with TestClient(app, base_url=BASE, headers={"Authorization": f"Bearer {TOKEN}"}) as client:
        r = client.post("/api/batch", json={"dt_s": 0.005, "strategy": "thermostat", "optimum": False,
                                            "overrides": {"vehicle.drag_coefficient": 0.3}})
        job = wait_for_job(client, r.json()["id"])
        assert job["status"] == "done", job
        assert job["result"]["params"]["vehicle"]["mass_kg"] == 1800.0
        assert job["result"]["params"]["vehicle"]["drag_coefficient"] == 0.3
        assert job["request"]["strategy"] == "thermostat" and "vehicle" not in job["request"]
    runner.stop()


@pytest.mark.slow
def test_served_strategies_from_the_data_directory_run_live_and_in_batch_jobs(tmp_path):
    """A strategy file in <data-dir>/strategies is offered by name (no path crosses the
    network), runs live and in a batch job's own process, and a broken file beside it is
    reported without stopping the others."""
    import shutil
    from pathlib import Path
    from sim_core.strategies import registry
    saved = dict(registry._REGISTRY)
    store = RunStore(tmp_path / "d")
    (store.root / "strategies").mkdir()
    shutil.copy(Path(__file__).resolve().parents[1] / "examples" / "strategies" / "soc_hold.py", store.root / "strategies")
    (store.root / "strategies" / "broken.py").write_text("def oops(:\n")
    try:
        loaded, errors = registry.load_directory(store.root / "strategies")
        assert [i.name for i in loaded] == ["soc-hold"] and "broken.py:1" in str(errors[0])
        library = CycleLibrary(store.root / "cycles")
        runner = RealtimeRunner(store=store, cycles=library)
        app = create_app(Rig(runner, store, library=library, jobs=BatchJobs(store)), AccessPolicy(TOKEN))
        with TestClient(app, base_url=BASE, headers={"Authorization": f"Bearer {TOKEN}"}) as client:
            listed = {s["name"]: s for s in client.get("/api/strategies").json()}
            assert listed["soc-hold"]["origin"] == "soc_hold.py:SocHold" and listed["soc-hold"]["section"] == "soc_hold"
            r = client.post("/api/batch", json={"dt_s": 0.01, "strategy": "soc-hold", "optimum": False,
                                                "overrides": {"soc_hold.soc_target": 0.68}})
            job = wait_for_job(client, r.json()["id"])
            assert job["status"] == "done", job
            assert job["result"]["strategy"] == "soc-hold" and job["result"]["params"]["soc_hold"]["soc_target"] == 0.68
            assert "strategy_files" not in job["request"]
            assert client.post("/api/run", json={"strategy": "soc-hold", "time_scale": "max"}).status_code == 200
            assert client.patch("/api/params", json={"soc_hold.gain_w": 150000.0}).status_code == 200
            assert runner.params.soc_hold.gain_w == 150000.0
            refused = client.post("/api/run", json={"strategy": "/tmp/x.py:Evil"})
            assert refused.status_code == 422
        runner.stop()
    finally:
        registry._REGISTRY.clear()
        registry._REGISTRY.update(saved)


def test_the_pedal_websocket_needs_the_token_and_names_bad_fields(service):
    from starlette.websockets import WebSocketDisconnect
    client, runner, _ = service
    LOOPBACK = {"Host": "127.0.0.1:8000"}  # the test client's websockets say "testserver", which is refused
    runner.start(cycle=None, driver="manual", time_scale=1.0)
    with pytest.raises(WebSocketDisconnect) as refused:  # no token: the handshake is refused
        with client.websocket_connect("/api/pedals/ws", headers={**LOOPBACK, "Authorization": "Bearer wrong-token-000"}):
            pass
    assert refused.value.code == 1008
    with pytest.raises(WebSocketDisconnect):  # a page of another site, even with the token
        with client.websocket_connect("/api/pedals/ws", headers={**LOOPBACK, "Origin": "http://evil.example",
                                                                  "Authorization": f"Bearer {TOKEN}"}):
            pass
    with client.websocket_connect("/api/pedals/ws", headers={**LOOPBACK, "Authorization": f"Bearer {TOKEN}"}) as ws:
        ws.send_text('{"accelerator": 7, "brake": 0}')
        assert "accelerator" in ws.receive_json()["error"]
        ws.send_text("not json")
        assert "error" in ws.receive_json()
        for _ in range(50):
            ws.send_text('{"accelerator": 0.5, "brake": 0.0}')
        assert wait_until(lambda: runner.sim.manual_pedals.accel_pedal == 0.5)
    assert sum(e["kind"] == "pedals" for e in runner.events) == 1  # 50 repeats, one change
    assert wait_until(lambda: runner.snapshot().pedal_source == "drive page")  # published with the next frame
    with client.websocket_connect("/api/pedals/ws", headers={**LOOPBACK, "Authorization": f"Bearer {TOKEN}"}) as ws:
        ws.send_bytes(b"\x00\x01binary")  # not a KeyError and a dropped socket: a close that says why
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_json()
    assert closed.value.code == 1003 and "JSON text" in closed.value.reason
    assert runner.sim.manual_pedals.accel_pedal == 0.5 and runner.status == "running"  # the last good values hold


def test_the_pedal_websocket_takes_the_dashboards_own_pages_and_no_other_origin(tmp_path):
    """The dashboard's sliders go straight to the pedal socket: its origin (its port, a
    loopback name) is the one other origin taken there, with the token still asked; another
    port, another host or a path-bearing origin is refused, and no other endpoint takes it."""
    from starlette.websockets import WebSocketDisconnect
    store = RunStore(tmp_path / "data")
    runner = RealtimeRunner(store=store)
    policy = AccessPolicy(TOKEN)
    assert not policy.dashboard_origin_ok("http://127.0.0.1:8080")  # no dashboard serves yet
    policy.dashboard_port = 8080
    assert policy.dashboard_origin_ok("http://127.0.0.1:8080") and policy.dashboard_origin_ok("http://localhost:8080")
    for other in ("http://127.0.0.1:8081", "http://evil.example:8080", "http://127.0.0.1:8080/x", "file://x:8080",
                  "http://127.0.0.1:notaport", None):
        assert not policy.dashboard_origin_ok(other), other
    LOOPBACK = {"Host": "127.0.0.1:8000"}
    with TestClient(create_app(Rig(runner, store), policy), base_url=BASE) as client:
        runner.start(cycle=None, driver="manual", time_scale=1.0)
        dashboard_page = {**LOOPBACK, "Origin": "http://127.0.0.1:8080"}
        with pytest.raises(WebSocketDisconnect) as refused:  # the dashboard's origin still needs the token
            with client.websocket_connect("/api/pedals/ws", headers=dashboard_page):
                pass
        assert refused.value.code == 1008
        with client.websocket_connect("/api/pedals/ws", headers={**dashboard_page, "Authorization": f"Bearer {TOKEN}"}) as ws:
            ws.send_text('{"accelerator": 0.3, "brake": 0.0}')
            assert wait_until(lambda: runner.sim.manual_pedals.accel_pedal == 0.3)
        assert runner.pedal_source[0] == "dashboard sliders, direct"
        with pytest.raises(WebSocketDisconnect):
            with client.websocket_connect("/api/pedals/ws", headers={**LOOPBACK, "Origin": "http://127.0.0.1:8081",
                                                                      "Authorization": f"Bearer {TOKEN}"}):
                pass
        refused_put = client.put("/api/pedals", json={"accelerator": 0.1, "brake": 0.0},
                                 headers={**dashboard_page, "Authorization": f"Bearer {TOKEN}"})
        assert refused_put.status_code == 403  # only the socket takes the dashboard's pages
        runner.stop("test over")


def wait_for_study(client, study_id, timeout=180.0):
    assert wait_until(lambda: client.get(f"/api/studies/{study_id}").json()["status"] not in ("queued", "running"),
                      timeout=timeout)
    return client.get(f"/api/studies/{study_id}").json()


@pytest.mark.slow
def test_sweeps_and_calibrations_are_jobs_with_results_and_a_best_set_for_the_live_car(tmp_path):
    import io
    import pyarrow.parquet as pq
    from shev_dash.studies.cluster import ClusterSpec
    from shev_dash.studies.study_jobs import StudyJobs
    store = RunStore(tmp_path / "d")
    library = CycleLibrary(store.root / "cycles")
    runner = RealtimeRunner(store=store, cycles=library)
    studies = StudyJobs(store.root / "studies", ClusterSpec(workers=1))
    app = create_app(Rig(runner, store, library=library, studies=studies), AccessPolicy(TOKEN))
    with TestClient(app, base_url=BASE, headers={"Authorization": f"Bearer {TOKEN}"}) as client:
        sweep = client.post("/api/sweeps", json={"cycle": "arterial", "dt_s": 0.01, "strategies": ["fuzzy", "ecms"],
                                                 "vary": {"vehicle.mass_kg": {"start": 1200, "stop": 1600, "count": 2}}})
        assert sweep.status_code == 202 and sweep.json()["total"] == 4, sweep.json()
        calibration = client.post("/api/calibrations", json={
            "cycle": "arterial", "dt_s": 0.01, "repeat": 2, "strategy": "power-follower", "trials": 12,
            "constraints": ["soc_min >= 0.45"], "space": {"power_follower.min_off_s": [0, 120]}, "optimum": False})
        assert calibration.status_code == 202, calibration.json()
        done = wait_for_study(client, sweep.json()["id"])
        assert done["status"] == "done" and done["done"] == 4 and done["result"]["failed"] == 0, done
        assert done["dask_dashboard"] is None  # Dask's dashboard is off unless asked for
        rows = client.get(f"/api/studies/{done['id']}/rows").json()
        table = [dict(zip(rows["columns"], r)) for r in rows["rows"]]
        assert sorted((r["vehicle.mass_kg"], r["controller.strategy"]) for r in table) == [
            (1200.0, "ecms"), (1200.0, "fuzzy"), (1600.0, "ecms"), (1600.0, "fuzzy")]
        parquet = client.get(f"/api/studies/{done['id']}/table.parquet")
        assert parquet.status_code == 200 and pq.read_table(io.BytesIO(parquet.content)).num_rows == 4
        cal = wait_for_study(client, calibration.json()["id"])
        assert cal["status"] == "done" and cal["result"]["trials"] == 12, cal
        assert cal["result"]["best_value"] <= cal["result"]["baseline_value"]
        trials = client.get(f"/api/studies/{cal['id']}/rows").json()
        assert len(trials["rows"]) == 12 and {"trial", "value", "feasible", "power_follower.min_off_s"} <= set(trials["columns"])
        best = client.get(f"/api/studies/{cal['id']}/best.toml")
        assert best.status_code == 200 and 'strategy = "power-follower"' in best.text
        applied = client.post(f"/api/studies/{cal['id']}/apply")
        assert applied.status_code == 200 and runner.base_params.controller.strategy == "power-follower"
        for key, value in cal["result"]["best_params"].items():
            section, name = key.split(".")
            assert getattr(getattr(runner.base_params, section), name) == pytest.approx(value)
        listed = [s["id"] for s in client.get("/api/studies").json()]
        assert listed == [cal["id"], done["id"]]
        assert client.post(f"/api/studies/{done['id']}/apply").status_code == 422  # a sweep has no best set
    # the record outlives the server: a new one lists the studies it finds
    again = StudyJobs(store.root / "studies", ClusterSpec(workers=1))
    try:
        assert [s["id"] for s in again.list()] == [cal["id"], done["id"]]
    finally:
        again.shutdown()


def test_a_study_is_sized_before_it_is_built(service):
    """10^9 points from three ranges are refused by their count (a product of three numbers),
    without one point being built: the request allocates almost nothing."""
    import tracemalloc
    client, _, _ = service
    huge = {"vary": {key: {"start": 1000, "stop": 2000, "count": 1000}
                     for key in ("vehicle.mass_kg", "vehicle.frontal_area_m2", "vehicle.drag_coefficient")}}
    huge["vary"]["vehicle.frontal_area_m2"].update(start=1.5, stop=3.0)
    huge["vary"]["vehicle.drag_coefficient"].update(start=0.2, stop=0.5)
    tracemalloc.start()
    try:
        r = client.post("/api/sweeps", json={**huge, "strategies": ["fuzzy", "ecms"]})
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert r.status_code == 422 and "2000000000 points; the limit is 5000" in r.text, r.text
    assert peak < 5_000_000, peak  # a built design of 2e9 dicts would not fit in memory at all
    too_many_values = client.post("/api/sweeps", json={"vary": {"vehicle.mass_kg": [1000.0] * 5001}})
    assert too_many_values.status_code == 422


def test_bad_study_requests_are_refused_by_name_and_need_the_token(service):
    client, _, _ = service
    for path, body, field in (
            ("/api/sweeps", {"vary": {"vehicle.mass_kg": [1200, -1]}}, "vehicle.mass_kg"),
            ("/api/sweeps", {"vary": {"vehicle.wings": [2]}}, "vehicle.wings"),
            ("/api/sweeps", {"vary": {"engine.map_file": ["/etc/passwd"]}}, "engine.map_file"),
            ("/api/sweeps", {"overrides": {"fuzzy.rule_file": "/etc/shadow"}}, "fuzzy.rule_file"),
            ("/api/sweeps", {"vary": {"vehicle.mass_kg": {"start": 1000, "stop": 2000, "count": 1000},
                                      "engine.power_max_w": {"start": 30000, "stop": 60000, "count": 10}}}, "vary"),
            ("/api/sweeps", {"cycle": "../../etc/passwd"}, "cycle"),
            ("/api/calibrations", {"strategy": "fuzzy", "constraints": ["__import__('os') > 0"]}, "constraint"),
            ("/api/calibrations", {"strategy": "fuzzy", "objective": "wall_clock"}, "objective"),
            ("/api/calibrations", {"strategy": "nonesuch"}, "strategy"),
            ("/api/calibrations", {"strategy": "ecms", "space": {"ecms.soc_gain": [5, 1]}}, "ecms.soc_gain"),
            ("/api/calibrations", {"strategy": "ecms", "space": {"controller.strategy": [0, 1]}}, "controller.strategy"),
            ("/api/calibrations", {"strategy": "ecms", "space": {"vehicle.mass_kg": [-5, 1000]}}, "vehicle.mass_kg"),
            ("/api/calibrations", {"strategy": "ecms", "space": {"vehicle.mass_kg": [1000, "Infinity"]}}, "space")):
        bad = client.post(path, json=body)
        named = [str(part) for d in bad.json()["detail"] for part in d["loc"]]
        assert bad.status_code == 422 and field in named, (body, bad.json())
    anonymous = client.post("/api/sweeps", json={}, headers={"Authorization": ""})
    assert anonymous.status_code == 401
    for study_id in ("s99999", "../x", "b00001"):
        assert client.get(f"/api/studies/{study_id}").status_code in (404, 422)
    assert client.get("/api/studies").json() == []


def test_bodies_are_refused_by_their_size_before_they_are_parsed(service):
    """A 0.7 MB PATCH /api/params once stalled every request for 3.3 s and answered a 12.9 MB
    error; a 25 MB body took 87 s. Now: a body over its route's limit is refused from its
    Content-Length (or as it arrives, without one) with a one-line error; a list is cut short
    at its length before its values are checked; an answer lists the first few errors."""
    from shev_dash.server.api_types import MAX_ERRORS_SHOWN, MAX_JSON_BYTES, MAX_UPLOAD_BYTES
    client, runner, _ = service
    mass = runner.params.vehicle.mass_kg
    for size in (100_000, 6_000_000):
        body = json.dumps({"controller.regen_fraction": [5.0] * size})
        r = client.patch("/api/params", content=body, headers={"Content-Type": "application/json"})
        assert r.status_code == 413 and field_of(r) == ["body"] and len(r.content) < 300, r.text[:300]
        assert f"at most {MAX_JSON_BYTES}" in r.text

    def arriving():  # no Content-Length: refused as it arrives
        for _ in range(20):
            yield b" " * 10_000
    r = client.patch("/api/params", content=arriving(), headers={"Content-Type": "application/json"})
    assert r.status_code == 413
    many = json.dumps({"controller.regen_fraction": [5.0] * 12_000, "vehicle.mass_kg": -1})  # under the limit
    assert len(many) < MAX_JSON_BYTES
    r = client.patch("/api/params", content=many, headers={"Content-Type": "application/json"})
    assert r.status_code == 422 and len(r.json()["detail"]) <= MAX_ERRORS_SHOWN + 1 and len(r.content) < 3000, r.text[:500]
    assert ["controller.regen_fraction"] in [d["loc"] for d in r.json()["detail"]]  # too many points, said once
    wrong = json.dumps({"vehicle.mass_kg": -1.0, "controller.regen_fraction": [1.5] * 4})
    r = client.patch("/api/params", content=wrong, headers={"Content-Type": "application/json"})
    assert r.status_code == 422 and field_of(r) == ["vehicle.mass_kg"]  # the parameters' own check: the first it meets
    assert runner.params.vehicle.mass_kg == mass
    cycle = b"time_s,speed_kmh\n" + b"".join(b"%d,1\n" % k for k in range(MAX_UPLOAD_BYTES // 8))
    r = client.post("/api/cycles", params={"name": "big"}, content=cycle, headers={"Content-Type": "text/csv"})
    assert r.status_code == 413 and field_of(r) == ["body"] and f"at most {MAX_UPLOAD_BYTES}" in r.text
    ok = client.post("/api/cycles", params={"name": "bigger-than-json"}, content=cycle[:200_000].rsplit(b"\n", 1)[0] + b"\n",
                     headers={"Content-Type": "text/csv"})
    assert ok.status_code == 201, ok.text  # a file's limit is its own


def test_the_token_is_kept_out_of_ps(tmp_path, capsys):
    """`--token` works but says every local user sees it; `--token-file` reads a file of this
    user's alone and refuses one others may read."""
    from shev_dash.cli import main
    from shev_dash.access import read_token_file
    from sim_core.errors import InputError
    assert main(["serve", "--token", TOKEN, "--data-dir", "/proc/shev-dash", "--api-port", "18733", "--port", "18734"]) == 2
    assert "--token shows the session token to every local user" in capsys.readouterr().err
    secret = tmp_path / "token"
    secret.write_text(TOKEN + "\n")
    secret.chmod(0o600)
    assert read_token_file(secret) == TOKEN
    secret.chmod(0o644)
    with pytest.raises(InputError, match="may be read by other users"):
        read_token_file(secret)


def test_a_batch_or_a_study_is_checked_whole_before_it_is_queued(tmp_path):
    """A control period that holds no whole number of plant steps fails every run: refused
    with 422 before 202 (it was accepted and failed in the worker)."""
    from shev_dash.studies.study_jobs import StudyJobs
    store = RunStore(tmp_path / "d")
    runner = RealtimeRunner(store=store)
    app = create_app(Rig(runner, store, jobs=BatchJobs(store, workers=0), studies=StudyJobs(store.root / "studies")),
                     AccessPolicy(TOKEN))
    with TestClient(app, base_url=BASE, headers={"Authorization": f"Bearer {TOKEN}"}) as client:
        for url, body in (("/api/batch", {"overrides": {"controller.step_s": 1e-9}}),
                          ("/api/batch", {"dt_s": 0.002, "overrides": {"controller.step_s": 0.005}}),
                          ("/api/sweeps", {"overrides": {"controller.step_s": 0.0105}, "vary": {"vehicle.mass_kg": [1300]}}),
                          ("/api/sweeps", {"vary": {"controller.step_s": [0.01, 0.0105]}}),
                          ("/api/calibrations", {"strategy": "fuzzy", "overrides": {"controller.step_s": 0.0015}})):
            r = client.post(url, json=body)
            assert r.status_code == 422 and field_of(r) == ["controller.step_s"], (url, body, r.text)
            assert "whole multiple of the plant step" in r.json()["detail"][0]["msg"]
        assert client.get("/api/batch").json() == [] and client.get("/api/studies").json() == []
    runner.stop()


@pytest.mark.slow
def test_the_curl_commands_of_the_docs_work_as_they_stand(tmp_path):
    """docs/use.md's console block, run with curl against a served API: each answers 2xx
    and does what it says (a run starts, the mass changes, a cycle is stored); a form
    upload (`curl -F`) is refused with a 422 that says how to send the file."""
    import re
    import shutil
    import subprocess
    from pathlib import Path
    from helpers import free_port
    from shev_dash.server.serve import api_in_thread
    if shutil.which("curl") is None:
        pytest.skip("no curl on this machine")
    store = RunStore(tmp_path / "d")
    library = CycleLibrary(store.root / "cycles")
    runner = RealtimeRunner(store=store, cycles=library)
    port = free_port()
    text = (Path(__file__).resolve().parents[1] / "docs" / "use.md").read_text()
    commands = [line.strip()[2:] for line in text.splitlines() if line.strip().startswith("$ curl")]
    assert len(commands) >= 5 and any("PATCH" in c for c in commands) and any("api/cycles" in c for c in commands)
    (tmp_path / "my-cycle.csv").write_text("time_s,speed_kmh\n0,0\n10,30\n20,30\n30,0\n")
    env = {"PATH": "/usr/bin:/bin", "T": TOKEN}

    def curl(command: str) -> tuple[int, str]:
        command = command.replace("localhost:8000", f"127.0.0.1:{port}")
        done = subprocess.run(["bash", "-c", command + " -o answer.json -w '%{http_code}'"], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=30)
        return int(done.stdout or 0), (tmp_path / "answer.json").read_text() if (tmp_path / "answer.json").exists() else ""

    with api_in_thread(create_app(Rig(runner, store, library=library), AccessPolicy(TOKEN)), port):
        for command in commands:
            code, answer = curl(command)
            assert 200 <= code < 300, (command, code, answer)
            if "PATCH" in command:
                assert runner.params.vehicle.mass_kg == 1500.0 and sorted(json.loads(answer)["applied"]) == [
                    "fuzzy.soc_target", "vehicle.mass_kg"]
        assert "my-cycle" in [c["name"] for c in library.summaries()]
        upload = re.sub(r"-H \"Content-Type: text/csv\" --data-binary @my-cycle.csv", "-F file=@my-cycle.csv",
                        next(c for c in commands if "api/cycles" in c))
        code, answer = curl(upload.replace("name=my-cycle", "name=form"))
        assert code == 422 and "--data-binary" in answer and json.loads(answer)["detail"][0]["loc"] == ["body"], (code, answer)
    runner.stop()


def test_a_port_a_stopped_server_left_in_time_wait_is_free_and_a_listening_one_is_not():
    """Restarting `serve` at once: the API port's connections the last server closed sit in
    TIME_WAIT for a minute; uvicorn binds over them (SO_REUSEADDR), so the probe before it
    must too; a port something listens on stays refused."""
    import socket
    from shev_dash.server.serve import _port_free
    listener = socket.socket()
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as uvicorn's (and its connections) are
    listener.bind(("127.0.0.1", 0))
    listener.listen()
    port = listener.getsockname()[1]
    assert not _port_free("127.0.0.1", port)
    client = socket.create_connection(("127.0.0.1", port))
    accepted, _ = listener.accept()
    accepted.close()  # the server's side closes first: its end of the connection waits in TIME_WAIT
    client.close()
    listener.close()
    assert _port_free("127.0.0.1", port)

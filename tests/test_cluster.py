"""The studies' Dask cluster is ours alone: tried as another local user or process would try
it (a real Dask client without the certificate pair, plain TCP, another pair), its processes
end with their owner (kill -9 included), and its dashboard answers only the token holder."""

import json
import os
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest
from helpers import need

distributed = need("distributed")
need("cryptography")

pytestmark = pytest.mark.slow  # servers, browsers, clusters or long runs: not in the quick subset

from shev_dash.studies.cluster import GUARD_GRACE_S, GUARD_POLL_S, ClusterSpec, dashboard_link, study_workers  # noqa: E402
from sim_core.errors import InputError  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TOKEN = "cluster-test-token-0123456789"
VIEW = "cluster-view-token-0123456789"


def _listening_ports(pids: set[int]) -> list[int]:
    import psutil
    ports = []
    for pid in pids:
        try:
            ports += [c.laddr.port for c in psutil.Process(pid).net_connections(kind="inet") if c.status == "LISTEN"]
        except psutil.NoSuchProcess:
            pass
    return ports


def _cluster_pids() -> set[int]:
    import psutil
    return {p.pid for p in psutil.Process().children(recursive=True)}


def test_a_client_without_the_pair_cannot_connect_run_code_or_read(tmp_path):
    from distributed import Client, Security
    from distributed.core import rpc
    with study_workers(ClusterSpec(workers=1)) as workers:
        client = workers.client
        address = client.scheduler.address
        assert address.startswith("tls://127.0.0.1:")
        assert client.submit(lambda x: x + 1, 1).result() == 2  # our client, with the pair, works
        secret = tmp_path / "secret"
        secret.write_text("the session token")
        for attempt in (dict(address=address.replace("tls://", "tcp://")),  # plain TCP
                        dict(address=address, security=Security.temporary())):  # a pair of the attacker's own
            with pytest.raises((OSError, TimeoutError)):
                other = Client(**attempt, timeout=3)
                other.run_on_scheduler(lambda: open(secret).read())  # what the attacker is after
        # no port of the cluster's processes answers plain TCP: not the nanny's, not the worker's
        # (both run code on request: Nanny.run, Worker.run)
        pids = _cluster_pids()
        comm_ports = [int(a.rsplit(":", 1)[1]) for a in [address, *client.scheduler_info()["workers"]]]
        nannies = [w["nanny"] for w in client.scheduler_info()["workers"].values()]
        for port in comm_ports + [int(a.rsplit(":", 1)[1]) for a in nannies]:
            assert port in _listening_ports(pids)

            async def plain_identity(port=port):
                async with rpc(f"tcp://127.0.0.1:{port}", timeout=3) as remote:
                    return await remote.identity()
            with pytest.raises((OSError, TimeoutError)):
                client.sync(plain_identity)
        # no key material on a command line (every local user can read those)
        import psutil
        command_lines = []
        for pid in pids:
            try:
                command_lines.append(" ".join(psutil.Process(pid).cmdline()))
            except psutil.NoSuchProcess:
                pass
        assert command_lines and not any("PRIVATE KEY" in line or "BEGIN CERTIFICATE" in line for line in command_lines)
        assert dashboard_link(workers, ClusterSpec()) is None  # off unless asked for
    assert "DASK_DISTRIBUTED__COMM__TLS__CA_FILE" not in os.environ  # the pair left this process's environment


def test_every_process_of_the_cluster_ends_when_its_owner_is_killed(tmp_path):
    """kill -9 of the server: the scheduler, the nannies and the workers close within the
    guard's poll and grace (GUARD_POLL_S + GUARD_GRACE_S), with nobody to close them."""
    import psutil
    owner = subprocess.Popen([sys.executable, "-c", f"""
import sys, time, psutil
sys.path.insert(0, {str(ROOT)!r})
from shev_dash.studies.cluster import ClusterSpec, open_workers
workers = open_workers(ClusterSpec(workers=2))
assert workers.executor.submit(sum, [1, 2]).result() == 3
print(" ".join(str(p.pid) for p in psutil.Process().children(recursive=True)), flush=True)
time.sleep(600)
"""], stdout=subprocess.PIPE, text=True)
    try:
        pids = [int(p) for p in owner.stdout.readline().split()]
        assert len(pids) >= 5  # a scheduler, two nannies and their two workers
        assert all(psutil.pid_exists(p) for p in pids)
        owner.send_signal(signal.SIGKILL)
        owner.wait()
        deadline = time.monotonic() + GUARD_POLL_S + GUARD_GRACE_S + 10.0
        alive = pids
        while alive and time.monotonic() < deadline:
            time.sleep(0.2)
            alive = [p for p in pids if psutil.pid_exists(p) and psutil.Process(p).status() != psutil.STATUS_ZOMBIE]
        assert not alive, [psutil.Process(p).cmdline()[:4] for p in alive]
    finally:
        owner.kill()
        owner.stdout.close()


def _get(url: str, headers: dict | None = None) -> tuple[int, str, dict]:
    request = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(request, timeout=10) as r:
            return r.status, r.read().decode(errors="replace"), dict(r.headers)
    except urllib.error.HTTPError as e:
        return e.code, e.read().decode(errors="replace"), dict(e.headers)


def test_the_dask_dashboard_is_off_unless_asked_and_then_needs_the_token():
    from urllib.parse import urlsplit
    with study_workers(ClusterSpec(workers=1)) as workers:
        port = workers.client.scheduler_info()["services"]["dashboard"]
        for path in ("/status", "/json/index.html", "/info/main/workers.html", "/health", "/proxy/8000/127.0.0.1/"):
            status, _, _ = _get(f"http://127.0.0.1:{port}{path}?token={TOKEN}")
            assert status == 404, path  # off: nothing, even with a token
    spec = ClusterSpec(workers=1, dashboard=True, tokens=(TOKEN, VIEW))
    with study_workers(spec) as workers:
        link = dashboard_link(workers, spec)
        base = f"{urlsplit(link).scheme}://{urlsplit(link).netloc}"
        assert base.startswith("http://127.0.0.1:")
        assert _get(f"{base}/status")[0] == 401  # no token
        assert _get(f"{base}/status?token=wrong-token-000")[0] == 401
        rebinding = _get(f"{base}/status?token={TOKEN}", {"Host": "evil.com"})
        assert rebinding[0] == 403 and "Host" in rebinding[1]  # DNS rebinding gets nothing
        assert _get(f"{base}/status?token={TOKEN}", {"Host": "localhost:1@evil.com"})[0] in (400, 403)  # tornado: 400
        assert _get(f"{base}/status?token={TOKEN}", {"Origin": "http://evil.com"})[0] == 403
        status, body, headers = _get(f"{base}/status?token={VIEW}")  # the view token watches
        assert status == 200 and "bokeh" in body.lower()
        cookie = headers.get("Set-Cookie", "")
        # bokeh's own requests carry no token: the page leaves a pass of the dashboard's own, never a token
        assert cookie.startswith("shev_dash_dask_dashboard=") and "HttpOnly" in cookie and "SameSite=Strict" in cookie
        assert TOKEN not in cookie and VIEW not in cookie
        assert headers["X-Frame-Options"] == "DENY" and headers["X-Content-Type-Options"] == "nosniff"
        assert _get(f"{base}/status", {"Cookie": cookie.split(";")[0]})[0] == 200  # the pass opens the dashboard
        assert _get(f"{base}/status", {"Cookie": f"shev_dash_dask_dashboard={TOKEN}"})[0] == 401  # a token as cookie does not
        assert _get(f"{base}/proxy/8000/127.0.0.1/api/state?token={TOKEN}")[0] == 403  # no way to other ports
        assert _get(f"{base}/json/identity.json", {"Authorization": f"Bearer {TOKEN}"})[0] == 200


def test_cluster_settings_are_checked_before_anything_starts(tmp_path):
    ca = tmp_path / "ca.pem"
    ca.write_text("x")
    with pytest.raises(InputError) as bad:
        ClusterSpec(tls_ca=str(ca), tls_cert=str(ca), tls_key=str(ca))
    assert bad.value.field == "tls-ca" and "--scheduler" in str(bad.value)
    with pytest.raises(InputError) as bad:
        ClusterSpec(scheduler="tls://127.0.0.1:8786", tls_ca=str(ca))
    assert bad.value.field == "tls-cert"
    with pytest.raises(InputError) as bad:
        ClusterSpec(scheduler="tls://127.0.0.1:8786", tls_ca=str(ca), tls_cert=str(ca), tls_key=str(tmp_path / "none"))
    assert bad.value.field == "tls-key"
    with pytest.raises(InputError) as bad:
        with study_workers(ClusterSpec(workers=1, dashboard=True)):
            pass
    assert bad.value.field == "dask-dashboard"
    with pytest.raises(InputError) as bad:
        ClusterSpec(dashboard=True, tokens=("t" * 12,), local="threads")
    assert bad.value.field == "dask-dashboard" and "--local processes" in str(bad.value)
    with pytest.raises(InputError) as bad:
        ClusterSpec(local="fibres")
    assert bad.value.field == "local"


def test_threads_open_no_port_start_no_process_and_end_with_the_block():
    """Studies on threads: nothing listens, nothing is started beside this process, and the
    threads are gone once the block ends (a run not started is dropped)."""
    import threading
    import psutil
    me = psutil.Process()
    listening = {c.laddr for c in me.net_connections("inet") if c.status == psutil.CONN_LISTEN}
    children = {p.pid for p in me.children(recursive=True)}
    with study_workers(ClusterSpec(workers=2, local="threads")) as workers:
        assert workers.count == 2 and workers.client is None and dashboard_link(workers, ClusterSpec()) is None
        assert [f.result() for f in [workers.executor.submit(pow, 2, k) for k in range(4)]] == [1, 2, 4, 8]
        assert {c.laddr for c in me.net_connections("inet") if c.status == psutil.CONN_LISTEN} == listening
        assert {p.pid for p in me.children(recursive=True)} == children
        assert any(t.name.startswith("shev-study") for t in threading.enumerate())
    assert not any(t.name.startswith("shev-study") for t in threading.enumerate())


def test_an_existing_cluster_is_reached_with_its_own_tls_files(tmp_path):
    """`--scheduler` with `--scheduler-tls-ca/cert/key`: the README's `dask scheduler --tls-...`
    cluster, reached with its files; without them, refused."""
    from distributed import Client, Security
    pair = Security.temporary()
    for name in ("ca", "cert", "key"):
        (tmp_path / f"{name}.pem").write_text(pair.tls_ca_file if name != "key" else pair.tls_scheduler_key)
    files = {n: str(tmp_path / f"{n}.pem") for n in ("ca", "cert", "key")}
    scheduler = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0",
                                  "--no-dashboard", "--protocol", "tls", "--tls-ca-file", files["ca"], "--tls-cert", files["cert"],
                                  "--tls-key", files["key"], "--scheduler-file", str(tmp_path / "scheduler.json")],
                                 stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 30
        while not (tmp_path / "scheduler.json").exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(0.3)
        address = json.loads((tmp_path / "scheduler.json").read_text())["address"]
        spec = ClusterSpec(scheduler=address, tls_ca=files["ca"], tls_cert=files["cert"], tls_key=files["key"])
        with study_workers(spec) as workers:
            assert workers.client.scheduler_info()["address"] == address
        with pytest.raises((OSError, TimeoutError)):
            Client(address, timeout=3, security=Security.temporary())  # anyone else's pair
    finally:
        scheduler.kill()
        scheduler.wait()


def test_every_port_a_running_server_opens_refuses_a_stranger(tmp_path):
    """`shev-dash serve` after its first study, as another local user or a web page would try
    it: every listening port of its process tree (the API, the dashboard, the cluster's
    scheduler, nannies and workers and their HTTP servers) answers nothing without the token:
    HTTP gets 401, 403 or 404, and a plain Dask connection is refused."""
    import psutil
    from distributed.core import rpc
    from helpers import free_port, wait_until
    import asyncio
    import httpx2
    api_port, port = free_port(), free_port()
    server = subprocess.Popen([sys.executable, "-m", "shev_dash", "serve", "--data-dir", str(tmp_path / "d"), "--port", str(port),
                               "--api-port", str(api_port), "--token", TOKEN, "--rt-priority", "0", "--workers", "1"],
                              cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    client = httpx2.Client(base_url=f"http://127.0.0.1:{api_port}", headers={"Authorization": f"Bearer {TOKEN}"}, timeout=30)
    try:
        def up():
            try:
                return client.get("/api/health").status_code == 200
            except httpx2.HTTPError:
                return False
        assert wait_until(up, timeout=60)
        study = client.post("/api/sweeps", json={"dt_s": 0.01, "vary": {"vehicle.mass_kg": [1300]}, "optimum": False}).json()
        assert wait_until(lambda: client.get(f"/api/studies/{study['id']}").json()["status"] == "done", timeout=120)
        tree = [psutil.Process(server.pid), *psutil.Process(server.pid).children(recursive=True)]
        ports = sorted({c.laddr.port for p in tree for c in p.net_connections(kind="inet") if c.status == "LISTEN"})
        assert api_port in ports and port in ports and len(ports) >= 7, ports  # + scheduler, nanny, worker, 2 HTTP
        answers = {}
        for each in ports:
            for headers in ({}, {"Host": "evil.com", "Authorization": "Bearer x"}, {"Origin": "http://evil.com"}):
                try:
                    r = httpx2.get(f"http://127.0.0.1:{each}/", headers=headers, timeout=5)
                    answers.setdefault(each, set()).add(r.status_code)
                    for path in ("/api/state", "/status", "/info/main/workers.html", "/json/index.html", "/sitemap.json"):
                        assert httpx2.get(f"http://127.0.0.1:{each}{path}", headers=headers, timeout=5).status_code in (
                            400, 401, 403, 404), (each, path, headers)
                except httpx2.HTTPError:
                    answers.setdefault(each, set()).add("no HTTP")  # a TLS port: the handshake fails

            if answers[each] != {"no HTTP"}:
                continue  # an HTTP server is no Dask server: the others must refuse plain Dask too

            async def identity(each=each):
                async with rpc(f"tcp://127.0.0.1:{each}", timeout=3) as remote:
                    return await asyncio.wait_for(remote.identity(), 5)
            try:
                got = asyncio.run(identity())
            except (OSError, TimeoutError, asyncio.TimeoutError):
                got = None
            assert got is None, (each, got)  # no Dask server answers plain TCP
        assert all(codes <= {400, 401, 403, 404, "no HTTP"} for codes in answers.values()), answers
        assert sum(codes == {"no HTTP"} for codes in answers.values()) >= 3, answers  # the cluster's TLS ports
    finally:
        client.close()
        server.terminate()
        server.wait(timeout=30)


OTHER_UID = 65534  # nobody: the other local user


def _as_other_user(script: str, env: dict) -> None:
    subprocess.run(["/bin/sh", "-c", script], check=True, env=env, preexec_fn=lambda: (os.setgid(OTHER_UID), os.setuid(OTHER_UID)))


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to act as a second local user (nobody)")
def test_another_user_cannot_plant_code_in_the_clusters_workspace(tmp_path, monkeypatch):
    """The attack as another local user makes it: in a shared temporary folder (a fresh one
    with /tmp's mode 1777), `dask-scratch-space` and `dask-scratch-space-<uid>` made first, open
    to all, each with a `pynvml.py` that a Dask worker imports at start. No process of the
    cluster imports it; each works in a private folder of its own, removed afterwards; and a
    process given a folder that is not private refuses to start."""
    import tempfile
    from shev_dash.studies.cluster import check_private_directory
    shared = Path(tempfile.mkdtemp(dir="/tmp", prefix="shev-test-shared-"))
    try:
        shared.chmod(0o1777)
        marker = shared / "planted-code-ran"
        payload = f"open({str(marker)!r}, 'a').write('imported')\nraise ImportError('planted')\n"
        names = ("dask-scratch-space", f"dask-scratch-space-{os.getuid()}")
        _as_other_user(" && ".join(f"mkdir -m 777 {shared}/{n} && printf '%s' \"$P\" > {shared}/{n}/pynvml.py" for n in names),
                       {"P": payload, "PATH": "/usr/bin:/bin"})
        monkeypatch.setenv("TMPDIR", str(shared))
        monkeypatch.setattr(tempfile, "tempdir", None)
        with study_workers(ClusterSpec(workers=1)) as workers:
            client = workers.client
            assert client.submit(lambda x: x + 1, 1).result() == 2
            workspaces = [Path(d) for d in client.run(lambda dask_worker: dask_worker.local_directory).values()]
            workspaces.append(Path(client.run_on_scheduler(lambda dask_scheduler: dask_scheduler.local_directory)))
        assert not marker.exists(), "the cluster imported a module another user planted"
        for workspace in workspaces:
            private = next(p for p in workspace.parents if p.name.startswith("shev-dash-dask-"))
            assert private.parent == shared and not private.exists()  # private, and gone with the cluster
        opened = tmp_path / "opened"
        opened.mkdir(mode=0o777)
        opened.chmod(0o777)
        with pytest.raises(InputError, match="open to others"):
            check_private_directory(opened)
        started = subprocess.run([sys.executable, "-c", "from shev_dash.studies.cluster_guard import refuse_shared_workspace\n"
                                  "class S: local_directory = " + repr(str(opened / "dask-scratch-space")) + "\n"
                                  "refuse_shared_workspace(S())\nprint('ran')"],
                                 env={**os.environ, "DASK_TEMPORARY_DIRECTORY": str(opened)}, cwd=ROOT,
                                 capture_output=True, text=True, timeout=60)
        assert started.returncode == 3 and "ran" not in started.stdout and "open to others" in started.stderr, started
    finally:
        import shutil
        shutil.rmtree(shared, ignore_errors=True)

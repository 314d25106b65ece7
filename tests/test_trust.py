"""Trust at the edges: logs that survive signals, crashes, full disks and concurrent
downloads; a data directory that cannot be used; names and paths from the network."""

import errno
import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from helpers import wait_until

from shev_dash.service.rig import Rig

from shev_dash.io.export import read_journal
from shev_dash.live.realtime import RealtimeRunner
from shev_dash.io.store import DataDirError, RunStore

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def store(tmp_path):
    return RunStore(tmp_path / "data")


@pytest.mark.slow
def test_kill_9_loses_at_most_the_block_being_recorded(tmp_path):
    """A run killed outright keeps its journal up to the last whole block: the simulated time
    the program had reached when it died minus the journal's last sample is the loss."""
    data = tmp_path / "data"
    child = subprocess.Popen([sys.executable, "-c", f"""
import sys, time
sys.path.insert(0, {str(ROOT)!r})
from shev_dash.live.realtime import RealtimeRunner
from shev_dash.io.store import RunStore
r = RealtimeRunner(store=RunStore({str(data)!r}))
print(r.start(cycle="arterial", time_scale=5.0), flush=True)
while True:
    print(r.snapshot().sim_time_s, flush=True)
    time.sleep(0.02)
"""], stdout=subprocess.PIPE, text=True)
    run_id = child.stdout.readline().strip()
    reached = 0.0
    while reached < 20.0:
        reached = float(child.stdout.readline())
    child.send_signal(signal.SIGKILL)
    reached = max([reached] + [float(x) for x in child.stdout.read().split()])
    child.stdout.close()
    child.wait()
    again = RunStore(data)  # a new process opening the same data directory
    row = next(x for x in again.list() if x["id"] == run_id)
    assert row["status"] == "interrupted"
    table = read_journal(again.journal(run_id))
    last = table.column("time_s")[-1].as_py()
    assert 0.0 <= reached - last <= 5.0, (reached, last)  # the bar: at most 5 s at risk
    assert reached - last <= 1.5  # what the one-second blocks give
    from shev_dash.io.export import export_journal
    with again.open_export(run_id, "csv", export_journal) as log:
        assert len(log.read()) > 0


def test_a_full_disk_ends_the_run_as_failed_with_what_was_written_kept(store, monkeypatch):
    from shev_dash.io import export
    original = export.Journal.append
    blocks = {"n": 0}

    def filling(self, block):
        blocks["n"] += 1
        if blocks["n"] > 5:
            raise OSError(errno.ENOSPC, "No space left on device")
        original(self, block)

    monkeypatch.setattr(export.Journal, "append", filling)
    r = RealtimeRunner(store=store)
    run_id = r.start(cycle="arterial", time_scale="max")
    assert r.wait(timeout=30)
    assert r.status == "failed" and "No space left on device" in r.reason
    row = store.get(run_id)
    assert row["status"] == "failed" and "No space left on device" in row["reason"]
    assert read_journal(store.journal(run_id)).num_rows == 500  # the five blocks written before
    store.delete(run_id)  # a failed run can be deleted
    assert run_id not in {x["id"] for x in store.list()}


def test_a_disk_that_cannot_keep_up_stops_the_run_cleanly(store, monkeypatch):
    from shev_dash.io import export
    from shev_dash.live import logwriter
    monkeypatch.setattr(logwriter, "QUEUE_BLOCKS", 3)
    release = threading.Event()
    original = export.Journal.append
    monkeypatch.setattr(export.Journal, "append", lambda self, block: (release.wait(), original(self, block)))
    r = RealtimeRunner(store=store)
    run_id = r.start(cycle="arterial", time_scale="max")
    assert wait_until(lambda: r.status != "running", timeout=20)
    release.set()
    assert r.wait(timeout=30)
    assert r.status == "failed" and "could not keep up" in r.reason
    assert store.get(run_id)["status"] == "failed"


def test_a_recording_run_cannot_be_deleted_but_a_finished_one_can(store):
    from sim_core.errors import InputError
    r = RealtimeRunner(store=store)
    run_id = r.start(cycle="arterial", time_scale=1.0)
    with pytest.raises(InputError, match="still recording"):
        store.delete(run_id)
    r.stop()
    store.delete(run_id)


def test_unusable_data_directory_gets_a_clear_message(tmp_path, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    with pytest.raises(DataDirError, match="cannot write to .*--data-dir"):
        RunStore(blocker / "data")
    from shev_dash.cli import main
    assert main(["serve", "--data-dir", "/proc/shev-dash", "--api-port", "18731", "--port", "18732"]) == 2
    err = capsys.readouterr().err
    assert "data-dir" in err and "Traceback" not in err


@pytest.mark.slow
def test_concurrent_first_downloads_share_one_export(store):
    """Eight first downloads at once: one conversion, every one served a whole file."""
    from shev_dash.io.export import export_journal
    r = RealtimeRunner(store=store)
    run_id = r.start(cycle="arterial", time_scale="max")
    assert r.wait(timeout=60)
    conversions, results, errors = [], [], []

    def convert(journal, fmt, target):
        conversions.append(fmt)
        time.sleep(0.2)  # long enough for every request to arrive meanwhile
        export_journal(journal, fmt, target)

    def download(fmt):
        try:
            with store.open_export(run_id, fmt, convert) as log:
                results.append((fmt, log.read()))
        except Exception as exc:  # noqa: BLE001 (any failure is the finding)
            errors.append(exc)

    threads = [threading.Thread(target=download, args=(fmt,)) for fmt in ["csv"] * 8 + ["mf4"] * 4]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors and sorted(conversions) == ["csv", "mf4"]
    assert len({body for fmt, body in results if fmt == "csv"}) == 1
    assert not list(store.folder(run_id).rglob("*.part*"))  # no temporary left behind


@pytest.mark.slow
def test_delete_waits_for_a_conversion_under_way(store):
    from shev_dash.io.export import export_journal
    r = RealtimeRunner(store=store)
    run_id = r.start(cycle="arterial", time_scale="max")
    assert r.wait(timeout=60)
    started = threading.Event()
    served = []

    def slow(journal, fmt, target):
        started.set()
        time.sleep(0.3)
        export_journal(journal, fmt, target)

    downloader = threading.Thread(target=lambda: served.append(store.open_export(run_id, "csv", slow)))
    downloader.start()
    started.wait(5)
    store.delete(run_id)  # waits for the conversion, then removes the run
    downloader.join()
    with served[0] as opened:  # the download opened before the deletion is still whole
        assert opened.read().count(b"\n") > 29000
    with pytest.raises(KeyError):
        store.get(run_id)


def interrupted_twice(tmp_path, log: Path, signum: int, extra: list[str] = ()) -> str:
    """Run `shev-dash run --repeat 20 --log LOG`, and once its journal holds a few seconds of
    rows send `signum` twice, 0.1 s apart (a user pressing Ctrl-C twice); returns stderr."""
    # 20 cycles: the compiled kernel runs 3 of them in a fraction of a second, so the signals
    # could land in the final write of a finished run instead of in the run
    # the child gets a terminal's default dispositions even when the tests run in the
    # background (where the shell starts them with SIGINT ignored, and a child inherits that)
    child = subprocess.Popen([sys.executable, "-m", "shev_dash", "run", "--repeat", "20", *extra, "--log", str(log)],
                             cwd=ROOT, stderr=subprocess.PIPE, text=True,
                             preexec_fn=lambda: [signal.signal(s, signal.SIG_DFL) for s in (signal.SIGINT, signal.SIGTERM)])
    assert wait_until(lambda: any(tmp_path.glob(".*.arrows")) and
                      next(tmp_path.glob(".*.arrows")).stat().st_size > 3_000_000, timeout=60)
    child.send_signal(signum)
    time.sleep(0.1)
    child.send_signal(signum)
    _, err = child.communicate(timeout=60)
    assert child.returncode == 130, err
    assert f"log so far written to {log}" in err
    assert not list(tmp_path.glob(".*")), list(tmp_path.glob(".*"))  # journal and temporaries gone
    return err


@pytest.mark.slow
@pytest.mark.parametrize("suffix", [".csv", ".mf4"])
def test_two_quick_ctrl_c_still_leave_a_whole_log(tmp_path, suffix):
    """The second signal lands during the final write and is deferred (or after it, and is
    ignored): the log and its sidecar exist and agree, and the CLI says so."""
    log = tmp_path / f"run{suffix}"
    interrupted_twice(tmp_path, log, signal.SIGINT, ["--strategy", "thermostat"])
    side = json.loads(Path(f"{log}.json").read_text())
    assert side["summary"]["interrupted"] and side["samples"] > 5000
    if suffix == ".csv":
        assert len(log.read_text().splitlines()) == side["samples"] + 2  # the names and the units lines
    else:
        from asammdf import MDF
        assert len(MDF(str(log)).get("soc").samples) == side["samples"]


@pytest.mark.slow
def test_sigterm_twice_is_the_same(tmp_path):
    log = tmp_path / "run.parquet"
    interrupted_twice(tmp_path, log, signal.SIGTERM)
    import pyarrow.parquet as pq
    assert pq.read_table(log).num_rows == json.loads(Path(f"{log}.json").read_text())["samples"]


def test_the_cli_never_calls_a_missing_log_written(capsys):
    from shev_dash.cli import _log_note

    class Args:
        log = "/nonexistent/run.csv"
    assert "no log was written" in _log_note(Args(), "log so far written to")


def test_bad_csv_bytes_are_named_errors():
    from sim_core.cycles import parse_cycle
    from sim_core.errors import CycleError
    with pytest.raises(CycleError, match="row 2"):
        parse_cycle("time_s,speed_kmh\n0,0\r1,2\n2,3\n", "x", source="body")


def test_huge_integers_are_named_errors(default_params):
    from sim_core.errors import ParameterError
    with pytest.raises(ParameterError, match="vehicle.mass_kg.*digits"):
        default_params.with_overrides({"vehicle.mass_kg": 10 ** 400})


def test_file_paths_are_refused_from_the_network(default_params):
    from sim_core.errors import ParameterError
    from sim_core.params import refuse_paths
    with pytest.raises(ParameterError, match="engine.map_file"):
        refuse_paths({"engine.map_file": "/dev/zero"})
    changed = default_params.with_overrides({"fuzzy.rule_file": "/etc/shadow"})
    with pytest.raises(ParameterError, match="fuzzy.rule_file"):
        refuse_paths(changed, default_params)
    refuse_paths(default_params, default_params)  # a set whose paths are the present ones is fine
    refuse_paths({"vehicle.mass_kg": 1400})


@pytest.fixture
def small_disk(tmp_path):
    """A 6 MB tmpfs as the data directory's disk, where the machine lets us mount one."""
    mount = tmp_path / "disk"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=6m", "tmpfs", str(mount)], capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here ({done.stderr.strip() or done.returncode}); "
                    "the injected-error test covers the same paths")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], capture_output=True)


def _fill(disk: Path, leave_bytes: int) -> Path:
    """A file that takes all but `leave_bytes` of the disk."""
    import os
    st = os.statvfs(disk)
    filler = disk / "filler"
    with open(filler, "wb") as f:
        f.write(b"\0" * max(0, st.f_bavail * st.f_frsize - leave_bytes))
    return filler


def _fill_whole(disk: Path) -> Path:
    """A file that takes every byte left on the disk."""
    filler = disk / "filler-rest"
    try:
        with open(filler, "wb") as f:
            while True:
                f.write(b"\0" * 4096)
                f.flush()
    except OSError:
        pass
    return filler


@pytest.mark.slow
@pytest.mark.parametrize("loop", ["thread", "board"])
def test_a_full_disk_all_the_way_on_a_real_small_disk(small_disk, loop):
    """The run fails with the reason at once; the record says so while the disk is full and
    after a restart, the run in the board's process too (whose own index update the disk
    refused, and which the parent never read); downloads and reports serve what was
    written; a new run and every other write are refused with 507, never a server error."""
    from fastapi.testclient import TestClient
    from shev_dash.server.api import create_app
    from shev_dash.io.library import CycleLibrary
    from shev_dash.live.board import BoardRunner
    from shev_dash.access import AccessPolicy
    token = "disk-test-token-0123"
    store = RunStore(small_disk / "data")
    library = CycleLibrary(store.root / "cycles")
    runner = (BoardRunner if loop == "board" else RealtimeRunner)(store=store, cycles=library, rt_priority=0)
    app = create_app(Rig(runner, store, library=library), AccessPolicy(token))
    filler = _fill(small_disk, 1_500_000)  # room to start (MIN_FREE_BYTES), not to finish
    try:
        with TestClient(app, base_url="http://127.0.0.1:8000", headers={"Authorization": f"Bearer {token}"}) as client:
            run_id = client.post("/api/run", json={"cycle": "udds", "time_scale": "max"}).json()["run_id"]
            assert runner.wait(timeout=60)
            assert runner.status == "failed" and "No space left on device" in runner.reason, runner.reason

            def recorded(row) -> bool:
                return row["status"] == "failed" and "No space left on device" in (row["reason"] or "")
            assert wait_until(lambda: recorded(next(r for r in client.get("/api/runs").json() if r["id"] == run_id)),
                              timeout=10), client.get("/api/runs").json()
            assert recorded(client.get(f"/api/runs/{run_id}").json())
            rows = read_journal(store.journal(run_id)).num_rows
            assert rows > 0
            for fmt in ("csv", "parquet", "mf4"):
                log = client.get(f"/api/runs/{run_id}/log", params={"format": fmt})
                assert log.status_code == 200 and len(log.content) > 1000, (fmt, log.status_code, log.text[:300])
            csv_rows = client.get(f"/api/runs/{run_id}/log", params={"format": "csv"}).text.count("\n") - 2  # names, units
            assert csv_rows == rows
            report = client.get("/api/report", params={"runs": run_id})
            assert report.status_code == 200 and "<svg" in report.text, report.text[:300]
            rest = _fill_whole(small_disk)  # not a byte left
            for method, url, kwargs in (("post", "/api/run", {"json": {"cycle": "arterial", "time_scale": "max"}}),
                                        ("post", "/api/cycles?name=mine", {"content": b"time_s,speed_kmh\n0,0\n1,5\n2,0\n",
                                                                           "headers": {"Content-Type": "text/csv"}})):
                refused = client.request(method, url, **kwargs)
                assert refused.status_code == 507 and refused.json()["detail"][0]["loc"] == ["disk"], (url, refused.text)
                assert "full" in refused.json()["detail"][0]["msg"]
            assert runner.status != "running"
            assert recorded(RunStore(store.root).row(run_id))  # a restart on the full disk reads it so
            rest.unlink()
            filler.unlink()  # space again: the record keeps its reason
            assert recorded(next(r for r in client.get("/api/runs").json() if r["id"] == run_id))
    finally:
        if loop == "board":
            runner.close()
    assert recorded(RunStore(store.root).row(run_id))  # and so does the next server's


def test_a_full_disk_all_the_way_with_injected_errors(store, monkeypatch):
    """The same paths where no small disk can be mounted: the index refuses writes as SQLite
    does on a full disk, exports in the data directory fail with ENOSPC."""
    import sqlite3
    from shev_dash.io import export
    from shev_dash.io import store as store_module
    from shev_dash.io.export import export_journal
    from shev_dash.io.store import DiskFull
    original = export.Journal.append
    full = threading.Event()

    def filling(self, block):
        if self.rows >= 300:
            full.set()
            raise OSError(errno.ENOSPC, "No space left on device")
        original(self, block)

    class FullIndex:
        def __init__(self, db):
            self.db = db

        def execute(self, sql, *args):
            if full.is_set() and not sql.lstrip().upper().startswith("SELECT"):
                raise sqlite3.OperationalError("database or disk is full")
            return self.db.execute(sql, *args)

        def __enter__(self):
            return self.db.__enter__()

        def __exit__(self, *exc):
            return self.db.__exit__(*exc)

    monkeypatch.setattr(export.Journal, "append", filling)
    store._db = FullIndex(store._db)
    r = RealtimeRunner(store=store)
    run_id = r.start(cycle="arterial", time_scale="max")
    assert r.wait(timeout=30) and r.status == "failed"
    row = store.row(run_id)
    assert row["status"] == "failed" and "No space left on device" in row["reason"], row

    def data_dir_full(journal, fmt, target):
        if store.root in Path(target).parents:
            raise OSError(errno.ENOSPC, "No space left on device")
        export_journal(journal, fmt, target)

    with store.open_export(run_id, "csv", data_dir_full) as log:
        assert store.root not in Path(log.name).parents and log.read().count(b"\n") == 302  # names, units, 300 rows
    assert not Path(log.name).parent.exists()  # the scratch copy gone once opened
    monkeypatch.setattr(store_module, "MIN_FREE_BYTES", 1 << 62)  # no disk has that much room
    with pytest.raises(DiskFull) as refused:
        store.new_run("arterial", "fuzzy", "pi")
    assert refused.value.field == "disk"
    full.clear()
    assert store.row(run_id)["reason"] == row["reason"] and store._pending == {}  # written once the disk takes it
    status, reason = store._db.execute("SELECT status, reason FROM runs WHERE id = ?", (run_id,)).fetchone()
    assert status == "failed" and reason == row["reason"]


def test_input_errors_cross_process_boundaries_whole():
    """A reader or worker process's InputError reaches the server as itself (it was an
    un-picklable error logged by the reader pool)."""
    import pickle
    from sim_core.errors import CycleError, InputError, ParameterError
    from shev_dash.io.store import DiskFull
    for cls in (InputError, ParameterError, CycleError, DiskFull):
        again = pickle.loads(pickle.dumps(cls("runs", "no run 1 with a log")))
        assert type(again) is cls and again.field == "runs" and str(again) == "runs: no run 1 with a log"


def test_the_data_directory_is_this_users_only(tmp_path):
    import os
    import stat
    old = tmp_path / "old"
    RunStore(old)
    os.chmod(old, 0o755)  # as an earlier version made it
    store = RunStore(old)
    assert stat.S_IMODE(old.stat().st_mode) == 0o700
    assert stat.S_IMODE((old / "runs.sqlite").stat().st_mode) == 0o600
    assert store.list() == []


def _rig_processes(marker: str) -> list[str]:
    """The processes that carry `marker` in their environment: every one `serve` started,
    however it was reparented."""
    import os
    found = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/environ", "rb") as f:
                if marker.encode() in f.read().split(b"\0"):
                    with open(f"/proc/{pid}/cmdline", "rb") as c:
                        command = c.read().replace(b"\0", b" ")[:120].decode(errors="replace")
                    found.append(f"{pid} {command}")
        except OSError:
            pass
    return found


SHARED_MEMORY_PREFIXES = ("sem.mp-", "psm_")


def _shared_memory() -> set[str]:
    import os
    return {name for name in os.listdir("/dev/shm") if name.startswith(SHARED_MEMORY_PREFIXES)}


def _mapped_shared_memory(pids=None) -> set[str]:
    """The names in /dev/shm that processes `pids` (all, by default) map now."""
    import os
    names = set()
    for pid in pids if pids is not None else filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/maps") as maps:
                for line in maps:
                    at = line.find("/dev/shm/")
                    if at >= 0:
                        name = line[at + len("/dev/shm/"):].split()[0]
                        if name.startswith(SHARED_MEMORY_PREFIXES):
                            names.add(name)
        except OSError:
            pass
    return names


@pytest.mark.slow
@pytest.mark.parametrize("stop", [signal.SIGKILL, signal.SIGTERM], ids=["kill-9", "sigterm"])
def test_every_child_of_serve_ends_with_it_and_leaves_nothing_in_dev_shm(tmp_path, stop):
    """`serve` after a run, a log conversion (the reader process) and a study (the cluster):
    killed outright or stopped, within 3 s no process it started is left (the reader used to
    stay for good, with multiprocessing's resource tracker) and nothing of it stays in
    /dev/shm (the board's page; the semaphores Dask's nannies made, which its close left).
    What is its own in /dev/shm is what its processes map while it runs; what is left that
    no process maps is also a leak (the tests of another worker make and drop their own)."""
    import os
    import urllib.request
    from helpers import free_port
    marker = f"SHEV_DASH_TEST_TREE={os.getpid()}-{stop}"
    token = "tree-test-token-0123456789"
    api_port, port = free_port(), free_port()
    before = _shared_memory()
    server = subprocess.Popen([sys.executable, "-m", "shev_dash", "serve", "--data-dir", str(tmp_path / "d"), "--port", str(port),
                               "--api-port", str(api_port), "--rt-priority", "0", "--workers", "1"], cwd=ROOT,
                              env={**os.environ, "SHEV_DASH_TOKEN": token, marker.split("=")[0]: marker.split("=")[1]},
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def call(path, body=None):
        request = urllib.request.Request(f"http://127.0.0.1:{api_port}{path}", method="GET" if body is None else "POST",
                                         data=None if body is None else json.dumps(body).encode(),
                                         headers={"Authorization": f"Bearer {token}", "Content-Type": "application/json"})
        with urllib.request.urlopen(request, timeout=60) as answer:
            return answer.read()

    def up() -> bool:
        try:
            return bool(call("/api/health"))
        except OSError:
            return False

    try:
        assert wait_until(up, timeout=120)
        run_id = json.loads(call("/api/run", {"cycle": "arterial", "time_scale": "max"}))["run_id"]
        assert wait_until(lambda: json.loads(call("/api/state"))["status"] == "finished", timeout=60)
        assert len(call(f"/api/runs/{run_id}/log?format=parquet")) > 1000  # converted in the reader process
        study = json.loads(call("/api/sweeps", {"dt_s": 0.01, "vary": {"vehicle.mass_kg": [1300]}, "optimum": False}))
        assert wait_until(lambda: json.loads(call(f"/api/studies/{study['id']}"))["status"] == "done", timeout=120)
        tree = _rig_processes(marker)
        assert len(tree) >= 6  # serve, the board, the reader, the tracker, the cluster's
        its_own = _mapped_shared_memory(int(line.split()[0]) for line in tree)
        assert any(name.startswith("psm_") for name in its_own), its_own  # the board's page at least
        server.send_signal(stop)
        server.wait(timeout=60)
        assert wait_until(lambda: not _rig_processes(marker), timeout=3.0), _rig_processes(marker)

        def left() -> set[str]:
            now = _shared_memory()
            return (now & its_own) | (now - before - _mapped_shared_memory())

        assert wait_until(lambda: not left(), timeout=3.0), left()
    finally:
        server.kill()
        server.wait()


def test_a_data_directory_others_can_write_is_refused_and_never_chmodded(tmp_path):
    """`--data-dir` on an existing folder open to other users' writes (holding another user's
    file, say) is refused with the reason, its mode untouched; a folder the rig did not make
    that is only readable is used as it is (what the rig makes in it is private)."""
    import os
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)
    (shared / "someone-elses.txt").write_text("theirs")
    with pytest.raises(DataDirError, match="writable by other users"):
        RunStore(shared)
    assert oct(shared.stat().st_mode & 0o777) == "0o777" and not (shared / "runs").exists()
    readable = tmp_path / "readable"
    readable.mkdir()
    readable.chmod(0o755)
    RunStore(readable)
    assert oct(readable.stat().st_mode & 0o777) == "0o755"  # not made by the rig: left as it is
    assert oct((readable / "runs").stat().st_mode & 0o777) == "0o700"  # what the rig makes in it is private
    if os.geteuid() == 0:
        theirs = tmp_path / "theirs"
        theirs.mkdir()
        os.chown(theirs, 65534, 65534)
        with pytest.raises(DataDirError, match="belongs to user 65534"):
            RunStore(theirs)

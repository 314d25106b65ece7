"""Where sweeps and calibrations run: threads of this process, or a Dask cluster nobody else may use.

The studies see one interface, `concurrent.futures`' (`Workers`: an executor and how many
runs it takes at once). **Threads** (`local="threads"`, the command line's default) run the
points in this process: the compiled kernel releases the interpreter lock, so each thread
drives a car on a core of its own, with no process to start, no kernel to load again and no
port opened. **Processes** (`local="processes"`, serve's default: a study there must not take
the interpreter lock from the dashboard and the rig) or an existing cluster (`scheduler=`) are
Dask's; a worker that dies there has its points run again elsewhere.

Dask's cluster:

A Dask scheduler runs whatever code a connected client submits, as the user who started it.
On a shared machine a cluster reachable on the loopback would hand any local user (or any
process) the server's rights and its session token. So, after Dask's own security model
(`distributed.security`):

- **The private local cluster** (the default) speaks TLS with mutual authentication on
  127.0.0.1: `Security.temporary()` makes a certificate pair in memory, and every process of
  the cluster (scheduler, nannies, workers) and our client require it. A process without that
  pair cannot connect, submit or read anything. The pair reaches the cluster's processes
  through Dask's own configuration in their environment (`DASK_DISTRIBUTED__COMM__TLS__...`),
  which only this user can read, never on a command line (`ps` shows those to everyone).
- **Every process of the cluster works in a private directory**: Dask's workspace (its
  scratch space, which it also puts first on `sys.path`) is otherwise `<tmp>/dask-scratch-space`,
  or `<tmp>/dask-scratch-space-<uid>` when another user owns that one, and another local user
  who makes either first has the cluster import the modules planted there. The private cluster
  takes Dask's `temporary-directory` (after Dask's own advice) in a folder `tempfile.mkdtemp`
  makes for it (0700, a random name nobody can make first), removed when the cluster closes;
  each process refuses to run in a workspace whose folder it does not own or others can
  write (`check_private_directory`, in the guard).
- **Every process of the cluster ends with the process that started it**, kill -9 included:
  each runs `cluster_guard` (a Dask preload), which closes it within `GUARD_POLL_S` of its
  parent's death (a worker's parent is its nanny) and exits outright after `GUARD_GRACE_S` more.
- **The HTTP servers** Dask opens whatever its dashboard setting (the scheduler's, each
  worker's) serve nothing unless the Dask dashboard is asked for (`dashboard=True`,
  `--dask-dashboard`); then the scheduler's answers loopback Hosts, same-origin pages and
  holders of the session token only (`cluster_guard.DashboardGate`).
- **An existing cluster** (`scheduler=`) is reached with the TLS files it needs
  (`tls_ca`, `tls_cert`, `tls_key`: `--scheduler-tls-ca/cert/key`), or with Dask's own
  configuration (`distributed.comm.tls.*`) when they are not given.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import importlib.util
import json
import os
import shutil
import stat
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sim_core.errors import InputError

from ..extras import require

GUARD_MODULE = "shev_dash.studies.cluster_guard"
GUARD_DASHBOARD_ENV = "SHEV_DASH_DASK_DASHBOARD"  # the gate's settings: the session's tokens (JSON)
SCRATCH_ENV = "DASK_TEMPORARY_DIRECTORY"  # Dask's `temporary-directory` setting
GUARD_POLL_S = 0.25
GUARD_GRACE_S = 2.0  # closing waits on a scheduler that is gone: 4.3 s seen for a nanny
_ENVIRONMENT_LOCK = threading.Lock()  # os.environ is one for the whole process


LOCAL_KINDS = ("threads", "processes")


@dataclass(frozen=True)
class ClusterSpec:
    """Where studies run. `scheduler`: an existing cluster's address (tls://host:8786), else
    `workers` on this machine, as `local` has them: threads of this process, or a private Dask
    cluster of processes. `dashboard`: Dask's dashboard, reachable with `tokens` only (the
    session's drive and view tokens)."""
    scheduler: str | None = None
    workers: int | None = None
    tls_ca: str | None = None
    tls_cert: str | None = None
    tls_key: str | None = None
    dashboard: bool = False
    tokens: tuple[str, ...] = ()
    local: str = "processes"

    def __post_init__(self):
        if self.local not in LOCAL_KINDS:
            raise InputError("local", f"must be one of {', '.join(LOCAL_KINDS)}, got {self.local!r}")
        if self.dashboard and self.in_threads:
            raise InputError("dask-dashboard", "threads have no Dask dashboard: add --local processes")
        given = [name for name in ("tls_ca", "tls_cert", "tls_key") if getattr(self, name)]
        if given and self.scheduler is None:
            raise InputError(given[0].replace("_", "-"), "TLS files are for an existing cluster (--scheduler)")
        if given and len(given) != 3:
            missing = sorted({"tls_ca", "tls_cert", "tls_key"} - set(given))
            raise InputError(missing[0].replace("_", "-"), "give the CA, the certificate and the key together")
        for name in given:
            if not Path(getattr(self, name)).is_file():
                raise InputError(name.replace("_", "-"), f"no such file: {getattr(self, name)}")

    @property
    def in_threads(self) -> bool:
        return self.scheduler is None and self.local == "threads"

    @property
    def workers_or_default(self) -> int:
        """Threads: one per core. Processes: one fewer than the cores, which leaves the paced
        run of `serve` a core of its own."""
        cores = os.cpu_count() or 1
        return self.workers or (cores if self.in_threads else max(1, cores - 1))

    def described(self) -> str:
        if self.scheduler:
            return f"the cluster at {self.scheduler}"
        if self.in_threads:
            return f"{self.workers_or_default} threads of this process"
        return f"a private Dask cluster of {self.workers_or_default} worker processes"


@dataclass
class Workers:
    """Where a study's runs go, as `concurrent.futures` has it: `executor.submit(f, task)` runs
    on a worker and gives a Future; `count` run at once. `client` and `cluster`: Dask's, where
    Dask runs them (None for threads)."""
    executor: concurrent.futures.Executor
    count: int
    client: Any = None
    cluster: Any = None

    def close(self) -> None:
        """Threads: the runs not started are dropped, the running ones end first. Dask: the
        client closes, and the private cluster with it."""
        if self.client is None:
            self.executor.shutdown(wait=True, cancel_futures=True)
            return
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()


def check_private_directory(path: str | Path) -> Path:
    """`path` if it is a real folder (no symbolic link) of this user that nobody else may
    write or read; else InputError naming it (a folder another user could plant code in)."""
    path = Path(path)
    try:
        info = os.lstat(path)
    except OSError as exc:
        raise InputError("scratch", f"the cluster's private folder {path} cannot be read: {exc.strerror}") from None
    if not stat.S_ISDIR(info.st_mode):
        raise InputError("scratch", f"the cluster's private folder {path} is not a folder (a link or a file)")
    if info.st_uid != os.geteuid():
        raise InputError("scratch", f"the cluster's private folder {path} belongs to user {info.st_uid}, not to this one")
    if info.st_mode & 0o077:
        raise InputError("scratch", f"the cluster's private folder {path} is open to others "
                                    f"(mode {stat.S_IMODE(info.st_mode):o}; 700 wanted)")
    return path


def private_scratch() -> Path:
    """A new folder for the cluster's workspace that only this user can reach."""
    return check_private_directory(tempfile.mkdtemp(prefix="shev-dash-dask-"))


def tls_environment(security) -> dict[str, str]:
    """Dask's configuration for the private cluster, as environment variables: encryption
    required, the in-memory certificate pair for every role, the guard preloaded in the
    scheduler, the nannies and the workers, and no HTTP routes on the workers."""
    env = {"DASK_DISTRIBUTED__COMM__REQUIRE_ENCRYPTION": "True",
           "DASK_DISTRIBUTED__COMM__TLS__CA_FILE": security.tls_ca_file,
           "DASK_DISTRIBUTED__WORKER__HTTP__ROUTES": "[]"}
    for role in ("scheduler", "nanny", "worker"):
        env[f"DASK_DISTRIBUTED__{role.upper()}__PRELOAD"] = json.dumps([GUARD_MODULE])
    for role in ("scheduler", "worker", "client"):
        env[f"DASK_DISTRIBUTED__COMM__TLS__{role.upper()}__CERT"] = getattr(security, f"tls_{role}_cert")
        env[f"DASK_DISTRIBUTED__COMM__TLS__{role.upper()}__KEY"] = getattr(security, f"tls_{role}_key")
    return env


@contextlib.contextmanager
def _environment(extra: dict[str, str]):
    """`extra` in os.environ while the cluster's processes are started (they inherit it)."""
    with _ENVIRONMENT_LOCK:
        saved = {key: os.environ.get(key) for key in extra}
        os.environ.update(extra)
        try:
            yield
        finally:
            for key, value in saved.items():
                if value is None:
                    os.environ.pop(key, None)
                else:
                    os.environ[key] = value


CLOSE_GRACE_S = 5.0  # for the cluster's processes to close on SIGTERM before Dask kills what is left


class PrivateCluster:
    """Dask's local cluster of subprocesses and the private folder its processes work in
    (removed when it closes). Closing asks each nanny to close first (SIGTERM, on which
    `dask spec` closes its nanny, and the nanny its worker): Dask's own close kills every
    process of the tree outright, multiprocessing's resource trackers among them, which
    left the nannies' semaphores in /dev/shm for good. The scheduler is left to Dask's
    close, which talks to it."""

    def __init__(self, cluster, scratch: Path):
        self.cluster, self.scratch = cluster, scratch

    def close(self) -> None:
        import psutil
        try:
            nannies = []
            for process in (getattr(worker, "process", None) for worker in self.cluster.workers.values()):
                with contextlib.suppress(psutil.Error, AttributeError, TypeError):
                    nannies.append(psutil.Process(process.pid))
                    nannies[-1].terminate()
            # waited for without reaping (psutil's wait would reap them, and Dask's close, which
            # reaps its own children, then met a process id that no longer exists)
            deadline = time.monotonic() + CLOSE_GRACE_S
            while nannies and time.monotonic() < deadline:
                nannies = [p for p in nannies if _still_running(p)]
                time.sleep(0.05)
            self.cluster.close()
        finally:
            shutil.rmtree(self.scratch, ignore_errors=True)


def _still_running(process) -> bool:
    """Whether a child process has yet to exit (an exited, unreaped one is a zombie)."""
    import psutil
    try:
        return process.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def start_private_cluster(spec: ClusterSpec):
    """A scheduler and `spec.workers` single-threaded worker processes, each in a process of
    its own (so none takes this process's interpreter lock), speaking TLS with a pair made for
    them alone, in a private folder. Returns (PrivateCluster, security) for a Client."""
    import logging

    from distributed import Security
    from distributed.deploy.subprocess import SubprocessCluster
    logging.getLogger("distributed").setLevel(logging.WARNING)
    security = Security.temporary()
    scratch = private_scratch()
    # the cluster's processes log warnings only, as this one does (their start is not news)
    env = tls_environment(security) | {SCRATCH_ENV: str(scratch), "DASK_LOGGING__DISTRIBUTED": "warning"}
    if spec.dashboard:
        if importlib.util.find_spec("bokeh") is None:
            raise InputError("dask-dashboard", "the Dask dashboard draws with bokeh, which is not installed: pip install bokeh")
        if not spec.tokens:
            raise InputError("dask-dashboard", "the Dask dashboard needs a session token to guard it")
        env[GUARD_DASHBOARD_ENV] = json.dumps({"tokens": list(spec.tokens)})
    else:
        env["DASK_DISTRIBUTED__SCHEDULER__HTTP__ROUTES"] = "[]"
    try:
        with _environment(env):
            cluster = SubprocessCluster(host="127.0.0.1", n_workers=spec.workers_or_default, threads_per_worker=1,
                                        dashboard_address="127.0.0.1:0",
                                        scheduler_kwargs={"protocol": "tls", "dashboard": spec.dashboard,
                                                          "scheduler_file": str(scratch / "scheduler.json")},
                                        worker_kwargs={"protocol": "tls"}, security=security)
    except BaseException:
        shutil.rmtree(scratch, ignore_errors=True)
        raise
    return PrivateCluster(cluster, scratch), security


def existing_cluster_security(spec: ClusterSpec):
    """The client's TLS settings for an existing cluster: the files given, else Dask's
    configuration (None)."""
    if not spec.tls_ca:
        return None
    from distributed import Security
    return Security(tls_ca_file=spec.tls_ca, tls_client_cert=spec.tls_cert, tls_client_key=spec.tls_key,
                    require_encryption=True)


def open_workers(spec: ClusterSpec) -> Workers:
    """The workers `spec` names: a pool of threads, or a Dask client (of a private cluster it
    starts, or of an existing one). The studies extra either way: the threads' studies are
    its too (optuna's, Parquet's), and a missing module is said before anything runs."""
    require("studies")
    if spec.in_threads:
        pool = concurrent.futures.ThreadPoolExecutor(spec.workers_or_default, thread_name_prefix="shev-study")
        return Workers(pool, spec.workers_or_default)
    from distributed import Client
    if spec.scheduler:
        client, cluster = Client(spec.scheduler, security=existing_cluster_security(spec)), None
    else:
        cluster, security = start_private_cluster(spec)
        try:
            client = Client(cluster.cluster, security=security)
        except BaseException:
            cluster.close()
            raise
    return Workers(client.get_executor(pure=False), max(1, sum(client.nthreads().values())), client, cluster)


@contextlib.contextmanager
def study_workers(spec: ClusterSpec):
    """`open_workers` for the length of a `with` block: they end with it."""
    workers = open_workers(spec)
    try:
        yield workers
    finally:
        workers.close()


def dashboard_link(workers: Workers | None, spec: ClusterSpec) -> str | None:
    """The Dask dashboard's address, where there is one to visit."""
    if workers is None or workers.client is None or (spec.scheduler is None and not spec.dashboard):
        return None
    return workers.client.dashboard_link

"""Sweeps and calibrations as jobs of the server: submitted at once, run one at a time on a
Dask cluster, followed by status and progress, cancellable, and kept in the data directory.

The workers are `cluster.ClusterSpec`'s: by default a private Dask cluster (scheduler and
workers in processes of their own, started at the first study, so neither takes the
interpreter lock from the dashboard and the rig; one worker fewer than the cores, so the paced
run keeps a core; TLS with a certificate pair of its own, so nobody else can use it), or an
existing one given to `serve --scheduler`, or threads of the server (`serve --local threads`).
This process only drives them, from the jobs thread: each result is a few kilobytes. Workers
left idle for IDLE_CLOSE_S are closed (a private cluster's processes woke a tenth of a core
between studies) and started again by the next study.

Each study is a folder entry under `studies/` named by its id: `<id>.json` (request,
status, progress, result; rewritten atomically), `<id>.parquet` (a sweep's rows, the table
of `sweep.run_sweep`) and `<id>.toml` (a calibration's best vehicle file); the trials of
calibrations live in optuna's SQLite file `studies/optuna.db`, one optuna study per id. A
study that was running when the server stopped reads as `interrupted` afterwards.
"""

from __future__ import annotations

import json
import re
import threading
import time
from pathlib import Path

from sim_core.cache import write_atomically

from .cluster import ClusterSpec, dashboard_link, open_workers
from .jobs import Cancelled, Job, JobQueue

STUDY_PATTERN = r"^[sc][0-9]{5}$"
MAX_QUEUED = 8
IDLE_CLOSE_S = 60.0  # a private cluster with no study this long is closed
PREFIXES = {"sweep": "s", "calibration": "c"}


class StudyJobs:
    def __init__(self, folder: str | Path, cluster: ClusterSpec | None = None):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.cluster = cluster or ClusterSpec()
        self._workers = None
        self._cluster_lock = threading.Lock()
        self._idle_since = time.monotonic()
        self.queue = JobQueue(self._run, PREFIXES, max_queued=MAX_QUEUED, save=self._save, jobs=tuple(self._load()),
                              on_idle=self._close_when_idle, name="shev-studies")

    # ----- requests -----------------------------------------------------------------------------

    def submit(self, kind: str, request: dict, total: int, work: tuple) -> dict:
        """Queue a study: `request` is what it shows, `work` what it runs
        (("sweep", params, spec, variations, strategies, options) or
        ("calibration", params, spec, objective, constraints, dims, options): the car, the
        `RunSpec` and the study's own settings)."""
        return self.queue.submit(kind, request, work, total)

    def get(self, study_id: str) -> dict:
        return self.queue.get(study_id)

    def list(self) -> list[dict]:
        return self.queue.list()

    def cancel(self, study_id: str) -> dict:
        return self.queue.cancel(study_id)

    def table_path(self, study_id: str) -> Path:
        self.get(study_id)
        return self.folder / f"{study_id}.parquet"

    def best_file(self, study_id: str) -> Path:
        self.get(study_id)
        return self.folder / f"{study_id}.toml"

    def optuna_storage(self) -> str:
        return f"sqlite:///{self.folder / 'optuna.db'}"

    def shutdown(self) -> None:
        self.queue.shutdown(30.0)
        self._close_cluster()

    # ----- the record on disk --------------------------------------------------------------------

    def _save(self, study: Job) -> None:
        try:
            write_atomically(self.folder / f"{study.id}.json", json.dumps(study.view(), default=str).encode())
        except OSError:
            pass  # the study goes on; its record is written at the next change

    def _load(self) -> list[Job]:
        paths = [p for p in self.folder.glob("*.json") if re.fullmatch(STUDY_PATTERN, p.stem)]
        studies = []
        for path in sorted(paths, key=lambda p: int(p.stem[1:])):  # in the order they were made
            try:
                data = json.loads(path.read_text())
                study = Job(path.stem, data["kind"], data["request"], None, int(data["total"]))
                study.status, study.done = data["status"], int(data["done"])
                study.error, study.result, study.created = data.get("error"), data.get("result"), data.get("created", 0.0)
            except (OSError, ValueError, KeyError, TypeError):
                continue  # not a study record of ours
            if study.status in ("queued", "running"):
                study.status, study.error = "interrupted", "the server stopped while it waited or ran"
                self._save(study)
            studies.append(study)
        return studies

    # ----- the cluster ---------------------------------------------------------------------------

    def _ensure_workers(self):
        with self._cluster_lock:
            if self._workers is None:
                self._workers = open_workers(self.cluster)
            return self._workers

    def dashboard_link(self) -> str | None:
        """The Dask dashboard, where one was asked for and the cluster is up."""
        return dashboard_link(self._workers, self.cluster)

    def _close_when_idle(self) -> None:
        if self._workers is not None and time.monotonic() - self._idle_since > IDLE_CLOSE_S:
            self._close_cluster()

    def _close_cluster(self) -> None:
        with self._cluster_lock:
            if self._workers is not None:
                try:
                    self._workers.close()
                except Exception:  # a cluster that is already gone has nothing left to close
                    pass
            self._workers = None

    # ----- a study on the jobs' thread --------------------------------------------------------------

    def _run(self, study: Job):
        from .calibrate import calibrate, vehicle_file_text
        from .sweep import run_sweep

        def stop() -> bool:
            return study.cancel_asked or self.queue.closing

        try:
            workers = self._ensure_workers()
            work = study.work
            if work[0] == "sweep":
                _, params, spec, variations, strategies, opt = work
                result = run_sweep(workers, params, spec, variations, strategies, self.folder / f"{study.id}.parquet",
                                   on_row=lambda row, done, total: study.report(done), should_stop=stop, **opt)
            else:
                _, params, spec, objective, constraints, dims, opt = work
                result = calibrate(workers, params, spec, objective, constraints, study.total, self.optuna_storage(), dims,
                                   name=study.id, on_trial=lambda trial: study.report(trial["trials"]), should_stop=stop,
                                   **opt)
                best = result.pop("best_params_full")
                if best is not None:
                    write_atomically(self.folder / f"{study.id}.toml", vehicle_file_text(best).encode())
        finally:
            self._idle_since = time.monotonic()
        if study.cancel_asked:
            raise Cancelled(result)
        return result


def study_rows(jobs: StudyJobs, study_id: str) -> dict:
    """The results of a study as columns of values: a sweep's table, or a calibration's trials
    (number, value, feasibility, parameters and figures)."""
    import math
    view = jobs.get(study_id)
    if view["kind"] == "sweep":
        path = jobs.table_path(study_id)
        if not path.exists():
            return {"columns": [], "rows": []}
        from .sweep import StudyTable
        rows = StudyTable(path).rows
    else:
        import optuna
        try:
            study = optuna.load_study(study_name=study_id, storage=jobs.optuna_storage())
        except KeyError:
            return {"columns": [], "rows": []}
        rows = []
        for t in study.get_trials(deepcopy=False):
            if not t.state.is_finished():
                continue
            rows.append({"trial": t.number, "state": t.state.name.lower(), "value": t.value,
                         "feasible": all(v <= 0 for v in t.constraints.values()) if t.value is not None else False,
                         "error": t.user_attrs.get("error"), **t.params, **t.user_attrs.get("figures", {})})
    columns = list(dict.fromkeys(k for r in rows for k in r))
    clean = [[(v if not isinstance(v, float) or math.isfinite(v) else None) for v in (r.get(c) for c in columns)]
             for r in rows]
    return {"columns": columns, "rows": clean}

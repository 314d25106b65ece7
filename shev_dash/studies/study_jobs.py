"""Sweeps and calibrations as jobs of the server: submitted at once, run one at a time on a
Dask cluster, followed by status and progress, cancellable, and kept in the data directory.

The cluster is Dask's own (`cluster.ClusterSpec`): by default a private cluster (scheduler
and workers in processes of their own, started at the first study, so neither takes the
interpreter lock from the real-time thread; one worker fewer than the cores, so the paced run
keeps a core; TLS with a certificate pair of its own, so nobody else can use it), or an
existing one given to `serve --scheduler`. This process only drives it, from the jobs thread:
each result is a few kilobytes.

Each study is a folder entry under `studies/` named by its id: `<id>.json` (request,
status, progress, result; rewritten atomically), `<id>.parquet` (a sweep's rows, the table
of `sweep.run_sweep`) and `<id>.toml` (a calibration's best vehicle file); the trials of
calibrations live in optuna's SQLite file `studies/optuna.db`, one optuna study per id. A
study that was running when the server stopped reads as `interrupted` afterwards.
"""

from __future__ import annotations

import itertools
import json
import re
import threading
import time
from collections import OrderedDict
from pathlib import Path

from sim_core.cache import write_atomically
from sim_core.errors import InputError

from .cluster import ClusterSpec, connect, dashboard_link

STUDY_PATTERN = r"^[sc][0-9]{5}$"
MAX_QUEUED = 8
FINISHED = ("done", "failed", "cancelled", "interrupted")


class StudyQueueFull(Exception):
    """No room for another study (the API answers 429)."""


class Study:
    __slots__ = ("id", "kind", "status", "done", "total", "error", "result", "request", "created", "cancel")

    def __init__(self, study_id: str, kind: str, request: dict, total: int):
        self.id, self.kind, self.request, self.total = study_id, kind, request, total
        self.status, self.done, self.error, self.result = "queued", 0, None, None
        self.created = time.time()
        self.cancel = False

    def view(self) -> dict:
        return {"id": self.id, "kind": self.kind, "status": self.status, "progress": self.done / self.total if self.total else 0.0,
                "done": self.done, "total": self.total, "error": self.error, "request": self.request,
                "result": self.result, "created": self.created}


class StudyJobs:
    def __init__(self, folder: str | Path, cluster: ClusterSpec | None = None):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.cluster = cluster or ClusterSpec()
        self._studies: OrderedDict[str, Study] = OrderedDict()
        self._work: dict[str, tuple] = {}
        self._queue: list[Study] = []
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._closing = False
        self._client = self._cluster = None
        self._load()
        numbers = [int(s.id[1:]) for s in self._studies.values()]
        self._ids = itertools.count(max(numbers, default=0) + 1)
        self._thread = threading.Thread(target=self._serve, name="shev-studies", daemon=True)
        self._thread.start()

    # ----- requests -----------------------------------------------------------------------------

    def submit(self, kind: str, request: dict, total: int, work: tuple) -> dict:
        """Queue a study: `request` is what it shows, `work` what it runs
        (("sweep", params, cycle, variations, strategies, options) or
        ("calibration", params, cycle, strategy, objective, constraints, dims, options))."""
        with self._lock:
            if self._closing:
                raise StudyQueueFull("the server is shutting down")
            if len(self._queue) >= MAX_QUEUED:
                raise StudyQueueFull(f"{len(self._queue)} studies are waiting already (at most {MAX_QUEUED})")
            study = Study(f"{kind[0]}{next(self._ids):05d}", kind, request, total)
            self._studies[study.id] = study
            self._work[study.id] = work
            self._queue.append(study)
            self._save(study)
        self._wake.set()
        return study.view()

    def get(self, study_id: str) -> dict:
        with self._lock:
            return self._find(study_id).view()

    def list(self) -> list[dict]:
        with self._lock:
            return [s.view() for s in reversed(self._studies.values())]

    def cancel(self, study_id: str) -> dict:
        with self._lock:
            study = self._find(study_id)
            if study.status == "queued":
                self._queue.remove(study)
                study.status = "cancelled"
                self._save(study)
            elif study.status == "running":
                study.cancel = True
            return study.view()

    def table_path(self, study_id: str) -> Path:
        with self._lock:
            self._find(study_id)
        return self.folder / f"{study_id}.parquet"

    def best_file(self, study_id: str) -> Path:
        with self._lock:
            self._find(study_id)
        return self.folder / f"{study_id}.toml"

    def optuna_storage(self) -> str:
        return f"sqlite:///{self.folder / 'optuna.db'}"

    def shutdown(self) -> None:
        with self._lock:
            self._closing = True
            for study in self._queue:
                study.status = "cancelled"
                self._save(study)
            self._queue.clear()
            for study in self._studies.values():
                if study.status == "running":
                    study.cancel = True
        self._wake.set()
        self._thread.join(30.0)

    def _find(self, study_id: str) -> Study:
        if not isinstance(study_id, str) or not re.fullmatch(STUDY_PATTERN, study_id) or study_id not in self._studies:
            raise KeyError(study_id)
        return self._studies[study_id]

    # ----- the record on disk --------------------------------------------------------------------

    def _save(self, study: Study) -> None:
        try:
            write_atomically(self.folder / f"{study.id}.json", json.dumps(study.view(), default=str).encode())
        except OSError:
            pass  # the study goes on; its record is written at the next change

    def _load(self) -> None:
        paths = [p for p in self.folder.glob("*.json") if re.fullmatch(STUDY_PATTERN, p.stem)]
        for path in sorted(paths, key=lambda p: int(p.stem[1:])):  # in the order they were made
            try:
                data = json.loads(path.read_text())
                study = Study(path.stem, data["kind"], data["request"], int(data["total"]))
                study.status, study.done = data["status"], int(data["done"])
                study.error, study.result, study.created = data.get("error"), data.get("result"), data.get("created", 0.0)
            except (OSError, ValueError, KeyError, TypeError):
                continue  # not a study record of ours
            if study.status in ("queued", "running"):
                study.status, study.error = "interrupted", "the server stopped while it waited or ran"
                self._save(study)
            self._studies[study.id] = study

    # ----- the jobs thread -----------------------------------------------------------------------

    def _serve(self) -> None:
        try:
            while True:
                with self._lock:
                    if self._closing:
                        return
                    study = self._queue.pop(0) if self._queue else None
                    if study is not None:
                        study.status = "running"
                        self._save(study)
                if study is None:
                    self._wake.wait(0.5)
                    self._wake.clear()
                    continue
                self._run(study, self._work.pop(study.id))
        finally:
            self._close_cluster()

    def _ensure_client(self):
        if self._client is None:
            self._client, self._cluster = connect(self.cluster)
        return self._client

    def dashboard_link(self) -> str | None:
        """The Dask dashboard, where one was asked for and the cluster is up."""
        return dashboard_link(self._client, self.cluster)

    def _close_cluster(self) -> None:
        for thing in (self._client, self._cluster):
            if thing is not None:
                try:
                    thing.close()
                except Exception:  # a cluster that is already gone has nothing left to close
                    pass
        self._client = self._cluster = None

    def _run(self, study: Study, work: tuple) -> None:
        from .calibrate import calibrate, vehicle_file_text
        from .sweep import run_sweep

        def stop() -> bool:
            return study.cancel or self._closing

        def note(done: int) -> None:
            with self._lock:
                study.done = done
                self._save(study)

        try:
            client = self._ensure_client()
            if work[0] == "sweep":
                _, params, cycle, variations, strategies, opt = work
                result = run_sweep(client, params, cycle, variations, strategies, self.folder / f"{study.id}.parquet",
                                   on_row=lambda row, done, total: note(done), should_stop=stop, **opt)
            else:
                _, params, cycle, strategy, objective, constraints, dims, opt = work
                result = calibrate(client, params, cycle, strategy, objective, constraints, study.total,
                                   self.optuna_storage(), dims, name=study.id,
                                   on_trial=lambda trial: note(trial["trials"]), should_stop=stop, **opt)
                best = result.pop("best_params_full")
                if best is not None:
                    write_atomically(self.folder / f"{study.id}.toml", vehicle_file_text(best).encode())
            status, error = ("cancelled", "cancelled") if study.cancel else ("done", None)
        except InputError as exc:
            result, status, error = None, "failed", str(exc)
        except Exception as exc:  # the cluster or a run failed as a whole: the study says why
            result, status, error = None, "failed", f"{type(exc).__name__}: {exc}"
        with self._lock:
            study.status, study.error, study.result = status, error, result
            self._save(study)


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

"""Run history on disk: one folder per run and an SQLite index.

A run's folder holds its journal (`log.arrows`, appended every second while it records, see
`export`), its events (`events.jsonl`, appended) and `run.json` (summary, parameters, status;
replaced atomically). The index survives restarts: a run still "running" at start-up became
"interrupted" and keeps everything its journal holds. Exports (CSV, Parquet, MF4) are built
from the journal on request, once per state of the journal, under the run's lock: concurrent
downloads share one conversion, and a deletion waits for it.
"""

from __future__ import annotations

import contextlib
import json
import re
import shutil
import sqlite3
import threading
import time
from collections import deque
from pathlib import Path

from sim_core.errors import InputError

from .export import FORMATS, load_writer_libraries, write_text_atomic

RUN_ID = re.compile(r"[0-9]{8}-[0-9]{6}-[0-9]{3}")
JOURNAL = "log.arrows"
EVENTS = "events.jsonl"
SIDECAR = "run.json"
EXPORTS = "exports"
COLUMNS = ("id", "started_at", "ended_at", "status", "reason", "kind", "cycle", "strategy", "driver", "sim_time_s",
           "fuel_g", "fuel_l_per_100km", "fuel_corrected_l_per_100km", "distance_km", "soc_initial", "soc_final",
           "soc_min", "soc_max", "optimum_fuel_g", "gap_to_optimum_pct")
ACTIVE = ("queued", "running", "paused")
RECENT_EVENTS = 1000


class DataDirError(InputError):
    """The data directory cannot be used (the message says why and what to do)."""


def check_run_id(run_id) -> str:
    if not isinstance(run_id, str) or not RUN_ID.fullmatch(run_id):
        raise InputError("run_id", f"not a run id: {run_id!r}")
    return run_id


class RunStore:
    def __init__(self, data_dir: str | Path):
        self.root = Path(data_dir)
        try:
            (self.root / "runs").mkdir(parents=True, exist_ok=True)
            probe = self.root / ".write-test"
            probe.write_text("")
            probe.unlink()
            self._db = sqlite3.connect(self.root / "runs.sqlite", check_same_thread=False)
            with self._db:
                self._db.execute(f"CREATE TABLE IF NOT EXISTS runs ({', '.join(c + (' TEXT PRIMARY KEY' if c == 'id' else '') for c in COLUMNS)})")
                known = {row[1] for row in self._db.execute("PRAGMA table_info(runs)")}
                for column in COLUMNS:
                    if column not in known:  # an index written by an earlier version
                        self._db.execute(f"ALTER TABLE runs ADD COLUMN {column}")
                self._db.execute("UPDATE runs SET status = 'interrupted', reason = 'the program stopped during the run' "
                                 f"WHERE status IN ({', '.join('?' * len(ACTIVE))})", ACTIVE)
        except (OSError, sqlite3.Error) as exc:
            raise DataDirError("data-dir", f"cannot write to {self.root}: {getattr(exc, 'strerror', None) or exc}; "
                                           "choose another folder with --data-dir") from None
        load_writer_libraries()
        self._lock = threading.Lock()
        self._run_locks: dict[str, threading.Lock] = {}
        self._protected: set[str] = set()

    # ----- paths and locks ------------------------------------------------------------------

    def folder(self, run_id: str) -> Path:
        return self.root / "runs" / check_run_id(run_id)

    def journal(self, run_id: str) -> Path:
        return self.folder(run_id) / JOURNAL

    def run_lock(self, run_id: str) -> threading.Lock:
        with self._lock:
            return self._run_locks.setdefault(check_run_id(run_id), threading.Lock())

    @contextlib.contextmanager
    def protected(self, run_id: str):
        """While the block runs, the run cannot be deleted (it is being recorded)."""
        with self._lock:
            self._protected.add(run_id)
        try:
            yield
        finally:
            with self._lock:
                self._protected.discard(run_id)

    # ----- writing ----------------------------------------------------------------------------

    def new_run(self, cycle: str | None, strategy: str, driver: str, kind: str = "live", status: str = "running") -> str:
        with self._lock:
            while True:
                now = time.time()
                run_id = time.strftime("%Y%m%d-%H%M%S", time.localtime(now)) + f"-{int(now * 1000) % 1000:03d}"
                try:
                    (self.root / "runs" / run_id).mkdir()
                    break
                except FileExistsError:
                    time.sleep(0.002)
            with self._db:
                self._db.execute("INSERT INTO runs (id, started_at, status, kind, cycle, strategy, driver) VALUES (?, ?, ?, ?, ?, ?, ?)",
                                 (run_id, time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(now)), status, kind, cycle, strategy, driver))
        return run_id

    def append_events(self, run_id: str, events: list[dict]) -> None:
        if events:
            with open(self.folder(run_id) / EVENTS, "a") as f:
                f.write("".join(json.dumps(e, default=str) + "\n" for e in events))

    def save_summary(self, run_id: str, summary: dict, status: str, reason: str = "", signals: list | None = None,
                     rows: int | None = None) -> None:
        """Write `run.json` (atomically) and update the index."""
        meta = {"summary": {k: v for k, v in summary.items() if k != "params"}, "params": summary.get("params"),
                "status": status, "reason": reason, "signals": signals, "samples": rows}
        write_text_atomic(self.folder(run_id) / SIDECAR, json.dumps(meta, indent=1, default=str))
        values = {k: summary[k] for k in COLUMNS if k in summary and k not in ("id", "status", "reason")}
        self.set_status(run_id, status, reason, **values)

    def set_status(self, run_id: str, status: str, reason: str = "", **values) -> None:
        values.update(status=status, reason=reason,
                      ended_at=time.strftime("%Y-%m-%dT%H:%M:%S") if status not in ACTIVE else None)
        with self._lock, self._db:
            self._db.execute(f"UPDATE runs SET {', '.join(f'{k} = ?' for k in values)} WHERE id = ?", (*values.values(), run_id))

    # ----- reading ----------------------------------------------------------------------------

    def list(self) -> list[dict]:
        with self._lock:
            rows = self._db.execute(f"SELECT {', '.join(COLUMNS)} FROM runs ORDER BY id DESC").fetchall()
        return [dict(zip(COLUMNS, r)) for r in rows]

    def row(self, run_id: str) -> dict:
        check_run_id(run_id)
        with self._lock:
            row = self._db.execute(f"SELECT {', '.join(COLUMNS)} FROM runs WHERE id = ?", (run_id,)).fetchone()
        if row is None:
            raise KeyError(run_id)
        return dict(zip(COLUMNS, row))

    def get(self, run_id: str) -> dict:
        """The index row, with the summary, parameters and events from the run's folder."""
        out = self.row(run_id)
        folder = self.folder(run_id)
        with contextlib.suppress(FileNotFoundError, json.JSONDecodeError):
            data = json.loads((folder / SIDECAR).read_text())
            out.update(summary=data.get("summary"), params=data.get("params"))
        out["events"], out["event_count"] = self.events(run_id)
        return out

    def events(self, run_id: str, last: int = RECENT_EVENTS) -> tuple[list[dict], int]:
        """The last `last` events of a run and how many it has (a day of manual driving logs
        a hundred pedal events a second)."""
        kept: deque = deque(maxlen=last)
        count = 0
        with contextlib.suppress(FileNotFoundError), open(self.folder(run_id) / EVENTS) as f:
            for line in f:
                count += 1
                kept.append(line)
        events = []
        for line in kept:
            with contextlib.suppress(json.JSONDecodeError):  # a line cut short by a crash
                events.append(json.loads(line))
        return events, count

    def export_file(self, run_id: str, fmt: str, convert) -> Path:
        """The run's log in `fmt`, built by `convert(journal, fmt, target)` from the journal as
        it stands now (once per journal state: concurrent callers share one build)."""
        if fmt not in FORMATS.values():
            raise InputError("format", f"must be one of {', '.join(sorted(FORMATS.values()))}, got {fmt!r}")
        with self.run_lock(run_id):
            self.row(run_id)
            journal = self.journal(run_id)
            try:
                size = journal.stat().st_size
            except FileNotFoundError:
                raise KeyError(run_id) from None
            exports = self.folder(run_id) / EXPORTS
            target = exports / f"log-{size}.{fmt}"
            if not target.exists():
                exports.mkdir(exist_ok=True)
                convert(journal, fmt, target)
                for stale in exports.glob(f"log-*.{fmt}"):
                    if stale != target:
                        stale.unlink(missing_ok=True)
            return target

    def delete(self, run_id: str) -> None:
        with self.run_lock(run_id):
            self.row(run_id)
            with self._lock:
                if run_id in self._protected:
                    raise InputError("run_id", f"run {run_id} is still recording; stop it first")
            shutil.rmtree(self.folder(run_id), ignore_errors=True)
            with self._lock, self._db:
                self._db.execute("DELETE FROM runs WHERE id = ?", (run_id,))

"""Run history on disk: one folder per run (log, sidecar) and an SQLite index.

The index survives restarts. A run's Parquet log is checkpointed while it runs, so a run cut
short by a crash is still listed (status "running" at start-up becomes "interrupted") with
everything it had recorded up to its last checkpoint.
"""

from __future__ import annotations

import json
import re
import shutil
import sqlite3
import threading
import time
from pathlib import Path

from sim_core.errors import InputError
from sim_core.history import FrozenHistory, Signal

from .export import WRITERS, load_writer_libraries, sidecar, write_atomic

RUN_ID = re.compile(r"^[0-9]{8}-[0-9]{6}-[0-9]{3}$")
COLUMNS = ("id", "started_at", "ended_at", "status", "reason", "cycle", "strategy", "driver", "sim_time_s",
           "fuel_g", "fuel_l_per_100km", "distance_km", "soc_initial", "soc_final", "soc_min", "soc_max")


def load_log(path: Path) -> FrozenHistory:
    """A log read back from Parquet, in the shape the exporters take (as a History's copy)."""
    import pyarrow.parquet as pq
    table = pq.read_table(path)
    signals = tuple(Signal(f.name, (f.metadata or {}).get(b"unit", b"").decode(),
                           (f.metadata or {}).get(b"description", b"").decode(), None) for f in table.schema)
    columns = {name: table.column(name).to_pylist() for name in table.column_names}
    meta = json.loads((table.schema.metadata or {}).get(b"shev_dash", b"{}"))
    return FrozenHistory(signals, columns, meta.get("raster_s"))


class RunStore:
    def __init__(self, data_dir: str | Path):
        self.root = Path(data_dir)
        (self.root / "runs").mkdir(parents=True, exist_ok=True)
        load_writer_libraries()
        self._lock = threading.Lock()
        self._db = sqlite3.connect(self.root / "runs.sqlite", check_same_thread=False)
        with self._lock, self._db:
            self._db.execute(f"CREATE TABLE IF NOT EXISTS runs ({', '.join(c + (' TEXT PRIMARY KEY' if c == 'id' else '') for c in COLUMNS)})")
            self._db.execute("UPDATE runs SET status = 'interrupted', reason = 'the program stopped during the run' WHERE status = 'running'")

    def folder(self, run_id: str) -> Path:
        if not isinstance(run_id, str) or not RUN_ID.match(run_id):
            raise InputError("run_id", f"not a run id: {run_id!r}")
        return self.root / "runs" / run_id

    def new_run(self, cycle: str | None, strategy: str, driver: str) -> str:
        with self._lock:
            while True:
                now = time.time()
                run_id = time.strftime("%Y%m%d-%H%M%S", time.localtime(now)) + f"-{int(now * 1000) % 1000:03d}"
                if not (self.root / "runs" / run_id).exists():
                    break
                time.sleep(0.002)
            (self.root / "runs" / run_id).mkdir()
            with self._db:
                self._db.execute("INSERT INTO runs (id, started_at, status, cycle, strategy, driver) VALUES (?, ?, 'running', ?, ?, ?)",
                                 (run_id, time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(now)), cycle, strategy, driver))
        return run_id

    def save(self, run_id: str, history, summary: dict, events: list, status: str, reason: str = "") -> None:
        """Write the log so far (Parquet, atomically) and its sidecar; update the index."""
        folder = self.folder(run_id)
        meta = sidecar(history, summary, events)
        write_atomic("parquet", folder / "log.parquet", history, {k: meta[k] for k in ("software", "raster_s", "samples")})
        meta.update(status=status, reason=reason)
        (folder / "run.json").write_text(json.dumps(meta, indent=1, default=str))
        values = {k: summary.get(k) for k in COLUMNS if k in summary}
        values.update(status=status, reason=reason,
                      ended_at=time.strftime("%Y-%m-%dT%H:%M:%S") if status != "running" else None)
        with self._lock, self._db:
            self._db.execute(f"UPDATE runs SET {', '.join(f'{k} = ?' for k in values)} WHERE id = ?", (*values.values(), run_id))

    def list(self) -> list[dict]:
        with self._lock:
            rows = self._db.execute(f"SELECT {', '.join(COLUMNS)} FROM runs ORDER BY id DESC").fetchall()
        return [dict(zip(COLUMNS, r)) for r in rows]

    def get(self, run_id: str) -> dict:
        folder = self.folder(run_id)
        with self._lock:
            row = self._db.execute(f"SELECT {', '.join(COLUMNS)} FROM runs WHERE id = ?", (run_id,)).fetchone()
        if row is None:
            raise KeyError(run_id)
        out = dict(zip(COLUMNS, row))
        meta = folder / "run.json"
        if meta.exists():
            data = json.loads(meta.read_text())
            out.update(summary=data.get("summary"), params=data.get("params"), events=data.get("events"))
        return out

    def log_file(self, run_id: str, fmt: str) -> Path:
        """The run's log in `fmt` (csv, parquet, mf4), converted from Parquet on first request."""
        if fmt not in WRITERS:
            raise InputError("format", f"must be one of {', '.join(sorted(WRITERS))}, got {fmt!r}")
        self.get(run_id)
        folder = self.folder(run_id)
        source = folder / "log.parquet"
        if not source.exists():
            raise KeyError(run_id)
        target = folder / f"log.{fmt}"
        if fmt != "parquet" and (not target.exists() or target.stat().st_mtime < source.stat().st_mtime):
            write_atomic(fmt, target, load_log(source), {})
        return target

    def delete(self, run_id: str) -> None:
        row = self.get(run_id)
        if row["status"] == "running":
            raise InputError("run_id", f"run {run_id} is still running; stop it first")
        shutil.rmtree(self.folder(run_id), ignore_errors=True)
        with self._lock, self._db:
            self._db.execute("DELETE FROM runs WHERE id = ?", (run_id,))



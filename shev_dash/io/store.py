"""Run history on disk: one folder per run and an SQLite index.

A run's folder holds its journal (`log.arrows`, appended every second while it records, see
`export`), its events (`events.jsonl`, appended) and `run.json` (summary, parameters, status;
replaced atomically). The index survives restarts: a run still "running" at start-up became
"interrupted" and keeps everything its journal holds. Exports (CSV, Parquet, MF4) are built
from the journal on request, once per state of the journal, under the run's lock: concurrent
downloads share one conversion, and a deletion waits for it.

A full disk: the data directory keeps a small reserve (`.reserve`, RESERVE_BYTES) that is
given up when the index has no room for an update, so the update that says a run failed, and
why, is written when the disk fills, and reads so after a restart; the reserve is taken back
once the disk has room again. An update the disk still refuses is kept in memory, shown by
every read at once, and written when the disk takes it again. A new run is refused
(`DiskFull`, HTTP 507) while the disk is full. An
export the data directory has no room for is built in a scratch directory instead (RAM-backed
where the machine has one) and removed once it is opened: what was recorded is still served.
An export is handed over open (`open_export`): a deletion or a newer export cannot take it
from a download under way.
The data directory is this user's only (0700): a new one is made so, and one that others may
write is refused (`_claim_root`).
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import shutil
import sqlite3
import tempfile
import threading
import time
from collections import deque
from pathlib import Path
from typing import BinaryIO

from sim_core.errors import InputError

from .export import CALCULATED_FILE, EVENTS_FILE, FORMATS, load_writer_libraries, write_text_atomic

RUN_ID = re.compile(r"[0-9]{8}-[0-9]{6}-[0-9]{3}")
JOURNAL = "log.arrows"
EVENTS = EVENTS_FILE
SIDECAR = "run.json"
EXPORTS = "exports"
QUALITY_COLUMNS = ("iwr_pct", "er_pct", "rmsse_kmh", "tolerance_violations")  # of the summary's drive_quality
COLUMNS = ("id", "started_at", "ended_at", "status", "reason", "kind", "cycle", "strategy", "driver", "sim_time_s",
           "fuel_g", "fuel_l_per_100km", "fuel_corrected_l_per_100km", "distance_km", "soc_initial", "soc_final",
           "soc_min", "soc_max", "optimum_fuel_g", "gap_to_optimum_pct") + QUALITY_COLUMNS
ACTIVE = ("queued", "running", "paused")
RECENT_EVENTS = 1000


MIN_FREE_BYTES = 1_000_000  # below this the disk counts as full: no new run starts
RESERVE = ".reserve"
RESERVE_BYTES = 512 * 1024  # room for the index's updates (and their journal) on a full disk
SCRATCH_DIRS = ("/dev/shm",)  # then tempfile's own


class DataDirError(InputError):
    """The data directory cannot be used (the message says why and what to do)."""


class DiskFull(InputError):
    """The data directory's disk has no room (the API answers 507)."""


def disk_full(exc: BaseException) -> bool:
    """Whether `exc` says the disk (or the user's quota) is full."""
    if isinstance(exc, OSError):
        return exc.errno in (errno.ENOSPC, errno.EDQUOT)
    return isinstance(exc, sqlite3.OperationalError) and "full" in str(exc)


def check_run_id(run_id) -> str:
    if not isinstance(run_id, str) or not RUN_ID.fullmatch(run_id):
        raise InputError("run_id", f"not a run id: {run_id!r}")
    return run_id


class RunStore:
    def __init__(self, data_dir: str | Path, read_only: bool = False, recover: bool = True):
        """`read_only`: a reader of another process's store (a report, an export): it opens the
        index as it is, writes nothing, and needs no room on the disk. `recover`: mark the
        runs a stopped program left running as interrupted (not for a second process of the
        same server, the real-time board, whose parent's jobs are running)."""
        self.root = Path(data_dir)
        self._lock = threading.Lock()
        self._run_locks: dict[str, threading.Lock] = {}
        self._protected: set[str] = set()
        self._pending: dict[str, dict] = {}  # index updates the disk refused, by run
        if read_only:
            try:
                self._db = sqlite3.connect(f"{(self.root / 'runs.sqlite').absolute().as_uri()}?mode=ro", uri=True,
                                           check_same_thread=False)
                self._db.execute("SELECT id FROM runs LIMIT 1")
            except sqlite3.Error as exc:
                raise DataDirError("data-dir", f"no run index in {self.root} ({exc}): is it a shev-dash data directory?") from None
            return
        try:
            self._claim_root()
            (self.root / "runs").mkdir(mode=0o700, exist_ok=True)
            probe = self.root / ".write-test"
            probe.write_text("")
            probe.unlink()
            self._db = sqlite3.connect(self.root / "runs.sqlite", check_same_thread=False)
            (self.root / "runs.sqlite").chmod(0o600)
            with self._db:
                columns = ", ".join(c + (" TEXT PRIMARY KEY" if c == "id" else "") for c in COLUMNS)
                self._db.execute(f"CREATE TABLE IF NOT EXISTS runs ({columns})")
                known = {row[1] for row in self._db.execute("PRAGMA table_info(runs)")}
                for column in COLUMNS:
                    if column not in known:  # an index written by an earlier version
                        self._db.execute(f"ALTER TABLE runs ADD COLUMN {column}")
                if recover:
                    self._db.execute("UPDATE runs SET status = 'interrupted', reason = 'the program stopped during the run' "
                                     f"WHERE status IN ({', '.join('?' * len(ACTIVE))})", ACTIVE)
        except (OSError, sqlite3.Error) as exc:
            raise DataDirError("data-dir", f"cannot write to {self.root}: {getattr(exc, 'strerror', None) or exc}; "
                                           "choose another folder with --data-dir") from None
        self._take_reserve()
        load_writer_libraries()

    def _claim_root(self) -> None:
        """The data directory, made 0700 if it is new. One that exists must be this user's
        and closed to other users' writes (its `strategies/` folder is loaded as code); it is
        made 0700 only if it is a data directory of the rig's own (one made by an earlier
        version was 0755), never a folder the rig did not make."""
        import stat
        try:
            self.root.mkdir(mode=0o700, parents=True)
            return
        except FileExistsError:
            pass
        info = os.stat(self.root)
        if not stat.S_ISDIR(info.st_mode):
            raise DataDirError("data-dir", f"{self.root} is not a folder; choose another with --data-dir")
        if info.st_uid != os.geteuid():
            raise DataDirError("data-dir", f"{self.root} belongs to user {info.st_uid}, not to this one; "
                                           "choose a folder of your own with --data-dir")
        mode = stat.S_IMODE(info.st_mode)
        if mode & 0o022:
            raise DataDirError("data-dir", f"{self.root} is writable by other users (mode {mode:o}): they could change "
                                           "its runs or plant code in it; use a folder only you can write "
                                           f"(chmod 700 {self.root}) or choose another with --data-dir")
        if mode & 0o077 and (self.root / "runs.sqlite").exists():
            self.root.chmod(0o700)  # the rig's own: other users read no run

    # ----- the reserve for a full disk ------------------------------------------------------

    def _take_reserve(self) -> None:
        """Make the reserve where it is missing and the disk has room for it and for a run."""
        path = self.root / RESERVE
        tmp = path.with_name(f"{RESERVE}.{os.getpid()}")
        try:
            if path.exists() or self._free_bytes() < RESERVE_BYTES + MIN_FREE_BYTES:
                return
            with open(tmp, "wb") as f:
                f.write(b"\0" * RESERVE_BYTES)
            os.replace(tmp, path)
        except OSError:
            with contextlib.suppress(OSError):
                tmp.unlink()

    def _give_up_reserve(self) -> bool:
        """Free the reserve for the index (True if there was one to free)."""
        try:
            (self.root / RESERVE).unlink()
            return True
        except OSError:
            return False

    def _free_bytes(self) -> int:
        try:
            st = os.statvfs(self.root)
        except OSError:
            return 1 << 62
        return st.f_bavail * st.f_frsize

    def check_space(self) -> None:
        """DiskFull when the data directory's disk has no room for a new run (the reserve
        taken back first where there is room for it)."""
        self._take_reserve()
        free = self._free_bytes()
        if free < MIN_FREE_BYTES:
            raise DiskFull("disk", f"the disk of {self.root} is full ({free} bytes free): free some space, "
                                   "then start again (what was recorded is kept)")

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
        self.check_space()
        with self._lock:
            while True:
                now = time.time()
                run_id = time.strftime("%Y%m%d-%H%M%S", time.localtime(now)) + f"-{int(now * 1000) % 1000:03d}"
                try:
                    (self.root / "runs" / run_id).mkdir()
                    break
                except FileExistsError:
                    time.sleep(0.002)
            try:
                with self._db:
                    self._db.execute("INSERT INTO runs (id, started_at, status, kind, cycle, strategy, driver) "
                                     "VALUES (?, ?, ?, ?, ?, ?, ?)",
                                     (run_id, time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(now)), status, kind, cycle,
                                      strategy, driver))
            except sqlite3.Error as exc:
                shutil.rmtree(self.root / "runs" / run_id, ignore_errors=True)
                if disk_full(exc):
                    raise DiskFull("disk", f"the disk of {self.root} is full: free some space, then start again") from None
                raise
        return run_id

    def keep_calculated(self, run_id: str, definitions: list[dict]) -> None:
        """The calculated signals a run started with, kept beside its journal (its exports
        compute them from it)."""
        if definitions:
            write_text_atomic(self.folder(run_id) / CALCULATED_FILE, json.dumps(definitions, indent=1))

    def append_events(self, run_id: str, events: list[dict]) -> None:
        if events:
            with open(self.folder(run_id) / EVENTS, "a") as f:
                f.write("".join(json.dumps(e, default=str) + "\n" for e in events))

    def save_summary(self, run_id: str, summary: dict, status: str, reason: str = "", signals: list | None = None,
                     rows: int | None = None) -> None:
        """Write `run.json` (atomically) and update the index: the index even where the disk
        refuses `run.json` (then the OSError follows)."""
        meta = {"summary": {k: v for k, v in summary.items() if k != "params"}, "params": summary.get("params"),
                "status": status, "reason": reason, "signals": signals, "samples": rows}
        values = {k: summary[k] for k in COLUMNS if k in summary and k not in ("id", "status", "reason")}
        values.update({k: v for k, v in (summary.get("drive_quality") or {}).items() if k in QUALITY_COLUMNS})
        try:
            write_text_atomic(self.folder(run_id) / SIDECAR, json.dumps(meta, indent=1, default=str))
        finally:
            self.set_status(run_id, status, reason, **values)

    def set_status(self, run_id: str, status: str, reason: str = "", **values) -> None:
        """Update the run's index row; one the disk refuses is kept and shown until it is written."""
        values.update(status=status, reason=reason,
                      ended_at=time.strftime("%Y-%m-%dT%H:%M:%S") if status not in ACTIVE else None)
        with self._lock:
            self._pending.setdefault(run_id, {}).update(values)
            self._write_pending()

    def _write_pending(self) -> None:
        """Write the kept index updates (under the lock), with the reserve's room if the disk
        has no other; those the disk still refuses stay kept."""
        for run_id, values in list(self._pending.items()):
            for attempt in (1, 2):
                try:
                    with self._db:
                        self._db.execute(f"UPDATE runs SET {', '.join(f'{k} = ?' for k in values)} WHERE id = ?",
                                         (*values.values(), run_id))
                    break
                except sqlite3.Error as exc:
                    if not disk_full(exc):
                        raise
                    if attempt == 2 or not self._give_up_reserve():
                        return
            del self._pending[run_id]

    # ----- reading ----------------------------------------------------------------------------

    def _rows(self, where: str = "", args: tuple = ()) -> list[dict]:
        with self._lock:
            if self._pending:
                self._write_pending()
            rows = [dict(zip(COLUMNS, r)) for r in
                    self._db.execute(f"SELECT {', '.join(COLUMNS)} FROM runs {where} ORDER BY id DESC", args).fetchall()]
            for row in rows:
                row.update(self._pending.get(row["id"], {}))
        return rows

    def list(self) -> list[dict]:
        return self._rows()

    def row(self, run_id: str) -> dict:
        check_run_id(run_id)
        rows = self._rows("WHERE id = ?", (run_id,))
        if not rows:
            raise KeyError(run_id)
        return rows[0]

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

    def open_export(self, run_id: str, fmt: str, convert) -> BinaryIO:
        """The run's log in `fmt`, open for reading: built by `convert(journal, fmt, target)`
        from the journal as it stands now (once per journal state: concurrent callers share
        one build), and opened before the run's lock is let go, so a deletion or a newer
        export that follows cannot take it from a download under way (an open file stays
        whole after its name is gone). One built outside a full data directory is removed
        once opened."""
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
            try:  # its events go into the export too: a bookmark after the end makes a new one
                events = (self.folder(run_id) / EVENTS).stat().st_size
            except FileNotFoundError:
                events = 0
            target = exports / f"log-{size}-{events}.{fmt}"
            if not target.exists():
                try:
                    exports.mkdir(exist_ok=True)
                    convert(journal, fmt, target)
                except OSError as exc:
                    if not disk_full(exc):
                        raise
                    scratch = self._scratch_export(journal, fmt, convert)
                    try:
                        return open(scratch, "rb")
                    finally:
                        shutil.rmtree(scratch.parent, ignore_errors=True)
                for stale in exports.glob(f"log-*.{fmt}"):
                    if stale != target:
                        stale.unlink(missing_ok=True)
            return open(target, "rb")

    @staticmethod
    def _scratch_export(journal: Path, fmt: str, convert) -> Path:
        """The export built outside the full data directory; the caller removes it once opened."""
        for folder in (*SCRATCH_DIRS, tempfile.gettempdir()):
            if not os.access(folder, os.W_OK):
                continue
            target = Path(tempfile.mkdtemp(prefix="shev-export-", dir=folder)) / f"log.{fmt}"
            try:
                convert(journal, fmt, target)
                return target
            except OSError as exc:
                shutil.rmtree(target.parent, ignore_errors=True)
                if not disk_full(exc):
                    raise
        raise DiskFull("disk", "no disk has room to build this export: free some space and ask again")

    def delete(self, run_id: str) -> None:
        with self.run_lock(run_id):
            self.row(run_id)
            with self._lock:
                if run_id in self._protected:
                    raise InputError("run_id", f"run {run_id} is still recording; stop it first")
            shutil.rmtree(self.folder(run_id), ignore_errors=True)
            with self._lock, self._db:
                self._db.execute("DELETE FROM runs WHERE id = ?", (run_id,))
                self._pending.pop(run_id, None)

"""The log writer of a live run: streams the recorder's blocks, the events and the summary
checkpoints of one run into its folder, in a thread of its own.

The simulation thread only puts items into a bounded queue and never waits: the journal is
appended one block (a second of rows) at a time, so memory stays flat whatever the run's
length and a crash loses at most the block being recorded. When the disk fails (full,
removed, read-only) or cannot keep up (the queue is full), the writer reports it once
through `on_failure` and the run is stopped as "failed" with what was written kept.
"""

from __future__ import annotations

import queue
import threading
import time
from typing import Callable

from ..io.export import Journal
from .stalls import SLOW_WRITE_S
from ..io.store import RunStore

QUEUE_BLOCKS = 600  # a minute of one-second blocks, with events and checkpoints between them
SYNC_EVERY_S = 5.0


class LogWriter:
    def __init__(self, store: RunStore, run_id: str, signals, raster_s: float, on_failure: Callable[[str], None],
                 scheduling: Callable[[], None] | None = None,
                 record_slow: Callable[[float, float, str], None] | None = None, run: dict | None = None):
        """`run`: the run's settings, carried in the journal (and every export of it)."""
        self.store = store
        self._run_settings = {"id": run_id, **(run or {})}
        self.run_id = run_id
        self.failure: str | None = None
        self.rows = 0
        self.bytes = 0
        self.writes = 0
        self.write_rate_bps = 0.0
        self._on_failure = on_failure
        self._queue: queue.Queue = queue.Queue(maxsize=QUEUE_BLOCKS)
        self._signals = [{"name": s.name, "unit": s.unit, "description": s.description} for s in signals]
        self._journal: Journal | None = None
        self._recorded = signals
        self._raster_s = raster_s
        self._scheduling = scheduling
        self._record_slow = record_slow  # (start, ms, what) of a write slower than SLOW_WRITE_S
        self._protect = store.protected(run_id)
        self._protect.__enter__()
        self._thread = threading.Thread(target=self._run, name="shev-log-writer", daemon=True)
        self._thread.start()

    # ----- from the simulation thread (never blocks) ------------------------------------------

    def block(self, rows) -> None:
        self._put(("block", rows))

    def events(self, events: list[dict]) -> None:
        if events:
            self._put(("events", events))

    def checkpoint(self, summary: dict, status: str, reason: str) -> threading.Event:
        done = threading.Event()
        self._put(("summary", (summary, status, reason, done)))
        return done

    def _put(self, item) -> None:
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self._fail("the disk could not keep up with the log (the write queue is full)")

    def finish(self, summary: dict, status: str, reason: str, timeout_s: float = 60.0) -> bool:
        """The last item: the final summary (status "failed" if writing failed); waits until it
        is written and the writer has ended. Returns whether it ended in time."""
        self._queue.put(("final", (summary, status, reason)))
        self._thread.join(timeout_s)
        return not self._thread.is_alive()

    # ----- the writer thread ------------------------------------------------------------------

    def _fail(self, reason: str) -> None:
        if self.failure is None:
            self.failure = reason
            self._on_failure(reason)

    def _run(self) -> None:
        if self._scheduling is not None:
            self._scheduling()
        last_sync = t_rate = time.monotonic()
        bytes_rate = 0
        try:
            self._journal = Journal(self.store.journal(self.run_id), self._recorded, self._raster_s, self._run_settings)
        except Exception as exc:
            self._fail(f"log not written: {_why(exc)}")
        while True:
            kind, value = self._queue.get()
            if kind == "final":
                self._final(*value)
                return
            if self.failure is not None and kind != "summary":
                continue  # keep draining, so the simulation thread never waits
            began = time.monotonic()
            try:
                if kind == "block":
                    self._journal.append(value)
                    self.rows, self.bytes, self.writes = self._journal.rows, self._journal.bytes, self.writes + 1
                    now = time.monotonic()
                    if now - last_sync >= SYNC_EVERY_S:
                        self._journal.sync()
                        last_sync = now
                    if now - t_rate >= 1.0:
                        self.write_rate_bps = (self.bytes - bytes_rate) / (now - t_rate)
                        bytes_rate, t_rate = self.bytes, now
                elif kind == "events":
                    self.store.append_events(self.run_id, value)
                elif kind == "summary":
                    summary, status, reason, done = value
                    try:
                        if self.failure is None:
                            self.store.save_summary(self.run_id, summary, status, reason, self._signals, self.rows)
                    finally:
                        done.set()
            except Exception as exc:  # whatever goes wrong here, the run is told and stops
                self._fail(f"log not written: {_why(exc)}")
            took = time.monotonic() - began
            if took >= SLOW_WRITE_S and self._record_slow is not None:
                self._record_slow(began, took * 1000.0, f"log writer: {kind}")

    def _final(self, summary: dict, status: str, reason: str) -> None:
        try:
            if self._journal is not None:
                try:
                    self._journal.close()
                except Exception as exc:
                    self._fail(f"log not written: {_why(exc)}")
            if self.failure is not None:
                status, reason = "failed", _joined(reason, self.failure)
            try:
                self.store.save_summary(self.run_id, summary, status, reason, self._signals, self.rows)
            except Exception as exc:
                # the disk refuses even the summary: the index (or, failing that, the run) still says why
                why = f"summary not written: {_why(exc)}"
                self._fail(why)
                try:
                    self.store.set_status(self.run_id, "failed", _joined(reason, why))
                except Exception:
                    pass
        finally:
            self._protect.__exit__(None, None, None)


def _joined(reason: str, why: str) -> str:
    """`reason`, then `why` where it does not say it already."""
    return reason if why in reason else f"{reason}; {why}" if reason else why


def _why(exc: Exception) -> str:
    return getattr(exc, "strerror", None) or f"{type(exc).__name__}: {exc}"


"""The triggered recorder, as INCA's: a capture starts when its start condition becomes true
(`soc < 0.62`, `engine_state == 3`), keeping the `pre_s` seconds before it (up to PRE_MAX_S,
from the rows the hub holds), and stops after `duration_s`, or `post_s` after its stop
condition becomes true; it arms again until it has made `repeat` captures. Each capture is an
entry of its own in the run history (kind `capture`, every row of the recorded and calculated
signals over its span, its CSV/Parquet/MF4 exports), with the trigger and the stop as events.

The conditions are evaluated on every recorded row, in order, as the hub reads them: no
trigger falls between two polls and no row is skipped. If the hub ever falls behind the live
window (it would lose rows), the capture under way fails, saying so, rather than keep a
trace with a hole.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from dataclasses import dataclass

import numpy as np

from sim_core.errors import InputError

from .expressions import Expression, Stream

PRE_MAX_S = 30.0
DURATION_MAX_S = 3600.0
REPEAT_MAX = 100
MAX_CAPTURES = 20  # defined at once


@dataclass(frozen=True)
class CaptureSpec:
    start: Expression
    pre_s: float = 0.0
    stop: Expression | None = None
    post_s: float = 0.0
    duration_s: float | None = None
    repeat: int = 1

    @classmethod
    def parse(cls, body: dict, known) -> "CaptureSpec":
        """A capture's definition (JSON: start, pre_s, stop, post_s, duration_s, repeat), each
        field checked; it needs a way to stop (a duration or a stop condition)."""
        if not isinstance(body, dict):
            raise InputError("capture", "must be an object with start, pre_s, stop, post_s, duration_s, repeat")
        unknown = set(body) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise InputError(sorted(unknown)[0], "unknown field of a capture")
        start = Expression.parse(body.get("start"), known, "start")
        stop = Expression.parse(body["stop"], known, "stop") if body.get("stop") not in (None, "") else None

        def seconds(name, high, default=0.0, allow_none=False):
            value = body.get(name, default)
            if value is None and allow_none:
                return None
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or not 0.0 <= value <= high:
                raise InputError(name, f"must be a number of seconds in [0, {high:g}], got {value!r}")
            return float(value)
        pre_s, post_s = seconds("pre_s", PRE_MAX_S), seconds("post_s", DURATION_MAX_S)
        duration_s = seconds("duration_s", DURATION_MAX_S, None, allow_none=True)
        if duration_s is None and stop is None:
            raise InputError("stop", "give a stop condition or a duration_s")
        repeat = body.get("repeat", 1)
        if isinstance(repeat, bool) or not isinstance(repeat, int) or not 1 <= repeat <= REPEAT_MAX:
            raise InputError("repeat", f"must be a whole number in [1, {REPEAT_MAX}], got {repeat!r}")
        return cls(start, pre_s, stop, post_s, duration_s, repeat)

    def as_json(self) -> dict:
        return {"start": self.start.text, "pre_s": self.pre_s, "stop": self.stop.text if self.stop else None,
                "post_s": self.post_s, "duration_s": self.duration_s, "repeat": self.repeat}


class Capture:
    """One defined capture: armed, recording, done, stopped or failed; the entries it made.
    Fed the recorded rows in order (`feed`, by the hub's thread). `writer(capture, trigger_s)`
    opens a history entry (a sink with `append(columns)`, `finish(reason) -> run id` and
    `fail(reason)`)."""

    def __init__(self, capture_id: str, spec: CaptureSpec, raster_s: float, writer):
        self.id, self.spec, self.raster_s, self.writer = capture_id, spec, raster_s, writer
        self.state, self.reason = "armed", ""
        self.made: list[str] = []  # the history entries, in order
        self.triggers: list[float] = []  # each capture's trigger time (s)
        self._lock = threading.Lock()
        self._pre_rows = int(round(spec.pre_s / raster_s))
        self._post_rows = int(round(spec.post_s / raster_s))
        self._duration_rows = None if spec.duration_s is None else int(round(spec.duration_s / raster_s))
        self._sink = None  # the capture under way
        self.restart()

    def view(self) -> dict:
        with self._lock:
            return {"id": self.id, **self.spec.as_json(), "state": self.state, "reason": self.reason,
                    "captures": list(self.made), "trigger_times_s": list(self.triggers)}

    def restart(self) -> None:
        """A new recording began (a new run): the conditions start afresh; a capture under
        way ends where the last run ended."""
        if self._sink is not None:
            self._close("the run ended")
        self._start = Stream(self.spec.start, self.raster_s)
        self._stop = Stream(self.spec.stop, self.raster_s) if self.spec.stop else None
        self._was_true = False
        self._next_row = self._end_row = None

    def cancel(self) -> None:
        with self._lock:
            if self._sink is not None:
                self._close("stopped by the user")
            if self.state == "armed":
                self.state = "stopped"

    def lost_rows(self, reason: str) -> None:
        """The hub missed rows: a capture under way cannot be whole; it fails, saying why."""
        with self._lock:
            if self._sink is not None:
                self._sink.fail(reason)
                self._sink = None
                self.state, self.reason = "failed", reason

    def feed(self, first_row: int, columns: dict, take) -> None:
        """The block of rows `first_row`... (`columns`: name -> values, recorded and
        calculated); `take(first, stop)` gives the rows the hub holds in [first, stop), this
        block's included."""
        with self._lock:
            if self.state not in ("armed", "recording"):
                return
            start = self._start.feed(columns) != 0.0
            stop = self._stop.feed(columns) != 0.0 if self._stop is not None else None
            n = len(start)
            rising = start & ~np.concatenate(([self._was_true], start[:-1]))
            self._was_true = bool(start[-1]) if n else self._was_true
            at = 0
            while at < n and self.state in ("armed", "recording"):
                if self._sink is None:
                    rises = np.flatnonzero(rising[at:])
                    if not len(rises):
                        return
                    at += int(rises[0])
                    self._open(first_row + at, float(columns["time_s"][at]), take)
                if self._end_row is None and stop is not None:
                    hits = np.flatnonzero(stop[at:])
                    if len(hits):
                        self._end_row = first_row + at + int(hits[0]) + self._post_rows
                stop_row = first_row + n if self._end_row is None else min(first_row + n, self._end_row + 1)
                if stop_row > self._next_row:
                    self._sink.append(take(self._next_row, stop_row))
                    self._next_row = stop_row
                if self._end_row is None or self._next_row <= self._end_row:
                    return  # it goes on in the next block
                at = self._end_row - first_row + 1
                self._close("")

    def _open(self, row: int, at_s: float, take) -> None:
        self._sink = self.writer(self, at_s)
        self._sink.append(take(row - self._pre_rows, row))  # the seconds before it, as far as the run had them
        self._next_row = row
        self._end_row = row + self._duration_rows if self._duration_rows is not None else None
        self.triggers.append(at_s)
        self.state = "recording"

    def _close(self, reason: str) -> None:
        self.made.append(self._sink.finish(reason))
        self._sink, self._next_row, self._end_row = None, None, None
        if reason:
            self.state, self.reason = "stopped", reason
        else:
            self.state = "armed" if len(self.made) < self.spec.repeat else "done"

"""The measurement hub: a thread of the server that reads every row the live recorder takes
(from its window: in this process, or on the board's shared page), as soon as a poll finds
them, and hands them on, so nothing of this runs in the paced loop:

- the calculated signals, computed on each block of rows (their window functions carried
  from block to block), kept row by row beside the recorder's window;
- the recent rows, recorded and calculated, for the captures' pre-trigger seconds;
- the captures (`mc.captures`), fed every row in order;
- a long window, every `LONG_EVERY`-th row, for plots wider than the recorder's window;
- the figures of the live state (drive quality, energy ledger), sampled as they change;
- every plant step's row, while a step listener wants them (`listen_steps`: XCP's 1 ms
  event), from the runner's step window (`record_steps`), handed on in order.

`traces` is what a plot asks for: the last `window_s` of any of them, thinned as an
oscilloscope draws (rows `stride` apart, the same rows as the window moves on), up to the
row the hub has read, so recorded and calculated traces stand on the same rows.
"""

from __future__ import annotations

import math
import threading

import numpy as np

from ..live.traces import thinned_tails
from .calculated import CalculatedSignals, computed
from .captures import PRE_MAX_S, Capture
from .variables import FIGURE_NAMES, figure_value

POLL_S = 0.05
WINDOW_ROWS = 15_000  # as the recorder's live window: the hub keeps calculated values as far back
LONG_EVERY = 10  # the long window keeps every tenth row (0.1 s at the 10 ms raster)
LONG_ROWS = 6_100  # 10 minutes of them, and a little
FIGURE_ROWS = 6_100
MAX_CALCULATED_COLUMNS = 50


class Hub:
    def __init__(self, runner, calculated: CalculatedSignals, poll_s: float = POLL_S, start: bool = True):
        self.runner, self.calculated, self.poll_s = runner, calculated, poll_s
        self.columns = runner.recorder_columns
        self.index = {name: k for k, name in enumerate(self.columns)}
        self.raster_s = runner.raster_s
        self._lock = threading.RLock()
        self.captures: dict[str, Capture] = {}
        self.listeners: set = set()  # called with every block of rows read (first row, columns): XCP's DAQ
        self._step_listeners: set = set()  # the same, with every block of plant steps (`listen_steps`)
        self._step_switch = threading.Lock()  # one change of the runner's step recording at a time
        self.step_rows = 0
        self.lost_step_rows = 0  # plant steps that left the step window unread
        self._allocate()
        self._reset(runner.snapshot().recording)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._loop, name="shev-measure", daemon=True)
        self.failure: str | None = None
        if start:
            self.thread.start()

    # ----- following the recorder -------------------------------------------------------------

    def _allocate(self) -> None:
        width = len(self.columns) + MAX_CALCULATED_COLUMNS
        self._calc_ring = np.empty((WINDOW_ROWS, MAX_CALCULATED_COLUMNS))
        self._recent = np.empty((int(PRE_MAX_S / self.raster_s) + 2 * int(1.0 / self.raster_s), width))
        self._long = np.empty((LONG_ROWS, width))
        self._figures_t = np.empty(FIGURE_ROWS)
        self._figure_names = tuple(sorted(FIGURE_NAMES))
        self._figures = np.empty((FIGURE_ROWS, len(self._figure_names)))

    def _reset(self, recording) -> None:
        """A new recording (a new run): everything kept starts empty again (the memory is reused)."""
        self._recording = recording
        self.rows = 0  # the rows read so far (the next one to read)
        self.lost_rows = 0  # rows that left the recorder's window unread (none, unless the server starved)
        self.step_rows = 0  # a new run's step window starts again from its first row
        for kept in (self._calc_ring, self._recent, self._long, self._figures_t, self._figures):
            kept.fill(np.nan)
        self._calc_names: tuple[str, ...] = ()
        self._calc_revision = -1
        self._streams: dict = {}
        self._figure_count = 0
        for capture in self.captures.values():
            capture.restart()

    def _loop(self) -> None:
        while not self._stop.wait(self.poll_s):
            try:
                self.poll()
            except Exception as exc:  # the hub must never touch the car; say what went wrong once
                if self.failure is None:
                    self.failure = f"{type(exc).__name__}: {exc}"

    def poll(self) -> int:
        """Read the rows recorded since the last poll and hand them on; returns how many."""
        snap = self.runner.snapshot()
        with self._lock:
            if snap.recording != self._recording:
                self._reset(snap.recording)
            first, block = self.runner.read_rows(self.rows)
            if first > self.rows:  # rows left the recorder's window before they were read
                self.lost_rows += first - self.rows
                for capture in self.captures.values():
                    capture.lost_rows(f"{first - self.rows} rows were not read in time (the server was too busy)")
            n = len(block)
            if n:
                self._take(first, block)
            self._sample_figures(snap)
            if self._step_listeners:
                self._take_steps()
            return n

    def _take_steps(self) -> None:
        first, block = self.runner.read_step_rows(self.step_rows)
        if first > self.step_rows:
            self.lost_step_rows += first - self.step_rows
        if len(block):
            self.step_rows = first + len(block)
            columns = {name: block[:, k] for k, name in enumerate(self.runner.step_columns)}
            for listener in list(self._step_listeners):
                listener(first, columns)

    def listen_steps(self, listener) -> None:
        """Hand `listener` (first row, columns) every plant step from now on: the runner
        records them while anyone listens (`record_steps`), and stops when the last one leaves
        (`unlisten_steps`)."""
        with self._step_switch:
            if not self._step_listeners:
                self.runner.record_steps(True)
                with self._lock:
                    self.step_rows = 0  # the runner's step window starts again from its first row
            self._step_listeners.add(listener)

    def unlisten_steps(self, listener) -> None:
        with self._step_switch:
            if listener in self._step_listeners:
                self._step_listeners.discard(listener)
                if not self._step_listeners:
                    self.runner.record_steps(False)

    def _take(self, first: int, block: np.ndarray) -> None:
        columns = {name: block[:, k] for name, k in self.index.items()}
        items = self.calculated.items[:MAX_CALCULATED_COLUMNS]
        if self.calculated.revision != self._calc_revision:  # (re)defined: its values start from here
            self._calc_revision, self._calc_names = self.calculated.revision, tuple(c.name for c in items)
            self._streams = {}
            self._calc_ring[:] = np.nan
        values = computed(items, columns, self.raster_s, self._streams)
        calc = np.full((len(block), MAX_CALCULATED_COLUMNS), np.nan)
        for k, name in enumerate(self._calc_names):
            calc[:, k] = values[name]
        rows = np.arange(first, first + len(block))
        self._calc_ring[rows % WINDOW_ROWS] = calc
        whole = np.hstack((block, calc))
        self._recent[rows % len(self._recent)] = whole
        kept = rows % LONG_EVERY == 0
        self._long[(rows[kept] // LONG_EVERY) % LONG_ROWS] = whole[kept]
        self.rows = first + len(block)
        if self.captures or self.listeners:
            columns.update(values)
            for capture in list(self.captures.values()):
                capture.feed(first, columns, self._take_recent)
            for listener in list(self.listeners):
                listener(first, columns)

    def latest(self, name: str) -> float:
        """A recorded or calculated signal's value in the newest row read (NaN before the first)."""
        with self._lock:
            if not self.rows:
                return math.nan
            row = self._recent[(self.rows - 1) % len(self._recent)]
            if name in self.index:
                return float(row[self.index[name]])
            if name in self._calc_names:
                return float(row[len(self.columns) + self._calc_names.index(name)])
            return math.nan

    def _take_recent(self, first: int, stop: int) -> dict:
        """The rows [first, stop) the hub still holds (fewer at a run's start), by name."""
        first = max(first, stop - len(self._recent), 0)
        rows = np.arange(first, stop) % len(self._recent)
        part = self._recent[rows]
        out = {name: part[:, k] for name, k in self.index.items()}
        for k, name in enumerate(self._calc_names):
            out[name] = part[:, len(self.columns) + k]
        return out

    def _sample_figures(self, snap) -> None:
        t = snap.sim_time_s
        last = self._figures_t[(self._figure_count - 1) % FIGURE_ROWS] if self._figure_count else -math.inf
        if t - last >= 0.1 - 1e-9 and (snap.drive_quality is not None or snap.energy_kwh is not None):
            k = self._figure_count % FIGURE_ROWS
            self._figures_t[k] = t
            self._figures[k] = [np.nan if (v := figure_value(snap, name)) is None else v for name in self._figure_names]
            self._figure_count += 1

    # ----- what plots read -------------------------------------------------------------------

    def signal_names(self) -> tuple[str, ...]:
        return self.columns + self.calculated.names() + self._figure_names

    def traces(self, names, window_s: float, points: int) -> tuple[int, dict]:
        """The last `window_s` of each signal named (recorded, calculated or a figure) and of
        `time_s`, thinned to at most `points` (see module docstring); (newest point's number,
        traces). A figure is the value it had at each point's time."""
        with self._lock:
            count = max(1, int(window_s / self.raster_s))  # (as the runners count a window's rows)
            wanted = tuple(dict.fromkeys(("time_s", *names)))
            if count <= WINDOW_ROWS - 2 * int(1.0 / self.raster_s):
                newest, out = self._short_traces(wanted, window_s, count, points)
            else:
                newest, out = self._long_traces(wanted, count, points)
            self._add_figures(out, wanted)
            return newest, out

    def _short_traces(self, names, window_s: float, count: int, points: int):
        end = self.rows
        calc = {name: k for k, name in enumerate(self._calc_names)}
        recorded = tuple(n for n in names if n in self.index)
        newest, out = self.runner.plot_traces(recorded, window_s, points, upto=end)

        def tail(name, n, stop):
            take = max(0, min(n, stop, WINDOW_ROWS))
            return self._calc_ring[np.arange(stop - take, stop) % WINDOW_ROWS, calc[name]]

        _, mine = thinned_tails(tail, [n for n in names if n in calc], count, points, end)
        return newest, {**out, **mine}

    def _long_traces(self, names, count: int, points: int):
        stride = max(LONG_EVERY, -(-count // points // LONG_EVERY) * LONG_EVERY)
        end = self.rows
        newest = (end - 1) // stride if end else -1
        picks = newest * stride - stride * np.arange(points)[::-1]
        valid = (picks >= 0) & (picks > end - 1 - LONG_EVERY * LONG_ROWS + LONG_EVERY) & (picks >= end - count)
        slots = (np.clip(picks, 0, None) // LONG_EVERY) % LONG_ROWS
        calc = {name: len(self.columns) + k for k, name in enumerate(self._calc_names)}
        out = {}
        for name in names:
            column = self.index.get(name, calc.get(name))
            if column is None:
                continue
            values = np.where(valid, self._long[slots, column], np.nan)
            out[name] = values
        return newest, out

    def _add_figures(self, out: dict, names) -> None:
        wanted = [n for n in names if n in FIGURE_NAMES]
        if not wanted:
            return
        n = min(self._figure_count, FIGURE_ROWS)
        order = np.arange(self._figure_count - n, self._figure_count) % FIGURE_ROWS
        t = self._figures_t[order]
        for name in wanted:
            column = self._figures[order, self._figure_names.index(name)]
            at = out["time_s"]
            out[name] = np.interp(at, t, column, left=np.nan, right=column[-1] if n else np.nan) if n else np.full(len(at), np.nan)

    # ----- captures ----------------------------------------------------------------------------

    def add_capture(self, capture: Capture) -> None:
        with self._lock:
            self.captures[capture.id] = capture

    def close(self) -> None:
        self._stop.set()
        if self.thread.is_alive():
            self.thread.join(2.0)
        with self._lock:
            for capture in self.captures.values():
                capture.cancel()


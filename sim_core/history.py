"""Recording: every signal of the catalogue on a raster, with units, in bounded memory.

A `History` samples the signals of `sim_core.catalogue` at the controller rate or a
multiple of it, in blocks of rows that a sink streams away (the run log on disk), keeping
only a bounded window in memory.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from .catalogue import SIGNALS, Signal
from .errors import ParameterError



class History:
    """Records every signal (plus `extra` ones, read off whatever their readers close over,
    e.g. the real-time runner) once every `raster_s`, at full resolution for as long as the
    run lasts, in bounded memory.

    Rows are collected in blocks of `block_rows`. A full block goes to `sink` (the log
    writer: it streams blocks to disk), or, without a sink, stays in memory (a short batch
    run). The last `window_rows` rows are also kept in a ring for live plots. Nothing is ever
    thinned: the log of a long run has every sample from its start.
    """

    __slots__ = ("raster_s", "every", "signals", "index", "block_rows", "window_rows", "sink", "blocks",
                 "rows", "_block", "_fill", "_ring", "_rows_out", "_readers", "_count", "_plan")

    def __init__(self, control_step_s: float, raster_s: float = 0.01, extra: tuple[Signal, ...] = (),
                 block_rows: int = 100, window_rows: int = 15_000, sink: Callable | None = None,
                 ring: np.ndarray | None = None, rows_out: np.ndarray | None = None):
        """`ring` (window_rows x signals) and `rows_out` (one int64 cell: the rows recorded so
        far, written after each row) let another process read the live window: e.g. arrays
        over shared memory (see `ring_tail`)."""
        every = raster_s / control_step_s
        if raster_s <= 0 or abs(every - round(every)) > 1e-6 or round(every) < 1:
            raise ParameterError("raster_s", f"must be a whole multiple of the control step {control_step_s} s, got {raster_s!r}")
        self.raster_s = raster_s
        self.every = int(round(every))
        self.signals = SIGNALS + tuple(extra)
        self.index = {sig.name: k for k, sig in enumerate(self.signals)}
        self.block_rows = block_rows
        self.window_rows = window_rows
        self.sink = sink
        self.blocks: list[np.ndarray] = []  # full blocks, kept only without a sink
        self.rows = 0  # rows recorded so far
        self._block = np.empty((block_rows, len(self.signals)))
        self._fill = 0
        if ring is None:
            ring = np.empty((window_rows, len(self.signals)))
        elif ring.shape != (window_rows, len(self.signals)):
            raise ParameterError("ring", f"must have shape {(window_rows, len(self.signals))}, got {ring.shape}")
        ring.fill(np.nan)
        self._ring = ring
        self._rows_out = rows_out if rows_out is not None else np.zeros(1, dtype=np.int64)
        self._rows_out[0] = 0
        self._readers = tuple(sig.read for sig in self.signals)
        self._count = 0
        self._plan: tuple | None = None  # how a row is read off the simulator it was made for (`_read_plan`)

    def __len__(self) -> int:
        return self.rows

    def sample(self, sim) -> None:
        """Called at every control update; records every `every`-th one."""
        self._count += 1
        if (self._count - 1) % self.every:
            return
        row = self._row(sim)
        self._block[self._fill] = row
        self._ring[self.rows % self.window_rows] = row  # one assignment: a reader never sees half a row
        self._fill += 1
        self.rows += 1
        self._rows_out[0] = self.rows
        if self._fill == self.block_rows:
            self._hand_over(self._block)
            self._block = np.empty_like(self._block)
            self._fill = 0

    def _row(self, sim):
        """Every signal's value now: those that are a field of the compiled kernel's records
        (a signal's `source`, `Simulator.record_field`) taken from them in one gather per
        group, the others by their readers; the same floats as the readers alone give."""
        plan = self._plan
        if plan is None or plan[0] is not sim or plan[1] != getattr(sim, "binding", None):
            plan = self._plan = self._read_plan(sim)
        _, _, gathers, slow = plan
        if gathers is None:
            return [read(sim) for read in self._readers]
        row = np.empty(len(self.signals))
        for values, take, at, factors in gathers:
            row[at] = values[take] * factors
        for at, read in slow:
            row[at] = read(sim)
        return row

    def _read_plan(self, sim) -> tuple:
        """(sim, its binding, per group (its values, indices to take, row positions, factors)
        or None when nothing is read from records, the signals read by their readers)."""
        locate = getattr(sim, "record_field", None)
        places = [locate(sig.source) if locate is not None and sig.source else None for sig in self.signals]
        if not any(places):
            return sim, getattr(sim, "binding", None), None, ()
        gathers = []
        for group, values in enumerate(sim.record_values()):
            mine = [(k, place[1]) for k, place in enumerate(places) if place is not None and place[0] == group]
            at = np.array([k for k, _ in mine], dtype=np.intp)
            gathers.append((values, np.array([i for _, i in mine], dtype=np.intp), at,
                            np.array([self.signals[k].factor for k in at], dtype=float)))
        slow = tuple((k, self._readers[k]) for k, place in enumerate(places) if place is None)
        return sim, sim.binding, tuple(gathers), slow

    def flush(self) -> None:
        """Hand over the partly filled block (at the end of a run, or before a checkpoint)."""
        if self._fill:
            self._hand_over(self._block[:self._fill].copy())
            self._fill = 0

    def _hand_over(self, block: np.ndarray) -> None:
        if self.sink is None:
            self.blocks.append(block)
        else:
            self.sink(block)

    def columns(self) -> dict[str, np.ndarray]:
        """Every kept row by signal (a sinkless history: its whole run; with a sink: only the
        rows not yet handed over)."""
        parts = self.blocks + ([self._block[:self._fill]] if self._fill else [])
        table = np.concatenate(parts) if parts else np.empty((0, len(self.signals)))
        return {sig.name: table[:, k] for k, sig in enumerate(self.signals)}

    def rows_from(self, first: int) -> tuple[int, np.ndarray]:
        """Every recorded row from row `first` that the live window still holds (`ring_rows`)."""
        return ring_rows(self._ring, self._rows_out, first)

    def tail_array(self, name: str, count: int, end: int | None = None) -> np.ndarray:
        """The last `count` (at most `window_rows`) samples of one signal before row `end`
        (default: all recorded so far), oldest first."""
        return ring_tail(self._ring, self._rows_out, self.index[name], count, end)


def ring_rows(ring: np.ndarray, rows: np.ndarray, first: int) -> tuple[int, np.ndarray]:
    """Every row of a recorder's ring from row `first` to the newest (rows x columns, a copy),
    and the number of the first row given: `first`, or the oldest the ring still holds if the
    rows from `first` have left it (the caller sees the gap). Safe while the recorder writes,
    in this process or another (read again if it lapped the rows being copied)."""
    window_rows = ring.shape[0]
    while True:
        recorded = int(rows[0])
        start = min(max(first, recorded - window_rows + 1, 0), recorded)
        block = np.take(ring, np.arange(start, recorded) % window_rows, axis=0)
        if int(rows[0]) - recorded <= window_rows - 1 - (recorded - start):
            return start, block


def ring_tail(ring: np.ndarray, rows: np.ndarray, column: int, count: int, end: int | None = None) -> np.ndarray:
    """The last `count` samples of `column` of a recorder's ring (`rows[0]`: rows recorded so
    far) before row `end` (default: all recorded so far), oldest first; safe while the
    recorder writes, in this process or another: read again if it lapped the rows being
    copied (wrote more than the window's spare rows meanwhile). Rows that left the window
    are not returned."""
    window_rows = ring.shape[0]
    while True:
        recorded = int(rows[0])
        stop = recorded if end is None else min(end, recorded)
        take = max(0, min(count, stop - (recorded - window_rows), stop))
        picks = np.arange(stop - take, stop) % window_rows
        values = np.take(ring[:, column], picks)
        if int(rows[0]) - stop <= window_rows - take:
            return values

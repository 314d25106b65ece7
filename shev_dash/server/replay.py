"""A recorded run played back in the dashboard's instruments and plots, as ControlDesk replays
a measurement in its layouts: the gauges, the power flow, the numeric displays (drive quality
included, as it stood at that moment) and the oscilloscope plots show the recording at a
cursor that runs at a chosen speed, can be paused and set anywhere; the car itself is not
touched (a live run goes on underneath).

Everything is read from the run's journal (the same rows every log format is built from).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from sim_core.drive_quality import DriveQuality, RoadLoad
from sim_core.params import params_from_dict
from sim_core.units import KMH_PER_MPS

from ..io.export import EVENTS_FILE, MappedJournal, last_row_by, read_events
from ..service.measurement import changes_of
from ..live.traces import preview_speeds, thinned_tails
from ..live.snapshot import Snapshot

REPLAY_SPEEDS = ("0.5", "1", "2", "5", "10")


@dataclass(frozen=True)
class _Schedule:
    """The recorded cycle speed as a table in m/s (what `preview_speeds` reads)."""
    xs: np.ndarray
    ys: np.ndarray


class Recording:
    """One recorded run, read from its journal in place as the cursor needs it (`MappedJournal`):
    the time and the cycle's speed are held (8 bytes a row each: 2.9 MB each for an hour at
    100 Hz), every other signal is read a row or a plot window at a time, so a long run is
    never loaded whole."""

    def __init__(self, run_id: str, journal: MappedJournal, summary: dict, params: dict | None, events=()):
        self.run_id = run_id
        self.events = list(events)
        self.journal = journal
        self.time_s = journal.held["time_s"]
        if not len(self.time_s):
            raise ValueError(f"run {run_id} recorded no rows")
        self.summary = summary or {}
        self.duration_s = float(self.time_s[-1])
        self.raster_s = float(np.median(np.diff(self.time_s[:1000]))) if len(self.time_s) > 1 else 0.01
        self.followed = "cycle_speed_kmh" in journal.held and self.summary.get("cycle") is not None
        self._schedule = _Schedule(self.time_s, journal.held["cycle_speed_kmh"] / KMH_PER_MPS) if self.followed else None
        vehicle = params_from_dict(params).vehicle if params else None
        self._road = RoadLoad.of_vehicle(vehicle) if vehicle is not None else None
        self._quality: tuple[int, DriveQuality] | None = None

    @classmethod
    def from_store(cls, store, run_id: str) -> "Recording":
        """The run `run_id` of `store` (KeyError if unknown, FileNotFoundError without rows)."""
        row = store.get(run_id)
        journal = MappedJournal(store.journal(run_id), held=("time_s", "cycle_speed_kmh"))
        events = read_events(store.folder(run_id) / EVENTS_FILE, ("bookmark", "params"))
        return cls(run_id, journal, row.get("summary") or {"cycle": row.get("cycle")}, row.get("params"), events)

    def bookmarks(self) -> list[dict]:
        """The run's bookmarks (simulated time, note), as the live plots showed them."""
        return [e for e in self.events if e.get("kind") == "bookmark" and isinstance(e.get("sim_time_s"), (int, float))]

    def changes_by(self, at_s: float) -> list[dict]:
        """The run's parameter changes made by `at_s`, one row each (as the live change log)."""
        return [row for e in self.events if e.get("kind") == "params" and (e.get("sim_time_s") or 0.0) <= at_s
                for row in changes_of(e)]

    def rows_at(self, at_s: float) -> int:
        """How many rows were recorded by `at_s`."""
        return int(np.searchsorted(self.time_s, at_s, side="right"))

    def snapshot_at(self, at_s: float, **state) -> Snapshot:
        """The signals at the last row recorded by `at_s`, with the drive quality so far and
        the run fields `state` (a signal the recording lacks is NaN)."""
        row = last_row_by(self.time_s, at_s)
        values = {name: float(column[0]) for name, column in self.journal.rows(self.journal.names, row, row + 1).items()}
        return Snapshot.recorded(values, self.quality_at(row + 1), sim_time_s=float(self.time_s[row]), **state)

    def quality_at(self, rows: int) -> dict | None:
        """SAE J2951's ratings as the live run showed them once `rows` rows were recorded: of
        the whole blocks among them (the live account takes the trace a recorder's block at a
        time, and each block is one batch of the journal). Kept while the cursor moves on;
        made again when it goes back."""
        if not self.followed or self._road is None:
            return None
        ends = self.journal.batch_ends
        rows = int(ends[np.searchsorted(ends, rows, side="right") - 1]) if len(ends) and rows >= ends[0] else 0
        done, quality = self._quality or (0, None)
        if quality is None or rows < done:
            done, quality = 0, DriveQuality(self._road)
        if rows > done:
            speed_kmh = self.journal.rows(("vehicle_speed_kmh",), done, rows)["vehicle_speed_kmh"]
            quality.add_rows(self.time_s[done:rows], speed_kmh / KMH_PER_MPS,
                             self.journal.held["cycle_speed_kmh"][done:rows] / KMH_PER_MPS)
        self._quality = (rows, quality)
        return quality.figures()

    def plot_traces(self, at_s: float, names, window_s: float, points: int) -> tuple[int, dict]:
        """The oscilloscope's traces ending at `at_s` (see `thinned_tails`): the window's
        batches are read once for every signal."""
        window: dict[str, np.ndarray] = {}

        def tail(name: str, count: int, end: int) -> np.ndarray:
            if not window:
                window.update(self.journal.rows(names, end - count, end))
            return window[name]

        return thinned_tails(tail, names, int(window_s / self.raster_s), points, self.rows_at(at_s))

    def cycle_preview(self, offsets_s, at_s: float) -> tuple:
        """The recorded cycle speed around `at_s`, with its tolerance band (`preview_speeds`)."""
        return preview_speeds(self._schedule, self.duration_s, at_s, offsets_s)


class Replay:
    """A cursor over a recording: it runs at `speed` times real time while playing and stops at
    the end; `seek` puts it anywhere."""

    def __init__(self, recording: Recording, speed: float = 1.0, clock=time.monotonic):
        self.recording = recording
        self.speed = speed
        self._clock = clock
        self._at_s = 0.0
        self._since = clock()
        self.playing = True

    def position_s(self) -> float:
        if self.playing:
            now = self._clock()
            self._at_s = min(self._at_s + (now - self._since) * self.speed, self.recording.duration_s)
            self._since = now
            if self._at_s >= self.recording.duration_s:
                self.playing = False
        return self._at_s

    def seek(self, at_s: float) -> None:
        self.position_s()
        self._at_s = min(max(float(at_s), 0.0), self.recording.duration_s)

    def play(self, playing: bool) -> None:
        self.position_s()
        if playing and self._at_s >= self.recording.duration_s:
            self._at_s = 0.0  # play again from the start
        self.playing = playing
        self._since = self._clock()

    def set_speed(self, speed: float) -> None:
        self.position_s()
        self.speed = speed

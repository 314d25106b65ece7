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

from sim_core.catalogue import LABELS
from sim_core.drive_quality import DriveQuality, RoadLoad
from sim_core.params import params_from_dict
from sim_core.units import KMH_PER_MPS

from ..io.export import last_row_by, read_journal
from ..live.realtime import preview_speeds, thinned_tails

REPLAY_SPEEDS = ("0.5", "1", "2", "5", "10")


@dataclass(frozen=True)
class _Schedule:
    """The recorded cycle speed as a table in m/s (what `preview_speeds` reads)."""
    xs: np.ndarray
    ys: np.ndarray


class Recording:
    """One recorded run's rows by signal, and what the instruments show at a time in it."""

    def __init__(self, run_id: str, columns: dict[str, np.ndarray], summary: dict, params: dict | None):
        self.run_id = run_id
        self.columns = columns
        self.time_s = columns["time_s"]
        if not len(self.time_s):
            raise ValueError(f"run {run_id} recorded no rows")
        self.summary = summary or {}
        self.duration_s = float(self.time_s[-1])
        self.raster_s = float(np.median(np.diff(self.time_s))) if len(self.time_s) > 1 else 0.01
        cycle = columns.get("cycle_speed_kmh")
        self.followed = cycle is not None and self.summary.get("cycle") is not None
        self._schedule = _Schedule(self.time_s, cycle / KMH_PER_MPS) if self.followed else None
        vehicle = params_from_dict(params).vehicle if params else None
        self._road = RoadLoad.of_vehicle(vehicle) if vehicle is not None else None
        self._quality: tuple[int, DriveQuality] | None = None

    @classmethod
    def from_store(cls, store, run_id: str) -> "Recording":
        """The run `run_id` of `store` (KeyError if unknown, FileNotFoundError without rows)."""
        row = store.get(run_id)
        table = read_journal(store.journal(run_id))
        columns = {name: table.column(name).to_numpy().astype(float) for name in table.column_names}
        return cls(run_id, columns, row.get("summary") or {"cycle": row.get("cycle")}, row.get("params"))

    def rows_at(self, at_s: float) -> int:
        """How many rows were recorded by `at_s`."""
        return int(np.searchsorted(self.time_s, at_s, side="right"))

    def snapshot_at(self, at_s: float) -> dict:
        """The signals as the live snapshot names them (modes and states by name), at the last
        row recorded by `at_s`, with the drive quality so far."""
        row = last_row_by(self.time_s, at_s)
        snap = {}
        for name, values in self.columns.items():
            value = float(values[row])
            snap[name] = LABELS[name].get(int(value), value) if name in LABELS else value
        snap["sim_time_s"] = float(self.time_s[row])
        snap["drive_quality"] = self.quality_at(row + 1)
        return snap

    def quality_at(self, rows: int) -> dict | None:
        """SAE J2951's ratings of the first `rows` rows (kept while the cursor moves on; made
        again when it goes back)."""
        if not self.followed or self._road is None:
            return None
        done, quality = self._quality or (0, None)
        if quality is None or rows < done:
            done, quality = 0, DriveQuality(self._road)
        if rows > done:
            quality.add_rows(self.time_s[done:rows], self.columns["vehicle_speed_kmh"][done:rows] / KMH_PER_MPS,
                             self.columns["cycle_speed_kmh"][done:rows] / KMH_PER_MPS)
        self._quality = (rows, quality)
        return quality.figures()

    def plot_traces(self, at_s: float, names, window_s: float, points: int) -> tuple[int, dict]:
        """The oscilloscope's traces ending at `at_s` (see `thinned_tails`)."""
        columns = self.columns
        return thinned_tails(lambda name, count, end: columns[name][max(0, end - count):end], names,
                             int(window_s / self.raster_s), points, self.rows_at(at_s))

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

"""The live state a runner publishes at every frame, as one typed record.

`Snapshot` is what readers get: the run's state and the rig's figures as attributes
(`snap.status`, `snap.sim_time_s`), every signal of the catalogue in `snap.signals`
(`snap.signals.soc`; modes and states as their codes, `snap.label("mode")` names one), and
the drive quality so far in `snap.drive_quality` (`DriveFigures`, or None).

The loop makes one per frame (a named tuple: immutable, so the runner in this process hands
the same object to every reader). On its way to another process it is never pickled: the
board's loop writes it into a numpy structured record of fixed layout (`encode`;
`SNAPSHOT_DTYPE`, made from `Snapshot`'s own fields: text as fixed-width strings, a missing
number as NaN) in one assignment, copied as bytes into its shared page, and a reader turns it
back into a `Snapshot` once per new frame (`Snapshot.of`).
`as_json` is the one place where it becomes a dict: the API's state, with modes and states by
name as before.
"""

from __future__ import annotations

import math
import typing
from collections import namedtuple
from typing import NamedTuple

import numpy as np

from sim_core.catalogue import LABELS, SIGNALS
from sim_core.drive_quality import FIGURES as QUALITY_FIGURES
from sim_core.runspec import AS_FAST_AS_POSSIBLE
from sim_core.simulator import LEDGER_ITEMS


class _ByName:
    """A record's value by its field's name too (`signals["soc"]`, for names from a list)."""
    __slots__ = ()

    def __getitem__(self, key):
        return getattr(self, key) if isinstance(key, str) else tuple.__getitem__(self, key)


class Signals(_ByName, namedtuple("_Signals", [sig.name for sig in SIGNALS])):
    """Every signal of the catalogue (`sim_core.catalogue.SIGNALS`) by its name, NaN where none."""
    __slots__ = ()


class DriveFigures(_ByName, namedtuple("_DriveFigures", list(QUALITY_FIGURES))):
    """The drive quality's figures (`sim_core.drive_quality.FIGURES`), NaN where none yet."""
    __slots__ = ()


class Energies(_ByName, namedtuple("_Energies", [*LEDGER_ITEMS, "residual"])):
    """The energy ledger's running terms (`Simulator.energy_ledger`), in kWh."""
    __slots__ = ()


NO_SIGNALS = Signals(*(math.nan,) * len(Signals._fields))
TEXT_WIDTHS = {"status": 12, "reason": 1000, "run_id": 40, "cycle": 120, "strategy": 40, "driver": 8, "scheduling": 160,
               "pedal_source": 24, "controller_link": 16}  # characters a text field keeps in the record


class Snapshot(NamedTuple):
    status: str = "idle"
    reason: str = ""
    run_id: str | None = None
    recording: int = 0  # which recording the live window holds: one more at every prepared run
    cycle: str | None = None
    strategy: str = ""
    driver: str = ""
    time_scale: float = 1.0  # AS_FAST_AS_POSSIBLE (inf) as fast as possible; NaN none (a replay)
    sim_time_s: float = 0.0
    steps: int = 0
    frame_ms: float = 0.0
    cycle_duration_s: float | None = None
    fuel_l_per_100km: float | None = None
    turnaround_max_us: float | None = None
    frame_turnaround_max_us: float | None = None
    overruns: int = 0
    dropped_steps: int = 0
    drift_ms: float | None = None
    drift_max_ms: float | None = None
    wake_late_max_ms: float | None = None
    cpu_pct: float | None = None
    scheduling: str = ""
    pedal_source: str | None = None  # who moved the pedals last ("PI driver" when it drives)
    pedals_wall_time: float | None = None  # when the loop took the present pedals (time.time())
    controller_link: str | None = None  # an external controller's link: ok, holding, safe state
    signals: Signals = NO_SIGNALS
    drive_quality: DriveFigures | None = None
    energy_kwh: Energies | None = None  # refreshed a few times a second (`ENERGIES_EVERY_S`)

    @classmethod
    def of(cls, record: np.ndarray) -> "Snapshot":
        """The snapshot a record (`SNAPSHOT_DTYPE`, one element) holds."""
        *scalars, signals, has_quality, quality, has_energies, energies = record[0].item()
        values = [None if optional and (value != value or value == "") else value  # NaN or blank: none
                  for value, optional in zip(scalars, _OPTIONAL)]
        return cls(*values, Signals._make(signals), DriveFigures._make(quality) if has_quality else None,
                   Energies._make(energies) if has_energies else None)

    @classmethod
    def recorded(cls, signals: dict, drive_quality: dict | None = None, **state) -> "Snapshot":
        """A snapshot of recorded values (a replay's): `signals` by name (codes for modes and
        states; a signal the recording lacks is NaN), the drive quality's figures, run fields."""
        values = NO_SIGNALS._replace(**{k: v for k, v in signals.items() if k in Signals._fields})
        return cls(**state, signals=values, drive_quality=drive_figures(drive_quality))

    def label(self, name: str):
        """A signal's value, a mode's or a state's by its name (`LABELS`)."""
        value = float(self.signals[name])
        if name in LABELS and math.isfinite(value):
            return LABELS[name].get(int(value), value)
        return value

    def value(self, name: str):
        """A run figure or a signal by its name (a display row's): None where there is none."""
        if name in _SCALAR_NAMES:
            return getattr(self, name)
        if name in Signals._fields:
            value = self.label(name)
            return None if isinstance(value, float) and math.isnan(value) else value
        return None

    @property
    def time_scale_text(self) -> str:
        scale = self.time_scale
        return "max" if scale == AS_FAST_AS_POSSIBLE else "–" if math.isnan(scale) else f"{scale:g}"

    def quality_figures(self) -> dict | None:
        """The drive quality as figures by name (NaN as None), or None."""
        q = self.drive_quality
        return None if q is None else {name: _plain(value) for name, value in zip(DriveFigures._fields, q)}

    def as_json(self) -> dict:
        """The state as the API answers it: every field, the signals by name (modes and states
        by theirs), the time scale "max" when as fast as possible."""
        out = {name: getattr(self, name) for name in _SCALAR_NAMES}
        out["time_scale"] = "max" if self.time_scale == AS_FAST_AS_POSSIBLE else _plain(self.time_scale)
        for name in Signals._fields:
            out[name] = _plain(self.label(name))
        out["drive_quality"] = self.quality_figures()
        out["energy_kwh"] = None if self.energy_kwh is None else {k: _plain(v) for k, v in zip(Energies._fields, self.energy_kwh)}
        return out


def _plain(value):
    if isinstance(value, str):
        return value
    if isinstance(value, (int, np.integer)):
        return int(value)
    value = float(value)
    return None if math.isnan(value) else value


def drive_figures(figures: dict | None) -> DriveFigures | None:
    """`DriveQuality.figures()` as the snapshot holds them (None as NaN)."""
    if figures is None:
        return None
    return DriveFigures(*(math.nan if (v := figures[name]) is None else v for name in DriveFigures._fields))


_SCALAR_NAMES = tuple(name for name in Snapshot._fields if name not in ("signals", "drive_quality", "energy_kwh"))
_HINTS = typing.get_type_hints(Snapshot)


def _base(name: str) -> tuple[type, bool]:
    hint = _HINTS[name]
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    return (args[0] if args else hint), len(args) < len(typing.get_args(hint))


_OPTIONAL = tuple(_base(name)[1] for name in _SCALAR_NAMES)
_TEXT = {name for name in _SCALAR_NAMES if _base(name)[0] is str}
_BLANK = tuple(("" if name in _TEXT else math.nan) for name in _SCALAR_NAMES)  # what None is in the record
assert _TEXT == set(TEXT_WIDTHS), "every text field of Snapshot has a width"
SIGNAL_DTYPE = np.dtype([(name, np.float64) for name in Signals._fields])
QUALITY_DTYPE = np.dtype([(name, np.int64 if kind is int else np.float64) for name, kind in QUALITY_FIGURES.items()])
SNAPSHOT_DTYPE = np.dtype([(name, f"<U{TEXT_WIDTHS[name]}" if name in _TEXT else
                            np.int64 if _base(name)[0] is int else np.float64) for name in _SCALAR_NAMES]
                          + [("signals", SIGNAL_DTYPE), ("has_drive_quality", np.bool_), ("drive_quality", QUALITY_DTYPE),
                             ("has_energy_kwh", np.bool_), ("energy_kwh", np.dtype([(n, np.float64) for n in Energies._fields]))])
SNAPSHOT_BYTES = SNAPSHOT_DTYPE.itemsize
_NO_QUALITY = (0,) * len(DriveFigures._fields)
_NO_ENERGIES = (math.nan,) * len(Energies._fields)


def encode(snap: Snapshot) -> np.ndarray:
    """The snapshot as a record (`SNAPSHOT_DTYPE`, one element), written in one assignment
    (None as blank text or NaN): what the board copies into its page at every frame."""
    record = np.frombuffer(bytearray(SNAPSHOT_BYTES), SNAPSHOT_DTYPE)  # (np.empty takes 9 times as long)
    *scalars, signals, quality, energies = snap
    row = tuple(blank if value is None else value for value, blank in zip(scalars, _BLANK))
    record[0] = row + (signals, quality is not None, _NO_QUALITY if quality is None else quality,
                       energies is not None, _NO_ENERGIES if energies is None else energies)
    return record


def new_record() -> np.ndarray:
    """A blank record: the state before any run."""
    return encode(Snapshot())

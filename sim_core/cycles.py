"""Driving cycles: requested speed (and grade) over time.

File formats, recognised by their header (one row per sample, time strictly increasing
from >= 0; a malformed file is rejected with the row and column named):
- shev-dash's own CSV: `time_s,speed_kmh[,grade_pct]`;
- FASTSim's CSV: `time_seconds,speed_meters_per_second[,grade]` (FASTSim 3) or
  `cycSecs,cycMps[,cycGrade]` (FASTSim 2), grade a ratio; their road-type column is ignored;
- EPA's dynamometer schedules (the `.txt` files): a title line, then
  `Test Time, secs<TAB>Target Speed, mph`, then tab-separated rows;
- ADVISOR's `.mat` cycles (by path): `cyc_mph` as [s, mph] and, if present, `cyc_grade` as
  [distance m, grade ratio], put on the time axis through the cycle's own distance.
Built-in cycles live in the project's `cycles/` folder and are loaded by name.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
import importlib
from pathlib import Path

from .errors import CycleError
from .maps import Table1D
from .units import KMH_PER_MPH, KMH_PER_MPS

REQUIRED_COLUMNS = ("time_s", "speed_kmh")
OPTIONAL_COLUMNS = ("grade_pct",)
EPA_HEADER = ("Test Time, secs", "Target Speed, mph")
MAX_SPEED_KMH = 400.0
MAX_GRADE_PCT = 30.0


@dataclass(frozen=True)
class CycleFormat:
    """A cycle file's columns: time (s), speed and its factor to km/h, grade and its factor to %,
    columns that are read past."""
    name: str
    time: str
    speed: str
    to_kmh: float
    grade: str | None
    to_pct: float
    ignored: tuple[str, ...] = ()


FORMATS = (
    CycleFormat("shev-dash", "time_s", "speed_kmh", 1.0, "grade_pct", 1.0),
    CycleFormat("FASTSim 3", "time_seconds", "speed_meters_per_second", KMH_PER_MPS, "grade", 100.0, ("road_type",)),
    CycleFormat("FASTSim 2", "cycSecs", "cycMps", KMH_PER_MPS, "cycGrade", 100.0, ("cycRoadType",)),
    CycleFormat("EPA schedule", EPA_HEADER[0], EPA_HEADER[1], KMH_PER_MPH, None, 1.0),
)


@dataclass(frozen=True)
class Cycle:
    name: str
    time_s: tuple[float, ...]
    speed_kmh: tuple[float, ...]
    grade_pct: tuple[float, ...]

    @property
    def duration_s(self) -> float:
        return self.time_s[-1]

    def distance_km(self) -> float:
        """Trapezoidal integral of the speed trace."""
        total = 0.0
        for i in range(1, len(self.time_s)):
            total += 0.5 * (self.speed_kmh[i] + self.speed_kmh[i - 1]) * (self.time_s[i] - self.time_s[i - 1])
        return total / 3600.0

    def repeated(self, times: int) -> "Cycle":
        """The cycle driven `times` times back to back (the joins are at rest)."""
        if not isinstance(times, int) or times < 1:
            raise CycleError("repeat", f"must be a whole number >= 1, got {times!r}")
        if times == 1:
            return self
        t, v, g = list(self.time_s), list(self.speed_kmh), list(self.grade_pct)
        for k in range(1, times):
            offset = k * self.duration_s
            start = 1 if self.time_s[0] == 0.0 else 0
            t += [offset + x for x in self.time_s[start:]]
            v += list(self.speed_kmh[start:])
            g += list(self.grade_pct[start:])
        return Cycle(f"{self.name}x{times}", tuple(t), tuple(v), tuple(g))

    def speed_table_mps(self) -> Table1D:
        return Table1D(self.time_s, [s / KMH_PER_MPS for s in self.speed_kmh], name=f"cycle {self.name}")

    def grade_table_pct(self) -> Table1D:
        return Table1D(self.time_s, self.grade_pct, name=f"cycle {self.name} grade")

    def summary(self) -> dict:
        return {"name": self.name, "duration_s": self.duration_s, "distance_km": round(self.distance_km(), 4),
                "max_speed_kmh": max(self.speed_kmh), "samples": len(self.time_s),
                "stops": sum(1 for i in range(1, len(self.speed_kmh)) if self.speed_kmh[i] == 0 < self.speed_kmh[i - 1])}


def _rows_and_format(text: str, where: str) -> tuple[list[list[str]], int, CycleFormat]:
    """The file's rows (blank ones dropped), the row number of its header, and its format."""
    text = text.lstrip("\ufeff")  # a spreadsheet's byte-order mark
    lines = text.splitlines()
    if len(lines) > 1 and tuple(c.strip() for c in lines[1].split("\t")) == EPA_HEADER:
        reader, first_row = csv.reader(io.StringIO("\n".join(lines[1:])), delimiter="\t"), 2  # after EPA's title line
    else:
        reader, first_row = csv.reader(io.StringIO(text)), 1
    try:
        rows = list(reader)
    except csv.Error as exc:  # e.g. a bare carriage return inside a line
        raise CycleError(f"{where}: row {reader.line_num + first_row - 1}", f"not valid CSV: {exc}") from None
    rows = [r for r in rows if any(c.strip() for c in r)]
    if not rows:
        raise CycleError(where, "the file is empty (expected a header time_s,speed_kmh[,grade_pct])")
    header = [c.strip() for c in rows[0]]
    for form in FORMATS:
        if form.time in header:
            break
    else:
        form = FORMATS[0]
    for col in (form.time, form.speed):
        if col not in header:
            raise CycleError(f"{where}: row {first_row}", f"missing column {col!r} (header is {','.join(header)}; "
                             f"formats read: time_s,speed_kmh[,grade_pct], FASTSim's, EPA's schedules)")
    known = (form.time, form.speed) + ((form.grade,) if form.grade else ()) + form.ignored
    unknown = [c for c in header if c not in known]
    if unknown:
        raise CycleError(f"{where}: row {first_row}", f"unknown column {unknown[0]!r} (allowed in {form.name} files: "
                         f"{', '.join(known)})")
    return rows, first_row, form


def parse_cycle(text: str, name: str, source: str | None = None) -> Cycle:
    """Parse a cycle file's text in any of the formats the module names; errors name
    `source: row N, column C` (the column as the file names it)."""
    where = source or name
    rows, first_row, form = _rows_and_format(text, where)
    header = [c.strip() for c in rows[0]]
    index = {c: header.index(c) for c in (form.time, form.speed, form.grade) if c in header}
    if len(rows) < 3:
        raise CycleError(where, "needs at least two samples after the header")
    times, speeds, grades = [], [], []
    for n, row in enumerate(rows[1:], start=first_row + 1):
        if len(row) != len(header):
            raise CycleError(f"{where}: row {n}", f"has {len(row)} fields, the header has {len(header)}")
        values = {}
        for col, i in index.items():
            cell = row[i].strip()
            try:
                value = float(cell)
            except ValueError:
                raise CycleError(f"{where}: row {n}, column {col}", f"not a number: {cell!r}") from None
            if not math.isfinite(value):
                raise CycleError(f"{where}: row {n}, column {col}", f"not a finite number: {cell!r}")
            values[col] = value
        t, v = values[form.time], values[form.speed] * form.to_kmh
        g = values.get(form.grade, 0.0) * form.to_pct
        if t < 0:
            raise CycleError(f"{where}: row {n}, column {form.time}", f"negative time {t}")
        if times and t <= times[-1]:
            raise CycleError(f"{where}: row {n}, column {form.time}", f"time {t} does not increase (previous {times[-1]})")
        if v < 0:
            raise CycleError(f"{where}: row {n}, column {form.speed}", f"negative speed {values[form.speed]}")
        if v > MAX_SPEED_KMH:
            raise CycleError(f"{where}: row {n}, column {form.speed}", f"speed {v:g} km/h exceeds {MAX_SPEED_KMH}")
        if abs(g) > MAX_GRADE_PCT:
            raise CycleError(f"{where}: row {n}, column {form.grade}", f"grade {g:g} % outside +-{MAX_GRADE_PCT}")
        times.append(t)
        speeds.append(v)
        grades.append(g)
    return Cycle(name, tuple(times), tuple(speeds), tuple(grades))


def load_advisor_mat(path: Path) -> Cycle:
    """An ADVISOR cycle file: `cyc_mph` [time s, speed mph] and, if present, `cyc_grade`
    [distance m, grade ratio] (a step function of distance in ADVISOR: each grade holds
    from its distance on), put on the time axis through the cycle's own distance."""
    import numpy as np
    from scipy.io import loadmat
    where = path.name
    try:
        data = loadmat(str(path))
    except (OSError, ValueError, NotImplementedError) as exc:
        raise CycleError(where, f"not a MATLAB file scipy can read: {exc}") from None
    trace = np.asarray(data.get("cyc_mph", np.empty((0, 0))), dtype=float)
    if trace.ndim != 2 or trace.shape[1] != 2 or len(trace) < 2:
        raise CycleError(f"{where}: cyc_mph", "missing, or not a [time s, speed mph] table of two rows or more")
    speed_kmh = trace[:, 1] * KMH_PER_MPH
    grade_pct = np.zeros(len(trace))
    if "cyc_grade" in data:
        grade = np.asarray(data["cyc_grade"], dtype=float)
        if grade.ndim != 2 or grade.shape[1] != 2 or not len(grade):
            raise CycleError(f"{where}: cyc_grade", "not a [distance m, grade] table")
        distance_m = np.concatenate(([0.0], np.cumsum(0.5 * (speed_kmh[1:] + speed_kmh[:-1]) / KMH_PER_MPS * np.diff(trace[:, 0]))))
        at = np.clip(np.searchsorted(grade[:, 0], distance_m, side="right") - 1, 0, len(grade) - 1)
        grade_pct = grade[at, 1] * 100.0
    text = "time_s,speed_kmh,grade_pct\n" + "".join(f"{t!r},{v!r},{g!r}\n" for t, v, g in
                                                      zip(trace[:, 0].tolist(), speed_kmh.tolist(), grade_pct.tolist()))
    return parse_cycle(text, path.stem, source=where)  # the same checks as any file


def builtin_dir() -> Path:
    """The installed cycle files (the project's `cycles/` folder, packaged as
    `sim_core.cycle_data`); from a source tree that is not installed, `cycles/` itself."""
    try:
        package = importlib.import_module("sim_core.cycle_data")
    except ModuleNotFoundError:
        return Path(__file__).resolve().parent.parent / "cycles"
    return Path(next(iter(package.__path__)))


def builtin_names() -> list[str]:
    return sorted(p.stem for p in builtin_dir().glob("*.csv"))


def load_cycle(name_or_path: str | Path) -> Cycle:
    """A built-in cycle by name (`arterial`) or any CSV file by path."""
    text_name = str(name_or_path)
    path = Path(text_name)
    if not path.suffix and text_name in builtin_names():
        path = builtin_dir() / f"{text_name}.csv"
    elif not path.exists():
        known = ", ".join(builtin_names())
        raise CycleError("cycle", f"no built-in cycle or file {text_name!r} (built-in: {known})")
    if path.suffix.lower() == ".mat":
        return load_advisor_mat(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise CycleError(str(path), f"cannot read: {exc}") from None
    return parse_cycle(text, path.stem, source=path.name)


def write_cycle_csv(cycle: Cycle) -> str:
    has_grade = any(g != 0.0 for g in cycle.grade_pct)
    out = ["time_s,speed_kmh" + (",grade_pct" if has_grade else "")]
    for t, v, g in zip(cycle.time_s, cycle.speed_kmh, cycle.grade_pct):
        out.append(f"{t:g},{v:.2f}" + (f",{g:g}" if has_grade else ""))
    return "\n".join(out) + "\n"

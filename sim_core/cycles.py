"""Driving cycles: requested speed (and grade) over time.

File formats, recognised by their header (one row per sample, time strictly increasing
from >= 0, each column named once, numbers in plain decimal or exponent notation; a
malformed file is rejected with the row and column named):
- shev-dash's own CSV: `time_s,speed_kmh[,grade_pct]`;
- FASTSim's CSV: `time_seconds,speed_meters_per_second[,grade]` (FASTSim 3) or
  `cycSecs,cycMps[,cycGrade]` (FASTSim 2), grade a ratio; their road-type column is ignored;
- EPA's dynamometer schedules (the `.txt` files): a title line, then
  `Test Time, secs<TAB>Target Speed, mph`, then tab-separated rows;
- ADVISOR's `.mat` cycles (by path): `cyc_mph` as [s, mph] and, if present, `cyc_grade` as
  [distance m, grade ratio], put on the time axis through the cycle's own distance.
Built-in cycles live in the project's `cycles/` folder and are loaded by name.

Sizes are checked before anything is built: a file is read a line at a time and refused at
MAX_CYCLE_ROWS samples, a file by path over MAX_CYCLE_FILE_BYTES is not read, and a `.mat`
file's compressed variables are inflated in a streaming pass, counted and thrown away,
before scipy reads it (a 255 KB file that inflates to 256 MiB once took 7.5 GB).
"""

from __future__ import annotations

import csv
import importlib
import io
import itertools
import re
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

from .errors import CycleError
from .maps import Table1D
from .units import KMH_PER_MPH, KMH_PER_MPS

REQUIRED_COLUMNS = ("time_s", "speed_kmh")
OPTIONAL_COLUMNS = ("grade_pct",)
EPA_HEADER = ("Test Time, secs", "Target Speed, mph")
MAX_SPEED_KMH = 400.0
MAX_GRADE_PCT = 30.0
MAX_CYCLE_ROWS = 500_000  # 13.9 h at 10 Hz
MAX_CYCLE_FILE_BYTES = 64 * 1024 * 1024  # a CSV of MAX_CYCLE_ROWS takes 10-20 MB
MAX_MAT_FILE_BYTES = 16 * 1024 * 1024
MAX_MAT_INFLATED_BYTES = 64 * 1024 * 1024
NUMBER = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")  # not Python's 1_0, inf, nan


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


def _header_and_format(lines: Iterable[str], where: str):
    """(reader, header, its row number, format) of a file's lines: the reader is positioned
    after the header (blank rows skipped)."""
    lines = iter(lines)
    head = list(itertools.islice(lines, 2))
    if head:
        head[0] = head[0].lstrip("\ufeff")  # a spreadsheet's byte-order mark
    if len(head) > 1 and tuple(c.strip() for c in head[1].rstrip("\r\n").split("\t")) == EPA_HEADER:
        reader, first_row = csv.reader(itertools.chain(head[1:], lines), delimiter="\t"), 2  # after EPA's title line
    else:
        reader, first_row = csv.reader(itertools.chain(head, lines)), 1
    header = next((row for row in _rows(reader, first_row, where)), None)
    if header is None:
        raise CycleError(where, "the file is empty (expected a header time_s,speed_kmh[,grade_pct])")
    header = [c.strip() for c in header]
    at = f"{where}: row {reader.line_num + first_row - 1}"
    for form in FORMATS:
        if form.time in header:
            break
    else:
        form = FORMATS[0]
    for col in (form.time, form.speed):
        if col not in header:
            raise CycleError(at, f"missing column {col!r} (header is {','.join(header)}; "
                                 f"formats read: time_s,speed_kmh[,grade_pct], FASTSim's, EPA's schedules)")
    known = (form.time, form.speed) + ((form.grade,) if form.grade else ()) + form.ignored
    unknown = [c for c in header if c not in known]
    if unknown:
        raise CycleError(at, f"unknown column {unknown[0]!r} (allowed in {form.name} files: {', '.join(known)})")
    twice = next((c for c in header if header.count(c) > 1), None)
    if twice is not None:
        raise CycleError(at, f"column {twice!r} appears twice")
    return reader, header, first_row, form


def _rows(reader, first_row: int, where: str):
    """The reader's rows that are not blank."""
    try:
        for row in reader:
            if any(c.strip() for c in row):
                yield row
    except csv.Error as exc:  # e.g. a bare carriage return inside a line
        raise CycleError(f"{where}: row {reader.line_num + first_row - 1}", f"not valid CSV: {exc}") from None


def _number(cell: str, at: str) -> float:
    if not NUMBER.fullmatch(cell):
        if cell.lower().lstrip("+-") in ("inf", "infinity", "nan"):
            raise CycleError(at, f"not a finite number: {cell!r}")
        raise CycleError(at, f"not a number: {cell!r}")
    return float(cell)


def read_cycle(lines: Iterable[str], name: str, source: str | None = None) -> Cycle:
    """A cycle from a file's lines (read one at a time, MAX_CYCLE_ROWS at most) in any of the
    formats the module names; errors name `source: row N, column C` (the column as the file
    names it)."""
    where = source or name
    reader, header, first_row, form = _header_and_format(lines, where)
    index = {c: header.index(c) for c in (form.time, form.speed, form.grade) if c in header}
    times, speeds, grades = [], [], []
    for row in _rows(reader, first_row, where):
        n = reader.line_num + first_row - 1
        if len(times) >= MAX_CYCLE_ROWS:
            raise CycleError(f"{where}: row {n}", f"more than {MAX_CYCLE_ROWS} samples (a cycle may have that many)")
        if len(row) != len(header):
            raise CycleError(f"{where}: row {n}", f"has {len(row)} fields, the header has {len(header)}")
        values = {col: _number(row[i].strip(), f"{where}: row {n}, column {col}") for col, i in index.items()}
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
    if len(times) < 2:
        raise CycleError(where, "needs at least two samples after the header")
    return Cycle(name, tuple(times), tuple(speeds), tuple(grades))


def parse_cycle(text: str, name: str, source: str | None = None) -> Cycle:
    """`read_cycle` of a file's whole text."""
    return read_cycle(io.StringIO(text), name, source)


def _check_file_size(path: Path, limit: int, where: str) -> None:
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise CycleError(where, f"cannot read: {exc.strerror or exc}") from None
    if size > limit:
        raise CycleError(where, f"the file has {size} bytes; a cycle file may have {limit}")


MAT5_HEADER_BYTES = 128
MI_COMPRESSED = 15


def check_mat_inflation(data: bytes, where: str, limit: int = MAX_MAT_INFLATED_BYTES) -> None:
    """Refuse a MATLAB 5 file whose compressed variables inflate beyond `limit` bytes in all:
    each is inflated in pieces that are counted and thrown away, so the check costs no
    memory. (Other files, MATLAB 4 and 7.3, hold nothing compressed that scipy inflates.)"""
    if len(data) < MAT5_HEADER_BYTES or data[126:128] not in (b"IM", b"MI"):
        return
    order = "<" if data[126:128] == b"IM" else ">"
    at, total = MAT5_HEADER_BYTES, 0
    while at + 8 <= len(data):
        kind, size = struct.unpack_from(order + "II", data, at)
        if kind >> 16:  # the small data element format: its data in the tag itself
            at += 8
            continue
        element = data[at + 8:at + 8 + size]
        at += 8 + size + (-size % 8 if kind != MI_COMPRESSED else 0)
        if kind != MI_COMPRESSED:
            continue
        inflater = zlib.decompressobj()
        try:
            while element:
                total += len(inflater.decompress(element, 1 << 20))
                if total > limit:
                    raise CycleError(where, f"its variables inflate to more than {limit} bytes (a cycle needs a few kB)")
                element = inflater.unconsumed_tail
        except zlib.error as exc:
            raise CycleError(where, f"a compressed variable is damaged: {exc}") from None


def load_advisor_mat(path: Path) -> Cycle:
    """An ADVISOR cycle file: `cyc_mph` [time s, speed mph] and, if present, `cyc_grade`
    [distance m, grade ratio] (a step function of distance in ADVISOR: each grade holds
    from its distance on), put on the time axis through the cycle's own distance."""
    import numpy as np
    from scipy.io import loadmat
    where = path.name
    _check_file_size(path, MAX_MAT_FILE_BYTES, where)
    check_mat_inflation(path.read_bytes(), where)
    try:
        data = loadmat(str(path), variable_names=["cyc_mph", "cyc_grade"])
    except Exception as exc:  # scipy's readers raise many kinds for a file that is not what it claims
        raise CycleError(where, f"not a MATLAB file scipy can read ({type(exc).__name__}: {exc})") from None

    def table(key: str, what: str):
        value = data.get(key)
        try:
            array = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            array = None
        if array is None or array.ndim != 2 or array.shape[1] != 2 or not 1 <= len(array) <= MAX_CYCLE_ROWS:
            kind = f"{value.dtype} array {value.shape}" if isinstance(value, np.ndarray) else type(value).__name__
            raise CycleError(f"{where}: {key}", f"not {what} of at most {MAX_CYCLE_ROWS} rows (found {kind})")
        return array

    if "cyc_mph" not in data:
        raise CycleError(f"{where}: cyc_mph", "missing: an ADVISOR cycle holds cyc_mph, a [time s, speed mph] table")
    trace = table("cyc_mph", "a numeric [time s, speed mph] table")
    speed_kmh = trace[:, 1] * KMH_PER_MPH
    grade_pct = np.zeros(len(trace))
    if "cyc_grade" in data:
        grade = table("cyc_grade", "a numeric [distance m, grade] table")
        distance_m = np.concatenate(([0.0], np.cumsum(0.5 * (speed_kmh[1:] + speed_kmh[:-1]) / KMH_PER_MPS * np.diff(trace[:, 0]))))
        at = np.clip(np.searchsorted(grade[:, 0], distance_m, side="right") - 1, 0, len(grade) - 1)
        grade_pct = grade[at, 1] * 100.0
    lines = itertools.chain(["time_s,speed_kmh,grade_pct\n"],
                            (f"{t!r},{v!r},{g!r}\n" for t, v, g in zip(trace[:, 0].tolist(), speed_kmh.tolist(), grade_pct.tolist())))
    return read_cycle(lines, path.stem, source=where)  # the same checks as any file


def read_cycle_file(path: str | Path, name: str | None = None) -> Cycle:
    """A cycle file by path, read a line at a time (its size checked first)."""
    path = Path(path)
    if path.suffix.lower() == ".mat":
        return load_advisor_mat(path)
    _check_file_size(path, MAX_CYCLE_FILE_BYTES, path.name)
    try:
        with open(path, encoding="utf-8") as lines:
            return read_cycle(lines, name or path.stem, source=path.name)
    except (OSError, UnicodeDecodeError) as exc:
        raise CycleError(path.name, f"cannot read: {exc}") from None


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
    return read_cycle_file(path)


def write_cycle_csv(cycle: Cycle) -> str:
    has_grade = any(g != 0.0 for g in cycle.grade_pct)
    out = ["time_s,speed_kmh" + (",grade_pct" if has_grade else "")]
    for t, v, g in zip(cycle.time_s, cycle.speed_kmh, cycle.grade_pct):
        out.append(f"{t:g},{v:.2f}" + (f",{g:g}" if has_grade else ""))
    return "\n".join(out) + "\n"

"""Driving cycles: requested speed (and grade) over time.

File format: CSV with a header `time_s,speed_kmh[,grade_pct]`, one row per sample, time
strictly increasing from >= 0. A malformed file is rejected with the row and column named.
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
from .units import KMH_PER_MPS

REQUIRED_COLUMNS = ("time_s", "speed_kmh")
OPTIONAL_COLUMNS = ("grade_pct",)
MAX_SPEED_KMH = 400.0
MAX_GRADE_PCT = 30.0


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


def parse_cycle(text: str, name: str, source: str | None = None) -> Cycle:
    """Parse cycle CSV text; errors name `source:row N, column C`."""
    where = source or name
    reader = csv.reader(io.StringIO(text))
    try:
        rows = list(reader)
    except csv.Error as exc:  # e.g. a bare carriage return inside a line
        raise CycleError(f"{where}: row {reader.line_num}", f"not valid CSV: {exc}") from None
    rows = [r for r in rows if any(c.strip() for c in r)]
    if not rows:
        raise CycleError(where, "the file is empty (expected a header time_s,speed_kmh[,grade_pct])")
    header = [c.strip() for c in rows[0]]
    for col in REQUIRED_COLUMNS:
        if col not in header:
            raise CycleError(f"{where}: row 1", f"missing column {col!r} (header is {','.join(header)})")
    unknown = [c for c in header if c not in REQUIRED_COLUMNS + OPTIONAL_COLUMNS]
    if unknown:
        raise CycleError(f"{where}: row 1", f"unknown column {unknown[0]!r} (allowed: time_s, speed_kmh, grade_pct)")
    index = {c: header.index(c) for c in header}
    if len(rows) < 3:
        raise CycleError(where, "needs at least two samples after the header")
    times, speeds, grades = [], [], []
    for n, row in enumerate(rows[1:], start=2):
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
        t, v = values["time_s"], values["speed_kmh"]
        g = values.get("grade_pct", 0.0)
        if t < 0:
            raise CycleError(f"{where}: row {n}, column time_s", f"negative time {t}")
        if times and t <= times[-1]:
            raise CycleError(f"{where}: row {n}, column time_s", f"time {t} does not increase (previous {times[-1]})")
        if v < 0:
            raise CycleError(f"{where}: row {n}, column speed_kmh", f"negative speed {v}")
        if v > MAX_SPEED_KMH:
            raise CycleError(f"{where}: row {n}, column speed_kmh", f"speed {v} km/h exceeds {MAX_SPEED_KMH}")
        if abs(g) > MAX_GRADE_PCT:
            raise CycleError(f"{where}: row {n}, column grade_pct", f"grade {g} % outside +-{MAX_GRADE_PCT}")
        times.append(t)
        speeds.append(v)
        grades.append(g)
    return Cycle(name, tuple(times), tuple(speeds), tuple(grades))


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

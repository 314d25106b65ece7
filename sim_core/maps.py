"""Lookup tables: piecewise-linear 1-D and bilinear 2-D, clamped at the edges.

A table checks its data and keeps it in a table bank of its own (`sim_core.kernel`): the
interpolation is the kernel's `lookup1`/`lookup2`, the same code the compiled kernel runs,
here on a list of plain floats (a scalar lookup on lists costs about a tenth of numpy's).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .errors import ParameterError
from .kernel import TableBank, lookup1, lookup2


MAP_KEYS = {  # what a block's measured map file (`<section>.map_file`, JSON) holds
    "engine": ("speed_radps", "torque_nm", "fuel_g_per_s", "max_torque_nm"),
    "generator": ("speed_radps", "torque_nm", "efficiency"),
    "motor": ("speed_radps", "torque_nm", "efficiency"),
    "battery": ("soc", "temperature_c", "ocv_v", "r_discharge_ohm", "r_charge_ohm"),
}


def read_map_file(section: str, name: str, base_dir: str) -> dict | None:
    """The measured maps of block `section` in the JSON file `name` (relative to the vehicle
    file's folder `base_dir`), every key it needs there and every value finite; None for no
    file (the parametric default)."""
    if not name:
        return None
    path = Path(name) if Path(name).is_absolute() else Path(base_dir) / name
    label = f"{section}.map_file"
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ParameterError(label, f"file not found: {path}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ParameterError(label, f"cannot read {path}: {exc}") from None
    if not isinstance(data, dict):
        raise ParameterError(label, "must hold a JSON object")
    missing = [k for k in MAP_KEYS[section] if k not in data]
    if missing:
        raise ParameterError(f"{label}: {missing[0]}", f"missing from {path.name} (needs {', '.join(MAP_KEYS[section])})")
    for key in MAP_KEYS[section]:
        _check_finite(f"{label}: {key}", data[key])
    return data


def _check_finite(name: str, value: Any) -> None:
    items = value if isinstance(value, list) else [value]
    for i, v in enumerate(items):
        if isinstance(v, list):
            _check_finite(f"{name}[{i}]", v)
        elif isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ParameterError(f"{name}[{i}]", f"must be a finite number, got {v!r}")


def _computed(values, shape: tuple[int, ...]) -> list | None:
    """A computed array (a fuzzy surface's axes and map) of `shape`, all finite, as lists: it is
    checked whole. None for anything else, which the checks below take value by value and name
    the entry at fault."""
    if isinstance(values, np.ndarray) and values.shape == shape and np.isfinite(values).all():
        return values.tolist()
    return None


def _check_axis(name: str, axis: Sequence[float]) -> list[float]:
    computed = _computed(axis, (len(axis),)) if len(axis) >= 2 else None
    if computed is not None and (np.diff(axis) > 0).all():
        return computed
    values = [float(v) for v in axis]
    if len(values) < 2:
        raise ParameterError(name, "an axis needs at least 2 points")
    for i, v in enumerate(values):
        if not math.isfinite(v):
            raise ParameterError(f"{name}[{i}]", f"not a finite number ({v})")
        if i and v <= values[i - 1]:
            raise ParameterError(f"{name}[{i}]", "axis must increase strictly")
    return values


def _check_values(name: str, values: Sequence[float], n: int) -> list[float]:
    computed = _computed(values, (n,))
    if computed is not None:
        return computed
    out = [float(v) for v in values]
    if len(out) != n:
        raise ParameterError(name, f"has {len(out)} values, the axis has {n}")
    for i, v in enumerate(out):
        if not math.isfinite(v):
            raise ParameterError(f"{name}[{i}]", f"not a finite number ({v})")
    return out


class Table1D:
    """y(x) by linear interpolation; x outside the axis is clamped to its ends."""

    __slots__ = ("xs", "ys", "bank")

    def __init__(self, xs: Sequence[float], ys: Sequence[float], name: str = "table"):
        self.xs = _check_axis(f"{name}.x", xs)
        self.ys = _check_values(f"{name}.y", ys, len(self.xs))
        bank = TableBank()
        bank.add1(self.xs, self.ys)
        self.bank = bank.values

    def __call__(self, x: float) -> float:
        return lookup1(self.bank, 0, x)

    def add_to(self, bank: TableBank) -> int:
        """Copy the table into a model's bank; returns its offset there."""
        return bank.add1(self.xs, self.ys)


class Table2D:
    """z(x, y) by bilinear interpolation on a grid; rows follow x, columns follow y."""

    __slots__ = ("xs", "ys", "z", "_bank")

    def __init__(self, xs: Sequence[float], ys: Sequence[float],
                 z: Sequence[Sequence[float]], name: str = "map"):
        self.xs = _check_axis(f"{name}.x", xs)
        self.ys = _check_axis(f"{name}.y", ys)
        if len(z) != len(self.xs):
            raise ParameterError(f"{name}.z", f"has {len(z)} rows, the x axis has {len(self.xs)}")
        self.z = _computed(z, (len(self.xs), len(self.ys))) or [
            _check_values(f"{name}.z[{i}]", row, len(self.ys)) for i, row in enumerate(z)]
        self._bank = None

    @property
    def bank(self) -> list[float]:
        """The table alone, as the kernel's lookups read it; made when first read (a fuzzy
        surface, rebuilt at a live retune, is read only from the model's bank)."""
        if self._bank is None:
            bank = TableBank()
            bank.add2(self.xs, self.ys, self.z)
            self._bank = bank.values
        return self._bank

    def __call__(self, x: float, y: float) -> float:
        return lookup2(self.bank, 0, x, y)

    def add_to(self, bank: TableBank) -> int:
        """Copy the table into a model's bank; returns its offset there."""
        return bank.add2(self.xs, self.ys, self.z)

    def to_dict(self) -> dict:
        return {"x": list(self.xs), "y": list(self.ys), "z": [list(r) for r in self.z]}

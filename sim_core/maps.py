"""Lookup tables: piecewise-linear 1-D and bilinear 2-D, clamped at the edges.

Plain-Python floats and `bisect` on purpose: one scalar lookup costs well under a
microsecond, about ten times less than numpy on scalars, and the step loop does several.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from typing import Sequence

from .errors import ParameterError


def _check_axis(name: str, axis: Sequence[float]) -> list[float]:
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
    out = [float(v) for v in values]
    if len(out) != n:
        raise ParameterError(name, f"has {len(out)} values, the axis has {n}")
    for i, v in enumerate(out):
        if not math.isfinite(v):
            raise ParameterError(f"{name}[{i}]", f"not a finite number ({v})")
    return out


def _uniform_step(axis: list[float]) -> float:
    """The spacing of an evenly spaced axis, or 0.0 when it is not evenly spaced."""
    step = (axis[-1] - axis[0]) / (len(axis) - 1)
    tol = 1e-9 * (axis[-1] - axis[0])
    if all(abs(axis[0] + i * step - v) <= tol for i, v in enumerate(axis)):
        return step
    return 0.0


class _Axis:
    """Locates a value on an axis: the cell index and the fraction within it.

    Evenly spaced axes (all generated maps) are located arithmetically, others by bisection.
    """

    __slots__ = ("values", "first", "end", "last", "inv_step")

    def __init__(self, values: list[float]):
        self.values = values
        self.first = values[0]
        self.end = values[-1]
        self.last = len(values) - 2
        step = _uniform_step(values)
        self.inv_step = 1.0 / step if step else 0.0

    def locate(self, v: float) -> tuple[int, float]:
        if v <= self.first:
            return 0, 0.0
        if v >= self.end:
            return self.last, 1.0
        if self.inv_step:
            f = (v - self.first) * self.inv_step
            i = int(f)
            if i > self.last:
                i = self.last
            return i, f - i
        axis = self.values
        i = bisect_right(axis, v) - 1
        if i > self.last:
            i = self.last
        return i, (v - axis[i]) / (axis[i + 1] - axis[i])


class Table1D:
    """y(x) by linear interpolation; x outside the axis is clamped to its ends."""

    __slots__ = ("xs", "ys", "_locate")

    def __init__(self, xs: Sequence[float], ys: Sequence[float], name: str = "table"):
        self.xs = _check_axis(f"{name}.x", xs)
        self.ys = _check_values(f"{name}.y", ys, len(self.xs))
        self._locate = _Axis(self.xs).locate

    def __call__(self, x: float) -> float:
        i, f = self._locate(x)
        y0 = self.ys[i]
        return y0 + f * (self.ys[i + 1] - y0)


class Table2D:
    """z(x, y) by bilinear interpolation on a grid; rows follow x, columns follow y."""

    __slots__ = ("xs", "ys", "z", "_locate_x", "_locate_y", "_grid")

    def __init__(self, xs: Sequence[float], ys: Sequence[float],
                 z: Sequence[Sequence[float]], name: str = "map"):
        self.xs = _check_axis(f"{name}.x", xs)
        self.ys = _check_axis(f"{name}.y", ys)
        if len(z) != len(self.xs):
            raise ParameterError(f"{name}.z", f"has {len(z)} rows, the x axis has {len(self.xs)}")
        self.z = [_check_values(f"{name}.z[{i}]", row, len(self.ys)) for i, row in enumerate(z)]
        ax, ay = _Axis(self.xs), _Axis(self.ys)
        self._locate_x = ax.locate
        self._locate_y = ay.locate
        # Evenly spaced on both axes: the lookup below is done inline, without method calls.
        self._grid = ((ax.first, ax.end, ax.inv_step, ax.last, ay.first, ay.end, ay.inv_step, ay.last)
                      if ax.inv_step and ay.inv_step else None)

    def __call__(self, x: float, y: float) -> float:
        grid = self._grid
        if grid is None:
            i, fx = self._locate_x(x)
            j, fy = self._locate_y(y)
        else:
            x0, x1, inv_x, last_x, y0, y1, inv_y, last_y = grid
            if x <= x0:
                i, fx = 0, 0.0
            elif x >= x1:
                i, fx = last_x, 1.0
            else:
                fx = (x - x0) * inv_x
                i = int(fx)
                if i > last_x:
                    i = last_x
                fx -= i
            if y <= y0:
                j, fy = 0, 0.0
            elif y >= y1:
                j, fy = last_y, 1.0
            else:
                fy = (y - y0) * inv_y
                j = int(fy)
                if j > last_y:
                    j = last_y
                fy -= j
        r0 = self.z[i]
        r1 = self.z[i + 1]
        a = r0[j] + fy * (r0[j + 1] - r0[j])
        b = r1[j] + fy * (r1[j + 1] - r1[j])
        return a + fx * (b - a)

    def column_at(self, x: float) -> list[float]:
        """The row interpolated at x: z(x, y) for every y of the grid."""
        i, fx = self._locate_x(x)
        r0, r1 = self.z[i], self.z[i + 1]
        return [a + fx * (b - a) for a, b in zip(r0, r1)]

    def to_dict(self) -> dict:
        return {"x": list(self.xs), "y": list(self.ys), "z": [list(r) for r in self.z]}

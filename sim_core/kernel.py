"""The model's compute kernel: how each block's physics is written once and run two ways.

Every equation of the plant lives in a small function marked `@kernel_function` in its
block's module. Such a function is plain Python (the interpreted kernel calls it as it is,
on plain floats: a debugger steps through it) and numba compiles it into the compiled kernel
(`sim_core.compiled`) when a compiled function calls it (numba's `register_jitable`). There
is no second copy of the model.

The data those functions work on is explicit:
- a **record** per block for its state and one for its constants, declared once as a list of
  field names (`RecordSpec`): a slots object for the interpreted kernel, a one-element
  numpy structured array for the compiled one (numba reads and writes its fields in place);
- a **group** of records that travel together (`RecordGroup`: the plant's, the control
  side's), declared once as member names and records; the compiled loop takes each group as
  one structured array (a few arguments, unboxed in a fraction of a microsecond, where a
  tuple of records costs microseconds);
- a **table bank**: every lookup table of a vehicle in one flat list of floats (an array
  for the compiled kernel), each table a header and its axes and values at an offset that
  the block's constants record names. `lookup1` and `lookup2` interpolate in it.

Integer codes (engine state, working mode) are floats in the records, as they are in logs.
"""

from __future__ import annotations

import contextlib
from typing import Sequence

import numpy as np

try:  # numba compiles the kernel; without it the same functions run interpreted
    from numba.extending import register_jitable
    kernel_function = register_jitable(error_model="numpy")
except ImportError:  # pragma: no cover - numba is a dependency; this keeps sim_core importable without it
    def kernel_function(fn):
        return fn


class RecordSpec:
    """The fields of one record (a block's state or constants, a signal of the bus), all
    float64. `python_type` is the record's class for Python code and the interpreted kernel
    (a signal's class is this one: `signals.ControlCommand` is `COMMAND.python_type`);
    `doc` and `module` are that class's docstring and home (where pickle finds it)."""

    def __init__(self, name: str, fields: Sequence[str], doc: str | None = None, module: str = __name__):
        self.name = name
        self.fields = tuple(fields)
        self.dtype = np.dtype([(f, np.float64) for f in self.fields])
        self.python_type = type(name, (), {"__slots__": self.fields, "__init__": _zero_fields,
                                           "__repr__": _record_repr, "__doc__": doc, "__module__": module})
        array_members = {f: _array_field(i) for i, f in enumerate(self.fields)}
        self.array_type = type(name + "Array", (), {"__slots__": ("array", "_flat"), "__init__": _wrap_array,
                                                    "__repr__": _record_repr, "fields": self.fields, **array_members})

    def new(self, compiled: bool = False, **values):
        """A record with every field 0.0 (or `values`): a slots object for the interpreted
        kernel; for the compiled one, a view of a one-element structured array (`.array`, what
        a compiled function is passed) whose fields read and write as plain floats."""
        record = self.array_type(np.zeros(1, self.dtype)) if compiled else self.python_type()
        for key, value in values.items():
            setattr(record, key, value)
        return record

    def copy_into(self, source, target) -> None:
        for f in self.fields:
            setattr(target, f, float(getattr(source, f)))


class RecordGroup:
    """Records that go into the kernel together, as one argument, declared once as
    member name -> `RecordSpec` (FASTSim's idea: each block's records declared with it, the
    loop's arguments following from the declarations instead of a positional list kept by hand).

    The kernel reads a member as an attribute (`plant.vehicle.speed_mps`): compiled, the group
    is a one-element structured array whose fields are its members' records (numba reads a
    nested field at a fixed offset, as fast as a record passed alone); interpreted, a slots
    object holding the records themselves."""

    def __init__(self, name: str, members: dict[str, RecordSpec]):
        self.name = name
        self.members = dict(members)
        self.dtype = np.dtype([(n, spec.dtype) for n, spec in self.members.items()])
        self.python_type = type(name, (), {"__slots__": tuple(self.members), "__repr__": _group_repr})

    def flat_index(self, member: str, field: str) -> int | None:
        """Where field `field` of member `member` lies in the group's array read as float64s
        (None if the group has no such field)."""
        spec = self.members.get(member)
        if spec is None or field not in spec.fields:
            return None
        return (self.dtype.fields[member][1] + spec.dtype.fields[field][1]) // 8

    def assemble(self, compiled: bool, **records) -> tuple:
        """(the group of `records`, what the kernel is handed). A member not given gets a
        blank record (what the kernel never reads on this run: an outside controller's
        records, the strategies not in use). Compiled, what the kernel is handed is a new
        structured array holding every record's values, and each given record is moved
        into it: the object its block holds reads and writes that memory from now on."""
        unknown = set(records) - set(self.members)
        if unknown:
            raise TypeError(f"{self.name} has no member {', '.join(sorted(unknown))}")
        group = self.python_type()
        for name, spec in self.members.items():
            record = records.get(name)
            setattr(group, name, record if record is not None else spec.new(compiled))
        if not compiled:
            return group, group
        array = np.zeros(1, self.dtype)
        for name in self.members:
            record = getattr(group, name)
            place = array[name]
            place.view(np.float64)[:] = record._flat
            _wrap_array(record, place)
        return group, array


def _group_repr(self) -> str:
    return f"{type(self).__name__}(" + ", ".join(f"{n}={getattr(self, n)!r}" for n in self.__slots__) + ")"


def _zero_fields(self) -> None:
    for f in self.__slots__:
        setattr(self, f, 0.0)


def _wrap_array(self, array: np.ndarray) -> None:
    self.array = array
    self._flat = array.view(np.float64)  # the same memory, read by position


def _array_field(index: int) -> property:
    def get(self):
        return self._flat.item(index)

    def put(self, value):
        self._flat[index] = value

    return property(get, put)


def _record_repr(self) -> str:
    names = getattr(self, "fields", None) or self.__slots__
    return f"{type(self).__name__}(" + ", ".join(f"{f}={getattr(self, f)!r}" for f in names) + ")"


def field_property(record: str, name: str, convert=float) -> property:
    """A read-only attribute that shows field `name` of the record held in attribute `record`
    (`p_term = field_property("s", "p_term")`), converted to a plain Python value."""
    def get(self):
        return convert(getattr(getattr(self, record), name))

    return property(get, doc=f"{record}.{name}")


# ----- the table bank ----------------------------------------------------------------------
# A table at offset `at`: [n_x, inv_step_x, ...x axis..., y values] (1-D) or
# [n_x, n_y, inv_step_x, inv_step_y, ...x axis..., ...y axis..., z row by row] (2-D), or
# a plain run of values read by index (`add_values`).
# inv_step is 1/spacing for an evenly spaced axis (located arithmetically), 0 otherwise
# (located by bisection).


def uniform_inverse_step(axis: Sequence[float]) -> float:
    """1/spacing of an evenly spaced axis, or 0.0 when it is not evenly spaced."""
    n = len(axis)
    step = (axis[-1] - axis[0]) / (n - 1)
    tol = 1e-9 * (axis[-1] - axis[0])
    if (np.abs(axis[0] + np.arange(n) * step - np.asarray(axis, dtype=float)) <= tol).all():
        return 1.0 / step
    return 0.0


class TableBank:
    """Collects the tables of one model into one flat list; `add1`/`add2` return offsets.

    A table replaced for good (a strategy rebuilt live, a new regen table) is `release`d: the
    next table of the same length takes its place instead of growing the bank, so a slider
    dragged for minutes keeps the bank the size it was. A released place is written only by
    a later `add`: a table is released once nothing reads it (the kernel has the one that
    replaced it). So a table that takes a released place is written straight into the array
    the compiled kernel reads (`array`), even while it runs: a live retune copies one table,
    not the bank (17 000 floats, 0.5 ms, for the default car's controller)."""

    def __init__(self) -> None:
        self.values: list[float] = []
        self._lengths: dict[int, int] = {}  # offset -> length of each table
        self._free: dict[int, list[int]] = {}  # length -> offsets of released tables
        self._collected: list[int] | None = None
        self._array: np.ndarray | None = None  # made when asked for after the bank grew

    def add1(self, xs: Sequence[float], ys: Sequence[float]) -> int:
        return self._place([float(len(xs)), uniform_inverse_step(xs), *map(float, xs), *map(float, ys)])

    def add_values(self, values: Sequence[float]) -> int:
        """A plain run of values, no header (read by index: a schedule's steps)."""
        return self._place([float(v) for v in values])

    def add2(self, xs: Sequence[float], ys: Sequence[float], z: Sequence[Sequence[float]]) -> int:
        table = [float(len(xs)), float(len(ys)), uniform_inverse_step(xs), uniform_inverse_step(ys),
                 *map(float, xs), *map(float, ys)]
        for row in z:
            table += row if isinstance(row, list) else map(float, row)  # a map's checked rows are floats
        return self._place(table)

    def _place(self, table: list[float]) -> int:
        free = self._free.get(len(table))
        if free:
            at = free.pop()
            self.values[at:at + len(table)] = table
            if self._array is not None:
                self._array[at:at + len(table)] = table
        else:
            at = len(self.values)
            self.values += table
            self._array = None
        self._lengths[at] = len(table)
        if self._collected is not None:
            self._collected.append(at)
        return at

    @contextlib.contextmanager
    def collecting(self):
        """Yields the list of offsets of the tables added inside the block (what a strategy
        built there owns, to `release` when it is replaced)."""
        outer, self._collected = self._collected, []
        try:
            yield self._collected
        finally:
            if outer is not None:
                outer.extend(self._collected)
            self._collected = outer

    def release(self, offsets: Sequence[int]) -> None:
        """The tables at `offsets` are no longer read: a later table of the same length may
        take their place."""
        for at in offsets:
            self._free.setdefault(self._lengths[at], []).append(at)

    def array(self) -> np.ndarray:
        """The bank as the compiled kernel reads it (the same array until the bank grows)."""
        if self._array is None:
            self._array = np.array(self.values, dtype=np.float64)
        return self._array


@kernel_function
def locate(bank, axis_at, n, inv_step, x):
    """Cell index i and fraction f of x on the axis of n points stored from `axis_at`,
    clamped to the ends (f = 0 below the first point, 1 above the last)."""
    first = bank[axis_at]
    if x <= first:
        return 0, 0.0
    if inv_step > 0.0:  # evenly spaced: located arithmetically
        f = (x - first) * inv_step
        i = int(f)
        if i > n - 2:
            return n - 2, 1.0
        return i, f - i
    return locate_by_bisection(bank, axis_at, n, x)


@kernel_function
def locate_by_bisection(bank, axis_at, n, x):
    """`locate` on an unevenly spaced axis (x above its first point)."""
    if x >= bank[axis_at + n - 1]:
        return n - 2, 1.0
    lo, hi = 0, n - 1  # bank[axis_at + lo] <= x < bank[axis_at + hi]
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if bank[axis_at + mid] <= x:
            lo = mid
        else:
            hi = mid
    x0 = bank[axis_at + lo]
    return lo, (x - x0) / (bank[axis_at + lo + 1] - x0)


@kernel_function
def locate1(bank, at, x):
    """`locate` on the axis of the 1-D table at `at`."""
    return locate(bank, at + 2, int(bank[at]), bank[at + 1], x)


@kernel_function
def value_at1(bank, at, i, f):
    """The 1-D table at `at` at a located cell: tables on one axis share one `locate1`."""
    y0 = bank[at + 2 + int(bank[at]) + i]
    return y0 + f * (bank[at + 3 + int(bank[at]) + i] - y0)


@kernel_function
def lookup1(bank, at, x):
    """y(x) by linear interpolation, clamped at the axis ends."""
    i, f = locate1(bank, at, x)
    return value_at1(bank, at, i, f)


@kernel_function
def locate2(bank, at, x, y):
    """Where (x, y) lies on the grid of the 2-D table at `at`: (cell, ny, fx, fy), `cell` the
    offset of its corner value from the table's start; tables on the same grid share one
    `locate2` (the same cell and fractions in each)."""
    nx = int(bank[at])
    ny = int(bank[at + 1])
    x_axis = at + 4
    i, fx = locate(bank, x_axis, nx, bank[at + 2], x)
    j, fy = locate(bank, x_axis + nx, ny, bank[at + 3], y)
    return 4 + nx + ny + i * ny + j, ny, fx, fy


@kernel_function
def value_at2(bank, at, cell, ny, fx, fy):
    """The 2-D table at `at` at a located cell, by bilinear interpolation."""
    r0 = at + cell
    r1 = r0 + ny
    a = bank[r0] + fy * (bank[r0 + 1] - bank[r0])
    b = bank[r1] + fy * (bank[r1 + 1] - bank[r1])
    return a + fx * (b - a)


@kernel_function
def lookup2(bank, at, x, y):
    """z(x, y) by bilinear interpolation on the grid, clamped at the edges."""
    cell, ny, fx, fy = locate2(bank, at, x, y)
    return value_at2(bank, at, cell, ny, fx, fy)

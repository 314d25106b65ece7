"""Calculated signals (CANape's formulas): named expressions over the recorded signals, with a
unit the user gives, kept in the data directory (`calculated.json`, written whole) so they
outlast a restart and go with every layout that plots them.

One may use those defined before it. They are computed off the paced loop, on the recorder's
rows as they come (`mc.hub`: every row, for plots and captures), and in a run's logs from its
journal (the definitions a run started with are kept with it).
"""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim_core.cache import write_atomically
from sim_core.errors import InputError

from .expressions import Expression, Stream, check_name
from .variables import CALCULATED, RECORDED_NAMES, Variable

MAX_CALCULATED = 50
MAX_UNIT = 16


@dataclass(frozen=True)
class Calculated:
    name: str
    expression: Expression
    unit: str
    description: str = ""

    def as_json(self) -> dict:
        return {"name": self.name, "expression": self.expression.text, "unit": self.unit, "description": self.description}

    def variable(self) -> Variable:
        return Variable(self.name, self.unit, self.description or f"= {self.expression.text}", CALCULATED, self.expression.text)


def parse_definitions(items, field: str = "calculated") -> tuple[Calculated, ...]:
    """Definitions (JSON: name, expression, unit[, description]) checked in their order, each
    against the recorded signals and the ones before it."""
    if not isinstance(items, list) or len(items) > MAX_CALCULATED:
        raise InputError(field, f"must be a list of at most {MAX_CALCULATED} definitions")
    out: list[Calculated] = []
    for k, item in enumerate(items):
        if not isinstance(item, dict):
            raise InputError(f"{field}[{k}]", "must be an object with name, expression and unit")
        out.append(define(item.get("name"), item.get("expression"), item.get("unit", ""), item.get("description", ""),
                          out, field=f"{field}[{k}]"))
    return tuple(out)


def define(name, expression, unit, description, before, field: str = "calculated") -> Calculated:
    """One definition, checked: its name (no recorded signal's, none of `before`'s), its
    expression over the recorded signals and `before`, its unit and description (text)."""
    known = RECORDED_NAMES | {c.name for c in before}
    check_name(name, RECORDED_NAMES | {c.name for c in before}, f"{field}.name")
    if not isinstance(unit, str) or len(unit) > MAX_UNIT or any(ch in unit for ch in "<>\"'&"):
        raise InputError(f"{field}.unit", f"must be a unit of at most {MAX_UNIT} characters, got {unit!r}")
    if not isinstance(description, str) or len(description) > 200:
        raise InputError(f"{field}.description", "must be text of at most 200 characters")
    return Calculated(name, Expression.parse(expression, known, f"{field}.expression"), unit, description)


class CalculatedSignals:
    """The rig's calculated signals, in definition order; thread-safe; kept in `path`."""

    def __init__(self, path: Path | None = None):
        self.path = path
        self._lock = threading.Lock()
        self._items: tuple[Calculated, ...] = ()
        self.revision = 0  # one more at every change: a stream of the old ones is stale
        if path is not None and path.exists():
            try:
                self._items = parse_definitions(json.loads(path.read_text()))
            except (OSError, ValueError, InputError):
                self._items = ()  # a damaged file: the rig starts without them (it is rewritten at the next change)

    @property
    def items(self) -> tuple[Calculated, ...]:
        return self._items

    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self._items)

    def get(self, name: str) -> Calculated:
        for item in self._items:
            if item.name == name:
                return item
        raise KeyError(name)

    def put(self, name: str, expression: str, unit: str = "", description: str = "") -> Calculated:
        """Define or redefine `name` (a redefinition keeps its place; it may use only those
        before it)."""
        with self._lock:
            names = [c.name for c in self._items]
            at = names.index(name) if name in names else len(names)
            if at == len(names) and len(names) >= MAX_CALCULATED:
                raise InputError("name", f"at most {MAX_CALCULATED} calculated signals")
            item = define(name, expression, unit, description, self._items[:at])
            items = list(self._items)
            items[at:at + 1] = [item]
            parse_definitions([c.as_json() for c in items])  # the ones after it still hold
            self._store(tuple(items))
            return item

    def remove(self, name: str) -> None:
        with self._lock:
            if name not in self.names():
                raise KeyError(name)
            users = [c.name for c in self._items if name in c.expression.names]
            if users:
                raise InputError("name", f"{name!r} is used by {', '.join(users)}: remove those first")
            self._store(tuple(c for c in self._items if c.name != name))

    def merge(self, items: tuple[Calculated, ...]) -> list[str]:
        """Add those of `items` (a layout's) not defined here; a name defined here otherwise is
        left as it is and returned (the caller says so)."""
        with self._lock:
            here = {c.name: c for c in self._items}
            differ = [c.name for c in items if c.name in here and c.as_json() != here[c.name].as_json()]
            new = tuple(c for c in items if c.name not in here)
            if new:
                self._store(parse_definitions([c.as_json() for c in (*self._items, *new)]))
            return differ

    def _store(self, items: tuple[Calculated, ...]) -> None:
        if self.path is not None:
            write_atomically(self.path, json.dumps([c.as_json() for c in items], indent=1).encode())
        self._items = items
        self.revision += 1


def computed(items: tuple[Calculated, ...], columns: dict, raster_s: float, streams: dict | None = None) -> dict:
    """Each calculated signal on `columns` (the recorded signals' rows), in order (one may use
    those before it). `streams`: name -> `Stream`, carried from block to block (made as needed)."""
    values = dict(columns)
    out = {}
    for item in items:
        if streams is None:
            result = item.expression.evaluate(values, raster_s)
        else:
            stream = streams.get(item.name)
            if stream is None or stream.expression is not item.expression:
                stream = streams[item.name] = Stream(item.expression, raster_s)
            result = stream.feed(values)
        values[item.name] = out[item.name] = np.asarray(result, dtype=float)
    return out

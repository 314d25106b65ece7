"""Every parameter the car takes while it drives, as a calibration tool lists them: each live
numeric field of every section (the strategies' included) and each entry of a live table
(`controller.regen_fraction[2]`), with its unit, description and the range its declaration
gives; searchable by name, unit and description. The value is read and a change built here,
once, for every front end."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from sim_core.params import SECTIONS
from sim_core.paramspec import slider_range


@dataclass(frozen=True)
class Tunable:
    key: str  # section.name, or section.name[i] for one entry of a table
    unit: str
    description: str
    low: float | None
    high: float | None

    def matches(self, words: list[str]) -> bool:
        text = f"{self.key} {self.unit} {self.description}".lower()
        return all(word in text for word in words)


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def live_numbers(params):
    """(section, field, value) of each live parameter of the car `params` that is a number or
    a table of numbers: what a calibration tool may set while it drives (names and flags not)."""
    for section, cls in SECTIONS.items():
        record = getattr(params, section)
        for f in dataclasses.fields(cls):
            if not f.metadata.get("live"):
                continue
            value = getattr(record, f.name)
            if _is_number(value) or (isinstance(value, tuple) and value and all(_is_number(v) for v in value)):
                yield section, f, value


def tunables(params) -> tuple[Tunable, ...]:
    """The live numeric parameters of the car `params`, tables entry by entry."""
    out = []
    for section, f, value in live_numbers(params):
        meta = f.metadata
        span = slider_range(f) or (meta.get("ge"), meta.get("le"))
        unit, doc = str(meta.get("unit") or ""), str(meta.get("doc") or "")
        if isinstance(value, tuple):
            out.extend(Tunable(f"{section}.{f.name}[{i}]", unit, f"{doc} (entry {i})", *span) for i in range(len(value)))
        else:
            out.append(Tunable(f"{section}.{f.name}", unit, doc, *span))
    return tuple(out)


def find(params, text: str, limit: int = 60) -> list[Tunable]:
    """The live parameters whose key, unit or description hold every word of `text`."""
    words = [w for w in str(text).lower().split() if w]
    return [t for t in tunables(params) if t.matches(words)][:limit]


def value_of(params, key: str) -> float:
    """A parameter's present value; `section.key[i]` is one entry of a table."""
    section, _, name = key.partition(".")
    name, _, index = name.partition("[")
    value = getattr(getattr(params, section), name)
    return float(value[int(index[:-1])] if index else value)


def change_of(params, key: str, value: float) -> dict:
    """The change of parameters that sets `key` (one entry of a table: the whole table)."""
    dotted, _, index = key.partition("[")
    if not index:
        return {dotted: value}
    section, _, name = dotted.partition(".")
    table = list(getattr(getattr(params, section), name))
    table[int(index[:-1])] = value
    return {dotted: table}

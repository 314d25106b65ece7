"""Typed, documented, range-checked parameter records.

Every block declares its parameters as a frozen dataclass whose fields carry a unit, a
one-line description and their bounds through `spec(...)`. `check_record` enforces them
and names the offending field (`section.key`) in its error.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

from .errors import ParameterError

MAX_TABLE_POINTS = 1024  # a table parameter's points (a curve's; the maps are files of their own)


def spec(default: Any, unit: str, doc: str, *, gt: float | None = None, ge: float | None = None,
         lt: float | None = None, le: float | None = None, live: bool = False,
         choices: "tuple[str, ...] | Callable[[], tuple[str, ...]] | None" = None,
         search: tuple[float, float] | None = None, label: str | None = None, axis: str | None = None):
    """A dataclass field with unit, description, bounds and whether it may change mid-run.
    `search` is where a sensible value lies (inside the bounds, narrower than what the model
    accepts): the range a calibration explores and a live slider spans. `label` is the short
    name people read on a slider (default: the field's name). `axis`: for a table's values, the
    field of the same section that holds its axis (the pair is one curve in DCM)."""
    meta = {"unit": unit, "doc": doc, "gt": gt, "ge": ge, "lt": lt, "le": le, "live": live,
            "choices": choices, "search": search, "label": label, "axis": axis}
    if isinstance(default, (list, tuple)):
        return dataclasses.field(default_factory=lambda: tuple(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _check_number(name: str, value: Any, meta: dict) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(name, f"must be a number, got {value!r:.60}")
    try:
        value = float(value)
    except OverflowError:
        raise ParameterError(name, f"must be a finite number, got an integer of {len(str(abs(value)))} digits") from None
    if not math.isfinite(value):
        raise ParameterError(name, f"must be finite, got {value}")
    unit = f" {meta['unit']}" if meta["unit"] and meta["unit"] != "-" else ""
    for key, ok, word in (("gt", lambda b: value > b, ">"), ("ge", lambda b: value >= b, ">="),
                          ("lt", lambda b: value < b, "<"), ("le", lambda b: value <= b, "<=")):
        bound = meta.get(key)
        if bound is not None and not ok(bound):
            raise ParameterError(name, f"must be {word} {bound}{unit}, got {value}{unit}")
    return value


def coerce_field(section: str, f: dataclasses.Field, value: Any) -> Any:
    """Check one value against its field's declared type and bounds; return it normalised."""
    name = f"{section}.{f.name}"
    meta = f.metadata
    kind = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
    if kind == "bool":
        if not isinstance(value, bool):
            raise ParameterError(name, f"must be true or false, got {value!r}")
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise ParameterError(name, f"must be a string, got {value!r}")
        choices = choices_of(meta)
        if choices and value not in choices:
            raise ParameterError(name, f"must be one of {', '.join(choices)}, got {value!r}")
        return value
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                raise ParameterError(name, f"must be a whole number, got {value!r}")
        _check_number(name, value, meta)
        return int(value)
    if kind.startswith("tuple"):
        if not isinstance(value, (list, tuple)) or not value:
            raise ParameterError(name, f"must be a non-empty list of numbers, got {value!r:.60}")
        if len(value) > MAX_TABLE_POINTS:
            raise ParameterError(name, f"has {len(value)} points; a table may have {MAX_TABLE_POINTS}")
        return tuple(_check_number(f"{name}[{i}]", v, meta) for i, v in enumerate(value))
    return _check_number(name, value, meta)


def check_record(section: str, record: Any) -> None:
    """Validate every field of a parameter dataclass in place (raises ParameterError)."""
    for f in dataclasses.fields(record):
        coerce_field(section, f, getattr(record, f.name))
    post = getattr(record, "check", None)
    if post is not None:
        post(section)


def build_record(cls: type, section: str, values: dict[str, Any]):
    """Make a `cls` from a mapping, rejecting unknown keys and bad values by name."""
    if not isinstance(values, dict):
        raise ParameterError(section, f"must be a table of keys, got {values!r}")
    known = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ParameterError(f"{section}.{unknown[0]}",
                             f"unknown parameter (known: {', '.join(sorted(known))})")
    kwargs = {k: coerce_field(section, known[k], v) for k, v in values.items()}
    record = cls(**kwargs)
    check_record(section, record)
    return record


def record_to_dict(record: Any) -> dict[str, Any]:
    out = {}
    for f in dataclasses.fields(record):
        v = getattr(record, f.name)
        out[f.name] = list(v) if isinstance(v, tuple) else v
    return out


def describe(record_cls: type) -> list[dict[str, Any]]:
    """Field name, unit, description, bounds and default of every parameter of a section."""
    rows = []
    for f in dataclasses.fields(record_cls):
        default = f.default if f.default is not dataclasses.MISSING else list(f.default_factory())
        rows.append({"name": f.name, "unit": f.metadata.get("unit"), "doc": f.metadata.get("doc"),
                     "default": default, "live": f.metadata.get("live", False),
                     **{k: f.metadata.get(k) for k in ("gt", "ge", "lt", "le") if f.metadata.get(k) is not None},
                     **({"choices": list(choices_of(f.metadata))} if f.metadata.get("choices") else {}),
                     **({"search": list(f.metadata["search"])} if f.metadata.get("search") else {})})
    return rows


def json_schema(f: dataclasses.Field) -> dict[str, Any]:
    """The JSON schema of one parameter's values, as `coerce_field` checks them (its bounds,
    its choices, a table's points), with its description and unit."""
    meta = f.metadata
    kind = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
    bounds = {name: meta[key] for key, name in (("gt", "exclusiveMinimum"), ("ge", "minimum"), ("lt", "exclusiveMaximum"),
                                                ("le", "maximum")) if meta.get(key) is not None}
    if kind == "bool":
        value: dict[str, Any] = {"type": "boolean"}
    elif kind == "str":
        value = {"type": "string", **({"enum": list(choices_of(meta))} if meta.get("choices") else {})}
    elif kind.startswith("tuple"):
        value = {"type": "array", "items": {"type": "number", **bounds}, "minItems": 1, "maxItems": MAX_TABLE_POINTS}
    else:
        value = {"type": "integer" if kind == "int" else "number", **bounds}
    return {"anyOf": [value], "description": f"{meta['doc']} [{meta['unit']}]"}


@dataclasses.dataclass(frozen=True)
class Slider:
    """A live slider for one parameter: `section.key` (or `section.key[i]`, one entry of a
    table), its label and range."""
    key: str
    label: str
    low: float
    high: float
    step: float


def slider_range(f: dataclasses.Field) -> tuple[float, float] | None:
    """The range a live slider of `f` spans: its `search` range where it has one, else its
    inclusive bounds (`ge`, `le`) when both are declared; None otherwise (an exclusive bound
    is not a value a slider may stop at)."""
    meta = f.metadata
    if meta.get("search"):
        return meta["search"]
    low, high = meta.get("ge"), meta.get("le")
    return None if low is None or high is None else (low, high)


def slider(key: str, f: dataclasses.Field, label: str | None = None) -> Slider:
    """The slider of a live numeric field, from its own declaration (`slider_range`); a step of
    at most a hundredth of the range (1, 2 or 5 x 10^n)."""
    meta = f.metadata
    if not meta.get("live"):
        raise ParameterError(key, "is not live: it cannot have a slider")
    span = slider_range(f)
    if span is None:
        raise ParameterError(key, "a slider needs a search range or both bounds")
    low, high = span
    raw = (high - low) / 100.0
    magnitude = 10.0 ** math.floor(math.log10(raw))
    step = max(m * magnitude for m in (1.0, 2.0, 5.0) if m * magnitude <= raw * 1.001)
    unit = meta.get("unit")
    text = label or meta.get("label") or f.name.replace("_", " ")
    return Slider(key, f"{text} ({unit})" if unit and unit != "-" else text, float(low), float(high), step)


def choices_of(meta) -> tuple[str, ...] | None:
    """A field's allowed values: a tuple, or a function giving the present ones (a registry)."""
    choices = meta.get("choices")
    return choices() if callable(choices) else choices


def require_increasing(name: str, values: tuple[float, ...]) -> None:
    for i in range(1, len(values)):
        if values[i] <= values[i - 1]:
            raise ParameterError(f"{name}[{i}]", "values must increase strictly")


def require_same_length(name: str, a: tuple, b: tuple, other: str) -> None:
    if len(a) != len(b):
        raise ParameterError(name, f"has {len(a)} values but {other} has {len(b)}")

"""ASAM DCM 2.0, the calibration tools' text exchange format (INCA, CANape, ControlDesk read and
write it), for a vehicle's parameters: a scalar is a `FESTWERT` (a number in `WERT`, a text in
`TEXT`, a flag as 0 or 1), a list of coefficients a `FESTWERTEBLOCK`, a table whose values go
with an axis parameter (the regen share over speed: `spec(axis=...)`) a `KENNLINIE` with the
axis in `ST/X`, and a map a `KENNFELD` (`ST/X`, then an `ST/Y` and a `WERT` line per y). Each
carries its description (`LANGNAME`) and units (`EINHEIT_W`, `EINHEIT_X`, `EINHEIT_Y`).

No library of the Python package lists reads or writes DCM (the format is short text); this
module is both directions, and numbers go through `repr` and `float`, so an export read back
gives every value to the last digit.
"""

from __future__ import annotations

import dataclasses
import re
import shlex
from dataclasses import dataclass

from sim_core.errors import InputError
from sim_core.params import SECTIONS, Params, field_of

HEADER = "KONSERVIERUNG_FORMAT 2.0"
BLOCKS = ("FESTWERT", "FESTWERTEBLOCK", "KENNLINIE", "KENNFELD")
MAX_DCM_BYTES = 1_000_000
NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_.\[\]]*$")


@dataclass
class Entry:
    """One block of a DCM file: its kind and name, texts, axes and values."""
    kind: str
    name: str
    size: tuple[int, ...] = ()
    long_name: str = ""
    unit: str = ""
    unit_x: str = ""
    unit_y: str = ""
    text: str | None = None
    x: list[float] = dataclasses.field(default_factory=list)
    y: list[float] = dataclasses.field(default_factory=list)
    values: list[float] = dataclasses.field(default_factory=list)  # a map's row by row (one row per y)
    line: int = 0


def _number(value) -> str:
    return repr(float(value))


def _quoted(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def write(entries: list[Entry], comment: str = "") -> str:
    """The DCM text of `entries`."""
    out = [f"* {line}" for line in comment.splitlines()] + [HEADER, ""]
    for e in entries:
        size = "".join(f" {n}" for n in e.size)
        out.append(f"{e.kind} {e.name}{size}")
        if e.long_name:
            out.append(f"   LANGNAME {_quoted(e.long_name)}")
        for key, unit in (("EINHEIT_X", e.unit_x), ("EINHEIT_Y", e.unit_y), ("EINHEIT_W", e.unit)):
            if unit:
                out.append(f"   {key} {_quoted(unit)}")
        if e.kind == "KENNFELD":
            out.append("   ST/X " + " ".join(_number(v) for v in e.x))
            nx = len(e.x)
            for k, y in enumerate(e.y):
                out.append(f"   ST/Y {_number(y)}")
                out.append("   WERT " + " ".join(_number(v) for v in e.values[k * nx:(k + 1) * nx]))
        else:
            if e.kind == "KENNLINIE":
                out.append("   ST/X " + " ".join(_number(v) for v in e.x))
            if e.text is not None:
                out.append(f"   TEXT {_quoted(e.text)}")
            else:
                out.append("   WERT " + " ".join(_number(v) for v in e.values))
        out += ["END", ""]
    return "\n".join(out)


def read(text: str) -> list[Entry]:
    """The blocks of a DCM text; an InputError names the line of the first fault."""
    if not isinstance(text, str) or len(text.encode()) > MAX_DCM_BYTES:
        raise InputError("dcm", f"must be DCM text of at most {MAX_DCM_BYTES} bytes")
    entries: list[Entry] = []
    current: Entry | None = None
    seen_header = False
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line[0] in "*!":
            continue
        try:
            words = shlex.split(line, comments=False, posix=True)
        except ValueError as exc:
            raise InputError(f"dcm line {number}", f"cannot read it: {exc}") from None
        key, args = words[0], words[1:]
        where = f"dcm line {number}"
        if key == "KONSERVIERUNG_FORMAT":
            seen_header = True
            continue
        if current is None:
            if key not in BLOCKS:
                raise InputError(where, f"expected one of {', '.join(BLOCKS)}, got {key!r}")
            if not args or not NAME.match(args[0]):
                raise InputError(where, f"{key} needs a name")
            size = tuple(_count(a, where) for a in args[1:])
            current = Entry(key, args[0], size, line=number)
            continue
        if key == "END":
            _check_entry(current)
            entries.append(current)
            current = None
        elif key in ("LANGNAME", "EINHEIT_W", "EINHEIT_X", "EINHEIT_Y", "TEXT"):
            value = " ".join(args)
            attr = {"LANGNAME": "long_name", "EINHEIT_W": "unit", "EINHEIT_X": "unit_x", "EINHEIT_Y": "unit_y",
                    "TEXT": "text"}[key]
            setattr(current, attr, value)
        elif key == "ST/X":
            current.x.extend(_floats(args, where))
        elif key == "ST/Y":
            current.y.extend(_floats(args, where))
        elif key == "WERT":
            current.values.extend(_floats(args, where))
        elif key in ("FUNKTION", "DISPLAYNAME", "VAR"):
            continue  # what other tools add; nothing here needs it
        else:
            raise InputError(where, f"unknown keyword {key!r} in {current.kind} {current.name}")
    if current is not None:
        raise InputError(f"dcm line {current.line}", f"{current.kind} {current.name} has no END")
    if not seen_header:
        raise InputError("dcm", f"not a DCM file: no {HEADER} line")
    return entries


def _count(text: str, where: str) -> int:
    if not text.isdigit() or not 0 < int(text) <= 10_000:
        raise InputError(where, f"a size is a whole number in [1, 10000], got {text!r}")
    return int(text)


def _floats(words, where: str) -> list[float]:
    try:
        return [float(w) for w in words]
    except ValueError:
        raise InputError(where, f"numbers expected, got {' '.join(words)!r}") from None


def _check_entry(e: Entry) -> None:
    where = f"dcm line {e.line}"
    if e.kind == "FESTWERT" and e.text is None and len(e.values) != 1:
        raise InputError(where, f"FESTWERT {e.name} needs one WERT or a TEXT")
    if e.kind == "FESTWERTEBLOCK" and e.size and len(e.values) != e.size[0]:
        raise InputError(where, f"FESTWERTEBLOCK {e.name} says {e.size[0]} values and has {len(e.values)}")
    if e.kind == "KENNLINIE" and (len(e.x) != len(e.values) or (e.size and len(e.x) != e.size[0])):
        raise InputError(where, f"KENNLINIE {e.name} has {len(e.x)} axis points and {len(e.values)} values")
    if e.kind == "KENNFELD" and len(e.values) != len(e.x) * len(e.y):
        raise InputError(where, f"KENNFELD {e.name} has {len(e.x)} x {len(e.y)} points and {len(e.values)} values")


# ----- a vehicle's parameters ------------------------------------------------------------------

def _axes() -> dict[str, str]:
    """Each table parameter with an axis parameter (`section.values` -> `section.axis`)."""
    out = {}
    for section, cls in SECTIONS.items():
        for f in dataclasses.fields(cls):
            axis = f.metadata.get("axis")
            if axis:
                out[f"{section}.{f.name}"] = f"{section}.{axis}"
    return out


def params_entries(params: Params) -> list[Entry]:
    """Every parameter of `params` as DCM blocks (tables with their axis as curves)."""
    axes = _axes()
    axis_of = set(axes.values())
    entries = []
    for section, values in params.to_dict().items():
        if not isinstance(values, dict):
            continue
        for key, value in values.items():
            name = f"{section}.{key}"
            if name in axis_of:
                continue
            meta = field_of(name).metadata
            unit = "" if meta.get("unit") in (None, "-") else meta["unit"]
            doc = meta.get("doc", "")
            if name in axes:
                x = params.to_dict()[section][axes[name].split(".", 1)[1]]
                x_unit = field_of(axes[name]).metadata.get("unit", "")
                entries.append(Entry("KENNLINIE", name, (len(value),), doc, unit, "" if x_unit == "-" else x_unit,
                                     x=[float(v) for v in x], values=[float(v) for v in value]))
            elif isinstance(value, list):
                entries.append(Entry("FESTWERTEBLOCK", name, (len(value),), doc, unit, values=[float(v) for v in value]))
            elif isinstance(value, bool):
                entries.append(Entry("FESTWERT", name, (), doc, unit, values=[1.0 if value else 0.0]))
            elif isinstance(value, str):
                entries.append(Entry("FESTWERT", name, (), doc, unit, text=value))
            else:
                entries.append(Entry("FESTWERT", name, (), doc, unit, values=[float(value)]))
    return entries


def params_changes(entries: list[Entry]) -> dict:
    """The `section.key` values a DCM's blocks give (a curve's axis too), typed as each
    parameter's declaration; an unknown name or a wrong kind is an InputError naming its line."""
    axes = _axes()
    changes = {}
    for e in entries:
        where = f"dcm line {e.line}: {e.name}"
        try:
            f = field_of(e.name)
        except InputError:
            raise InputError(where, "no such parameter") from None
        kind = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
        if e.kind == "KENNLINIE":
            if e.name not in axes:
                raise InputError(where, "a curve here must be a table with an axis (KENNLINIE)")
            changes[axes[e.name]] = tuple(e.x)
            changes[e.name] = tuple(e.values)
        elif e.kind in ("FESTWERTEBLOCK", "KENNFELD"):
            if "tuple" not in kind:
                raise InputError(where, f"is a {kind}, not a block of values")
            changes[e.name] = tuple(e.values)
        elif "str" in kind:
            if e.text is None:
                raise InputError(where, "is text: give it as TEXT \"...\"")
            changes[e.name] = e.text
        elif e.text is not None:
            raise InputError(where, f"is a number ({kind}), not text")
        elif "bool" in kind:
            if e.values[0] not in (0.0, 1.0):
                raise InputError(where, f"is a flag: 0 or 1, got {e.values[0]!r}")
            changes[e.name] = e.values[0] == 1.0
        elif "int" in kind:
            changes[e.name] = int(e.values[0])
        else:
            changes[e.name] = e.values[0]
    return changes

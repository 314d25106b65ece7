"""The whole parameter set of a vehicle: one validated record per block.

A vehicle is a TOML file with one table per block (`[vehicle]`, `[engine]`, ...) and keys
whose names carry their units. Missing keys take the documented defaults; unknown keys,
wrong types and out-of-range values are rejected with the `section.key` named. Measured
maps are JSON files named by a block's `map_file` (relative to the vehicle file).
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .blocks.battery import BatteryParams
from .blocks.controller import ControllerParams
from .blocks.driver import DriverParams
from .blocks.engine import EngineParams
from .blocks.generator import GeneratorParams
from .blocks.motor import MotorParams
from .blocks.thermal import EnvironmentParams
from .blocks.vehicle import VehicleParams
from .errors import TOML_ERRORS, ParameterError, toml_of
from .maps import read_map_file
from .paramspec import build_record, coerce_field, json_schema, record_to_dict
from .strategies import strategies

DEFAULT_VEHICLE_FILE = Path(__file__).parent / "data" / "shev_default.toml"

BLOCK_SECTIONS: dict[str, type] = {
    "vehicle": VehicleParams,
    "driver": DriverParams,
    "engine": EngineParams,
    "generator": GeneratorParams,
    "motor": MotorParams,
    "battery": BatteryParams,
    "controller": ControllerParams,
    "environment": EnvironmentParams,
}


class _Sections(Mapping):
    """Every parameter section, by name: the blocks', then one per registered strategy that
    has parameters (read from the strategy registry each time, so a strategy loaded later
    brings its section)."""

    def _table(self) -> dict[str, type]:
        table = dict(BLOCK_SECTIONS)
        table.update((info.section, info.params_type) for info in strategies() if info.section)
        return table

    def __getitem__(self, name: str) -> type:
        return self._table()[name]

    def __iter__(self):
        return iter(self._table())

    def __len__(self) -> int:
        return len(self._table())


SECTIONS: Mapping[str, type] = _Sections()

@dataclass(frozen=True)
class Params:
    """A vehicle: one record per block, and one per registered strategy (`params.fuzzy`,
    `params.ecms`, ... read from `strategy_sections`; a strategy registered after this set
    was made reads as its defaults)."""

    vehicle: VehicleParams = field(default_factory=VehicleParams)
    driver: DriverParams = field(default_factory=DriverParams)
    engine: EngineParams = field(default_factory=EngineParams)
    generator: GeneratorParams = field(default_factory=GeneratorParams)
    motor: MotorParams = field(default_factory=MotorParams)
    battery: BatteryParams = field(default_factory=BatteryParams)
    controller: ControllerParams = field(default_factory=ControllerParams)
    environment: EnvironmentParams = field(default_factory=EnvironmentParams)
    strategy_sections: Mapping[str, Any] = field(default_factory=dict)
    base_dir: str = "."

    def __getattr__(self, name: str):
        if name.startswith("__") or name == "strategy_sections":
            raise AttributeError(name)
        record = self.strategy_sections.get(name)
        if record is not None:
            return record
        cls = SECTIONS.get(name) if name not in BLOCK_SECTIONS else None
        if cls is None:
            raise AttributeError(f"no parameter section {name!r}")
        return cls()

    def to_dict(self) -> dict[str, dict[str, Any]]:
        return {name: record_to_dict(getattr(self, name)) for name in SECTIONS}

    def with_overrides(self, overrides: dict[str, Any]) -> "Params":
        """A new validated set with `section.key` values replaced."""
        changed: dict[str, dict[str, Any]] = {}
        for dotted, value in overrides.items():
            section, key = split_key(dotted)
            changed.setdefault(section, {})[key] = value
        blocks, strategy_sections = {}, dict(self.strategy_sections)
        for section, values in changed.items():
            current = record_to_dict(getattr(self, section))
            current.update(values)
            record = build_record(SECTIONS[section], section, current)
            if section in BLOCK_SECTIONS:
                blocks[section] = record
            else:
                strategy_sections[section] = record
        return dataclasses.replace(self, **blocks, strategy_sections=strategy_sections)

    def map_data(self, section: str) -> dict | None:
        """The measured maps named by `section.map_file`, or None for the parametric default."""
        return read_map_file(section, getattr(self, section).map_file, self.base_dir)


def path_keys() -> set[str]:
    """The `section.key` names of parameters that hold a file path."""
    return {f"{name}.{f.name}" for name, cls in SECTIONS.items() for f in dataclasses.fields(cls)
            if f.metadata.get("unit") == "path"}


def live_params_schema() -> dict[str, Any]:
    """The JSON schema of a change of live parameters, by `section.key`, each with its own
    declaration's bounds (the sections of the strategies registered now)."""
    properties = {f"{section}.{f.name}": json_schema(f) for section, cls in SECTIONS.items()
                  for f in dataclasses.fields(cls) if f.metadata.get("live")}
    return {"title": "LiveParameters", "type": "object", "properties": properties, "additionalProperties": False,
            "minProperties": 1}


def refuse_paths(changes, current: "Params | None" = None) -> None:
    """Parameters from the network never name a file: a change of any path parameter (or, for
    a whole set, a path that differs from `current`'s) is refused by name."""
    for dotted in path_keys():
        section, key = dotted.split(".")
        if isinstance(changes, Params):
            if current is not None and getattr(getattr(changes, section), key) == getattr(getattr(current, section), key):
                continue
            if current is None and not getattr(getattr(changes, section), key):
                continue
        elif dotted not in changes:
            continue
        raise ParameterError(dotted, "a file path cannot be set over the network (set it in the vehicle file)")


def split_key(dotted: str) -> tuple[str, str]:
    section, _, key = dotted.partition(".")
    if section not in SECTIONS:
        raise ParameterError(dotted, f"unknown section {section!r} (known: {', '.join(SECTIONS)})")
    known = {f.name for f in dataclasses.fields(SECTIONS[section])}
    if key not in known:
        raise ParameterError(dotted, f"unknown parameter (known in [{section}]: {', '.join(sorted(known))})")
    return section, key


def field_of(dotted: str) -> dataclasses.Field:
    section, key = split_key(dotted)
    found = next((f for f in dataclasses.fields(SECTIONS[section]) if f.name == key), None)
    if found is None:
        raise ParameterError(dotted, f"{SECTIONS[section].__name__} has no parameter {key!r}")
    return found


MAX_PARAMS_FILE_BYTES = 1_000_000  # a vehicle file takes a few kB


def parse_override(text: str) -> tuple[str, Any]:
    """`section.key=value` from the command line; the value is read as TOML (number, bool,
    string, list), falling back to a bare string."""
    if "=" not in text:
        raise ParameterError(text, "an override must look like section.key=value")
    dotted, _, raw = text.partition("=")
    dotted = dotted.strip()
    f = field_of(dotted)
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except TOML_ERRORS:
        value = raw.strip()
    section = dotted.partition(".")[0]
    coerce_field(section, f, value)
    return dotted, value


def params_from_dict(data: dict[str, Any], base_dir: str = ".") -> Params:
    if not isinstance(data, dict):
        raise ParameterError("vehicle file", "must hold tables of parameters")
    unknown = sorted(set(data) - set(SECTIONS))
    if unknown:
        raise ParameterError(unknown[0], f"unknown section (known: {', '.join(SECTIONS)})")
    records = {name: build_record(cls, name, data.get(name, {})) for name, cls in SECTIONS.items()}
    blocks = {name: records.pop(name) for name in BLOCK_SECTIONS}
    return Params(**blocks, strategy_sections=records, base_dir=base_dir)


def load_params(path: str | Path | None = None) -> Params:
    """Read and validate a vehicle file (TOML); None reads the default vehicle."""
    path = Path(path) if path is not None else DEFAULT_VEHICLE_FILE
    try:
        if path.stat().st_size > MAX_PARAMS_FILE_BYTES:
            raise ParameterError("vehicle", f"{path} has {path.stat().st_size} bytes; a vehicle file may have {MAX_PARAMS_FILE_BYTES}")
        text = path.read_text()
    except FileNotFoundError:
        raise ParameterError("vehicle", f"file not found: {path}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ParameterError("vehicle", f"cannot read {path}: {exc}") from None
    if path.suffix.lower() != ".json":
        return params_from_dict(toml_of(text, str(path)), base_dir=str(path.parent))
    try:
        data = json.loads(text)
    except (json.JSONDecodeError, ValueError, RecursionError) as exc:
        raise ParameterError(str(path), f"not valid JSON: {str(exc)[:200]}") from None
    return params_from_dict(data, base_dir=str(path.parent))


def dump_toml(params: Params) -> str:
    """The parameter set as a TOML vehicle file (round-trips through `load_params`)."""
    lines = []
    for section, values in params.to_dict().items():
        lines.append(f"[{section}]")
        for key, value in values.items():
            lines.append(f"{key} = {_toml_value(value)}")
        lines.append("")
    return "\n".join(lines)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return repr(value)

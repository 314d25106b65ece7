"""The cycles a network client may name: the built-in ones and those uploaded to the data
directory. Names are checked against that list; no path ever comes from the network."""

from __future__ import annotations

import re
from pathlib import Path

from sim_core.cycles import Cycle, builtin_dir, builtin_names, parse_cycle
from sim_core.errors import InputError

from .export import write_text_atomic

CYCLE_NAME = re.compile(r"[A-Za-z0-9_-]{1,40}")
NAME_RULE = "1-40 letters, digits, '-' or '_'"


class CycleLibrary:
    def __init__(self, upload_dir: Path):
        self.upload_dir = Path(upload_dir)
        self.upload_dir.mkdir(parents=True, exist_ok=True)

    def names(self) -> list[str]:
        return sorted(set(builtin_names()) | {p.stem for p in self.upload_dir.glob("*.csv") if CYCLE_NAME.fullmatch(p.stem)})

    def path(self, name, field: str = "cycle") -> Path:
        """The file of a known cycle name (InputError naming `field` for anything else)."""
        if not isinstance(name, str) or not CYCLE_NAME.fullmatch(name):
            raise InputError(field, f"a cycle name is {NAME_RULE}, got {name!r}")
        uploaded = self.upload_dir / f"{name}.csv"
        if uploaded.is_file():
            return uploaded
        if name in builtin_names():
            return builtin_dir() / f"{name}.csv"
        raise InputError(field, f"unknown cycle {name!r} (known: {', '.join(self.names())})")

    def load(self, name) -> Cycle:
        path = self.path(name)
        return parse_cycle(path.read_text(), name, source=path.name)

    def add(self, name, text: str) -> Cycle:
        """Check and store an uploaded cycle under `name` (not a built-in's)."""
        if not isinstance(name, str) or not CYCLE_NAME.fullmatch(name):
            raise InputError("name", NAME_RULE)
        if name in builtin_names():
            raise InputError("name", f"{name!r} is a built-in cycle")
        cycle = parse_cycle(text, name, source="body")
        write_text_atomic(self.upload_dir / f"{name}.csv", text)
        return cycle

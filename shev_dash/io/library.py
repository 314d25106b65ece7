"""The cycles a network client may name: the built-in ones and those uploaded to the data
directory. Names are checked against that list; no path ever comes from the network.

Uploads are bounded (MAX_UPLOADED files, MAX_UPLOADED_BYTES in all), and the list of cycles
with their summaries is read from an index beside the files (`index.json`, rewritten
atomically), not by parsing every file at every request: an entry counts while its file's
size and modification time are the ones it was made from, and a file copied in by hand is
parsed once and indexed."""

from __future__ import annotations

import functools
import json
import re
import threading
from pathlib import Path

from sim_core.cycles import Cycle, builtin_dir, builtin_names, parse_cycle, read_cycle_file
from sim_core.errors import InputError

from .export import write_text_atomic

CYCLE_NAME = re.compile(r"[A-Za-z0-9_-]{1,40}")
NAME_RULE = "1-40 letters, digits, '-' or '_'"
MAX_UPLOADED = 200
MAX_UPLOADED_BYTES = 50_000_000
INDEX = "index.json"


@functools.cache
def _builtin_summary(name: str) -> dict:
    return read_cycle_file(builtin_dir() / f"{name}.csv", name).summary()


class CycleLibrary:
    def __init__(self, upload_dir: Path):
        self.upload_dir = Path(upload_dir)
        self.upload_dir.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()  # the index is read, amended and rewritten whole

    def _uploaded(self) -> dict[str, Path]:
        return {p.stem: p for p in self.upload_dir.glob("*.csv") if CYCLE_NAME.fullmatch(p.stem)}

    def names(self) -> list[str]:
        return sorted(set(builtin_names()) | set(self._uploaded()))

    def summaries(self) -> list[dict]:
        """Every cycle's summary, by name (uploaded ones from the index)."""
        with self._lock:
            index = self._read_index()
            fresh = {}
            for name, path in self._uploaded().items():
                stat = path.stat()
                entry = index.get(name)
                if not entry or entry.get("stamp") != [stat.st_size, stat.st_mtime_ns]:
                    try:
                        entry = {"stamp": [stat.st_size, stat.st_mtime_ns], "summary": self.load(name).summary()}
                    except InputError:
                        continue  # a file that is not a cycle is not offered
                fresh[name] = entry
            if fresh != index:
                self._write_index(fresh)
        uploaded = {name: entry["summary"] for name, entry in fresh.items()}
        return [(uploaded.get(n) or _builtin_summary(n)) | {"name": n} for n in self.names()]

    def _read_index(self) -> dict:
        try:
            data = json.loads((self.upload_dir / INDEX).read_text())
        except (OSError, ValueError):
            return {}
        return data if isinstance(data, dict) else {}

    def _write_index(self, index: dict) -> None:
        try:
            write_text_atomic(self.upload_dir / INDEX, json.dumps(index))
        except OSError:
            pass  # a full disk: the index is made again at the next listing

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
        return read_cycle_file(self.path(name), name)

    def add(self, name, text: str) -> Cycle:
        """Check and store an uploaded cycle under `name` (not a built-in's)."""
        if not isinstance(name, str) or not CYCLE_NAME.fullmatch(name):
            raise InputError("name", NAME_RULE)
        if name in builtin_names():
            raise InputError("name", f"{name!r} is a built-in cycle")
        cycle = parse_cycle(text, name, source="body")
        with self._lock:
            others = {n: p.stat().st_size for n, p in self._uploaded().items() if n != name}
            if len(others) >= MAX_UPLOADED:
                raise InputError("name", f"{len(others)} cycles are uploaded already (at most {MAX_UPLOADED}); "
                                         "replace one by its name")
            size = len(text.encode())
            if sum(others.values()) + size > MAX_UPLOADED_BYTES:
                raise InputError("body", f"the uploaded cycles would take {sum(others.values()) + size} bytes; "
                                         f"at most {MAX_UPLOADED_BYTES} in all")
            path = self.upload_dir / f"{name}.csv"
            write_text_atomic(path, text)
            index = self._read_index()
            stat = path.stat()
            index[name] = {"stamp": [stat.st_size, stat.st_mtime_ns], "summary": cycle.summary()}
            self._write_index(index)
        return cycle

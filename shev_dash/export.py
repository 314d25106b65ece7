"""Run-log export: CSV with units in the header, plus a JSON sidecar (parameters, events,
software version, summary)."""

from __future__ import annotations

import json
import math
from pathlib import Path

from sim_core.errors import InputError
from sim_core.history import SIGNALS, History

from . import __version__

FORMATS = {".csv": "csv"}


def check_log_path(path: str | Path) -> str:
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        raise InputError("log", f"unknown log format {suffix or '(none)'!r}: use {', '.join(sorted(FORMATS))}")
    parent = Path(path).parent
    if not parent.exists():
        raise InputError("log", f"folder does not exist: {parent}")
    return FORMATS[suffix]


def _number(v: float) -> str:
    return repr(v) if math.isfinite(v) else ""


def write_csv(path: Path, history: History) -> None:
    cols = [history.columns[sig.name] for sig in SIGNALS]
    with open(path, "w", newline="") as f:
        f.write(",".join(f"{sig.name} [{sig.unit}]" for sig in SIGNALS) + "\n")
        for row in zip(*cols):
            f.write(",".join(_number(v) for v in row) + "\n")


def sidecar(history: History, summary: dict | None, events: list) -> dict:
    return {
        "software": {"name": "shev-dash", "version": __version__},
        "raster_s": history.raster_s,
        "samples": len(history),
        "signals": [{"name": s.name, "unit": s.unit, "description": s.description} for s in SIGNALS],
        "events": events,
        "summary": {k: v for k, v in (summary or {}).items() if k != "params"},
        "params": (summary or {}).get("params"),
    }


def write_log(path: str | Path, history: History, summary: dict | None = None, events: list | None = None) -> Path:
    path = Path(path)
    fmt = check_log_path(path)
    writers = {"csv": write_csv}
    writers[fmt](path, history)
    side = path.with_suffix(path.suffix + ".json")
    side.write_text(json.dumps(sidecar(history, summary, events or []), indent=1, default=str))
    return path

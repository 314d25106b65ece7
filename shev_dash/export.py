"""Run-log export: CSV (units in the header), Parquet and ASAM MDF4 (`.mf4`, the format
ControlDesk records), each with a JSON sidecar holding parameters, events, software version
and summary. One exporter serves `shev-dash run --log`, the dashboard and the API.

pyarrow writes Parquet and asammdf writes MF4: both are well-kept libraries that other tools
(pandas, polars, asammdf's GUI, CANape, ControlDesk) read without converters.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from sim_core.errors import InputError
from sim_core.history import History

from . import __version__

FORMATS = {".csv": "csv", ".parquet": "parquet", ".mf4": "mf4"}
MEDIA_TYPES = {"csv": "text/csv", "parquet": "application/vnd.apache.parquet", "mf4": "application/octet-stream"}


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


def write_csv(path: Path, history: History, meta: dict) -> None:
    sigs = history.signals
    cols = [history.columns[sig.name] for sig in sigs]
    n = min(len(c) for c in cols)
    with open(path, "w", newline="") as f:
        f.write(",".join(f"{sig.name} [{sig.unit}]" for sig in sigs) + "\n")
        for k in range(n):
            f.write(",".join(_number(c[k]) for c in cols) + "\n")


def write_parquet(path: Path, history: History, meta: dict) -> None:
    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq
    sigs = history.signals
    n = min(len(history.columns[s.name]) for s in sigs)
    fields = [pa.field(s.name, pa.float64(), metadata={"unit": s.unit, "description": s.description}) for s in sigs]
    # through numpy: pyarrow copies a float buffer at once instead of converting item by item
    table = pa.table({s.name: pa.array(np.asarray(history.columns[s.name][:n], dtype=float)) for s in sigs},
                     schema=pa.schema(fields, metadata={"shev_dash": json.dumps(meta, default=str)}))
    pq.write_table(table, path)


def write_mf4(path: Path, history: History, meta: dict) -> None:
    import numpy as np
    from asammdf import MDF, Signal
    sigs = history.signals
    n = min(len(history.columns[s.name]) for s in sigs)
    time = np.array(history.columns["time_s"][:n], dtype=float)
    mdf = MDF(version="4.10")
    mdf.append([Signal(np.array(history.columns[s.name][:n], dtype=float), time, name=s.name,
                       unit=s.unit, comment=s.description) for s in sigs if s.name != "time_s"],
               comment=f"shev-dash {__version__} run log")
    mdf.save(path, overwrite=True)
    mdf.close()


WRITERS = {"csv": write_csv, "parquet": write_parquet, "mf4": write_mf4}


def load_writer_libraries() -> None:
    """Import pyarrow and asammdf now, before any run. Loading their compiled libraries holds
    the interpreter lock (measured here: pyarrow.parquet 85 ms, asammdf 500 ms); the first
    checkpoint of a run, importing them on the way, stalled the simulation thread by 40 ms."""
    import asammdf  # noqa: F401
    import pyarrow.parquet  # noqa: F401


def sidecar(history: History, summary: dict | None, events: list) -> dict:
    return {
        "software": {"name": "shev-dash", "version": __version__},
        "raster_s": history.raster_s,
        "samples": len(history),
        "signals": [{"name": s.name, "unit": s.unit, "description": s.description} for s in history.signals],
        "events": events,
        "summary": {k: v for k, v in (summary or {}).items() if k != "params"},
        "params": (summary or {}).get("params"),
    }


def write_atomic(fmt: str, path: Path, history, meta: dict) -> None:
    """Write to a temporary beside `path`, then rename: a reader never sees half a file.
    (The temporary keeps the real suffix: asammdf appends `.mf4` to any other.)"""
    tmp = path.with_name(f"{path.stem}.part{path.suffix}")
    WRITERS[fmt](tmp, history, meta)
    tmp.replace(path)


def write_log(path: str | Path, history: History, summary: dict | None = None, events: list | None = None) -> Path:
    """Write the log in the format its suffix names, and `<path>.json` beside it."""
    path = Path(path)
    fmt = check_log_path(path)
    meta = sidecar(history, summary, events or [])
    write_atomic(fmt, path, history, {k: meta[k] for k in ("software", "raster_s", "samples")})
    path.with_name(path.name + ".json").write_text(json.dumps(meta, indent=1, default=str))
    return path

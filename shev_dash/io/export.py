"""Run logs on disk: an append-only journal while a run records, and the exports built from it.

The journal is an Arrow IPC stream (`log.arrows`): each block of rows the recorder hands
over (a second at the 10 ms raster) is appended as one record batch and flushed, so a crash
(kill -9 included) loses at most the block being recorded. A journal cut short in the middle
of a batch is read up to its last whole batch. Exports are built from the journal by
streaming it batch by batch: CSV (units in the header), Parquet and ASAM MDF4 (`.mf4`, the
format ControlDesk records), each with a JSON sidecar holding parameters, events, software
version and summary.

Every file is written to a temporary name of its own beside its target and renamed into
place once complete (`write_atomic`): a reader never sees half a file, and writers never
share a temporary. pyarrow writes the journal, CSV and Parquet and asammdf writes MF4: both
are well-kept libraries that other tools (pandas, polars, asammdf's GUI, CANape,
ControlDesk) read without converters.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from sim_core.errors import InputError

from .. import __version__

FORMATS = {".csv": "csv", ".parquet": "parquet", ".mf4": "mf4"}
MEDIA_TYPES = {"csv": "text/csv", "parquet": "application/vnd.apache.parquet", "mf4": "application/octet-stream"}
PARQUET_ROW_GROUP = 100_000


def _process_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


FILE_MODE = 0o666 & ~_process_umask()  # what open() would give: mkstemp makes files private


def check_log_path(path: str | Path) -> str:
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        raise InputError("log", f"unknown log format {suffix or '(none)'!r}: use {', '.join(sorted(FORMATS))}")
    parent = Path(path).parent
    if not parent.exists():
        raise InputError("log", f"folder does not exist: {parent}")
    return FORMATS[suffix]


def load_writer_libraries() -> None:
    """Import pyarrow and asammdf now, before any run. Loading their compiled libraries holds
    the interpreter lock (measured here: pyarrow.parquet 85 ms, asammdf 500 ms); the first
    checkpoint of a run, importing them on the way, stalled the simulation thread by 40 ms."""
    import asammdf  # noqa: F401
    import pyarrow.ipc  # noqa: F401
    import pyarrow.parquet  # noqa: F401


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """A fresh temporary path beside `path`; renamed onto `path` when the block succeeds,
    removed when it fails. (The temporary keeps the real suffix: asammdf appends `.mf4` to
    any other.)"""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=f".part{path.suffix}")
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_text_atomic(path: Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_atomic(path: Path, write: Callable[[Path], None]) -> None:
    """Run `write(tmp)` on a temporary of its own, then rename it onto `path`."""
    with atomic_path(path) as tmp:
        write(tmp)


# ----- the journal ------------------------------------------------------------------------------


def log_schema(signals, raster_s: float, run: dict | None = None):
    """The journal's columns with their units, and what the log is: the software, the raster
    and the run's settings (`run`: its id, cycle, strategy, driver and so on), which every
    export carries from there."""
    import pyarrow as pa
    fields = [pa.field(s.name, pa.float64(), metadata={"unit": s.unit, "description": s.description}) for s in signals]
    meta = {"software": {"name": "shev-dash", "version": __version__}, "raster_s": raster_s, "run": run or {}}
    return pa.schema(fields, metadata={"shev_dash": json.dumps(meta, default=str)})


def run_title(meta: dict) -> str:
    """One line naming a log's run and its settings (an MF4 file's header comment)."""
    run = meta.get("run") or {}
    software = meta.get("software") or {}
    settings = ", ".join(f"{key} {value}" for key, value in run.items() if key != "id" and value not in (None, ""))
    return f"{software.get('name', 'shev-dash')} {software.get('version', '')} run {run.get('id', '(unnamed)')}: {settings}".strip()


class Journal:
    """The append-only log of one run (Arrow IPC stream), written by one thread."""

    def __init__(self, path: Path, signals, raster_s: float, run: dict | None = None):
        import pyarrow as pa
        self.path = Path(path)
        self.schema = log_schema(signals, raster_s, run)
        self.rows = 0
        self.bytes = 0
        self._file = open(self.path, "wb")
        try:
            self._writer = pa.ipc.new_stream(self._file, self.schema)
            self._file.flush()
        except BaseException:
            self._file.close()
            raise

    def append(self, block: np.ndarray) -> None:
        """One block of rows (rows x signals) as one record batch, flushed to the file."""
        import pyarrow as pa
        batch = pa.record_batch([pa.array(block[:, k]) for k in range(block.shape[1])], schema=self.schema)
        self._writer.write_batch(batch)
        self._file.flush()
        self.rows += len(block)
        self.bytes = self._file.tell()

    def sync(self) -> None:
        """Push the file to the disk itself (a crash of the machine, not only of the program)."""
        os.fsync(self._file.fileno())

    def close(self) -> None:
        if not self._file.closed:
            try:
                self._writer.close()
            finally:
                self._file.close()


def read_journal(path: Path):
    """The journal's rows as a pyarrow Table: every whole batch, ending at the first one cut
    short (a crash mid-write). Raises FileNotFoundError if there is none."""
    import pyarrow as pa
    source = pa.memory_map(str(path))
    try:
        reader = pa.ipc.open_stream(source)
    except pa.ArrowInvalid:  # cut short before the schema was whole: nothing recorded
        raise FileNotFoundError(path) from None
    return pa.Table.from_batches([batch for _, batch in _whole_batches(source, reader)], schema=reader.schema)


def _whole_batches(source, reader):
    """(offset in `source`, batch) of each whole batch `reader` reads, ending at the first one
    cut short (a crash mid-write)."""
    import pyarrow as pa
    while True:
        at = source.tell()
        try:
            batch = reader.read_next_batch()
        except (StopIteration, pa.ArrowInvalid, OSError):
            return
        yield at, batch


def table_meta(table) -> dict:
    return json.loads((table.schema.metadata or {}).get(b"shev_dash", b"{}"))


def table_signals(table) -> list[dict]:
    return [{"name": f.name, "unit": (f.metadata or {}).get(b"unit", b"").decode(),
             "description": (f.metadata or {}).get(b"description", b"").decode()} for f in table.schema]


# ----- exports ----------------------------------------------------------------------------------


def _write_csv(path: Path, table, meta: dict) -> None:
    """The columns under the signals' own names, as in Parquet and MF4, so a script reads any
    of the three formats with the same names; the second line gives each column's unit, from
    the same catalogue as Parquet's field metadata and MF4's channel units (pandas:
    `read_csv(path, skiprows=[1])`)."""
    import pyarrow.csv as pacsv
    with open(path, "wb") as f:
        f.write((",".join(table.column_names) + "\n").encode())  # pyarrow would quote each name
        f.write((",".join(s["unit"] for s in table_signals(table)) + "\n").encode())
        pacsv.write_csv(table, f, write_options=pacsv.WriteOptions(include_header=False, quoting_style="none"))


def _write_parquet(path: Path, table, meta: dict) -> None:
    import pyarrow.parquet as pq
    schema = table.schema.with_metadata({**(table.schema.metadata or {}), b"shev_dash": json.dumps(meta, default=str).encode()})
    with pq.ParquetWriter(path, schema) as writer:
        for start in range(0, max(table.num_rows, 1), PARQUET_ROW_GROUP):
            writer.write_table(table.slice(start, PARQUET_ROW_GROUP).cast(schema))


def _write_mf4(path: Path, table, meta: dict) -> None:
    """The channels with their units and descriptions; a mode or a state with a value-to-text
    conversion (its names from the catalogue, as asammdf and CANape show them); the run's name
    and settings in the file's header."""
    from asammdf import MDF, Signal

    from sim_core.catalogue import LABELS
    time_s = table.column("time_s").to_numpy()
    mdf = MDF(version="4.10")

    def conversion(name: str) -> dict | None:
        labels = LABELS.get(name)
        if labels is None:
            return None
        out = {}
        for k, (value, text) in enumerate(sorted(labels.items())):
            out[f"val_{k}"], out[f"text_{k}"] = value, text.encode()
        return out

    mdf.append([Signal(table.column(s["name"]).to_numpy(), time_s, name=s["name"], unit=s["unit"], comment=s["description"],
                       conversion=conversion(s["name"])) for s in table_signals(table) if s["name"] != "time_s"],
               comment=f"shev-dash {__version__} run log")
    mdf.header.comment = run_title(meta)
    mdf.header.project = "shev-dash"
    mdf.header.subject = f"run {(meta.get('run') or {}).get('id', '')}".strip()
    for event in meta.get("events") or ():
        mdf.events.append(mdf_event(event))
    mdf.save(path, overwrite=True)
    mdf.close()


def mdf_event(event: dict):
    """A run's event as an MF4 event block: its kind as the name, what it says as the comment,
    at its simulated time (microseconds)."""
    from asammdf.blocks.v4_blocks import EventBlock
    block = EventBlock(sync_base=int(round(float(event.get("sim_time_s", 0.0)) * 1e6)), sync_factor=1e-6)
    block.name = str(event.get("kind", "event"))
    detail = {k: v for k, v in event.items() if k not in ("kind", "sim_time_s", "wall_time")}
    block.comment = json.dumps(detail, default=str, sort_keys=True)
    return block


WRITERS = {"csv": _write_csv, "parquet": _write_parquet, "mf4": _write_mf4}


def export_table(table, fmt: str, path: Path, meta: dict | None = None) -> Path:
    """Write `table` (a journal read back) in `fmt` to `path`, atomically."""
    write_atomic(Path(path), lambda tmp: WRITERS[fmt](tmp, table, meta or {}))
    return Path(path)


CALCULATED_FILE = "calculated.json"  # beside a run's journal: the calculated signals it started with
EVENTS_FILE = "events.jsonl"  # beside a run's journal: its events (parameter changes, bookmarks, triggers), a line each


def export_journal(journal: Path, fmt: str, path: Path) -> int:
    """Build `path` in `fmt` from a journal; returns the rows written. The calculated signals
    the run started with (`calculated.json` beside it) are columns of their own, computed from
    the recorded ones over the whole run; its events (`events.jsonl`) go into the MF4 as
    events and into Parquet's metadata."""
    table = with_calculated(read_journal(journal), Path(journal).parent / CALCULATED_FILE)
    export_table(table, fmt, path, {**table_meta(table), "events": read_events(Path(journal).parent / EVENTS_FILE)})
    return table.num_rows


def read_events(path: Path, kinds: tuple[str, ...] = ()) -> list[dict]:
    """A run's events from its `events.jsonl` (none if it has no such file), only those of
    `kinds` if given (a day of manual driving logs a hundred pedal events a second: the other
    lines are passed over unread); a line cut short by a crash is left out."""
    events = []
    marks = tuple(f'"kind": "{kind}"' for kind in kinds)
    with contextlib.suppress(FileNotFoundError):
        with open(path) as f:
            for line in f:
                if marks and not any(mark in line for mark in marks):
                    continue
                with contextlib.suppress(ValueError):
                    event = json.loads(line)
                    if not kinds or event.get("kind") in kinds:
                        events.append(event)
    return events


def with_calculated(table, definitions: Path):
    """`table` with a column for each calculated signal defined in `definitions` (JSON, as
    `mc.calculated` keeps them), each computed over the whole run: exactly what the live
    plots showed, every row. A file that does not hold (a signal gone) adds nothing."""
    import pyarrow as pa

    from ..mc.calculated import computed, parse_definitions
    try:
        items = parse_definitions(json.loads(definitions.read_text()))
    except (OSError, ValueError, InputError):
        return table
    if not items or table.num_rows == 0:
        return table
    columns = {name: table.column(name).to_numpy() for name in table.column_names}
    raster_s = table_meta(table).get("raster_s") or 0.01
    values = computed(items, columns, raster_s)
    for item in items:
        field = pa.field(item.name, pa.float64(), metadata={"unit": item.unit,
                                                            "description": item.description or f"= {item.expression.text}"})
        table = table.append_column(field, pa.array(values[item.name]))
    return table


def sidecar(signals: list[dict], raster_s: float, rows: int, summary: dict | None, events: list) -> dict:
    return {
        "software": {"name": "shev-dash", "version": __version__},
        "raster_s": raster_s,
        "samples": rows,
        "signals": signals,
        "events": events,
        "summary": {k: v for k, v in (summary or {}).items() if k != "params"},
        "params": (summary or {}).get("params"),
    }


def write_log(path: str | Path, journal: Path, summary: dict | None = None, events: list | None = None) -> Path:
    """Write the log in the format its suffix names from a journal, then `<path>.json` beside
    it (each atomically: a file that exists is whole)."""
    path = Path(path)
    fmt = check_log_path(path)
    table = read_journal(journal)
    meta = sidecar(table_signals(table), table_meta(table).get("raster_s"), table.num_rows, summary, events or [])
    export_table(table, fmt, path, {"run": table_meta(table).get("run", {}), **{k: meta[k] for k in ("software", "raster_s", "samples")}})
    write_text_atomic(path.with_name(path.name + ".json"), json.dumps(meta, indent=1, default=str))
    return path


def last_row_by(time_s: np.ndarray, at_s: float) -> int:
    """The index of the last row recorded by `at_s` (the first row for a time before it)."""
    return max(int(np.searchsorted(time_s, at_s, side="right")) - 1, 0)


class MappedJournal:
    """A journal read in place, a batch at a time, for a cursor over a run of any length:
    opening it reads only the `held` columns of every whole batch (the time, so rows can be
    found by time; anything else asked for), and `rows` decodes only the batches a row range
    spans, from the memory map. Nothing else of the run is held, so an hour-long journal
    costs its held columns (8 bytes a row each) and no more. A batch cut short (a crash
    mid-write) ends the journal, as in `read_journal`. Any number of threads may read at
    once: each batch is read from a slice of the mapping of its own, never from a shared
    file position."""

    def __init__(self, path: Path, held: tuple[str, ...] = ("time_s",)):
        import pyarrow as pa
        self._pa = pa
        self._source = pa.memory_map(str(path))
        try:
            self.schema = pa.ipc.open_stream(self._source).schema
        except pa.ArrowInvalid:  # cut short before the schema was whole: nothing recorded
            raise FileNotFoundError(path) from None
        self.names = tuple(self.schema.names)
        held = tuple(name for name in held if name in self.names)
        self._source.seek(0)
        options = pa.ipc.IpcReadOptions(included_fields=[self.names.index(name) for name in held])
        reader = pa.ipc.open_stream(self._source, options=options)
        offsets, counts, parts = [], [], {name: [] for name in held}
        for at, batch in _whole_batches(self._source, reader):
            offsets.append(at)
            counts.append(batch.num_rows)
            for name in held:
                parts[name].append(batch.column(name).to_numpy().astype(float))
        self._offsets = offsets
        self._source.seek(0)
        self._mapped = self._source.read_buffer()  # the whole file, zero-copy: sliced per read
        self._first_rows = np.concatenate(([0], np.cumsum(counts))).astype(np.int64)
        self.num_rows = int(self._first_rows[-1])
        self.batch_ends = self._first_rows[1:]  # the rows recorded by the end of each batch (a recorder's block)
        self.held = {name: np.concatenate(parts[name]) if parts[name] else np.empty(0) for name in held}

    def rows(self, names, start: int, stop: int) -> dict[str, np.ndarray]:
        """Rows start..stop (clipped to the journal) of each signal in `names`, in floats."""
        start, stop = max(0, start), min(stop, self.num_rows)
        out = {name: [] for name in names}
        if stop > start:
            first = int(np.searchsorted(self._first_rows, start, side="right")) - 1
            last = int(np.searchsorted(self._first_rows, stop, side="left"))
            for k in range(first, last):
                message = self._pa.ipc.read_message(self._mapped.slice(self._offsets[k]))
                batch = self._pa.ipc.read_record_batch(message, self.schema)
                lo = max(start - int(self._first_rows[k]), 0)
                hi = min(stop - int(self._first_rows[k]), batch.num_rows)
                for name in names:
                    out[name].append(batch.column(name).to_numpy()[lo:hi])
        return {name: np.concatenate(parts).astype(float) if parts else np.empty(0) for name, parts in out.items()}


def sample_at(journal: Path, at_s: float) -> dict:
    """The journal's last row recorded by `at_s` (the first row before the run's start),
    every signal by name (NaN as None): what a replay shows at that moment. The journal is
    read in place (`MappedJournal`): the time column and the one batch holding the row."""
    import pyarrow as pa
    mapped = MappedJournal(journal)
    if not mapped.num_rows:
        raise FileNotFoundError(journal)
    row = last_row_by(mapped.held["time_s"], at_s)
    values = mapped.rows(mapped.names, row, row + 1)
    kinds = {field.name: field.type for field in mapped.schema}

    def plain(name: str):
        value = values[name][0].item()
        if not math.isfinite(value):
            return None
        return int(value) if pa.types.is_integer(kinds[name]) else value

    return {name: plain(name) for name in mapped.names}


def trace_json(journal: Path, names: list[str], points: int, run_id: str) -> bytes | tuple[str, str]:
    """Every `stride`-th sample of some signals of a journal, as the JSON the trace endpoint
    answers (NaN as null); or ("field", "message") for an unknown signal. Run in a reader
    process: encoding tens of thousands of numbers holds the interpreter lock throughout."""
    table = read_journal(journal)
    unknown = [n for n in names if n not in table.column_names]
    if unknown:
        return ("signals", f"unknown signal {unknown[0]!r}")
    stride = max(1, table.num_rows // points)

    def column(name):
        values = table.column(name).to_numpy()[::stride]
        return [v if v == v and abs(v) != float("inf") else None for v in values.tolist()]

    units = {s["name"]: s["unit"] for s in table_signals(table)}
    out = {"time_s": column("time_s"), **{n: column(n) for n in names}}
    return json.dumps({"run_id": run_id, "signals": out, "units": units, "stride": stride}).encode()

"""The engineer's instrument panel as use cases, written once under the API and the dashboard:
the variables (every signal, searchable), calculated signals, layouts, data sets, the
triggered recorder and bookmarks, and the log of every calibration change. It holds the
measurement hub (`mc.hub`), which follows the live recorder off the paced loop.
"""

from __future__ import annotations

import itertools
import threading
from pathlib import Path

import numpy as np

from sim_core.catalogue import Signal
from sim_core.errors import InputError

from ..io.export import EVENTS_FILE, read_events
from ..mc.calculated import CalculatedSignals
from ..mc.captures import MAX_CAPTURES, Capture, CaptureSpec
from ..mc.datasets import DataSets, compare
from ..mc.hub import Hub
from ..mc.layouts import Layout, LayoutStore
from ..mc.variables import FIGURE_VARIABLES, RECORDED_NAMES, RECORDED_VARIABLES, search



class Measurement:
    def __init__(self, rig, root: Path | None, start_hub: bool = True):
        self.rig = rig
        self.calculated = CalculatedSignals(root / "calculated.json" if root is not None else None)
        self.layouts = LayoutStore(root / "layouts") if root is not None else None
        self.datasets = DataSets(root / "datasets", live=lambda: rig.runner.params, best=rig.best_file) \
            if root is not None else None
        self.hub = Hub(rig.runner, self.calculated, start=start_hub)
        self._capture_ids = itertools.count(1)
        self._lock = threading.Lock()
        self._events_read: tuple = (None, [])  # ((run id, file size), its changes and bookmarks)

    def shutdown(self) -> None:
        self.hub.close()

    # ----- variables and calculated signals ------------------------------------------------------

    def variables(self, text: str = "") -> list:
        every = (*RECORDED_VARIABLES, *(c.variable() for c in self.calculated.items), *FIGURE_VARIABLES)
        return search(every, text, limit=len(every)) if text else list(every)

    def units(self) -> dict[str, str]:
        return {v.name: v.unit for v in self.variables()}

    def put_calculated(self, name: str, expression: str, unit: str = "", description: str = ""):
        return self.calculated.put(name, expression, unit, description)

    def remove_calculated(self, name: str) -> None:
        self.calculated.remove(name)

    def calculated_definitions(self) -> list[dict]:
        return [c.as_json() for c in self.calculated.items]

    # ----- layouts -------------------------------------------------------------------------------

    def _store(self) -> LayoutStore:
        if self.layouts is None:
            raise InputError("layouts", "this rig has no data directory to keep layouts in")
        return self.layouts

    def layout_names(self) -> list[str]:
        return self._store().names()

    def layout(self, name: str) -> tuple[Layout, list[str]]:
        """A saved layout (KeyError if none) and the signals it names that the rig lacks; the
        calculated signals it brings are defined here if they are not yet."""
        layout, missing = self._store().get(name, self.units())
        return layout, missing + self._bring_calculated(layout)

    def save_layout(self, name: str, data) -> tuple[Layout, list[str]]:
        layout, missing = Layout.parse(data, self.units(), name)
        self._store().put(layout)
        return layout, missing

    def delete_layout(self, name: str) -> None:
        self._store().delete(name)

    def _bring_calculated(self, layout: Layout) -> list[str]:
        """Its calculated signals defined here (a name defined otherwise here keeps this rig's)."""
        differ = self.calculated.merge(layout.calculated)
        return [f"{name} (defined otherwise here: this rig's definition is used)" for name in differ]

    # ----- data sets -----------------------------------------------------------------------------

    def _sets(self) -> DataSets:
        if self.datasets is None:
            raise InputError("datasets", "this rig has no data directory to keep data sets in")
        return self.datasets

    def dataset_list(self) -> list[dict]:
        return self._sets().list([s["id"] for s in self.rig.calibrations()])

    def dataset_text(self, name: str, fmt: str) -> str:
        return self._sets().exported(name, fmt)

    def import_dataset(self, name: str, text: str, fmt: str) -> None:
        sets = self._sets()
        sets.save(name, sets.imported(text, fmt))

    def save_live_as(self, name: str) -> None:
        self._sets().save(name, self.rig.runner.params)

    def delete_dataset(self, name: str) -> None:
        self._sets().delete(name)

    def compare_datasets(self, a: str, b: str, rtol: float = 0.0) -> list[dict]:
        sets = self._sets()
        return compare(sets.get(a), sets.get(b), rtol)

    def apply_dataset(self, name: str, source: str) -> None:
        """The set applied whole: between two steps during a run (its live parameters)."""
        self.rig.load_params(self._sets().get(name), source)

    # ----- the triggered recorder and bookmarks --------------------------------------------------

    def add_capture(self, body: dict) -> dict:
        """Arm a capture (see `mc.captures`); its conditions may use the calculated signals."""
        spec = CaptureSpec.parse(body, RECORDED_NAMES | set(self.calculated.names()))
        if self.rig.store is None:
            raise InputError("capture", "this rig has no run history to keep captures in")
        with self._lock:
            live = [c for c in self.hub.captures.values() if c.state in ("armed", "recording")]
            if len(live) >= MAX_CAPTURES:
                raise InputError("capture", f"at most {MAX_CAPTURES} captures may be armed at once")
            capture = Capture(f"c{next(self._capture_ids):05d}", spec, self.hub.raster_s, self._capture_sink)
        self.hub.add_capture(capture)
        return capture.view()

    def capture(self, capture_id: str) -> dict:
        return self.hub.captures[capture_id].view()

    def captures(self) -> list[dict]:
        return [c.view() for c in self.hub.captures.values()]

    def cancel_capture(self, capture_id: str) -> dict:
        capture = self.hub.captures[capture_id]
        capture.cancel()
        return capture.view()

    def _capture_sink(self, capture: Capture, trigger_s: float):
        return CaptureSink(self.rig.store, self.rig.runner, capture, trigger_s, self.hub.columns, self.calculated.items)

    def bookmark(self, note: str, source: str) -> dict:
        return self.rig.runner.bookmark(note, source)

    def change_log(self) -> list[dict]:
        """The live run's calibration changes (time, parameter, old and new value, by whom)."""
        return [row for event in self._run_events() if event.get("kind") == "params" for row in changes_of(event)]

    def bookmarks(self) -> list[dict]:
        """The live run's bookmarks (simulated time, note)."""
        return [e for e in self._run_events() if e.get("kind") == "bookmark" and isinstance(e.get("sim_time_s"), (int, float))]

    def _run_events(self) -> list[dict]:
        """The live run's parameter changes and bookmarks, from its record: both runners write
        every event there (the board's from its own process, which keeps no list here), where
        the runner's own list holds only the newest few among the pedal events. Read again only
        when the file has grown."""
        run_id, store = self.rig.runner.run_id, self.rig.store
        if run_id is None or store is None:
            return []
        path = store.folder(run_id) / EVENTS_FILE
        try:
            size = path.stat().st_size
        except FileNotFoundError:
            return []
        with self._lock:
            if self._events_read[0] != (run_id, size):
                self._events_read = ((run_id, size), read_events(path, ("params", "bookmark")))
            return self._events_read[1]


def changes_of(event: dict) -> list[dict]:
    """A parameter event's changes, one row each (others: none)."""
    if event.get("kind") != "params":
        return []
    old = event.get("old") or {}
    return [{"sim_time_s": event.get("sim_time_s"), "wall_time": event.get("wall_time"), "key": key, "old": old.get(key),
             "new": value, "by": event.get("by", "")}
            for key, value in event.items() if key not in ("sim_time_s", "wall_time", "kind", "old", "by")]


class CaptureSink:
    """One capture's history entry: its journal written as rows come (recorded and calculated
    signals), its trigger and end as events, its record when it ends."""

    def __init__(self, store, runner, capture: Capture, trigger_s: float, columns, calculated):
        from ..io.export import Journal
        snap = runner.snapshot()
        self.store, self.capture, self.trigger_s = store, capture, trigger_s
        self.source_run = snap.run_id
        self.run_id = store.new_run(snap.cycle, snap.strategy, snap.driver, kind="capture")
        units = {v.name: v for v in RECORDED_VARIABLES}
        self.names = tuple(columns) + tuple(c.name for c in calculated)
        signals = [Signal(n, units[n].unit, units[n].description, None) for n in columns]
        signals += [Signal(c.name, c.unit, c.description or f"= {c.expression.text}", None) for c in calculated]
        self.signals = [{"name": s.name, "unit": s.unit, "description": s.description} for s in signals]
        self.journal = Journal(store.journal(self.run_id), signals, capture.raster_s,
                               run={"id": self.run_id, "kind": "capture", "of_run": self.source_run, "cycle": snap.cycle,
                                    "strategy": snap.strategy, "start": capture.spec.start.text})
        self.first_s = self.last_s = None
        store.append_events(self.run_id, [{"sim_time_s": trigger_s, "kind": "trigger", "condition": capture.spec.start.text,
                                           "pre_s": capture.spec.pre_s}])

    def append(self, columns: dict) -> None:
        n = len(columns.get("time_s", ()))
        if not n:
            return
        block = np.column_stack([columns.get(name, np.full(n, np.nan)) for name in self.names])
        self.journal.append(block)
        self.first_s = self.first_s if self.first_s is not None else float(columns["time_s"][0])
        self.last_s = float(columns["time_s"][-1])

    def finish(self, reason: str) -> str:
        self.journal.close()
        spec = self.capture.spec
        self.store.append_events(self.run_id, [{"sim_time_s": self.last_s, "kind": "capture end", "reason": reason or "done"}])
        summary = {"capture": spec.as_json(), "capture_id": self.capture.id, "of_run": self.source_run,
                   "trigger_s": self.trigger_s, "first_s": self.first_s, "last_s": self.last_s, "rows": self.journal.rows}
        self.store.save_summary(self.run_id, summary, "finished" if not reason else "stopped", reason, self.signals,
                                self.journal.rows)
        return self.run_id

    def fail(self, reason: str) -> None:
        self.journal.close()
        self.store.set_status(self.run_id, "failed", reason)

"""Each browser's instruments and plots, as its layout (`mc.layouts`) has them. The instrument
panel (gauges, the power flow, the layout's numeric displays: `instruments.instruments_html`)
floats over the canvas between the docked columns, fitted to it at each resize, and is redrawn
at 10 Hz as keyframes and deltas; the plots sit in two columns docked right, drawn by
web/dashboard.js from the plots' own socket (`plotstream`). Browsers showing the same layout
share one view (`LayoutView`: its plot feed and panel stream); each browser may load another
(a watcher too) without changing anyone else's. The plots are fed by the measurement hub
(recorded and calculated signals, the live state's figures) or, during a replay, the recording."""

from __future__ import annotations

import json
import math
import threading
import time

import numpy as np

from ...live.snapshot import Snapshot
from ...mc.layouts import DEFAULT_LAYOUT, Layout
from ...mc.variables import FIGURE_NAMES, figure_value
from ..instruments import PanelStream, instruments_html
from ..plotstream import Group, PlotFeed, PlotWindow, cycle_grid_s
from .layout import CONTROLS_W, INSTRUMENTS_MARGIN, PLOT_COLUMN_W, PLOT_POINTS, instruments_size
from .plot_spec import PREVIEW_S, layout_spec

INSTRUMENT_S = 0.1  # the power flow and gauges are redrawn at 10 Hz
MARKS_KEPT = 50


def shown(value, fmt: str = "") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    if isinstance(value, str):
        return value or "–"
    if fmt:
        return fmt.format(value)
    size = abs(float(value))
    return f"{value:.4f}" if size < 1 else f"{value:.3f}" if size < 10 else f"{value:.2f}" if size < 1000 else f"{value:.1f}"


def displays(snap: Snapshot, layout: Layout, variables: dict, extra: dict) -> list[tuple[str, str, str]]:
    """(label, value, unit) of each of the layout's displays, read from the snapshot by name
    (a figure, a signal, a run field), or from `extra` (calculated signals' latest values)."""
    rows = []
    for display in layout.displays:
        variable = variables.get(display.name)
        value = extra[display.name] if display.name in extra else snap.value(display.name)
        if value is None and display.name in FIGURE_NAMES:
            value = figure_value(snap, display.name)
        unit = variable.unit if variable is not None else ""
        rows.append((display.label or display.name, shown(value), "" if unit == "-" else unit))
    return rows


def drive_quality_readings(quality: dict | None) -> list[tuple[str, str, str]]:
    """The drive-quality displays (label, value, unit) of a followed cycle: SAE J2951's
    ratings so far and the excursions beyond EPA's tolerance."""
    if quality is None:
        return []

    def pct(key: str) -> str:
        return shown(quality.get(key), "{:+.2f}")

    outside = (f"{quality['tolerance_violations']} ({quality['tolerance_violations_1s']} of 1 s or more), "
               f"{quality['tolerance_outside_s']:.1f} s")
    return [("IWR · ER · DR (J2951)", f"{pct('iwr_pct')} · {pct('er_pct')} · {pct('dr_pct')}", "%"),
            ("EER · ASCR (J2951)", f"{pct('eer_pct')} · {pct('ascr_pct')}", "%"),
            ("RMS speed error (J2951)", shown(quality.get("rmsse_kmh"), "{:.2f}"), "km/h"),
            ("Outside 2 mph / 1 s (EPA)", outside, "")]


def rig_line(snap: Snapshot) -> str:
    """The real-time figures in one line under the status (what the board keeps to)."""
    def ms(value):
        return "–" if value is None else f"{value:.2f} ms"
    parts = [f"drift {ms(snap.drift_ms)}", f"latest frame start {ms(snap.wake_late_max_ms)} late",
             f"{snap.dropped_steps} dropped steps", f"{snap.overruns} overruns",
             f"CPU {shown(snap.cpu_pct, '{:.1f}')} %", snap.scheduling or ""]
    if snap.controller_link:
        parts.append(f"CAN link {snap.controller_link}")
    return " · ".join(p for p in parts if p)


class LayoutView:
    """What one layout shows to the browsers that have it: its plot feed and its panel stream."""

    def __init__(self, layout: Layout, spec: dict, groups: dict):
        self.layout, self.spec, self.groups = layout, spec, groups
        self.feed = PlotFeed(groups, spec)
        self.stream = PanelStream()
        self.text = instruments_html(Snapshot(), "", ())
        self.stream.update(self.text, time.monotonic())
        self.clients: set[int] = set()


class InstrumentsPanel:
    def __init__(self, dash, preview_s: float = PREVIEW_S):
        self.dash = dash
        self.preview_s = preview_s
        self._lock = threading.Lock()
        self.views: dict[str, LayoutView] = {}  # by the layout's content
        self.client_view: dict[int, str] = {}
        # each browser's own layout: a view is shared by content, so its layout may bear another name
        self.client_layout: dict[int, Layout] = {}
        self.handles: dict[int, tuple] = {}  # per browser: its panel's keyframe and delta elements
        self.places: dict[int, list] = {}  # per browser: its plot places
        self.columns: dict[int, tuple] = {}  # per browser: its two plot columns' tabs
        self._drawn_at = 0.0
        self.default = self.view_of(DEFAULT_LAYOUT)

    # ----- views -------------------------------------------------------------------------------

    def view_of(self, layout: Layout) -> LayoutView:
        """The view of a layout (one per content: browsers with the same layout share it)."""
        key = json.dumps({**layout.as_json(), "name": ""}, sort_keys=True)
        with self._lock:
            view = self.views.get(key)
            if view is None:
                spec, groups = layout_spec(layout, {v.name: v for v in self.dash.rig.measure.variables()},
                                           self.dash.rig.runner.params)
                view = self.views[key] = LayoutView(layout, spec, groups)
            return view

    def feed(self, feed_id: str):
        """The plot feed a browser's socket names, or None."""
        with self._lock:
            return next((v.feed for v in self.views.values() if v.feed.id == feed_id), None)

    def view_for(self, client_id: int) -> LayoutView:
        with self._lock:
            return self.views.get(self.client_view.get(client_id, ""), self.default)

    @property
    def text(self) -> str:
        """The default layout's panel as shown now (what most browsers see)."""
        return self.default.text

    @property
    def plot_feed(self) -> PlotFeed:
        return self.default.feed

    # ----- a browser ---------------------------------------------------------------------------

    def connect(self, client) -> None:
        gui = client.gui
        instruments = gui.add_panel()
        with instruments.add_tab("Instruments"):
            pictures = (gui.add_html(self.default.stream.keyframe), gui.add_html(self.default.stream.delta))
        self.dash.panel_tabs(client, instruments)  # the browser's own: signals, plots, layout, tuning
        columns = (gui.add_panel(), gui.add_panel())
        tabs = (columns[0].add_tab("Plots"), columns[1].add_tab("More plots"))
        for column in reversed(columns):  # the first docked sits at the edge: speed reads first, left
            column.dock_right()
            column.set_width(PLOT_COLUMN_W)
        self.columns[client.client_id] = tabs
        self.handles[client.client_id] = pictures
        self.show_layout(client, DEFAULT_LAYOUT)
        # over the canvas this browser has left between the docked columns, where the eye goes
        # first; it covers only the empty 3-D view. Its size is known from the first camera
        # message (which comes before the connection counts: the whole window, nothing docked
        # yet), and from each later one when the window is resized (the canvas between the columns)
        window_w, window_h = client.camera.image_width or 1366, client.camera.image_height or 768
        instruments.float(x=INSTRUMENTS_MARGIN, y=INSTRUMENTS_MARGIN,
                          **instruments_size(window_w - CONTROLS_W - 2 * PLOT_COLUMN_W, window_h))
        fitted = [None]

        async def canvas_resized(camera) -> None:
            canvas = (camera.image_width, camera.image_height)
            if fitted[0] is None:  # the columns docked: the canvas the instruments were placed in
                fitted[0] = canvas
            elif canvas != fitted[0] and all(canvas):
                fitted[0] = canvas
                size = instruments_size(*canvas)
                instruments.set_width(size["width"])
                instruments.set_height(size["height"])

        client.camera.on_update(canvas_resized)

    def show_layout(self, client, layout: Layout) -> LayoutView:
        """This browser's plots and displays as `layout` has them (its places rebuilt)."""
        view = self.view_of(layout)
        client_id = client.client_id
        with self._lock:
            old = self.views.get(self.client_view.get(client_id, ""))
            if old is not None:
                old.clients.discard(client_id)
            view.clients.add(client_id)
            self.client_view[client_id] = next(k for k, v in self.views.items() if v is view)
            self.client_layout[client_id] = layout
            self._forget_unused()
        for place in self.places.pop(client_id, []):
            place.remove()
        tabs = self.columns[client_id]
        count = len(layout.plots)
        first = (count + 1) // 2
        places = []
        for k in range(count):
            share = first if k < first else max(1, count - first)
            with tabs[0 if k < first else 1]:
                places.append(client.gui.add_html(f'<div class="shev-plot" data-plot="{k}" data-share="{share}" '
                                                  f'data-feed="{view.feed.id}"></div>'))
        self.places[client_id] = places
        keyframe, delta = self.handles[client_id]
        keyframe.content, delta.content = view.stream.keyframe, view.stream.delta
        return view

    def _forget_unused(self) -> None:
        for key in [k for k, v in self.views.items() if not v.clients and v is not self.default]:
            del self.views[key]

    def layout_of(self, client_id: int) -> Layout:
        with self._lock:
            mine = self.client_layout.get(client_id)
        return mine if mine is not None else self.view_for(client_id).layout

    def disconnect(self, client_id: int) -> None:
        self.handles.pop(client_id, None)
        self.places.pop(client_id, None)
        self.columns.pop(client_id, None)
        with self._lock:
            self.client_layout.pop(client_id, None)
            view = self.views.get(self.client_view.pop(client_id, ""))
            if view is not None:
                view.clients.discard(client_id)
            self._forget_unused()

    # ----- refresh -----------------------------------------------------------------------------

    def refresh(self, snap: Snapshot, replay_at_s: float | None = None, replay=None) -> None:
        with self._lock:
            views = [v for v in self.views.values() if v.clients or v is self.default]
        now = time.monotonic()
        draw = now - self._drawn_at >= INSTRUMENT_S
        if draw:
            self._drawn_at = now
        for view in views:
            latest = self._feed_plots(view, snap, replay_at_s, replay)
            if draw:
                self._draw(view, snap, latest, now)

    def _draw(self, view: LayoutView, snap: Snapshot, latest: dict, now: float) -> None:
        """The view's gauges, power flow and displays, at 10 Hz, as its panel stream's
        keyframes and deltas; sent only when changed (every update is a message to a browser)."""
        variables = {v.name: v for v in self.dash.rig.measure.variables()}
        readings = displays(snap, view.layout, variables, latest) + drive_quality_readings(snap.quality_figures())
        status = (f"{snap.status} {snap.reason} · t = {snap.sim_time_s:.1f} s · strategy {snap.strategy} · "
                  f"driver {snap.driver} · scale {snap.time_scale_text}")
        view.text = instruments_html(snap, status, readings, rig_line(snap))
        messages = view.stream.update(view.text, now)
        for client_id in list(view.clients):
            pictures = self.handles.get(client_id)
            for element, message in zip(pictures or (), messages):
                if element.content != message:
                    element.content = message

    def _feed_plots(self, view: LayoutView, snap: Snapshot, replay_at_s: float | None, replay=None) -> dict:
        """The view's window, published to its browsers' plot sockets when it has a new point or a
        new picture; during a replay, the recording's. Returns the newest value of each
        calculated signal it plots or shows (for the displays)."""
        hub = self.dash.rig.measure.hub
        groups = []
        if replay is not None:
            source = replay.recording
            picture = ("replay", replay.recording.run_id)
            for window_s, signals in view.groups.items():
                recorded = tuple(s for s in signals if s in source.journal.names)
                newest, traces = source.plot_traces(replay_at_s, (*recorded, "time_s"), window_s, PLOT_POINTS)
                groups.append(_group(window_s, newest, traces, signals))
            marks = tuple((e["sim_time_s"], e.get("note", "")) for e in source.bookmarks() if e["sim_time_s"] <= replay_at_s)
        else:
            source = self.dash.rig.runner
            picture = ("live", snap.recording, snap.cycle)
            for window_s, signals in view.groups.items():
                newest, traces = hub.traces(signals, window_s, PLOT_POINTS)
                groups.append(_group(window_s, newest, traces, signals))
            marks = tuple((e["sim_time_s"], e.get("note", "")) for e in self.dash.rig.measure.bookmarks())[-MARKS_KEPT:]
        calculated = set(self.dash.rig.measure.calculated.names())
        latest = {}
        for g in groups:
            for name, values in g.traces.items():
                if name in calculated and len(values):
                    latest[name] = float(values[-1])
        window = view.feed.window
        if (picture, tuple(g.newest for g in groups), marks) == (window.picture, tuple(g.newest for g in window.groups),
                                                                  window.marks):
            return latest
        times = [g.time_s for g in groups if len(g.time_s)]
        newest_s = max((float(t[-1]) for t in times), default=0.0)
        widest = max(view.groups, default=60.0)
        cycle_s = cycle_grid_s(newest_s - widest, newest_s + self.preview_s)
        cycle = source.cycle_preview(cycle_s, 0.0)
        view.feed.publish(PlotWindow(picture, tuple(groups), cycle_s, *cycle, marks=marks))
        return latest


def _group(window_s: float, newest: int, traces: dict, signals) -> Group:
    recorded = np.isfinite(traces["time_s"])
    nan = np.full(int(recorded.sum()), np.nan)
    return Group(window_s, newest, traces["time_s"][recorded],
                 {name: traces[name][recorded] if name in traces else nan for name in signals})


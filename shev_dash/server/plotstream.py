"""The live plots' own stream: each browser is sent only the points it has not had.

viser's uPlot element resends a plot's whole arrays (cast to float64) at every update, so five
oscilloscope plots of 300 points cost each browser about 260 kB/s at 5 redraws a second. Here
the dashboard publishes the latest window of each layout in use (`PlotWindow`) on that
layout's feed (`PlotFeed`; browsers showing the same layout share it), and every browser's
socket (`stream_plots`, on the dashboard's own port behind its gate, `?feed=` naming its
feed) is sent:
- a keyframe, the whole window, when it arrives, when the picture starts again (a new run, a
  replay, a cursor moved back or beyond the window, another layout) or after it fell more than
  a window behind;
- else a delta: the points newer than the newest it has, and the cycle's trace as far ahead as
  the preview reaches, nothing it has already.
A browser that reads slowly is never sent a backlog: each send carries everything new since
its last, so it lags, coalesces, and never loses a point. `web/dashboard.js` draws the plots
with the vendored uPlot.

A window is one or more groups, one per plot window length (10 s to 10 min): each its own
points, thinned to its length, with the signals its plots draw. The wire format is one binary
frame: a little-endian uint32 header length, the header (UTF-8 JSON, padded with spaces to a
multiple of 8 bytes: the kind, the layout with a keyframe, each group's window, signals and
point count, the cycle's point count, the bookmarks), then for each group the points' times
(float64 x n) and each of its signals in order (float32 x n each), then the cycle's times
(float64 x m) and its speed, lower and upper tolerance band (float32 x m each, km/h). NaN is a gap.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import secrets
import struct
import threading
from dataclasses import dataclass

import numpy as np

CYCLE_STEP_S = 0.5  # the cycle trace and its band are drawn at this spacing (cycles are given at 1 s or finer)


@dataclass(frozen=True)
class Group:
    """The points of one window length: numbered along the picture (`newest`, -1 before the
    first), so the same number is the same sample for as long as the picture lasts."""
    window_s: float
    newest: int
    time_s: np.ndarray
    traces: dict  # signal -> np.ndarray, aligned with time_s

    @classmethod
    def empty(cls, window_s: float, signals) -> Group:
        return cls(window_s, -1, np.zeros(0), {name: np.zeros(0) for name in signals})


@dataclass(frozen=True)
class PlotWindow:
    """What a layout's plots show now: each window length's points, the cycle around them and
    the bookmarks (simulated time, note) of the picture."""
    picture: tuple
    groups: tuple[Group, ...]
    cycle_time_s: np.ndarray
    cycle_kmh: np.ndarray
    cycle_low_kmh: np.ndarray
    cycle_high_kmh: np.ndarray
    marks: tuple[tuple[float, str], ...] = ()

    @classmethod
    def empty(cls, groups: dict) -> PlotWindow:
        none = np.zeros(0)
        return cls(("none",), tuple(Group.empty(w, signals) for w, signals in groups.items()), none, none, none, none)


def cycle_grid_s(first_s: float, last_s: float) -> np.ndarray:
    """The times from `first_s` to `last_s` on the CYCLE_STEP_S grid of the run's clock (so a
    point is the same in every window)."""
    return np.arange(np.floor(first_s / CYCLE_STEP_S), np.floor(last_s / CYCLE_STEP_S) + 1) * CYCLE_STEP_S


@dataclass(frozen=True)
class Had:
    """What one browser has been sent: the picture, each group's newest point, its cycle
    trace's end, the bookmarks."""
    picture: tuple
    newest: tuple[int, ...]
    cycle_until_s: float
    marks: int


class PlotFeed:
    """The latest window of one layout, published by the dashboard's refresh thread and read
    by its browsers' sockets on viser's event loop; `layout` (the plots, their signals, axes,
    ranges and windows) goes with each keyframe. `groups`: window length -> the signals its
    plots draw."""

    def __init__(self, groups: dict, layout: dict):
        self.groups = {float(w): tuple(signals) for w, signals in groups.items()}
        self.layout = layout
        self.id = secrets.token_urlsafe(12)  # what a browser's socket names it by (?feed=)
        self._lock = threading.Lock()
        self._window = PlotWindow.empty(self.groups)
        self._listeners: set[tuple[asyncio.AbstractEventLoop, asyncio.Event]] = set()

    @property
    def window(self) -> PlotWindow:
        return self._window

    @property
    def listening_count(self) -> int:
        with self._lock:
            return len(self._listeners)

    def publish(self, window: PlotWindow) -> None:
        with self._lock:
            self._window = window
            listeners = list(self._listeners)
        for loop, event in listeners:
            with contextlib.suppress(RuntimeError):  # a loop that has closed
                loop.call_soon_threadsafe(event.set)

    @contextlib.contextmanager
    def listening(self):
        """An event set at every publication, for a coroutine on the running loop."""
        listener = (asyncio.get_running_loop(), asyncio.Event())
        with self._lock:
            self._listeners.add(listener)
        try:
            yield listener[1]
        finally:
            with self._lock:
                self._listeners.discard(listener)

    def message(self, had: Had | None) -> tuple[bytes | None, Had | None]:
        """What a browser that has had `had` (None: nothing yet) is sent now, and what it then
        has: a keyframe first (empty before the first point: the plots' axes and titles)."""
        w = self._window
        cycle_until_s = float(w.cycle_time_s[-1]) if len(w.cycle_time_s) else -np.inf
        have = Had(w.picture, tuple(g.newest for g in w.groups), cycle_until_s, len(w.marks))
        if had is not None and had.picture == w.picture and had.newest == have.newest and had.marks == have.marks:
            return None, had
        whole = [slice(0, len(g.time_s)) for g in w.groups]
        if (had is None or had.picture != w.picture or len(had.newest) != len(w.groups) or had.marks > len(w.marks)
                or any(not 0 <= g.newest - n <= len(g.time_s) or (g.newest < n) for g, n in zip(w.groups, had.newest))):
            return encode({"kind": "keyframe", "layout": self.layout}, w, whole, slice(0, len(w.cycle_time_s)), 0), have
        points = [slice(len(g.time_s) - (g.newest - n), len(g.time_s)) for g, n in zip(w.groups, had.newest)]
        first_cycle = int(np.searchsorted(w.cycle_time_s, had.cycle_until_s, side="right"))
        return encode({"kind": "delta"}, w, points, slice(first_cycle, len(w.cycle_time_s)), had.marks), have


def encode(header: dict, w: PlotWindow, points: list[slice], cycle: slice, marks_from: int) -> bytes:
    """One frame of the wire format (module docstring): the points and cycle samples chosen."""
    cycle_times = w.cycle_time_s[cycle]
    groups = [{"window_s": g.window_s, "signals": list(g.traces), "points": len(g.time_s[p])} for g, p in zip(w.groups, points)]
    text = json.dumps({**header, "groups": groups, "cycle_points": len(cycle_times),
                       "marks": [list(m) for m in w.marks[marks_from:]]})
    text += " " * (-(4 + len(text.encode())) % 8)
    parts = [struct.pack("<I", len(text.encode())), text.encode()]
    for g, p in zip(w.groups, points):
        parts.append(g.time_s[p].astype("<f8").tobytes())
        parts += [values[p].astype("<f4").tobytes() for values in g.traces.values()]
    parts.append(cycle_times.astype("<f8").tobytes())
    parts += [column[cycle].astype("<f4").tobytes() for column in (w.cycle_kmh, w.cycle_low_kmh, w.cycle_high_kmh)]
    return b"".join(parts)


async def stream_plots(connection, feeds) -> None:
    """A browser's plot socket (websockets' server connection) on the feed its path names
    (`?feed=`; `feeds(id)` gives it, None for an unknown one, which closes the socket): every
    publication sends it what it lacks; it has nothing to say, and anything it sends closes it."""
    from urllib.parse import parse_qs, urlsplit

    from websockets.exceptions import ConnectionClosed
    query = parse_qs(urlsplit(connection.request.path).query)
    feed = feeds((query.get("feed") or [""])[0])
    if feed is None:
        await connection.close(1008, "no such plot feed: reload the page")
        return

    async def refuse_messages() -> None:
        with contextlib.suppress(ConnectionClosed):
            await connection.recv()
            await connection.close(1003, "the plot socket only sends")

    reader = asyncio.ensure_future(refuse_messages())
    waiting = None
    had = None
    try:
        with feed.listening() as published:
            while True:
                message, had = feed.message(had)
                if message is not None:
                    await connection.send(message)
                if waiting is None or waiting.done():
                    waiting = asyncio.ensure_future(published.wait())
                done, _ = await asyncio.wait([reader, waiting], return_when=asyncio.FIRST_COMPLETED)
                if reader in done:
                    return
                published.clear()
    except ConnectionClosed:
        pass
    finally:
        for task in (reader, waiting):
            if task is not None:
                task.cancel()

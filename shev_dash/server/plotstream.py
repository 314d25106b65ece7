"""The live plots' own stream: each browser is sent only the points it has not had.

viser's uPlot element resends a plot's whole arrays (cast to float64) at every update, so five
oscilloscope plots of 300 points cost each browser about 260 kB/s at 5 redraws a second. Here
the dashboard publishes its latest window (`PlotWindow`) and every browser's socket
(`stream_plots`, on the dashboard's own port behind its gate) is sent:
- a keyframe, the whole window, when it arrives, when the picture starts again (a new run, a
  replay, a cursor moved back or beyond the window) or after it fell more than a window behind;
- else a delta: the points newer than the newest it has, and the cycle's trace as far ahead as
  the preview reaches, nothing it has already.
A browser that reads slowly is never sent a backlog: each send carries everything new since
its last, so it lags, coalesces, and never loses a point. `web/dashboard.js` draws the plots
with the vendored uPlot.

The wire format is one binary frame: a little-endian uint32 header length, the header (UTF-8
JSON, padded with spaces to a multiple of 8 bytes), then the points' times (float64 x n), each
plotted signal in `signals` order (float32 x n each), the cycle's times (float64 x m) and its
speed, lower and upper tolerance band (float32 x m each, km/h). NaN is a gap.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import struct
import threading
from dataclasses import dataclass

import numpy as np

CYCLE_STEP_S = 0.5  # the cycle trace and its band are drawn at this spacing (cycles are given at 1 s or finer)


@dataclass(frozen=True)
class PlotWindow:
    """What the plots show now: the last window's points and the cycle around it.

    `picture` names the source (live or replay, run, cycle, the points' spacing): points are
    numbered along it (`newest`, the newest point's number, -1 before the first), so the same
    number is the same sample for as long as the picture lasts."""
    picture: tuple
    newest: int
    time_s: np.ndarray
    traces: dict  # signal -> np.ndarray, as plotted (scaled), aligned with time_s
    cycle_time_s: np.ndarray
    cycle_kmh: np.ndarray
    cycle_low_kmh: np.ndarray
    cycle_high_kmh: np.ndarray

    @classmethod
    def empty(cls, signals) -> PlotWindow:
        none = np.zeros(0)
        return cls(("none",), -1, none, {name: none for name in signals}, none, none, none, none)


def cycle_grid_s(first_s: float, last_s: float) -> np.ndarray:
    """The times from `first_s` to `last_s` on the CYCLE_STEP_S grid of the run's clock (so a
    point is the same in every window)."""
    return np.arange(np.floor(first_s / CYCLE_STEP_S), np.floor(last_s / CYCLE_STEP_S) + 1) * CYCLE_STEP_S


@dataclass(frozen=True)
class Had:
    """What one browser has been sent: the picture, its newest point, its cycle trace's end."""
    picture: tuple
    newest: int
    cycle_until_s: float


class PlotFeed:
    """The latest window, published by the dashboard's refresh thread and read by every
    browser's socket on viser's event loop; `layout` (titles, series, ranges) goes with each
    keyframe."""

    def __init__(self, signals: tuple[str, ...], layout: dict):
        self.signals = signals
        self.layout = layout
        self._lock = threading.Lock()
        self._window = PlotWindow.empty(signals)
        self._listeners: set[tuple[asyncio.AbstractEventLoop, asyncio.Event]] = set()

    @property
    def window(self) -> PlotWindow:
        return self._window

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
        n = len(w.time_s)
        cycle_until_s = float(w.cycle_time_s[-1]) if len(w.cycle_time_s) else -np.inf
        have = Had(w.picture, w.newest, cycle_until_s)
        if had is not None and had.picture == w.picture and had.newest == w.newest:
            return None, had
        if had is None or had.picture != w.picture or not 0 < w.newest - had.newest <= n:
            return encode({"kind": "keyframe", "layout": self.layout}, w, slice(0, n), slice(0, len(w.cycle_time_s)),
                          self.signals), have
        first_cycle = int(np.searchsorted(w.cycle_time_s, had.cycle_until_s, side="right"))
        return encode({"kind": "delta"}, w, slice(n - (w.newest - had.newest), n), slice(first_cycle, len(w.cycle_time_s)),
                      self.signals), have


def encode(header: dict, w: PlotWindow, points: slice, cycle: slice, signals) -> bytes:
    """One frame of the wire format (module docstring): the points and cycle samples chosen."""
    times, cycle_times = w.time_s[points], w.cycle_time_s[cycle]
    text = json.dumps({**header, "signals": list(signals), "points": len(times), "cycle_points": len(cycle_times)})
    text += " " * (-(4 + len(text.encode())) % 8)
    parts = [struct.pack("<I", len(text.encode())), text.encode(), times.astype("<f8").tobytes()]
    parts += [w.traces[name][points].astype("<f4").tobytes() for name in signals]
    parts.append(cycle_times.astype("<f8").tobytes())
    parts += [column[cycle].astype("<f4").tobytes() for column in (w.cycle_kmh, w.cycle_low_kmh, w.cycle_high_kmh)]
    return b"".join(parts)


async def stream_plots(connection, feed: PlotFeed) -> None:
    """A browser's plot socket (websockets' server connection): every publication sends it
    what it lacks; it has nothing to say, and anything it sends closes the socket."""
    from websockets.exceptions import ConnectionClosed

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

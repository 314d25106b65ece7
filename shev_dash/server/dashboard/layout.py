"""The dashboard's page: what viser's page is given (web/dashboard.js and the vendored uPlot,
with the settings they read), and the screen it lays out at 1366 x 768 and up: the controls
column on the left (run settings over the pedals), two columns of plots on the right, and
between them the instruments, as large as the browser's canvas. Docked panels share a column
by halving: the controls get half of it, the Control panel a quarter, each pedal an eighth
(room for a slider)."""

from __future__ import annotations

import dataclasses
import functools
import json

import websockets.datastructures

PLOT_POINTS = 1200  # a plot's points across its window: one every 0.05 s of a 60 s window
PLOT_SOCKET = "/shev-dash/plots"  # the plots' own socket on the dashboard's port (plotstream)
PEDAL_STEP = 0.01  # one key press on a pedal slider (web/dashboard.js sends the same step straight away)
MAX_MESSAGE_BYTES = 2 * 1024 * 1024  # a browser's message: an upload part (512 KiB) with room to spare
CONTROLS_W = 300
PLOT_COLUMN_W = 320
INSTRUMENTS_W = (380, 1000)  # narrowest and widest instrument panel
INSTRUMENTS_MARGIN = 4
PLOT_COLUMN_HEAD_H = 70  # a plot column's tab and margins
PLOT_FRAME_H = 95  # a plot's title, axis labels and legend beside its canvas
PLOT_MIN_H = 110

def instruments_size(canvas_w: float, canvas_h: float) -> dict[str, float]:
    """The instrument panel's size on a canvas of `canvas_w` x `canvas_h` (the space between the
    docked columns): its width less the margins, within INSTRUMENTS_W; its height less them."""
    return {"width": float(min(max(canvas_w - 2 * INSTRUMENTS_MARGIN, INSTRUMENTS_W[0]), INSTRUMENTS_W[1])),
            "height": float(max(canvas_h - 2 * INSTRUMENTS_MARGIN, 300))}


@functools.cache
def _page_with_helpers(page: bytes, api_port: int | None) -> bytes:
    from ..api import web_dir
    web = web_dir()
    uplot = web / "vendor" / "uplot"
    uplot_js, uplot_css = (uplot / "uPlot.iife.min.js").read_text(), (uplot / "uPlot.min.css").read_text()
    script = (web / "dashboard.js").read_text()
    config = json.dumps({"apiPort": api_port, "plotSocket": PLOT_SOCKET, "pedalStep": PEDAL_STEP,
                         "plotHeight": {"columnHead": PLOT_COLUMN_HEAD_H, "frame": PLOT_FRAME_H, "least": PLOT_MIN_H}})
    return page.replace(b"</body>", (f"<style>{uplot_css}</style><script>{uplot_js}</script>"
                                      f"<script>window.SHEV_DASH = {config};\n{script}</script></body>").encode(), 1)


def with_page_helpers(response, api_port: int | None = None):
    """viser's page with the rig's helpers (web/dashboard.js: the arrow keys drive the
    accelerator from the first press; the pedal sliders also reach the car straight through
    the API's pedal socket on `api_port`; typed values held until committed; the moot
    software-WebGL notice closed; the instrument panel rebuilt from its keyframes and deltas;
    the plots drawn from their own socket, with the vendored uPlot), sent whole and
    uncompressed (0.9 MB, once per page load)."""
    import gzip
    page = gzip.decompress(response.body) if response.headers.get("Content-Encoding") == "gzip" else response.body
    body = _page_with_helpers(bytes(page), api_port)
    headers = websockets.datastructures.Headers(
        [(k, v) for k, v in response.headers.raw_items() if k.lower() not in ("content-length", "content-encoding")])
    headers["Content-Length"] = str(len(body))
    return dataclasses.replace(response, headers=headers, body=body)

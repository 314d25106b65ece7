"""The live dashboard on viser (ControlDesk's part): pedals, run control, live plots,
numeric displays, parameter tuning and log downloads.

Design choices forced by viser 1.1.1 (measured, see the project notes):
- each pedal slider sits in its own panel: inputs in one panel share one throttled sender
  that drops updates, which lost the accelerator's last value when the brake moved soon after;
- the plots are not viser's: its uPlot element resends every array whole at each update, so
  each browser's plots get only their new points on a socket of their own (`plotstream`) and
  are drawn by the vendored uPlot in web/dashboard.js, oscilloscope style: x fixed at
  [-window, 0] (plus a preview of the coming cycle trace), fixed y ranges;
- callbacks are `async` and only hand values to the runner (they run on viser's loop);
- widgets a user edits are never written by the refresh thread (one writer per handle);
- logs download over HTTP from the API, not through the websocket (large files would
  stall that client's live updates);
- the share button is off, the host defaults to 127.0.0.1 and the real port is read back.

It reads the runner only through its public methods (snapshot, params, plot_traces,
cycle_preview, realtime figures) and commands.

Access (`security.AccessPolicy`): the websocket handshake and the page are refused for a
foreign Origin or an unknown Host, and without a token (the page then says how to get in).
A browser that opened the URL with the session token (which sets a cookie) may drive; the
first such browser to arrive drives at once when nobody else does, another takes over with
"Take control". A browser with the view token watches: a change it makes to a shared widget
(run settings, tuning, the calibration to load) is put back and changes nothing, and it may
not upload (an upload it announces is refused before any part is kept; so is one over
MAX_UPLOAD_BYTES from the driver). Names (cycles, strategies, driver modes, time scales) are
checked against their lists. Every answer carries the secure headers.
"""

from __future__ import annotations

import asyncio
import dataclasses
import functools
import html
import http
import json
import math
import threading
import time
import weakref
from urllib.parse import urlsplit

import numpy as np
import viser
import websockets.datastructures

from sim_core.errors import InputError
from sim_core.params import dump_toml, field_of, params_from_dict, refuse_paths
from sim_core.paramspec import Slider, slider
from sim_core.simulator import DRIVER_MODES
from sim_core.blocks.battery import check_soc
from sim_core.blocks.thermal import STARTS
from sim_core.catalogue import UNITS
from sim_core.strategies import names as strategy_names, strategies

from .api_types import MAX_UPLOAD_BYTES
from .instruments import PanelStream, instruments_html
from .plotstream import PlotFeed, PlotWindow, cycle_grid_s, stream_plots
from .replay import REPLAY_SPEEDS, Recording, Replay
from ..io.library import CycleLibrary
from ..live.realtime import DASHBOARD_DIRECT, DASHBOARD_PEDALS, RealtimeRunner, RunConfig
from ..live.scheduling import helper_priority, use_fifo_scheduling
from .security import SECURITY_HEADERS, VISER_PAGE_POLICY, AccessPolicy, gated_websocket_server, how_to_get_in_page

PLOT_POINTS = 1200  # a point every 0.05 s of the 60 s window: 20 new points a second at 1x
PLOT_SOCKET = "/shev-dash/plots"  # the plots' own socket on the dashboard's port (plotstream)
PEDAL_DISPLAY_S = 0.1  # the sliders follow what drives at 10 Hz (each change is a message to every browser)
EXTERNAL_PEDALS_HOLD_S = 0.5  # pedals from elsewhere (the /drive page, a script) own the sliders this long
OWN_PEDALS = ("", DASHBOARD_PEDALS, DASHBOARD_DIRECT)  # the sliders' own moves, by either path
PEDAL_STEP = 0.01  # one key press on a pedal slider (web/dashboard.js sends the same step straight away)
TIME_SCALES = ("0.1", "0.25", "0.5", "1", "2", "5", "10", "max")
NO_CYCLE = "(none)"
NO_STUDY = "(no calibration yet)"
NO_RECORDING = "(no recorded run yet)"
REPLAYABLE = ("finished", "stopped", "interrupted", "failed")  # a run whose journal is complete
REPLAY_ACTIONS = ("Play recording", "Freeze", "Back to live")  # none named as a Run button
RECORDINGS_LISTED = 50  # the newest runs offered for replay
STUDY_LIST_S = 2.0
INSTRUMENT_S = 0.1  # the power flow and gauges are redrawn at 10 Hz
MAX_MESSAGE_BYTES = 2 * 1024 * 1024  # a browser's message: an upload part (512 KiB) with room to spare
# One screen at 1366 x 768 and up: the controls column on the left (run settings over the
# pedals), two columns of plots on the right, and between them the instruments, as large as
# the browser's canvas. Docked panels share a column by halving: the controls get half of it,
# the Control panel a quarter, each pedal an eighth (room for a slider).
CONTROLS_W = 300
PLOT_COLUMN_W = 320
INSTRUMENTS_W = (380, 1000)  # narrowest and widest instrument panel
INSTRUMENTS_MARGIN = 4
RUN_ACTIONS = ("Start", "Pause", "Resume", "Stop", "Reset")
PLOT_COLUMN_HEAD_H = 70  # a plot column's tab and margins
PLOT_FRAME_H = 95  # a plot's title, axis labels and legend beside its canvas
PLOT_MIN_H = 110

# (title, y range, [(signal, label, colour)])
PLOTS = (
    ("Powers (kW)", (-40.0, 60.0), [("demand_power_w", "demand", "#1f77b4"), ("apu_power_w", "APU", "#2ca02c"),
                                    ("battery_power_w", "battery", "#d62728"), ("motor_power_w", "motor", "#9467bd"),
                                    ("friction_brake_power_w", "friction brake", "#8c564b")]),
    ("SOC", (0.3, 1.0), [("soc", "SOC", "#17becf")]),
    ("Engine", (0.0, 6000.0), [("engine_speed_rpm", "speed rpm", "#ff7f0e"), ("engine_torque_nm", "torque Nm x50", "#2ca02c"),
                               ("fuel_rate_g_per_s", "fuel g/s x2000", "#7f7f7f")]),
    ("Pedals and mode", (-0.05, 2.1), [("accel_pedal", "accelerator", "#2ca02c"), ("brake_pedal", "brake", "#d62728"),
                                       ("mode", "mode 0 el / 1 hyb / 2 brk", "#000000")]),
)
SCOPE_SIGNALS = tuple(name for _, _, series in PLOTS for name, _, _ in series)
STREAMED_SIGNALS = SCOPE_SIGNALS + ("vehicle_speed_kmh",)  # the speed plot's too
PLOT_SIGNALS = STREAMED_SIGNALS + ("time_s",)  # and the time axis
SPEED_PLOT = ("Speed: vehicle and cycle, in its tolerance band (ahead: the coming trace)", (0.0, 100.0),
              [("vehicle_speed_kmh", "vehicle km/h", "#1f77b4"), ("cycle", "cycle km/h", "#ff7f0e"),
               ("cycle_low", "EPA band low", "#b8b8b8"), ("cycle_high", "high (2 mph, 1 s)", "#b8b8b8")])


SCALE = {"demand_power_w": 1e-3, "apu_power_w": 1e-3, "battery_power_w": 1e-3, "motor_power_w": 1e-3,
         "friction_brake_power_w": 1e-3, "engine_torque_nm": 50.0, "fuel_rate_g_per_s": 2000.0}

# Live tuning: which parameters the Tune folder offers, by group; each slider's label and
# range come from its parameter's declaration (`paramspec.slider`), each strategy brings its
# own (the registry), and the regen table's sliders follow the vehicle's speed axis
TUNING = (
    ("Driver", ("driver.kp_per_mps", "driver.ki_per_m")),
    ("Vehicle", ("vehicle.mass_kg", "vehicle.drag_coefficient", "vehicle.grade_offset_pct", "vehicle.accessory_power_w")),
    ("Battery and APU", ("battery.temperature_c", "controller.apu_power_max_w", "controller.regen_soc_max")),
    ("Air", ("environment.ambient_c",)),
)
REGEN_GROUP = "Regen share alpha(v)"


def plot_layout(window_s: float, preview_s: float) -> dict:
    """What web/dashboard.js draws, sent with every keyframe: the speed plot (with the cycle's
    trace ahead) and the scope plots, each with its title, y range and series."""
    def plot(title, yrange, series, ahead=False):
        return {"title": title, "range": list(yrange), "ahead": ahead,
                "series": [{"signal": name, "label": label, "stroke": colour} for name, label, colour in series]}
    return {"window_s": window_s, "preview_s": preview_s,
            "plots": [plot(*SPEED_PLOT, ahead=True)] + [plot(*spec) for spec in PLOTS]}


def instruments_size(canvas_w: float, canvas_h: float) -> dict[str, float]:
    """The instrument panel's size on a canvas of `canvas_w` x `canvas_h` (the space between the
    docked columns): its width less the margins, within INSTRUMENTS_W; its height less them."""
    return {"width": float(min(max(canvas_w - 2 * INSTRUMENTS_MARGIN, INSTRUMENTS_W[0]), INSTRUMENTS_W[1])),
            "height": float(max(canvas_h - 2 * INSTRUMENTS_MARGIN, 300))}


def regen_sliders(params) -> tuple[Slider, ...]:
    """One slider per point of the vehicle's regen table above standstill, labelled with its speed."""
    table = field_of("controller.regen_fraction")
    return tuple(slider(f"controller.regen_fraction[{i}]", table, label=f"at {speed_kmh:g} km/h")
                 for i, speed_kmh in enumerate(params.controller.regen_speed_kmh) if i > 0)


def tuning_groups(params) -> tuple[tuple[str, tuple[Slider, ...]], ...]:
    """The sliders of the Tune folder for the car `params`: driver, strategies, vehicle, regen table, battery and APU."""
    fixed = [(group, tuple(slider(key, field_of(key)) for key in keys)) for group, keys in TUNING]
    strategy_rows = tuple(t for info in strategies() for t in info.tuning)
    return (fixed[0], ("Strategy", strategy_rows), fixed[1], (REGEN_GROUP, regen_sliders(params)), *fixed[2:])


# (snapshot key, label, format); units from the signal catalogue, else the last field: the
# car's displays, then (after the drive quality) the rig's
CAR_DISPLAYS = (
    ("vehicle_speed_kmh", "Speed", "{:.1f}"), ("cycle_speed_kmh", "Cycle speed", "{:.1f}"),
    ("soc", "SOC", "{:.4f}"), ("battery_voltage_v", "Battery voltage", "{:.1f}"),
    ("battery_current_a", "Battery current", "{:.1f}"), ("fuel_g", "Fuel used", "{:.1f}"),
    ("fuel_l_per_100km", "Fuel so far", "{:.2f}", "L/100 km"), ("distance_km", "Distance", "{:.3f}"),
    ("mode", "Mode", "{}"), ("engine_reason", "Engine on because", "{}"),
    ("battery_temperature_c", "Battery temperature", "{:.1f}", "°C"), ("engine_coolant_c", "Engine coolant", "{:.1f}", "°C"),
)
RIG_DISPLAYS = (
    ("frame_turnaround_max_us", "Step turnaround (max in frame)", "{:.0f}", "us"),
    ("turnaround_max_us", "Step turnaround (max of run)", "{:.0f}", "us"), ("overruns", "Frame overruns", "{}", ""),
    ("dropped_steps", "Dropped steps", "{}", ""), ("drift_ms", "Drift (sim - wall)", "{:.2f}", "ms"),
    ("wake_late_max_ms", "Latest frame start", "{:.2f}", "ms late"),
    ("cpu_pct", "Simulation CPU", "{:.1f}", "%"), ("scheduling", "Scheduling", "{}", ""),
    ("controller_link", "External controller (CAN)", "{}", ""),
)


@functools.cache
def _page_with_helpers(page: bytes, api_port: int | None) -> bytes:
    from .api import web_dir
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
    the API's pedal socket on `api_port`; the moot software-WebGL notice closed; the
    instrument panel rebuilt from its keyframes and deltas; the plots drawn from their own
    socket, with the vendored uPlot), sent whole and uncompressed (0.9 MB, once per page load)."""
    import gzip
    page = gzip.decompress(response.body) if response.headers.get("Content-Encoding") == "gzip" else response.body
    body = _page_with_helpers(bytes(page), api_port)
    headers = websockets.datastructures.Headers(
        [(k, v) for k, v in response.headers.raw_items() if k.lower() not in ("content-length", "content-encoding")])
    headers["Content-Length"] = str(len(body))
    return dataclasses.replace(response, headers=headers, body=body)


def pedal_hint(driving: bool, driver_mode: str, status: str, holder: str | None) -> str:
    """The line by a browser's pedals: who holds them and how this browser can take them (a
    fresh `serve` starts with the PI driver and no run, where the arrow keys do nothing)."""
    if not driving:
        return "Watching: the pedals are read-only here. To drive, enter the token and press **Take control**."
    if driver_mode == "pi":
        return "The PI driver holds the pedals. To drive by hand: **Driver mode** manual (or assist), then **Start**."
    if status not in ("running", "paused"):
        return "Press **Start**: the pedals act once the run is going (arrow keys or drag; Home releases)."
    if holder is not None:
        return f"The {holder} holds the pedals now; they return to these sliders when it stops sending."
    return "You hold the pedals: the arrow keys move the accelerator, or drag either slider; Home releases."


def drive_quality_readings(quality: dict | None) -> list[tuple[str, str, str]]:
    """The drive-quality displays (label, value, unit) of a followed cycle: SAE J2951's
    ratings so far and the excursions beyond EPA's tolerance."""
    if quality is None:
        return []

    def pct(key: str) -> str:
        return _show(quality.get(key), "{:+.2f}")

    outside = (f"{quality['tolerance_violations']} ({quality['tolerance_violations_1s']} of 1 s or more), "
               f"{quality['tolerance_outside_s']:.1f} s")
    return [("IWR · ER · DR (J2951)", f"{pct('iwr_pct')} · {pct('er_pct')} · {pct('dr_pct')}", "%"),
            ("EER · ASCR (J2951)", f"{pct('eer_pct')} · {pct('ascr_pct')}", "%"),
            ("RMS speed error (J2951)", _show(quality.get("rmsse_kmh"), "{:.2f}"), "km/h"),
            ("Outside 2 mph / 1 s (EPA)", outside, "")]


def _offer(setting: list, options: tuple[str, ...]) -> None:
    """A dropdown setting ([handle, accepted value, check]) given its newest options; a chosen
    one stays, the placeholder (or a vanished choice) gives way to the first."""
    handle = setting[0]
    if tuple(handle.options) != options:
        handle.options = options
        if setting[1] not in options:
            setting[1] = options[0]
            handle.value = options[0]


def displays(snap: dict, rows) -> list[tuple[str, str, str]]:
    """(label, value, unit) of each display row, read from the snapshot."""
    return [(row[1], _show(snap.get(row[0]), row[2]), display_unit(row)) for row in rows]


def display_unit(row: tuple) -> str:
    unit = row[3] if len(row) > 3 else UNITS.get(row[0], "")
    return "" if unit == "-" else unit


def _is_soc(value) -> bool:
    try:
        check_soc(value)
    except InputError:
        return False
    return True


def _show(value, fmt: str) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    return fmt.format(value) if value != "" else "–"


class Dashboard:
    def __init__(self, runner: RealtimeRunner, policy: AccessPolicy, host: str = "127.0.0.1", port: int = 8080,
                 api_url: str | None = None, library: CycleLibrary | None = None, refresh_hz: float = 20.0,
                 window_s: float = 60.0, preview_s: float = 20.0, studies=None, token_file: str | None = None):
        """`token_file`: where the page for a browser without a token says the token can be read."""
        self.runner = runner
        self.token_file = str(token_file) if token_file else None
        self.studies = studies  # the server's sweeps and calibrations (StudyJobs), for their best sets
        self.api_url = api_url
        self.policy = policy
        self.library = library
        self.refresh_s = 1.0 / refresh_hz
        self.window_s = window_s
        self.preview_s = preview_s
        # what the plots show, the same for every browser (each its own sizes: `_add_plots`)
        self.plot_feed = PlotFeed(STREAMED_SIGNALS, plot_layout(window_s, preview_s))
        self.driver_id: int | None = None
        self.authorised: set[int] = set()
        self.pedal_handles: dict[int, tuple] = {}
        self.pedal_hints: dict = {}  # per browser: the line saying who holds its pedals
        self.instrument_handles: dict[int, tuple] = {}  # per browser: its panel's keyframe and delta elements
        self.instrument_text = instruments_html({}, "", ())  # what the panel shows, whole
        self.panel_stream = PanelStream()  # what its browsers are sent
        self.panel_stream.update(self.instrument_text, time.monotonic())
        self._instruments_at = 0.0
        self._pedals_shown_at = 0.0
        self._token_connections: weakref.WeakSet = weakref.WeakSet()  # handshakes that carried the token
        plot_socket = functools.partial(stream_plots, feed=self.plot_feed)
        with gated_websocket_server(self._gate, MAX_MESSAGE_BYTES, routes={PLOT_SOCKET: plot_socket}):
            self.server = viser.ViserServer(host=host, port=port, label="shev-dash", verbose=False)
        self.port = self.server.get_port()
        self.host = host
        # this dashboard's pages may send their sliders to the API's pedal socket (its one
        # other origin there), which reaches the car without viser's round trip
        policy.dashboard_port = self.port
        self._api_port = urlsplit(api_url).port if api_url else None
        self.server.gui.configure_theme(show_share_button=False, control_width="large",
                                        show_logo=False)
        self._build_global()
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        self._guard_uploads()
        # viser's event loop and the refresh thread hold the interpreter lock in short bursts:
        # in SCHED_FIFO just below the simulation thread they never wait for a core while
        # holding it (see the real-time engine's notes); a runner on a board of its own shares
        # no lock with them, and they need no priority
        self._feed_priority = helper_priority(runner.rt_priority) if getattr(runner, "shares_interpreter", True) else 0
        if self._feed_priority:
            self.server.get_event_loop().call_soon_threadsafe(use_fifo_scheduling, self._feed_priority)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._refresh_loop, name="shev-dashboard", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    @property
    def token_url(self) -> str:
        """The URL to open: with the token, so this browser may drive (printed by serve)."""
        return f"{self.url}/?token={self.policy.token}"

    # ----- access -------------------------------------------------------------------------------

    def _gate(self, viser_hook):
        """Every HTTP request and websocket handshake of viser's server passes here first."""
        policy = self.policy

        def process_request(connection, request):
            hosts, origins = request.headers.get_all("Host"), request.headers.get_all("Origin")
            if len(hosts) != 1 or len(origins) > 1:
                return connection.respond(http.HTTPStatus.BAD_REQUEST, "one Host and at most one Origin header, please\n")
            refused = policy.refusal(hosts[0], origins[0] if origins else None)
            if refused is not None:
                return connection.respond(http.HTTPStatus(refused[0]), refused[2] + "\n")
            path, _, query = request.path.partition("?")
            given = policy.given_token(request.headers, query)
            if request.headers.get("Upgrade", "").lower() == "websocket":
                if not policy.may_watch(given):
                    return connection.respond(http.HTTPStatus.UNAUTHORIZED, "open the URL shev-dash serve printed\n")
                if policy.token_ok(given):
                    self._token_connections.add(connection)
                return None
            if path in ("/", "/index.html") and not policy.may_watch(given):
                response = connection.respond(http.HTTPStatus.UNAUTHORIZED, how_to_get_in_page("dashboard", self.token_file))
                del response.headers["Content-Type"]  # websockets' headers append on assignment
                response.headers["Content-Type"] = "text/html; charset=utf-8"
            else:
                response = viser_hook(connection, request) if viser_hook is not None else None
                if response is not None and path in ("/", "/index.html") and response.status_code == http.HTTPStatus.OK:
                    response = with_page_helpers(response, self._api_port)
            if response is None:
                return None
            if "token=" in query and policy.may_watch(given):
                response.headers["Set-Cookie"] = policy.set_cookie_header(given)
            for name, value in SECURITY_HEADERS.items():
                response.headers[name] = VISER_PAGE_POLICY if name == "Content-Security-Policy" else value
            return response

        return process_request

    def _guard_uploads(self) -> None:
        """viser buffers an upload's parts for whoever announces one, of any size, until the
        last part comes. Its handler of the announcement is wrapped: an upload from a browser
        that does not drive, or over MAX_UPLOAD_BYTES, is refused there, so no part of it is
        kept (viser drops parts of a transfer it does not know)."""
        from viser._messages import FileTransferStartUpload
        websocket = self.server._websock_server
        accept = self.server.gui._handle_file_transfer_start
        websocket.unregister_handler(FileTransferStartUpload, accept)

        def announced(client_id, message) -> None:
            client = self.server.get_clients().get(client_id)
            if client_id != self.driver_id:
                refusal = "only the browser that drives may upload (Take control first)"
            elif not isinstance(message.size_bytes, int) or not 0 <= message.size_bytes <= MAX_UPLOAD_BYTES:
                refusal = f"{message.filename!r} has {message.size_bytes} bytes; a parameter set may have {MAX_UPLOAD_BYTES}"
            else:
                accept(client_id, message)
                return
            if client is not None:
                client.add_notification("Upload refused", refusal, color="red")

        websocket.register_handler(FileTransferStartUpload, announced)

    def _arrived_with_token(self, client) -> bool:
        """Whether this client's websocket handshake carried the token. viser gives no public
        way from a client to its connection; its server's table of live connections is read,
        and anything unexpected there means no control (fail closed)."""
        connections = getattr(getattr(self.server, "_websock_server", None), "_live_connections", None)
        connection = connections.get(client.client_id) if isinstance(connections, dict) else None
        return connection is not None and connection in self._token_connections

    def _cycle_names(self) -> tuple[str, ...]:
        from sim_core.cycles import builtin_names
        return tuple(self.library.names() if self.library is not None else builtin_names())

    # ----- layout ---------------------------------------------------------------------------

    def _build_global(self) -> None:
        gui = self.server.gui
        cfg = self.runner.config
        self.driver_text = gui.add_markdown("**Driver:** nobody holds the pedals")
        with gui.add_folder("Run"):
            self.mode_in = gui.add_dropdown("Driver mode", ("manual", "pi", "assist"), initial_value=cfg.driver)
            self.cycle_in = gui.add_dropdown("Cycle", (NO_CYCLE,) + self._cycle_names(), initial_value=cfg.cycle or NO_CYCLE)
            self.strategy_in = gui.add_dropdown("Strategy", strategy_names(), initial_value=self.runner.params.controller.strategy)
            self.soc_in = gui.add_number("Initial SOC", cfg.soc0, min=0.0, max=1.0, step=0.01)
            start = self.runner.params.environment.start
            self.start_in = gui.add_dropdown("Start", STARTS, initial_value=start,
                                             hint="warm: the engine at its thermostat; cold: engine and pack at the air's temperature")
            self.scale_in = gui.add_dropdown("Time scale", TIME_SCALES, initial_value="1")
            # what the next Start uses: only the driver changes it, each value checked against its list
            # handle -> [accepted value, check]; handles are not hashable, so keyed by label
            self.run_settings = {h.label: [h, value, valid] for h, value, valid in (
                (self.mode_in, cfg.driver, lambda v: v in DRIVER_MODES),
                (self.cycle_in, cfg.cycle or NO_CYCLE, lambda v: v == NO_CYCLE or v in self._cycle_names()),
                (self.strategy_in, self.runner.params.controller.strategy, lambda v: v in strategy_names()),
                (self.soc_in, cfg.soc0, _is_soc),
                (self.start_in, start, lambda v: v in STARTS),
                (self.scale_in, "1", lambda v: v in TIME_SCALES))}
            for setting in self.run_settings.values():
                self._run_setting(setting)
            self._run_actions(gui.add_button_group("Run", RUN_ACTIONS))
        with gui.add_folder("Tune", expand_by_default=False):
            self.tuners = {}
            for group, rows in tuning_groups(self.runner.params):
                with gui.add_folder(group) as folder:
                    self._add_sliders(rows)
                if group == REGEN_GROUP:
                    self.regen_folder, self.regen_axis = folder, self.runner.params.controller.regen_speed_kmh
            save = gui.add_button("Download parameter set (TOML)")
            save.on_click(self._save_params)
            load = gui.add_upload_button("Load parameter set (TOML)", mime_type=".toml")
            load.on_upload(self._load_params)
        with gui.add_folder("Logs"):
            self.log_links = gui.add_markdown(self._log_markdown())
        with gui.add_folder("Replay a recorded run", expand_by_default=False):
            # ControlDesk's measurement replay: the instruments and plots show a recording while
            # the car goes on (only the driver chooses; the list grows as runs end)
            self.replay: Replay | None = None
            self.replay_in = gui.add_dropdown("Recorded run", self._recordings(), initial_value=self._recordings()[0])
            self.replay_setting = [self.replay_in, self.replay_in.value, lambda v: v in self._recordings()]
            self._run_setting(self.replay_setting)
            self.replay_speed_in = gui.add_dropdown("Replay speed", REPLAY_SPEEDS, initial_value="1")
            self.replay_speed_setting = [self.replay_speed_in, "1", lambda v: v in REPLAY_SPEEDS]
            self._run_setting(self.replay_speed_setting, then=self._replay_speed)
            self.replay_at_in = gui.add_slider("Replay at (s)", 0.0, 1.0, 0.1, 0.0)
            self._run_setting([self.replay_at_in, 0.0, lambda v: self.replay is not None],
                              then=lambda v: self.replay.seek(float(v)))
            self._replay_actions(gui.add_button_group("Replay", REPLAY_ACTIONS))
        with gui.add_folder("Studies", expand_by_default=False):
            # the options grow as calibrations finish (the refresh thread adds them; a chosen one stays)
            self.study_in = gui.add_dropdown("Calibration", self._calibrations(), initial_value=self._calibrations()[0])
            self.study_setting = [self.study_in, self.study_in.value, lambda v: v in self._calibrations()]
            self._run_setting(self.study_setting)
            load_best = gui.add_button("Load its best parameters")
            load_best.on_click(self._load_study)
            gui.add_markdown(f"[Sweeps and calibrations]({self.api_url}/web/studies.html)" if self.api_url else "")
        self._studies_listed_at = time.monotonic()

        gui.main_panel.dock_left()
        gui.main_panel.set_width(CONTROLS_W)

    def _add_plots(self, client: viser.ClientHandle) -> None:
        """This browser's oscilloscope plots, in two columns docked right. Each is a place
        web/dashboard.js draws the plot `data-plot` of the layout into, as tall as the browser's
        window gives it, at any size and after a resize: its share (`data-share`, the plots in
        its column) of the column's height, less its title and legend."""
        gui = client.gui

        def place(k: int, plots_in_column: int) -> None:
            gui.add_html(f'<div class="shev-plot" data-plot="{k}" data-share="{plots_in_column}"></div>')

        columns = (gui.add_panel(), gui.add_panel())
        in_first, in_second = 1 + len(PLOTS[:2]), len(PLOTS[2:])  # the speed plot over the first two
        with columns[0].add_tab("Speed, powers, SOC"):
            for k in range(in_first):
                place(k, in_first)
        with columns[1].add_tab("Engine, pedals, mode"):
            for k in range(in_first, in_first + in_second):
                place(k, in_second)
        for column in reversed(columns):  # the first docked sits at the edge: speed reads first, left
            column.dock_right()
            column.set_width(PLOT_COLUMN_W)

    def _run_setting(self, setting: list, then=None) -> None:
        """`setting` = [handle, accepted value, check]: the driver's change is taken when it
        passes the check (and `then(value)` called), any other is put back."""
        handle = setting[0]

        async def changed(event) -> None:
            _, accepted, valid = setting
            value = handle.value
            # no client: the server's own assignment (a put-back, a new option list), which viser
            # calls back later on its loop; judged then, it could undo a driver's newer change
            if value == accepted or event.client is None:
                return
            if event.client is not None and self._allowed(event.client) and valid(value):
                setting[1] = value
                if then is not None:
                    then(value)
            else:
                handle.value = accepted  # a watcher's change (or an unknown name) is put back

        handle.on_update(changed)

    # ----- replay -------------------------------------------------------------------------------

    def _recordings(self) -> tuple[str, ...]:
        """The newest recorded runs that can be replayed, as `id · cycle · strategy · driver`."""
        store = getattr(self.runner, "store", None)
        found = tuple(f"{r['id']} · {r['cycle'] or 'manual'} · {r['strategy']} · {r['driver']}"
                      for r in (store.list() if store is not None else []) if r["status"] in REPLAYABLE)
        return found[:RECORDINGS_LISTED] or (NO_RECORDING,)

    def _replay_speed(self, value: str) -> None:
        if self.replay is not None:
            self.replay.set_speed(float(value))

    def _replay_actions(self, group) -> None:
        async def clicked(event) -> None:
            client, action = event.client, group.value
            if not self._allowed(client):
                return
            if action == "Back to live":
                self.replay = None
            elif action == "Freeze":
                if self.replay is not None:
                    self.replay.play(False)
            elif action == "Play recording":
                chosen = self.replay_setting[1]  # the driver's choice, checked against the list
                run_id = chosen.split(" ", 1)[0]
                if chosen == NO_RECORDING:
                    client.add_notification("Nothing to replay", "no run has been recorded yet", color="yellow")
                elif self.replay is not None and self.replay.recording.run_id == run_id:
                    self.replay.play(True)
                else:
                    try:
                        recording = await asyncio.get_running_loop().run_in_executor(
                            None, Recording.from_store, self.runner.store, run_id)
                    except (KeyError, OSError, ValueError) as exc:
                        client.add_notification("Cannot replay", f"run {run_id}: {exc}", color="red")
                        return
                    self.replay = Replay(recording, float(self.replay_speed_setting[1]))
                    self.replay_at_in.max = max(recording.duration_s, 0.1)

        group.on_click(clicked)

    def _replayed(self, replay: Replay, live: dict) -> dict:
        """What the instruments show during a replay: the recording at the cursor, with the
        live car's state in words."""
        at_s = replay.position_s()
        recording = replay.recording
        snap = recording.snapshot_at(at_s)
        state = "playing" if replay.playing else "paused"
        snap.update(status="replay", reason=(f"of run {recording.run_id} at {at_s:.1f} of {recording.duration_s:.1f} s "
                                             f"({state}, {replay.speed:g}x); the car: {live['status']}"),
                    run_id=recording.run_id, cycle=recording.summary.get("cycle"),
                    strategy=recording.summary.get("strategy", "?"), driver=recording.summary.get("driver", "?"),
                    time_scale="replay", replay_at_s=at_s)
        return snap

    def _setting(self, handle):
        """What the next Start uses for this run setting (the last accepted value)."""
        return self.run_settings[handle.label][1]

    def _run_actions(self, group) -> None:
        actions = dict(zip(RUN_ACTIONS, (self._start, self.runner.pause, self.runner.resume, self.runner.stop,
                                         self.runner.reset)))

        async def clicked(event) -> None:
            action = actions.get(group.value)
            if action is not None and self._allowed(event.client):
                self._guarded(event.client, action)

        group.on_click(clicked)

    def _add_sliders(self, rows: tuple[Slider, ...]) -> None:
        for s in rows:
            self._tuner(self.server.gui.add_slider(s.label, s.low, s.high, s.step, self._param_value(s.key)), s.key)

    def _show_params(self) -> None:
        """The sliders after a whole parameter set was loaded: the regen table's rebuilt when its
        speed axis changed (another vehicle file), every slider showing its loaded value."""
        params = self.runner.params
        if params.controller.regen_speed_kmh != self.regen_axis:
            for key in [k for k in self.tuners if k.startswith("controller.regen_fraction[")]:
                self.tuners.pop(key).remove()
            with self.regen_folder:
                self._add_sliders(regen_sliders(params))
            self.regen_axis = params.controller.regen_speed_kmh
        for key, handle in self.tuners.items():  # (the callbacks see no change)
            handle.value = self._param_value(key)

    def _tuner(self, handle, key: str) -> None:
        self.tuners[key] = handle

        async def changed(event) -> None:
            value = float(handle.value)
            current = self._param_value(key)
            if value == current or event.client is None:  # (as for run settings: the server's own assignment)
                return
            if not self._allowed(event.client):
                handle.value = current  # a watcher changes nothing shared
                return
            self._guarded(event.client, lambda: self.runner.set_params(self._change(key, value)))

        handle.on_update(changed)

    def _on_connect(self, client: viser.ClientHandle) -> None:
        gui = client.gui
        control_panel = gui.add_panel()
        with control_panel.add_tab("Control"):
            token = gui.add_text("Token", "", hint="printed by shev-dash serve (or open the URL it printed)")
            take = gui.add_button("Take control")
            release = gui.add_button("Release all pedals")
            hint = gui.add_markdown("")
        accel_panel = gui.add_panel()
        with accel_panel.add_tab("Accelerator"):
            accel = gui.add_slider("Accelerator", 0.0, 1.0, PEDAL_STEP, 0.0, hint="arrow keys move it; Home releases")
        brake_panel = gui.add_panel()
        with brake_panel.add_tab("Brake"):
            brake = gui.add_slider("Brake", 0.0, 1.0, PEDAL_STEP, 0.0, hint="arrow keys move it; Home releases")
        # below the run settings, each in its own panel (one throttled sender per panel)
        control_panel.dock_below(gui.main_panel)
        accel_panel.dock_below(control_panel)
        brake_panel.dock_below(accel_panel)
        instruments = gui.add_panel()
        with instruments.add_tab("Instruments"):
            pictures = (gui.add_html(self.panel_stream.keyframe), gui.add_html(self.panel_stream.delta))
        # over the canvas this browser has left between the docked columns, where the eye goes
        # first; it covers only the empty 3-D view. Its size is known from the first camera
        # message (which comes before the connection counts: the whole window, nothing docked
        # yet), and from each later one when the window is resized (the canvas between the columns)
        self._add_plots(client)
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
        self.instrument_handles[client.client_id] = pictures
        self.pedal_handles[client.client_id] = (accel, brake)
        self.pedal_hints[client.client_id] = hint

        async def pedal_moved(event) -> None:
            if self.driver_id != client.client_id or accel.disabled:  # read-only: showing what drives
                return
            source, when = self.runner.pedal_source
            if source == DASHBOARD_DIRECT and time.monotonic() - when < EXTERNAL_PEDALS_HOLD_S:
                return  # the page sends its sliders straight to the API; viser's copy comes later, maybe older
            self._guarded(client, lambda: self.runner.set_pedals(float(accel.value), float(brake.value), source=DASHBOARD_PEDALS))

        async def take_control(event) -> None:
            if client.client_id not in self.authorised and not self.policy.token_ok(token.value):
                client.add_notification("Not allowed", "enter the token printed when shev-dash started, "
                                                       "or open the URL it printed", color="red")
                return
            self._give_control(client)

        async def release_all(event) -> None:
            accel.value = 0.0
            brake.value = 0.0
            if self.driver_id == client.client_id:
                self._guarded(client, lambda: self.runner.set_pedals(0.0, 0.0, source=DASHBOARD_PEDALS))

        accel.on_update(pedal_moved)
        brake.on_update(pedal_moved)
        take.on_click(take_control)
        release.on_click(release_all)
        self.cycle_in.options = (NO_CYCLE,) + self._cycle_names()  # uploads made since
        if self._arrived_with_token(client):
            self.authorised.add(client.client_id)
            if self.driver_id is None:
                self._give_control(client)

    def _give_control(self, client) -> None:
        self.authorised.add(client.client_id)
        self.driver_id = client.client_id
        self.driver_text.content = f"**Driver:** browser {client.client_id}"
        client.add_notification("You have control", "pedals, run controls and tuning act on the car", color="green",
                                auto_close_seconds=4.0)

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        self.pedal_handles.pop(client.client_id, None)
        self.pedal_hints.pop(client.client_id, None)
        self.instrument_handles.pop(client.client_id, None)
        self.authorised.discard(client.client_id)
        if self.driver_id == client.client_id:
            self.driver_id = None
            self.driver_text.content = "**Driver:** nobody holds the pedals"
            if self.runner.config.driver != "pi" and self.runner.status in ("running", "paused"):
                self.runner.set_pedals(0.0, 0.0)  # the driver left: let go of the pedals

    # ----- actions ----------------------------------------------------------------------------

    def _allowed(self, client) -> bool:
        if client is not None and client.client_id == self.driver_id:
            return True
        if client is not None:
            client.add_notification("Take control first", "one browser at a time drives; the others watch", color="yellow")
        return False

    def _guarded(self, client, action) -> None:
        try:
            action()
        except InputError as exc:
            if client is not None:
                client.add_notification("Rejected", str(exc), color="red")

    def _start(self) -> None:
        cycle = self._setting(self.cycle_in)
        scale = self._setting(self.scale_in)
        start = self._setting(self.start_in)
        if start != self.runner.params.environment.start:  # the start is the car's state, not the run's settings
            self.runner.load_params(self.runner.params.with_overrides({"environment.start": start}))
        self.runner.start(RunConfig(cycle=None if cycle == NO_CYCLE else cycle, strategy=self._setting(self.strategy_in),
                                    driver=self._setting(self.mode_in), soc0=float(self._setting(self.soc_in)),
                                    time_scale="max" if scale == "max" else float(scale)))
        self.log_links.content = self._log_markdown()

    def _param_value(self, key: str) -> float:
        """A parameter's present value; `section.key[i]` is one entry of a table."""
        section, _, name = key.partition(".")
        name, _, index = name.partition("[")
        value = getattr(getattr(self.runner.params, section), name)
        return float(value[int(index[:-1])] if index else value)

    def _change(self, key: str, value: float) -> dict:
        dotted, _, index = key.partition("[")
        if not index:
            return {dotted: value}
        section, _, name = dotted.partition(".")
        table = list(getattr(getattr(self.runner.params, section), name))
        table[int(index[:-1])] = value
        return {dotted: table}

    async def _save_params(self, event) -> None:
        if event.client is not None:
            event.client.send_file_download("shev_params.toml", dump_toml(self.runner.params).encode())

    async def _load_params(self, event) -> None:
        import tomllib
        client = event.client
        if not self._allowed(client):
            return
        upload = event.target.value
        try:
            new = params_from_dict(tomllib.loads(upload.content.decode()))
            refuse_paths(new, self.runner.params)  # a file path never comes from the network
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            client.add_notification("Rejected", f"not a TOML parameter file: {exc}", color="red")
            return
        except RecursionError:
            client.add_notification("Rejected", "not a parameter file: its tables are nested too deep", color="red")
            return
        except InputError as exc:
            client.add_notification("Rejected", str(exc), color="red")
            return
        self._guarded(client, lambda: self.runner.load_params(new))
        self._show_params()
        client.add_notification("Parameters loaded", upload.name, color="green")

    def _calibrations(self) -> tuple[str, ...]:
        """Finished calibrations with a best parameter set, newest first, as `id · strategy · value`."""
        if self.studies is None:
            return (NO_STUDY,)
        found = tuple(f"{s['id']} · {s['request'].get('strategy')} · {s['result']['best_value']:.4f}"
                      for s in self.studies.list()
                      if s["kind"] == "calibration" and s["status"] == "done" and (s["result"] or {}).get("best_value") is not None)
        return found or (NO_STUDY,)

    async def _load_study(self, event) -> None:
        client = event.client
        if not self._allowed(client):
            return
        choice = self.study_setting[1]  # the driver's choice, never a watcher's
        if self.studies is None or choice == NO_STUDY:
            client.add_notification("Nothing to load", "no calibration has finished yet", color="yellow")
            return
        study_id = choice.split(" ", 1)[0]
        from sim_core.params import load_params
        try:
            new = load_params(self.studies.best_file(study_id))
        except (KeyError, InputError) as exc:
            client.add_notification("Rejected", f"study {study_id}: {exc}", color="red")
            return
        self._guarded(client, lambda: self.runner.load_params(new))
        self._show_params()
        client.add_notification("Best parameters loaded", f"study {study_id} ({new.controller.strategy})", color="green")

    def _log_markdown(self) -> str:
        if not self.api_url:
            return "Logs: start shev-dash with its API (`shev-dash serve`) to download them."
        run_id = self.runner.run_id
        links = " · ".join(f"[{fmt.upper()}]({self.api_url}/api/runs/{run_id}/log?format={fmt})" for fmt in ("csv", "parquet", "mf4"))
        current = f"Current run `{run_id}`: {links}" if run_id else "No run started yet."
        return f"{current}\n\nPast runs: [run history]({self.api_url}/)"

    # ----- refresh ------------------------------------------------------------------------------

    def _refresh_loop(self) -> None:
        if self._feed_priority:
            use_fifo_scheduling(self._feed_priority)
        while not self._stop.is_set():
            started = time.perf_counter()
            try:
                with self.server.atomic():  # one batch of messages per refresh
                    self._refresh()
            except Exception as exc:  # a display problem must never touch the car
                self.instrument_text = f"<p>display error: {html.escape(str(exc))}</p>"
            self._stop.wait(max(0.0, self.refresh_s - (time.perf_counter() - started)))

    def _refresh(self) -> None:
        snap = self.runner.snapshot()
        replay = self.replay
        shown = self._replayed(replay, snap) if replay is not None else snap
        self._show_instruments(shown)
        self._show_pedals(snap)
        self._list_studies()
        self._show_plots(shown, replay)

    def _show_plots(self, snap: dict, replay: Replay | None = None) -> None:
        """The plots' window, published to every browser's plot socket when it has a new point
        (one per window / PLOT_POINTS of simulated time) or a new picture. During a replay, the
        recording's."""
        if replay is not None:
            source, at_s = replay.recording, snap["replay_at_s"]
            newest, traces = source.plot_traces(at_s, PLOT_SIGNALS, self.window_s, PLOT_POINTS)
        else:
            source = self.runner
            newest, traces = source.plot_traces(PLOT_SIGNALS, self.window_s, PLOT_POINTS)
        picture = ("replay", replay.recording.run_id) if replay is not None else ("live", snap.get("recording"), snap.get("cycle"))
        shown = self.plot_feed.window
        if (picture, newest) == (shown.picture, shown.newest):
            return
        recorded = np.isfinite(traces["time_s"])
        time_s = traces["time_s"][recorded]
        newest_s = float(time_s[-1]) if len(time_s) else 0.0
        cycle_s = cycle_grid_s(newest_s - self.window_s, newest_s + self.preview_s)
        cycle = source.cycle_preview(cycle_s, 0.0)
        self.plot_feed.publish(PlotWindow(
            picture, newest, time_s, {n: traces[n][recorded] * SCALE.get(n, 1.0) for n in STREAMED_SIGNALS},
            cycle_s, *cycle))

    def _show_instruments(self, snap: dict) -> None:
        """Each browser's gauges, power flow and displays, at 10 Hz, as the panel stream's
        keyframes and deltas; sent only when changed (every update is a message to that browser)."""
        now = time.monotonic()
        if now - self._instruments_at < INSTRUMENT_S:
            return
        self._instruments_at = now
        readings = (displays(snap, CAR_DISPLAYS) + drive_quality_readings(snap.get("drive_quality"))
                    + displays(snap, RIG_DISPLAYS))
        status = (f"{snap['status']} {snap['reason']} · t = {snap['sim_time_s']:.1f} s · strategy {snap['strategy']} · "
                  f"driver {snap['driver']} · scale {snap['time_scale']}")
        self.instrument_text = instruments_html(snap, status, readings)
        messages = self.panel_stream.update(self.instrument_text, now)
        for pictures in list(self.instrument_handles.values()):
            for element, message in zip(pictures, messages):
                if element.content != message:
                    element.content = message

    def _list_studies(self) -> None:
        """The calibrations and recorded runs on offer, every STUDY_LIST_S (a chosen one stays)."""
        now = time.monotonic()
        if now - self._studies_listed_at < STUDY_LIST_S:
            return
        self._studies_listed_at = now
        _offer(self.replay_setting, self._recordings())
        if self.studies is not None:
            _offer(self.study_setting, self._calibrations())

    def _show_pedals(self, snap: dict) -> None:
        """Pedal sliders show what drives the car: read-only with the PI driver's (or another
        input's) positions; the driving browser's own sliders are never overwritten."""
        now = time.monotonic()
        if now - self._pedals_shown_at < PEDAL_DISPLAY_S:
            return
        self._pedals_shown_at = now
        source, when = self.runner.pedal_source
        holder = source if source not in OWN_PEDALS and now - when < EXTERNAL_PEDALS_HOLD_S else None  # another input's
        external = snap["driver"] == "pi" or holder is not None
        shown = (round(float(snap["accel_pedal"]), 2), round(float(snap["brake_pedal"]), 2))
        for client_id, hint in list(self.pedal_hints.items()):
            text = pedal_hint(client_id == self.driver_id, snap["driver"], snap["status"], holder)
            if hint.content != text:  # viser sends every change: only real changes
                hint.content = text
        for client_id, handles in list(self.pedal_handles.items()):
            own = client_id == self.driver_id and not external
            for handle, value in zip(handles, shown):
                if handle.disabled == own:  # viser sends every change: only real changes
                    handle.disabled = not own
                # the driver's own sliders follow only what another input left behind (a script's
                # one-off setting); while the driver moves them, they are theirs
                if (not own or source not in OWN_PEDALS) and handle.value != value:
                    handle.value = value

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.server.stop()

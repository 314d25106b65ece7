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

It is panels: the controls column's tabs (`run_panel`, `tune_panel`, `sets_panel`,
`record_panel`, `replay_panel`) and the pedals (`pedals_panel`), which every browser shares;
each browser's instruments and plots as its layout has them (`instruments_panel`) and its own
Signals, Plots and Tune tabs (`browser_tabs`). Each has its build or connect and its refresh; what they do to the car is one call of the rig
(`service.rig.Rig`, the API's too). They read the runner only through its public methods
(snapshot, params, plot_traces, cycle_preview, realtime figures).

Access (`access.AccessPolicy`): the websocket handshake and the page are refused for a
foreign Origin or an unknown Host, and without a token (the page then says how to get in).
A browser that opened the URL with the session token may drive (the page carries the token on
its websockets, web/dashboard.js; it is never a cookie, which every port of the host gets); the
first such browser to arrive drives at once when nobody else does, another takes over with
"Take control". A browser with the view token watches: a change it makes to a shared widget
(run settings, tuning, the calibration to load) is put back and changes nothing, and it may
not upload (an upload it announces is refused before any part is kept; so is one over
MAX_UPLOAD_BYTES from the driver). Names (cycles, strategies, driver modes, time scales) are
checked against their lists. Every answer carries the secure headers.
"""

from __future__ import annotations

import functools
import http
import sys
import threading
import time
import traceback
import weakref
from urllib.parse import urlsplit

import viser

from sim_core.errors import InputError

from ...access import SECURITY_HEADERS, AccessPolicy
from ...live.runner import ACTIVE
from ...live.scheduling import helper_priority, use_fifo_scheduling
from ...service.rig import Rig
from ..api_types import MAX_UPLOAD_BYTES
from ..plotstream import stream_plots
from ..security import VISER_PAGE_POLICY, gated_websocket_server, how_to_get_in_page
from .instruments_panel import InstrumentsPanel
from .layout import CONTROLS_W, MAX_MESSAGE_BYTES, PLOT_SOCKET, with_page_helpers
from .browser_tabs import BrowserTabs
from .pedals_panel import PedalsPanel
from .record_panel import RecordPanel
from .replay_panel import ReplayPanel
from .run_panel import RunPanel
from .sets_panel import SetsPanel
from .tune_panel import TunePanel


TABS_EVERY_S = 1.0  # a browser's change log


class Dashboard:
    def __init__(self, rig: Rig, policy: AccessPolicy, host: str = "127.0.0.1", port: int = 8080,
                 api_url: str | None = None, refresh_hz: float = 20.0, preview_s: float = 20.0,
                 token_file: str | None = None):
        """`token_file`: where the page for a browser without a token says the token can be read."""
        self.rig, self.policy, self.api_url = rig, policy, api_url
        self.token_file = str(token_file) if token_file else None
        self.refresh_s = 1.0 / refresh_hz
        self.driver_id: int | None = None
        self.authorised: set[int] = set()
        self.run, self.tune, self.replay = RunPanel(self), TunePanel(self), ReplayPanel(self)
        self.sets, self.record, self.pedals = SetsPanel(self), RecordPanel(self), PedalsPanel(self)
        self.instruments = InstrumentsPanel(self, preview_s)
        self.tabs: dict[int, BrowserTabs] = {}
        self._token_connections: weakref.WeakSet = weakref.WeakSet()  # handshakes that carried the token
        plot_socket = functools.partial(stream_plots, feeds=self.instruments.feed)
        with gated_websocket_server(self._gate, MAX_MESSAGE_BYTES, routes={PLOT_SOCKET: plot_socket}):
            self.server = viser.ViserServer(host=host, port=port, label="shev-dash", verbose=False)
        self.port = self.server.get_port()
        self.host = host
        # this dashboard's pages may send their sliders to the API's pedal socket (its one
        # other origin there), which reaches the car without viser's round trip
        policy.dashboard_port = self.port
        self._api_port = urlsplit(api_url).port if api_url else None
        gui = self.server.gui
        gui.configure_theme(show_share_button=False, control_width="large", show_logo=False)
        self.run.build_driver_line(gui)
        controls = gui.add_tab_group()
        for label, panel in (("Run", self.run), ("Tune", self.tune), ("Sets", self.sets), ("Record", self.record),
                             ("Replay", self.replay)):  # each tab has the column's whole height
            with controls.add_tab(label):
                panel.build(gui)
        gui.main_panel.dock_left()
        gui.main_panel.set_width(CONTROLS_W)
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        self._guard_uploads()
        # viser's event loop and the refresh thread hold the interpreter lock in short bursts:
        # in SCHED_FIFO just below the simulation thread they never wait for a core while
        # holding it (see the real-time engine's notes); a runner on a board of its own shares
        # no lock with them, and they need no priority
        runner = rig.runner
        self.feed_priority = helper_priority(runner.rt_priority) if runner.shares_interpreter else 0
        if self.feed_priority:
            self.server.get_event_loop().call_soon_threadsafe(use_fifo_scheduling, self.feed_priority)
        self._stop = threading.Event()
        self._tabs_at = 0.0
        self.refresh_errors = 0
        self._refresh_errors_told: dict[str, str] = {}
        self.thread = threading.Thread(target=self._refresh_loop, name="shev-dashboard", daemon=True)
        self.thread.start()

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

    def cycle_names(self) -> tuple[str, ...]:
        from sim_core.cycles import builtin_names
        library = self.rig.library
        return tuple(library.names() if library is not None else builtin_names())

    def allowed(self, client) -> bool:
        """Whether `client` drives (else it is told to take control first)."""
        if client is not None and client.client_id == self.driver_id:
            return True
        if client is not None:
            client.add_notification("Take control first", "one browser at a time drives; the others watch", color="yellow")
        return False

    def who(self, client) -> str:
        """Who made a change, for the change log and the bookmarks."""
        return f"dashboard browser {client.client_id}" if client is not None else "dashboard"

    def panel_tabs(self, client, panel) -> None:
        """This browser's own tabs in its instrument panel (`browser_tabs`)."""
        self.tabs[client.client_id] = BrowserTabs(self, client, panel)

    def guarded(self, client, action) -> None:
        """`action()`, its InputError shown to `client` as a rejection."""
        try:
            action()
        except InputError as exc:
            if client is not None:
                client.add_notification("Rejected", str(exc), color="red")

    # ----- browsers -----------------------------------------------------------------------------

    def _on_connect(self, client: viser.ClientHandle) -> None:
        self.pedals.connect(client)  # below the run settings
        self.instruments.connect(client)  # between the columns, and the plots docked right
        self.run.connect(client)
        if self._arrived_with_token(client):
            self.authorised.add(client.client_id)
            if self.driver_id is None:
                self.give_control(client)

    def give_control(self, client) -> None:
        self.authorised.add(client.client_id)
        self.driver_id = client.client_id
        self.run.driver_text.content = f"**Driver:** browser {client.client_id}"
        client.add_notification("You have control", "pedals, run controls and tuning act on the car", color="green",
                                auto_close_seconds=4.0)

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        self.pedals.disconnect(client.client_id)
        self.instruments.disconnect(client.client_id)
        self.tabs.pop(client.client_id, None)
        self.authorised.discard(client.client_id)
        if self.driver_id == client.client_id:
            self.driver_id = None
            self.run.driver_text.content = "**Driver:** nobody holds the pedals"
            runner = self.rig.runner
            if runner.spec.driver != "pi" and runner.status in ACTIVE:
                runner.set_pedals(0.0, 0.0)  # the driver left: let go of the pedals

    # ----- refresh ------------------------------------------------------------------------------

    def _refresh_loop(self) -> None:
        if self.feed_priority:
            use_fifo_scheduling(self.feed_priority)
        while not self._stop.is_set():
            started = time.perf_counter()
            try:
                with self.server.atomic():  # one batch of messages per refresh
                    self.refresh()
            except Exception as exc:  # a display problem must never touch the car, nor end the display
                self._refresh_failed(exc)
            self._stop.wait(max(0.0, self.refresh_s - (time.perf_counter() - started)))

    def _refresh_failed(self, exc: Exception) -> None:
        """Counted, and told on stderr with its traceback once per kind: the loop goes on at its
        30 Hz, which would flood the log with one fault. One kind seen in CI is viser's: its
        message buffer sets an asyncio.Event from the calling thread (`push`), racing the event
        loop's own use of it ("deque mutated during iteration"); the message was buffered
        first and goes out at the end of the atomic block, so the next refresh carries on."""
        self.refresh_errors += 1
        kind = f"{type(exc).__name__}: {exc}"
        if kind not in self._refresh_errors_told:
            self._refresh_errors_told[kind] = "".join(traceback.format_exception(exc))
            print(f"shev-dash: a dashboard refresh failed and the next goes on ({kind})\n"
                  f"{self._refresh_errors_told[kind]}", file=sys.stderr, flush=True)

    @property
    def refresh_faults(self) -> tuple[str, ...]:
        """Each kind of refresh fault seen, with the traceback of its first."""
        return tuple(self._refresh_errors_told.values())

    def refresh(self) -> None:
        live = self.rig.runner.snapshot()
        self.instruments.refresh(*self.replay.shown(live), self.replay.replay)
        self.pedals.refresh(live)
        self.replay.refresh()
        self.sets.refresh()
        self.record.refresh()
        if time.monotonic() - self._tabs_at >= TABS_EVERY_S:
            self._tabs_at = time.monotonic()
            for tabs in list(self.tabs.values()):
                tabs.refresh()

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(timeout=2)
        self.server.stop()

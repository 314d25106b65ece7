"""Each browser's pedals: the Control panel (the token box, Take control, Release all
pedals, the line saying who holds the pedals) and the Accelerator and Brake sliders, each in
its own panel (inputs in one panel share one throttled sender that drops updates, which lost
the accelerator's last value when the brake moved soon after). The sliders show what drives
the car: read-only with the PI driver's (or another input's) positions; the driving
browser's own sliders are never overwritten."""

from __future__ import annotations

import math
import time

from ...live.pedals import DASHBOARD_DIRECT, DASHBOARD_PEDALS
from ...live.snapshot import Snapshot
from .layout import PEDAL_STEP
from ...live.runner import ACTIVE

PEDAL_DISPLAY_S = 0.1  # the sliders follow what drives at 10 Hz (each change is a message to every browser)
EXTERNAL_PEDALS_HOLD_S = 0.5  # pedals from elsewhere (the /drive page, a script) own the sliders this long
OWN_PEDALS = ("", DASHBOARD_PEDALS, DASHBOARD_DIRECT)  # the sliders' own moves, by either path


def pedal_hint(driving: bool, driver_mode: str, status: str, holder: str | None) -> str:
    """The line by a browser's pedals: who holds them and how this browser can take them (a
    fresh `serve` starts with the PI driver and no run, where the arrow keys do nothing), short
    enough to be whole in the Control panel at 1366 x 768."""
    if not driving:
        return "Watching (read-only). To drive: the token, then **Take control**."
    if driver_mode == "pi":
        return "The PI driver drives. By hand: **Driver mode** manual, then **Start**."
    if status not in ACTIVE:
        return "Press **Start**; then arrows (Shift: brake) or drag; Home releases."
    if holder is not None:
        return f"The {holder} holds the pedals until it stops sending."
    return "You hold the pedals: arrows (Shift: brake) or drag; Home releases."


class PedalsPanel:
    def __init__(self, dash):
        self.dash = dash
        self.handles: dict[int, tuple] = {}  # per browser: its accelerator and brake
        self.hints: dict = {}  # per browser: the line saying who holds its pedals
        self._shown_at = 0.0

    def connect(self, client) -> None:
        dash, rig, gui = self.dash, self.dash.rig, client.gui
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
        self.handles[client.client_id] = (accel, brake)
        self.hints[client.client_id] = hint

        async def pedal_moved(event) -> None:
            if dash.driver_id != client.client_id or accel.disabled:  # read-only: showing what drives
                return
            source, when = rig.runner.pedal_source
            if source == DASHBOARD_DIRECT and time.monotonic() - when < EXTERNAL_PEDALS_HOLD_S:
                return  # the page sends its sliders straight to the API; viser's copy comes later, maybe older
            dash.guarded(client, lambda: rig.set_pedals(float(accel.value), float(brake.value), DASHBOARD_PEDALS))

        async def take_control(event) -> None:
            if client.client_id not in dash.authorised and not dash.policy.token_ok(token.value):
                client.add_notification("Not allowed", "enter the token printed when shev-dash started, "
                                                       "or open the URL it printed", color="red")
                return
            dash.give_control(client)

        async def release_all(event) -> None:
            accel.value = 0.0
            brake.value = 0.0
            if dash.driver_id == client.client_id:
                dash.guarded(client, lambda: rig.set_pedals(0.0, 0.0, DASHBOARD_PEDALS))

        accel.on_update(pedal_moved)
        brake.on_update(pedal_moved)
        take.on_click(take_control)
        release.on_click(release_all)

    def disconnect(self, client_id: int) -> None:
        self.handles.pop(client_id, None)
        self.hints.pop(client_id, None)

    def refresh(self, snap: Snapshot) -> None:
        now = time.monotonic()
        if now - self._shown_at < PEDAL_DISPLAY_S:
            return
        self._shown_at = now
        source, when = self.dash.rig.runner.pedal_source
        holder = source if source not in OWN_PEDALS and now - when < EXTERNAL_PEDALS_HOLD_S else None  # another input's
        external = snap.driver == "pi" or holder is not None
        shown = tuple(round(float(value), 2) if math.isfinite(value) else 0.0
                      for value in (snap.signals.accel_pedal, snap.signals.brake_pedal))
        driver_id = self.dash.driver_id
        for client_id, hint in list(self.hints.items()):
            text = pedal_hint(client_id == driver_id, snap.driver, snap.status, holder)
            if hint.content != text:  # viser sends every change: only real changes
                hint.content = text
        for client_id, handles in list(self.handles.items()):
            own = client_id == driver_id and not external
            for handle, value in zip(handles, shown):
                if handle.disabled == own:  # viser sends every change: only real changes
                    handle.disabled = not own
                # the driver's own sliders follow only what another input left behind (a script's
                # one-off setting); while the driver moves them, they are theirs
                if (not own or source not in OWN_PEDALS) and handle.value != value:
                    handle.value = value

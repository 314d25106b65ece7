"""The Record tab: the triggered recorder (`mc.captures`): a start condition, the seconds kept
before it, a stop (a duration, or a stop condition and the seconds after it), a repeat count;
the captures armed, their state and the history entries they made, linked to the history page."""

from __future__ import annotations

import html

from sim_core.errors import InputError

LISTED = 8


class RecordPanel:
    def __init__(self, dash):
        self.dash = dash
        self._shown = ""

    def build(self, gui) -> None:
        self.start_in = gui.add_text("Start when", "vehicle_speed_kmh > 40", hint="a condition over signals, e.g. soc < 0.62")
        self.pre_in = gui.add_number("Keep before (s)", 5.0, min=0.0, max=30.0, step=0.5)
        self.duration_in = gui.add_number("Record for (s)", 10.0, min=0.0, max=3600.0, step=1.0,
                                          hint="0: until the stop condition")
        self.stop_in = gui.add_text("Or stop when", "", hint="a condition; empty: the duration")
        self.post_in = gui.add_number("Keep after the stop (s)", 0.0, min=0.0, max=3600.0, step=0.5)
        self.repeat_in = gui.add_number("Captures", 1, min=1, max=100, step=1)
        arm = gui.add_button("Arm the capture")
        arm.on_click(self._arm)
        self.listing = gui.add_html("")

    def spec(self) -> dict:
        duration = float(self.duration_in.value)
        stop = self.stop_in.value.strip()
        return {"start": self.start_in.value, "pre_s": float(self.pre_in.value),
                "duration_s": duration if duration > 0 or not stop else None, "stop": stop or None,
                "post_s": float(self.post_in.value), "repeat": int(self.repeat_in.value)}

    async def _arm(self, event) -> None:
        client = event.client
        if not self.dash.allowed(client):
            return
        try:
            self.dash.rig.measure.add_capture(self.spec())
        except InputError as exc:
            client.add_notification("Rejected", str(exc), color="red")

    def refresh(self) -> None:
        text = captures_html(self.dash.rig.measure.captures()[-LISTED:], self.dash.api_url)
        if text != self._shown:
            self._shown = self.listing.content = text


def captures_html(captures: list[dict], api_url: str | None) -> str:
    if not captures:
        return '<p style="font-size:12px;color:#666">No capture armed.</p>'
    rows = []
    for c in reversed(captures):
        made = " ".join(f'<a href="{api_url}/?run={html.escape(r)}">{html.escape(r[-10:])}</a>' if api_url else html.escape(r)
                        for r in c["captures"])
        rows.append(f'<tr><td>{html.escape(c["id"])}</td><td>{html.escape(c["start"])}</td><td>{html.escape(c["state"])}'
                    f'{" (" + html.escape(c["reason"]) + ")" if c["reason"] else ""}</td><td>{made}</td></tr>')
    return ('<table class="captures" style="font-size:11px;width:100%"><tr><th>id</th><th>start</th><th>state</th>'
            f'<th>captures</th></tr>{"".join(rows)}</table>')

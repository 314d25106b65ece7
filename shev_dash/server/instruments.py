"""The instrument panel's pictures, as SVG text built from one state snapshot: the power flow of
the series hybrid (the reference paper's Fig. 3, a hybrid car's energy monitor) and round
gauges for speed, SOC and power. Pure functions of the snapshot; the dashboard puts the text
in an HTML element of each browser.

Each arrow is one power of the snapshot, drawn in the direction the energy flows, as wide as
its power (up to `FULL_SCALE_KW`) and labelled in kW:
- engine -> generator: shaft power T_e * omega (engine torque times shaft speed);
- generator -> DC bus: the APU's electrical power;
- battery <-> DC bus: terminal power, up when discharging, down when charging;
- DC bus <-> motor: electrical power, towards the motor when motoring, back when regenerating;
- motor <-> wheels: shaft power T_m * omega_m;
- DC bus -> accessories, and wheels -> friction brakes (brake force times speed).
A power under `IDLE_W` in size is drawn as an idle (thin, dashed) link.
"""

from __future__ import annotations

import html
import json
import math
import re

from sim_core.units import RPM_PER_RADPS

from ..live.snapshot import Snapshot

FULL_SCALE_KW = 50.0
IDLE_W = 50.0
BOX_W, BOX_H = 64, 40
BOXES = {  # centre x, centre y in a 520 x 250 picture
    "engine": (36, 125), "generator": (148, 125), "bus": (260, 125), "motor": (372, 125), "wheels": (484, 125),
    "battery": (260, 215), "accessories": (260, 32), "brakes": (484, 215),
}
TITLES = {"engine": "Engine", "generator": "Generator", "bus": "DC bus", "motor": "Motor", "wheels": "Wheels",
          "battery": "Battery", "accessories": "Accessories", "brakes": "Brakes"}
FLOW_COLOUR = {"forward": "#2a7ab8", "back": "#2ca02c", "idle": "#b0b0b0"}


def _number(value: float) -> float:
    return float(value) if math.isfinite(value) else 0.0


def _optional(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def flows_w(snap: Snapshot) -> dict[str, float]:
    """Each link's power in W, positive along its drawn direction (source -> sink as named)."""
    s = snap.signals
    return {
        "engine>generator": _number(s.engine_torque_nm) * _number(s.engine_speed_rpm) / RPM_PER_RADPS,
        "generator>bus": _number(s.apu_power_w),
        "battery>bus": _number(s.battery_power_w),  # positive = discharge
        "bus>motor": _number(s.motor_power_w),  # negative = regenerating
        "motor>wheels": _number(s.motor_torque_nm) * _number(s.motor_speed_rpm) / RPM_PER_RADPS,
        "bus>accessories": _number(s.accessory_power_w),
        "wheels>brakes": _number(s.friction_brake_power_w),
    }


def direction(link: str, power_w: float) -> str:
    """What the sign of a link's power means, in the words of the drawing."""
    if abs(power_w) < IDLE_W:
        return "idle"
    if link == "battery>bus":
        return "discharge" if power_w > 0 else "charge"
    if link in ("bus>motor", "motor>wheels"):
        return "motoring" if power_w > 0 else "regenerating"
    return "forward" if power_w > 0 else "back"


def _edge(box: str, towards: str) -> tuple[float, float]:
    """The point where a line from `box`'s centre to `towards`'s centre leaves `box`."""
    (x, y), (tx, ty) = BOXES[box], BOXES[towards]
    if abs(tx - x) >= abs(ty - y):
        return (x + math.copysign(BOX_W / 2, tx - x), y)
    return (x, y + math.copysign(BOX_H / 2, ty - y))


def _arrow(link: str, power_w: float) -> str:
    source, sink = link.split(">")
    way = direction(link, power_w)
    start, end = _edge(source, sink), _edge(sink, source)
    if power_w < 0 and way != "idle":
        start, end = end, start
    kw = abs(power_w) / 1000.0
    width = 1.5 if way == "idle" else 2.0 + 9.0 * min(1.0, kw / FULL_SCALE_KW)
    colour = FLOW_COLOUR["idle" if way == "idle" else ("back" if way in ("charge", "regenerating", "back") else "forward")]
    dash = ' stroke-dasharray="4 3"' if way == "idle" else ""
    marker = "" if way == "idle" else f' marker-end="url(#head-{colour[1:]})"'
    mx, my = (start[0] + end[0]) / 2, (start[1] + end[1]) / 2
    vertical = start[0] == end[0]
    label_x, label_y = ((mx - 8 if mx > 400 else mx + 8), my + 4) if vertical else (mx, my - 9)
    anchor = ("end" if mx > 400 else "start") if vertical else "middle"
    return (f'<g class="flow" data-link="{link}" data-direction="{way}" data-kw="{kw:.2f}">'
            f'<line x1="{start[0]:.1f}" y1="{start[1]:.1f}" x2="{end[0]:.1f}" y2="{end[1]:.1f}" stroke="{colour}" '
            f'stroke-width="{width:.1f}"{dash}{marker}/>'
            f'<text x="{label_x:.1f}" y="{label_y:.1f}" font-size="11" text-anchor="{anchor}">{kw:.1f} kW</text></g>')


def power_flow_svg(snap: Snapshot) -> str:
    """The series hybrid's power flow at this instant, with the working mode and engine state."""
    engine = str(snap.value("engine_state") or "off")
    mode = str(snap.value("mode") or "")
    markers = "".join(
        f'<marker id="head-{c[1:]}" viewBox="0 0 10 10" refX="9" refY="5" markerWidth="12" markerHeight="12" '
        f'markerUnits="userSpaceOnUse" orient="auto">'
        f'<path d="M0,0 L10,5 L0,10 z" fill="{c}"/></marker>' for c in (FLOW_COLOUR["forward"], FLOW_COLOUR["back"]))
    boxes = []
    for name, (x, y) in BOXES.items():
        fill = "#f4f6f8"
        if name == "engine":
            fill = "#ffe9b3" if engine in ("on", "idle", "cranking") else "#e6e6e6"
        note = f'<text x="{x}" y="{y + 14}" font-size="10" text-anchor="middle">{html.escape(engine)}</text>' if name == "engine" else ""
        if name == "brakes":
            note = f'<text x="{x}" y="{y + 14}" font-size="10" text-anchor="middle">friction</text>'
        if name == "battery":
            soc = _optional(snap.signals.soc)
            note = f'<text x="{x}" y="{y + 14}" font-size="10" text-anchor="middle">SOC {soc:.3f}</text>' if soc is not None else ""
        boxes.append(f'<g class="box" data-box="{name}"><rect x="{x - BOX_W / 2}" y="{y - BOX_H / 2}" width="{BOX_W}" height="{BOX_H}" '
                     f'rx="5" fill="{fill}" stroke="#44546a"/><text x="{x}" y="{y + (-2 if note else 4)}" font-size="12" '
                     f'text-anchor="middle" font-weight="600" textLength="{min(BOX_W - 6, 7 * len(TITLES[name]))}" '
                     f'lengthAdjust="spacingAndGlyphs">{TITLES[name]}</text>{note}</g>')
    arrows = "".join(_arrow(link, power) for link, power in flows_w(snap).items())
    header = (f'<text x="6" y="16" font-size="12" class="mode" data-mode="{html.escape(mode)}" data-engine="{html.escape(engine)}">'
              f'mode <tspan font-weight="700">{html.escape(mode)}</tspan> · '
              f'engine <tspan font-weight="700">{html.escape(engine)}</tspan></text>')
    return (f'<svg class="power-flow" viewBox="0 0 520 250" width="100%" role="img" aria-label="power flow" '
            f'font-family="system-ui, sans-serif">'
            f'<defs>{markers}</defs>{header}{"".join(boxes)}{arrows}</svg>')


def gauge_svg(label: str, value: float | None, low: float, high: float, unit: str, digits: int = 1,
              target: float | None = None, name: str = "") -> str:
    """A round gauge (a 240 degree dial) with its needle at `value` and, if given, a marker at
    `target` (the cycle's speed on the speedometer)."""
    def angle(v: float) -> float:
        share = (min(max(v, low), high) - low) / (high - low)
        return math.radians(210.0 - 240.0 * share)

    cx, cy, r = 60, 58, 44

    def point(v: float, radius: float) -> tuple[float, float]:
        a = angle(v)
        return cx + radius * math.cos(a), cy - radius * math.sin(a)

    (x0, y0), (x1, y1) = point(low, r), point(high, r)
    ticks = "".join(
        f'<line x1="{point(v, r)[0]:.1f}" y1="{point(v, r)[1]:.1f}" x2="{point(v, r - 6)[0]:.1f}" '
        f'y2="{point(v, r - 6)[1]:.1f}" stroke="#666"/>'
        for v in (low + (high - low) * i / 4 for i in range(5)))
    parts = [f'<path d="M{x0:.1f},{y0:.1f} A{r},{r} 0 1 1 {x1:.1f},{y1:.1f}" fill="none" stroke="#c8d0da" stroke-width="7"/>', ticks]
    if target is not None and math.isfinite(target):
        (tx, ty), (ux, uy) = point(target, r + 5), point(target, r - 9)
        parts.append(f'<line class="target" x1="{tx:.1f}" y1="{ty:.1f}" x2="{ux:.1f}" y2="{uy:.1f}" stroke="#ff7f0e" stroke-width="4"/>')
    shown = "–"
    if value is not None and math.isfinite(value):
        nx, ny = point(value, r - 8)
        parts.append(f'<line class="needle" x1="{cx}" y1="{cy}" x2="{nx:.1f}" y2="{ny:.1f}" stroke="#b00020" stroke-width="3"/>')
        shown = f"{value:.{digits}f}"
    parts.append(f'<circle cx="{cx}" cy="{cy}" r="4" fill="#333"/>'
                 f'<text x="{cx}" y="{cy + 26}" font-size="15" font-weight="700" text-anchor="middle">{shown}</text>'
                 f'<text x="{cx}" y="{cy + 40}" font-size="10" text-anchor="middle">{html.escape(label)} ({html.escape(unit)})</text>')
    return (f'<svg class="gauge" data-gauge="{name or label}" data-value="{shown}" viewBox="0 0 120 104" '
            f'width="32%" role="img" aria-label="{html.escape(label)}" font-family="system-ui, sans-serif">{"".join(parts)}</svg>')


def readings_table(status: str, readings, rig: str = "") -> str:
    """The numeric displays: (label, value text, unit) rows under a status line and the rig's
    real-time line."""
    rows = "".join(f'<tr><td>{html.escape(label)}</td><td style="text-align:right;font-variant-numeric:tabular-nums">'
                   f'{html.escape(value)}</td><td>{html.escape(unit)}</td></tr>' for label, value, unit in readings)
    line = f'<p class="rig" style="margin:2px 0 4px;font-size:11px;color:#555">{html.escape(rig)}</p>' if rig else ""
    return (f'<div style="flex:1 1 300px;min-width:260px;font-size:13px"><p class="status" style="margin:4px 0">'
            f'{html.escape(status)}</p>{line}<table class="displays" style="border-collapse:collapse;width:100%">{rows}</table></div>')


def instruments_html(snap: Snapshot, status: str, readings, rig: str = "") -> str:
    """Gauges (speed with the cycle's target, SOC, bus power demand) over the power flow, and
    the numeric displays beside them where the panel is wide, below where it is narrow."""
    s = snap.signals
    gauges = (gauge_svg("speed", _optional(s.vehicle_speed_kmh), 0.0, 140.0, "km/h", 0, target=_optional(s.cycle_speed_kmh),
                        name="speed")
              + gauge_svg("SOC", _optional(s.soc), 0.0, 1.0, "-", 3, name="soc")
              + gauge_svg("power demand", _number(s.demand_power_w) / 1000.0 if math.isfinite(s.demand_power_w) else None,
                          -40.0, 80.0, "kW", 1, name="power"))
    pictures = f'<div style="flex:1 1 380px;max-width:560px">{gauges}{power_flow_svg(snap)}</div>'
    return (f'<div class="instruments" style="display:flex;flex-wrap:wrap;gap:8px;align-items:flex-start">'
            f'{pictures}{readings_table(status, readings, rig)}</div>')


NUMBER = re.compile(r"(-?[0-9]+(?:\.[0-9]+)?)")  # web/dashboard.js splits with the same pattern
KEYFRAME_S = 2.0


class PanelStream:
    """The instrument panel as its browsers receive it, lighter than the whole HTML ten times a
    second (11 kB each: what the browser re-parsed, re-laid out and repainted whole). Split at
    its numbers, the panel is markup and numbers: a keyframe carries the whole HTML when the
    markup changes (a link changes direction, the mode its name) or KEYFRAME_S has passed; a
    delta carries, by position, the numbers that differ from the keyframe's. Each is complete
    against its keyframe, so a lost delta loses nothing. They go in two HTML elements of
    their own because viser drops an update not yet sent when a newer one of the same element
    comes (a slow connection): a delta must never take a keyframe's place. Both are inert
    <template>s; web/dashboard.js rebuilds the HTML and changes the shown panel in place, so
    the browser repaints only what moved."""

    def __init__(self, keyframe_s: float = KEYFRAME_S):
        self.keyframe_s = keyframe_s
        self.key = 0
        self.keyframe = ""
        self.delta = ""
        self._markup: list[str] = []
        self._numbers: list[str] = []
        self._keyframe_at = -math.inf

    def update(self, panel_html: str, now_s: float) -> tuple[str, str]:
        """The keyframe and the delta that show `panel_html` at monotonic time `now_s`."""
        parts = NUMBER.split(panel_html)
        markup, numbers = parts[0::2], parts[1::2]
        if markup != self._markup or now_s - self._keyframe_at >= self.keyframe_s:
            self.key += 1
            self._markup, self._numbers, self._keyframe_at = markup, numbers, now_s
            self.keyframe = (f'<template class="shev-panel-keyframe" data-key="{self.key}" '
                             f'data-html="{html.escape(panel_html, quote=True)}"></template>')
        changed = {i: new for i, (new, old) in enumerate(zip(numbers, self._numbers)) if new != old}
        self.delta = (f'<template class="shev-panel-delta" data-key="{self.key}" '
                      f'data-numbers="{html.escape(json.dumps(changed, separators=(",", ":")), quote=True)}"></template>')
        return self.keyframe, self.delta

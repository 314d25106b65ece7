"""Layouts of the instrument panel, as ControlDesk's: the plots (their signals, titles, y
ranges and windows; time plots and the engine's XY plot), the numeric displays, and the
calculated signals they use, as one JSON document a user saves, lists, loads, exports and
imports. They are files in the data directory (`layouts/<name>.json`, written whole);
`default` is today's panel, built in. A layout that names a signal the rig does not have loads
without it and says which (`Layout.parse` returns them).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

from sim_core.cache import write_atomically
from sim_core.errors import InputError

from .calculated import Calculated, parse_definitions

NAME = re.compile(r"^[A-Za-z0-9_-]{1,40}$")
DEFAULT = "default"
WINDOW_MIN_S, WINDOW_MAX_S = 10.0, 600.0
MAX_PLOTS, MAX_SERIES, MAX_DISPLAYS, MAX_TITLE = 12, 8, 40, 60
MAX_LAYOUT_BYTES = 256 * 1024
KINDS = ("time", "xy")


@dataclass(frozen=True)
class Plot:
    title: str
    signals: tuple[str, ...]
    kind: str = "time"  # "time": signals against time; "xy": the engine's operating points on its fuel map
    window_s: float = 60.0
    ranges: tuple[tuple[str, float, float], ...] = ()  # (unit, low, high) of each fixed y axis; others automatic
    cycle: bool = False  # the cycle's speed, ahead and behind, with its tolerance band (a speed plot)

    def as_json(self) -> dict:
        out = {"title": self.title, "kind": self.kind, "signals": list(self.signals), "window_s": self.window_s,
               "ranges": {unit: [low, high] for unit, low, high in self.ranges}}
        if self.cycle:
            out["cycle"] = True
        return out


@dataclass(frozen=True)
class Display:
    name: str
    label: str = ""

    def as_json(self) -> dict:
        return {"name": self.name, **({"label": self.label} if self.label else {})}


@dataclass(frozen=True)
class Layout:
    name: str
    plots: tuple[Plot, ...]
    displays: tuple[Display, ...] = ()
    calculated: tuple[Calculated, ...] = field(default=())

    def as_json(self) -> dict:
        return {"name": self.name, "plots": [p.as_json() for p in self.plots],
                "displays": [d.as_json() for d in self.displays], "calculated": [c.as_json() for c in self.calculated]}

    def signals(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(s for p in self.plots for s in p.signals))

    @classmethod
    def parse(cls, data, units: dict, name: str | None = None) -> tuple["Layout", list[str]]:
        """A layout from its JSON, every field checked, against `units` (signal -> unit: what
        the rig has, calculated signals included); its own calculated signals are checked and
        count as known. Returns it and the names it gave that the rig lacks (left out)."""
        if not isinstance(data, dict):
            raise InputError("layout", "must be a JSON object with plots, displays and calculated")
        unknown = set(data) - {"name", "plots", "displays", "calculated"}
        if unknown:
            raise InputError(sorted(unknown)[0], "unknown field of a layout")
        name = check_layout_name(name if name is not None else data.get("name", ""))
        calculated = parse_definitions(data.get("calculated", []), "calculated")
        known = dict(units) | {c.name: c.unit for c in calculated}
        missing: list[str] = []
        plots = data.get("plots", [])
        if not isinstance(plots, list) or len(plots) > MAX_PLOTS:
            raise InputError("plots", f"must be a list of at most {MAX_PLOTS} plots")
        parsed = tuple(_plot(p, f"plots[{k}]", known, missing) for k, p in enumerate(plots))
        displays = data.get("displays", [])
        if not isinstance(displays, list) or len(displays) > MAX_DISPLAYS:
            raise InputError("displays", f"must be a list of at most {MAX_DISPLAYS} displays")
        shown = []
        for k, item in enumerate(displays):
            item = {"name": item} if isinstance(item, str) else item
            if not isinstance(item, dict) or not isinstance(item.get("name"), str):
                raise InputError(f"displays[{k}]", "must be a signal's name or {name, label}")
            label = item.get("label", "")
            if not isinstance(label, str) or len(label) > MAX_TITLE:
                raise InputError(f"displays[{k}].label", f"must be text of at most {MAX_TITLE} characters")
            if item["name"] in known:
                shown.append(Display(item["name"], label))
            else:
                missing.append(item["name"])
        return cls(name, parsed, tuple(shown), calculated), list(dict.fromkeys(missing))


def _plot(data, where: str, known: dict, missing: list) -> Plot:
    if not isinstance(data, dict):
        raise InputError(where, "must be an object with title, signals and window_s")
    unknown = set(data) - {"title", "kind", "signals", "window_s", "ranges", "cycle"}
    if unknown:
        raise InputError(f"{where}.{sorted(unknown)[0]}", "unknown field of a plot")
    title = data.get("title", "")
    if not isinstance(title, str) or len(title) > MAX_TITLE:
        raise InputError(f"{where}.title", f"must be text of at most {MAX_TITLE} characters")
    kind = data.get("kind", "time")
    if kind not in KINDS:
        raise InputError(f"{where}.kind", f"must be one of {', '.join(KINDS)}, got {kind!r}")
    window = data.get("window_s", 60.0)
    if isinstance(window, bool) or not isinstance(window, (int, float)) or not WINDOW_MIN_S <= window <= WINDOW_MAX_S:
        raise InputError(f"{where}.window_s", f"must be in [{WINDOW_MIN_S:g}, {WINDOW_MAX_S:g}] s, got {window!r}")
    signals = data.get("signals", [])
    if not isinstance(signals, list) or len(signals) > MAX_SERIES or not all(isinstance(s, str) for s in signals):
        raise InputError(f"{where}.signals", f"must be a list of at most {MAX_SERIES} signal names")
    present = [s for s in dict.fromkeys(signals) if s in known]
    missing.extend(s for s in signals if s not in known)
    if kind == "xy":
        present = [s for s in present if s in ("engine_speed_rpm", "engine_torque_nm")]
        present = ["engine_speed_rpm", "engine_torque_nm"] if len(present) < 2 else present
    units = list(dict.fromkeys(known[s] for s in present))
    if kind == "time" and len(units) > 2:
        raise InputError(f"{where}.signals", f"a plot holds signals of at most two units, got {', '.join(units)}")
    ranges = data.get("ranges", {})
    if not isinstance(ranges, dict):
        raise InputError(f"{where}.ranges", "must map a unit to [low, high]")
    fixed = []
    for unit, span in ranges.items():
        if (not isinstance(span, list) or len(span) != 2
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in span) or not span[0] < span[1]):
            raise InputError(f"{where}.ranges.{unit}", f"must be [low, high] with low < high, got {span!r}")
        fixed.append((str(unit), float(span[0]), float(span[1])))
    cycle = data.get("cycle", False)
    if not isinstance(cycle, bool):
        raise InputError(f"{where}.cycle", "must be true or false")
    return Plot(title, tuple(present), kind, float(window), tuple(fixed), cycle)


def check_layout_name(name) -> str:
    if not isinstance(name, str) or not NAME.match(name):
        raise InputError("name", f"a layout's name is 1-40 letters, digits, - or _, got {name!r}")
    return name


W, KMH, ONE = "W", "km/h", "-"
DEFAULT_LAYOUT = Layout(DEFAULT, (
    Plot("Speed: vehicle and cycle in its band (ahead: the trace)", ("vehicle_speed_kmh",),
         ranges=((KMH, 0.0, 100.0),), cycle=True),
    Plot("Powers", ("demand_power_w", "apu_power_w", "battery_power_w", "motor_power_w", "friction_brake_power_w"),
         ranges=((W, -40000.0, 60000.0),)),
    Plot("SOC", ("soc",), ranges=((ONE, 0.3, 1.0),)),
    Plot("Engine", ("engine_speed_rpm", "engine_torque_nm"), ranges=(("rpm", 0.0, 6000.0), ("Nm", 0.0, 120.0))),
    Plot("Fuel rate", ("fuel_rate_g_per_s",), ranges=(("g/s", 0.0, 3.0),)),
    Plot("Pedals and mode (0 electric, 1 hybrid, 2 braking)", ("accel_pedal", "brake_pedal", "mode"),
         ranges=((ONE, -0.05, 2.1),)),
), tuple(Display(*d) for d in (
    ("vehicle_speed_kmh", "Speed"), ("cycle_speed_kmh", "Cycle speed"), ("soc", "SOC"),
    ("battery_voltage_v", "Battery voltage"), ("battery_current_a", "Battery current"), ("fuel_g", "Fuel used"),
    ("fuel_l_per_100km", "Fuel so far"), ("distance_km", "Distance"), ("mode", "Mode"),
    ("engine_reason", "Engine on because"), ("battery_temperature_c", "Battery temperature"),
    ("engine_coolant_c", "Engine coolant"),
)))


class LayoutStore:
    """The saved layouts of a data directory (`folder`), and the built-in default."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)

    def names(self) -> list[str]:
        saved = sorted(p.stem for p in self.folder.glob("*.json") if NAME.match(p.stem)) if self.folder.exists() else []
        return [DEFAULT, *(n for n in saved if n != DEFAULT)]

    def get(self, name: str, units: dict) -> tuple[Layout, list[str]]:
        """The layout `name` (KeyError if there is none) and the signals it names that the rig lacks."""
        check_layout_name(name)
        if name == DEFAULT:
            return DEFAULT_LAYOUT, []
        path = self.folder / f"{name}.json"
        try:
            text = path.read_text()
        except FileNotFoundError:
            raise KeyError(name) from None
        return Layout.parse(json.loads(text), units, name)

    def put(self, layout: Layout) -> Path:
        if layout.name == DEFAULT:
            raise InputError("name", "the default layout is built in: save yours under another name")
        self.folder.mkdir(parents=True, exist_ok=True)
        path = self.folder / f"{layout.name}.json"
        write_atomically(path, json.dumps(layout.as_json(), indent=1).encode())
        return path

    def delete(self, name: str) -> None:
        check_layout_name(name)
        if name == DEFAULT:
            raise InputError("name", "the default layout is built in: it cannot be deleted")
        try:
            (self.folder / f"{name}.json").unlink()
        except FileNotFoundError:
            raise KeyError(name) from None


def renamed(layout: Layout, name: str) -> Layout:
    return replace(layout, name=check_layout_name(name))


def edited(layout: Layout, units: dict, change) -> tuple[Layout, list[str]]:
    """`layout` after `change(data)` edits its JSON in place, checked again whole (`Layout.parse`):
    an edit from the dashboard meets the same limits as a file or the API."""
    data = layout.as_json()
    change(data)
    return Layout.parse(data, units, layout.name)


def with_signal(data: dict, plot: int | None, name: str, window_s: float = 60.0) -> None:
    """`name` added to plot number `plot` (None: on a new time plot of its own)."""
    if plot is None:
        data["plots"].append({"title": name, "signals": [name], "window_s": window_s})
    elif name not in data["plots"][plot]["signals"]:
        data["plots"][plot]["signals"].append(name)


def with_display(data: dict, name: str) -> None:
    if all(d["name"] != name for d in data["displays"]):
        data["displays"].append({"name": name})


def with_engine_plot(data: dict) -> None:
    """The engine's operating points over its fuel map and operating line (the XY plot)."""
    data["plots"].append({"title": "Engine operating points on its fuel map", "kind": "xy",
                          "signals": ["engine_speed_rpm", "engine_torque_nm"], "window_s": 60.0})

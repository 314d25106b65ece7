"""The instrument panel's pictures and the stream that carries them to the browsers."""

import html
import json
import re

from shev_dash.live.snapshot import Snapshot
from shev_dash.server.instruments import NUMBER, PanelStream, direction, flows_w, instruments_html
from sim_core.signals import EngineState, Mode

SIGNALS = {"vehicle_speed_kmh": 42.0, "cycle_speed_kmh": 44.5, "soc": 0.712, "demand_power_w": 21000.0,
           "engine_torque_nm": 80.0, "engine_speed_rpm": 2400.0, "apu_power_w": 18000.0,
           "battery_power_w": -3000.0, "motor_power_w": 14500.0, "motor_torque_nm": 60.0,
           "motor_speed_rpm": 3000.0, "accessory_power_w": 700.0, "friction_brake_power_w": 0.0,
           "engine_state": EngineState.ON, "mode": Mode.HYBRID}


def driving(**changes) -> Snapshot:
    return Snapshot.recorded({**SIGNALS, **changes}, status="running")


DRIVING = driving()


def attribute(message: str, name: str) -> str | None:
    found = re.search(f' data-{name}="([^"]*)"', message)
    return html.unescape(found.group(1)) if found else None


def rebuilt(keyframe: str, message: str) -> str:
    """What web/dashboard.js shows for `message`, given the keyframe it holds."""
    assert attribute(message, "key") == attribute(keyframe, "key")
    parts = NUMBER.split(attribute(keyframe, "html"))
    for index, number in json.loads(attribute(message, "numbers") or "{}").items():
        parts[2 * int(index) + 1] = number
    return "".join(parts)


def test_the_flows_point_the_way_the_energy_goes():
    flows = flows_w(DRIVING)
    assert abs(flows["engine>generator"] - 80.0 * 2400.0 * 3.141592653589793 / 30.0) < 1e-6  # T w, w from rpm
    assert direction("battery>bus", flows["battery>bus"]) == "charge"  # negative terminal power: charging
    assert direction("bus>motor", -5000.0) == "regenerating" and direction("bus>motor", 5000.0) == "motoring"
    assert direction("wheels>brakes", 10.0) == "idle"


def test_deltas_carry_only_the_numbers_that_moved_and_rebuild_the_panel():
    stream = PanelStream(keyframe_s=2.0)
    first = instruments_html(DRIVING, "running", [("Speed", "42.0", "km/h")])
    keyframe, delta = stream.update(first, now_s=0.0)
    assert attribute(keyframe, "html") == first and json.loads(attribute(delta, "numbers")) == {}
    moved = instruments_html(driving(vehicle_speed_kmh=43.0, soc=0.711), "running", [("Speed", "43.0", "km/h")])
    same_keyframe, delta = stream.update(moved, now_s=0.1)
    assert same_keyframe == keyframe and rebuilt(keyframe, delta) == moved
    changed = json.loads(attribute(delta, "numbers"))
    assert 0 < len(changed) < 20 and "43.0" in changed.values()
    assert len(delta) < len(first) / 10
    _, again = stream.update(first, now_s=0.2)  # against the keyframe, not the last delta
    assert json.loads(attribute(again, "numbers")) == {} and rebuilt(keyframe, again) == first


def test_a_new_markup_or_the_keyframe_interval_makes_a_new_keyframe():
    stream = PanelStream(keyframe_s=2.0)
    first, _ = stream.update(instruments_html(DRIVING, "running", []), now_s=0.0)
    braking = instruments_html(driving(mode=Mode.BRAKING, motor_power_w=-9000.0), "running", [])
    keyframe, delta = stream.update(braking, now_s=0.1)
    assert attribute(keyframe, "html") == braking and attribute(keyframe, "key") == attribute(delta, "key") == "2"
    assert stream.update(braking, now_s=1.0)[0] == keyframe
    later, _ = stream.update(braking, now_s=2.2)  # a page that missed one catches up
    assert later != keyframe and attribute(later, "html") == braking and attribute(later, "key") == "3"


def test_every_string_in_the_panel_is_escaped(monkeypatch):
    """The panel is markup the server draws: a hostile status, reading, mode or engine state
    name arrives as text (web/dashboard.js parses the panel, so nothing in it may be markup)."""
    from sim_core import catalogue
    hostile = '<img src=x onerror="alert(1)">'
    monkeypatch.setitem(catalogue.LABELS, "mode", {int(Mode.HYBRID): hostile})
    monkeypatch.setitem(catalogue.LABELS, "engine_state", {int(EngineState.ON): hostile})
    panel = instruments_html(DRIVING, f"stopped {hostile}", [(hostile, hostile, hostile)])
    assert "<img" not in panel and "onerror=\"" not in panel and panel.count("&lt;img") == 9  # mode 2, engine 3, status 1, the reading 3

"""The rig's A2L: made from the records (every signal and every live parameter in it, at the
addresses of one memory image), and a file a checker made for A2L reads without a problem."""

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import IN_CI

from shev_dash.mc.tunables import tunables
from shev_dash.mc.variables import RECORDED_VARIABLES
from shev_dash.xcp.a2l import CHARACTERISTIC_BASE, MEASUREMENT_BASE, VALUE_BYTES, a2l, memory_image
from sim_core.catalogue import SIGNALS
from sim_core.params import field_of, load_params


def a2ltool() -> str:
    """a2ltool (the test extra installs it beside the interpreter): missing, a skip, in CI a failure."""
    found = shutil.which("a2ltool", path=str(Path(sys.executable).parent)) or shutil.which("a2ltool")
    if found is None:
        if IN_CI:
            raise AssertionError("a2ltool is not installed: pip install -e '.[test]'")
        pytest.skip("a2ltool is not installed: pip install -e '.[test]'")
    return found


def blocks(text: str, kind: str) -> dict[str, str]:
    """name -> the whole block of each `/begin KIND name ...` of an A2L text."""
    return {m.group(1): m.group(0) for m in re.finditer(rf"/begin {kind} (\S+) .*?/end {kind}", text, re.S)}


def test_every_signal_and_every_live_parameter_is_in_it_at_its_own_address():
    params = load_params()
    text = a2l(params)
    measurements, characteristics = blocks(text, "MEASUREMENT"), blocks(text, "CHARACTERISTIC")
    axes = blocks(text, "AXIS_PTS")
    assert set(measurements) == {v.name for v in RECORDED_VARIABLES}
    live = {t.key.split("[")[0] for t in tunables(params)}  # what the Tune tab offers, tables whole
    assert set(characteristics) | set(axes) == live
    assert 'PHYS_UNIT' not in text  # the units are the conversions' (one COMPU_METHOD per unit)
    assert '"V"' in blocks(text, "COMPU_METHOD")["CM.V"] and "CM.V" in measurements["battery_ocv_v"]
    image = memory_image(params)
    addresses = [m.address for m in image.measurements]
    assert addresses == list(range(MEASUREMENT_BASE, MEASUREMENT_BASE + VALUE_BYTES * len(addresses), VALUE_BYTES))
    spans = sorted((c.address, c.address + VALUE_BYTES * c.count) for c in image.characteristics)
    assert spans[0][0] == CHARACTERISTIC_BASE and all(a[1] == b[0] for a, b in zip(spans, spans[1:]))  # no overlap, no gap
    mass = image.characteristic("vehicle.mass_kg")
    meta = field_of("vehicle.mass_kg").metadata
    assert (mass.low, mass.high) == (meta["gt"], meta["le"])  # the limits its declaration checks
    assert f"0x{mass.address:08X} RL.F64 0 CM.kg {mass.low!r} {mass.high!r}" in characteristics["vehicle.mass_kg"]
    regen = characteristics["controller.regen_fraction"]
    assert " CURVE " in regen and "AXIS_PTS_REF controller.regen_speed_kmh" in regen  # the regen share over its speed axis
    assert re.search(r"XCP_ON_TCP_IP 0x0104 5555 ADDRESS \"127.0.0.1\"", text)
    assert re.search(r"XCP_ON_UDP_IP 0x0104 5555 ADDRESS \"127.0.0.1\"", text)
    events = re.findall(r'/begin EVENT "([^"]*)" "([^"]*)" (\d+) DAQ 0xFF (\d+) (\d+) 0 /end EVENT', text)
    assert events == [("control 10 ms", "control", "0", "10", "6"), ("plant 1 ms", "plant", "1", "1", "6")]  # unit 6: ms
    on_steps = {sig.name for sig in SIGNALS}
    for name, block in measurements.items():  # the catalogue's signals on both events, the rig's own on the 10 ms one
        if name in on_steps:
            assert "AVAILABLE_EVENT_LIST EVENT 0 EVENT 1 /end AVAILABLE_EVENT_LIST" in block, name
        else:
            assert "FIXED_EVENT_LIST EVENT 0 /end DAQ_EVENT" in block, name
    assert on_steps < set(measurements) and "rt_drift_ms" in set(measurements) - on_steps


def test_a2ltool_reads_it_whole_and_strict(tmp_path):
    """a2ltool's strict parse and consistency check find no problem; with the standard XCP
    A2ML inserted, none of its IF_DATA blocks is one the A2ML cannot parse (the cleanup that
    drops those keeps every one), and the XCP settings it reads are the port asked for. A
    file with a dangling axis reference or a mangled IF_DATA is caught (the check can fail)."""
    tool = a2ltool()
    path = tmp_path / "rig.a2l"
    path.write_text(a2l(load_params(), port=6123))

    def run(*args) -> subprocess.CompletedProcess:
        return subprocess.run([tool, *map(str, args)], capture_output=True, text=True, timeout=60)

    checked = run(path, "--strict", "--check", "--show-xcp")
    assert checked.returncode == 0 and "No problems found" in checked.stdout, checked.stdout + checked.stderr
    assert "port: 6123" in checked.stdout and "address: 127.0.0.1" in checked.stdout
    with_a2ml, cleaned = tmp_path / "with-a2ml.a2l", tmp_path / "cleaned.a2l"
    assert run(path, "--insert-a2ml", "-o", with_a2ml).returncode == 0
    assert run(with_a2ml, "--ifdata-cleanup", "-o", cleaned).returncode == 0

    def if_data(file: Path) -> int:
        text = file.read_text()
        return text[text.find("/end A2ML"):].count("/begin IF_DATA")
    assert if_data(with_a2ml) == if_data(cleaned) == len(RECORDED_VARIABLES) + 1  # each measurement's event and the module's

    dangling = tmp_path / "dangling.a2l"
    dangling.write_text(path.read_text().replace("AXIS_PTS_REF controller.regen_speed_kmh", "AXIS_PTS_REF controller.none"))
    assert run(dangling, "--strict", "--check").returncode != 0
    mangled = tmp_path / "mangled.a2l"
    text = with_a2ml.read_text()
    at = text.find("/begin PROTOCOL_LAYER", text.find("/end A2ML"))
    mangled.write_text(text[:at] + re.sub(r"0x104 1000 2000 0 0 0 0 0 248 1024", "0x104 1000", text[at:], count=1))
    assert run(mangled, "--ifdata-cleanup", "-o", tmp_path / "mangled-clean.a2l").returncode == 0
    assert if_data(tmp_path / "mangled-clean.a2l") == if_data(with_a2ml) - 1  # the protocol layer it could not parse

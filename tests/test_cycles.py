import math

import pytest

from sim_core.cycles import builtin_dir, builtin_names, load_cycle, parse_cycle, write_cycle_csv
from sim_core.errors import CycleError
from sim_core.sae_j1376 import PHASES


@pytest.mark.parametrize("text, where, why", [
    ("", "bad.csv", "empty"),
    ("time_s,speed\n0,0\n1,1\n", "row 1", "missing column 'speed_kmh'"),
    ("time_s,speed_kmh\n0,0\n", "bad.csv", "at least two samples"),
    ("time_s,speed_kmh\n0,0\n2,5\n1,6\n", "row 4, column time_s", "does not increase"),
    ("time_s,speed_kmh\n0,0\n1,-5\n", "row 3, column speed_kmh", "negative speed"),
    ("time_s,speed_kmh\n0,0\n1,nan\n", "row 3, column speed_kmh", "not a finite number"),
    ("time_s,speed_kmh\n0,0\n1,abc\n", "row 3, column speed_kmh", "not a number"),
    ("time_s,speed_kmh\n0,0\n1\n", "row 3", "has 1 fields"),
    ("time_s,speed_kmh,grade_pct\n0,0,0\n1,5,45\n", "row 3, column grade_pct", "outside"),
    ("time_s,speed_kmh,wind\n0,0,0\n1,5,0\n", "row 1", "unknown column 'wind'"),
    ("time_s,speed_kmh,time_s\n0,0,0\n1,5,1\n", "row 1", "column 'time_s' appears twice"),
    ("time_s,speed_kmh\n0,0\n1,1_0\n", "row 3, column speed_kmh", "not a number: '1_0'"),  # Python's float() reads 10
    ("time_s,speed_kmh\n0,0\n1,0x10\n", "row 3, column speed_kmh", "not a number"),
    ("time_s,speed_kmh\n0,0\n1,inf\n", "row 3, column speed_kmh", "not a finite number"),
    ("time_s,speed_kmh\n0,0\n\n1,5\n2,x\n", "row 5, column speed_kmh", "not a number"),  # rows counted as the file has them
])
def test_malformed_cycle_names_row_and_column(text, where, why):
    with pytest.raises(CycleError) as err:
        parse_cycle(text, "bad", source="bad.csv")
    assert where in str(err.value) and why in str(err.value)


def test_user_csv_loads_by_path_with_grade(tmp_path):
    path = tmp_path / "hill.csv"
    path.write_text("time_s,speed_kmh,grade_pct\n0,0,0\n10,36,2\n20,36,2\n")
    c = load_cycle(path)
    assert c.name == "hill" and c.grade_pct[1] == 2.0
    assert c.distance_km() == pytest.approx((0.5 * 36 * 10 + 36 * 10) / 3600)


def test_unknown_cycle_lists_builtins():
    with pytest.raises(CycleError, match="arterial"):
        load_cycle("no-such-cycle")


def test_builtins_present():
    assert {"arterial", "cbd", "commuter"} <= set(builtin_names())


@pytest.mark.parametrize("name", sorted(PHASES))
def test_builtin_files_are_what_the_builder_writes(name):
    assert (builtin_dir() / f"{name}.csv").read_text() == write_cycle_csv(PHASES[name]())


def test_repeat_chains_cycles():
    c = load_cycle("arterial")
    r = c.repeated(3)
    assert r.duration_s == 3 * c.duration_s
    assert r.distance_km() == pytest.approx(3 * c.distance_km(), rel=1e-9)
    assert all(b > a for a, b in zip(r.time_s, r.time_s[1:]))
    with pytest.raises(CycleError, match="repeat"):
        c.repeated(0)


def _compare(reference_dir, name):
    ref = parse_cycle((reference_dir / "cycles" / f"{name}.csv").read_text(), "ref")
    ours = load_cycle(name)
    assert ours.duration_s == ref.duration_s
    assert ours.distance_km() == pytest.approx(ref.distance_km(), rel=0.01)
    return ours, ref


def test_arterial_matches_reference(reference_dir):
    ours, ref = _compare(reference_dir, "arterial")
    rms = math.sqrt(sum((a - b) ** 2 for a, b in zip(ours.speed_kmh, ref.speed_kmh)) / len(ref.speed_kmh))
    assert rms < 1.0
    assert ours.summary()["stops"] == ref.summary()["stops"] == 4
    assert max(ours.speed_kmh) == pytest.approx(max(ref.speed_kmh), abs=0.05)


def test_commuter_matches_reference_duration_and_distance(reference_dir):
    ours, ref = _compare(reference_dir, "commuter")
    assert max(ours.speed_kmh) == pytest.approx(max(ref.speed_kmh), abs=0.05)


# The published figures of the standard schedules: EPA's (UDDS 1369 s and 7.45 mi, HWFET 765 s
# and 10.26 mi, US06 600 s and 8.01 mi) and UNECE GTR 15's WLTC class 3b (1800 s, 23.266 km)
@pytest.mark.parametrize("name, duration_s, distance_km, stops", [
    ("udds", 1369.0, 7.45 * 1.609344, 17), ("hwfet", 765.0, 10.26 * 1.609344, 1),
    ("us06", 600.0, 8.01 * 1.609344, 5), ("wltc3b", 1800.0, 23.266, 8)])
def test_the_standard_schedules_are_built_in_with_their_published_figures(name, duration_s, distance_km, stops):
    cycle = load_cycle(name)
    assert cycle.duration_s == duration_s and cycle.summary()["stops"] == stops
    assert cycle.distance_km() == pytest.approx(distance_km, rel=0.002)


@pytest.mark.parametrize("name", ["udds", "hwfet"])
def test_the_epa_schedules_match_advisors_second_by_second(reference_dir, name):
    ours, ref = _compare(reference_dir, name)
    assert max(abs(a - b) for a, b in zip(ours.speed_kmh, ref.speed_kmh)) < 0.01  # km/h: the files' rounding


def test_fastsim_files_are_read_in_both_generations():
    """FASTSim 2's headers (with a spreadsheet's byte-order mark and its road-type column) and
    FASTSim 3's: speeds in m/s, grade a ratio."""
    two = parse_cycle("\ufeffcycSecs,cycMps,cycGrade,cycRoadType\n0,0,0,0\n1,10,0.02,0\n2,20,-0.01,0\n", "f2")
    three = parse_cycle("time_seconds,speed_meters_per_second,grade\n0,0,0\n1,10,0.02\n2,20,-0.01\n", "f3")
    for cycle in (two, three):
        assert cycle.speed_kmh == (0.0, 36.0, 72.0) and cycle.grade_pct == pytest.approx((0.0, 2.0, -1.0))
    with pytest.raises(CycleError, match=r"row 3, column cycMps.*negative speed -1"):
        parse_cycle("cycSecs,cycMps\n0,0\n1,-1\n", "bad", source="bad.csv")


def test_an_epa_schedule_text_file_is_read_in_mph():
    text = "EPA Highway Fuel Economy Test Driving Schedule\nTest Time, secs\tTarget Speed, mph\n0\t0.0\n1\t30.0\n2\t60.0\n"
    cycle = parse_cycle(text, "hwfet")
    assert cycle.time_s == (0.0, 1.0, 2.0) and cycle.speed_kmh == pytest.approx((0.0, 48.28032, 96.56064))
    with pytest.raises(CycleError, match="row 4, column Target Speed, mph"):
        parse_cycle(text.replace("\t30.0", "\tfast"), "hwfet", source="hwfet.txt")


def test_an_advisor_mat_file_gives_its_grade_by_distance(tmp_path):
    """cyc_mph [s, mph]; cyc_grade [m, ratio] holds each grade from its distance on: at
    22.352 m/s (50 mph) the 2 % grade that starts at 100 m begins after 100 / 22.352 = 4.47 s."""
    from scipy.io import savemat
    t = [float(k) for k in range(11)]
    savemat(tmp_path / "CYC_TEST.mat", {"cyc_mph": [[k, 50.0] for k in t], "cyc_grade": [[0.0, 0.0], [100.0, 0.02]]})
    cycle = load_cycle(tmp_path / "CYC_TEST.mat")
    assert cycle.speed_kmh == pytest.approx([50.0 * 1.609344] * 11)
    assert cycle.grade_pct == pytest.approx([0.0] * 5 + [2.0] * 6)  # distances 0, 22.4, ..., 89.4 m, then 111.8 m
    savemat(tmp_path / "CYC_BAD.mat", {"speed": [[0.0, 1.0]]})
    with pytest.raises(CycleError, match="cyc_mph"):
        load_cycle(tmp_path / "CYC_BAD.mat")


def test_a_cycle_with_too_many_rows_is_refused_as_it_is_read(monkeypatch):
    """The row limit is met while reading, a line at a time: no list of the whole file is built."""
    from sim_core import cycles
    monkeypatch.setattr(cycles, "MAX_CYCLE_ROWS", 100)
    lines_read = [0]

    def lines():
        yield "time_s,speed_kmh\n"
        for k in range(10**9):
            lines_read[0] += 1
            yield f"{k},1\n"
    with pytest.raises(CycleError, match="row 102.*more than 100 samples"):
        cycles.read_cycle(lines(), "long")
    assert lines_read[0] <= 110
    cycles.read_cycle(["time_s,speed_kmh\n"] + [f"{k},1\n" for k in range(100)], "just")


def test_a_cycle_file_too_large_is_not_read(tmp_path, monkeypatch):
    from sim_core import cycles
    monkeypatch.setattr(cycles, "MAX_CYCLE_FILE_BYTES", 1000)
    big = tmp_path / "big.csv"
    big.write_text("time_s,speed_kmh\n" + "".join(f"{k},1\n" for k in range(500)))
    with pytest.raises(CycleError, match=r"big.csv: the file has \d+ bytes; a cycle file may have 1000"):
        load_cycle(big)


def _mat_bomb(path, inflated_bytes: int) -> int:
    """A MATLAB 5 file of one compressed variable that inflates to `inflated_bytes` (zeros)."""
    import struct
    import zlib
    header = b"MATLAB 5.0 MAT-file, shev-dash test".ljust(116, b" ") + b"\0" * 8 + struct.pack("<H", 0x0100) + b"IM"
    packer, chunk, parts = zlib.compressobj(9), b"\0" * (1 << 20), []
    for _ in range(inflated_bytes // len(chunk)):
        parts.append(packer.compress(chunk))
    parts.append(packer.flush())
    body = b"".join(parts)
    path.write_bytes(header + struct.pack("<II", 15, len(body)) + body)
    return path.stat().st_size


def test_a_mat_bomb_is_refused_before_it_inflates_with_memory_flat(tmp_path, report_figure):
    """255 kB that inflate to 256 MiB (before: 7.5 GB of memory in 110 s, then a MemoryError):
    a one-line error naming the file, the inflation counted in pieces and thrown away."""
    import subprocess
    import sys
    bomb = tmp_path / "bomb.mat"
    size = _mat_bomb(bomb, 256 << 20)
    assert size < 300_000
    probe = subprocess.run([sys.executable, "-c", f"""
import resource, time
from sim_core.cycles import load_cycle
from sim_core.errors import CycleError
import scipy.io
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
began = time.perf_counter()
try:
    load_cycle({str(bomb)!r})
except CycleError as exc:
    print(time.perf_counter() - began, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before)
    print(exc)
"""], capture_output=True, text=True, timeout=120)
    lines = probe.stdout.splitlines()
    assert len(lines) == 2, probe.stdout + probe.stderr
    took_s, grew_kb = (float(x) for x in lines[0].split())
    assert lines[1].startswith("bomb.mat: ") and "inflate to more than" in lines[1]
    assert grew_kb < 64 * 1024, grew_kb  # memory flat: the file and a piece at a time, never the whole
    report_figure(f"a {size // 1000} kB .mat that inflates to 256 MiB refused in {took_s * 1000:.0f} ms, "
                  f"peak memory +{grew_kb / 1024:.1f} MB")


@pytest.mark.parametrize("content, why", [
    ({"cyc_mph": [[0.0, "a"], [1.0, "b"]]}, "not a numeric"),  # cell-like (object) array
    ({"cyc_mph": {"time": [0, 1], "speed": [0, 1]}}, "not a numeric"),  # a struct
    ({"cyc_mph": "0 0; 1 1"}, "not a numeric"),  # a string
    ({"cyc_mph": "sparse"}, "not a numeric"),  # a sparse matrix
    ({"cyc_mph": [[0.0, 0.0, 0.0]]}, "not a numeric"),  # the wrong shape
    ({"cyc_mph": [[0.0, 0.0]]}, "at least two samples"),
    ({"speed": [[0.0, 0.0], [1.0, 1.0]]}, "missing"),
    ({"cyc_mph": [[0.0, 0.0], [1.0, 1.0]], "cyc_grade": {"a": 1}}, "cyc_grade: not a numeric"),
])
def test_crafted_mat_files_get_one_line_errors(tmp_path, content, why):
    import numpy as np
    import scipy.io
    import scipy.sparse
    values = {}
    for key, value in content.items():
        if value == "sparse":
            value = scipy.sparse.csr_matrix(np.eye(2))
        elif isinstance(value, list) and any(isinstance(x, str) for row in value for x in row):
            value = np.array(value, dtype=object)
        values[key] = value
    path = tmp_path / "crafted.mat"
    scipy.io.savemat(path, values, do_compression=True)
    with pytest.raises(CycleError) as err:
        load_cycle(path)
    assert "crafted.mat" in str(err.value) and why in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("data", [b"", b"MATLAB 5.0 MAT-file" + b"\0" * 200, b"\x00" * 128 + b"\x0f\0\0\0\xff\0\0\0junk"])
def test_empty_truncated_and_damaged_mat_files_get_one_line_errors(tmp_path, data):
    path = tmp_path / "damaged.mat"
    path.write_bytes(data)
    with pytest.raises(CycleError) as err:
        load_cycle(path)
    assert str(err.value).startswith("damaged.mat") and "\n" not in str(err.value)

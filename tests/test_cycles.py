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

import json

import pytest

from sim_core.history import SIGNALS, History
from shev_dash.batch import run_batch
from shev_dash.cli import main


@pytest.mark.parametrize("suffix", [".csv", ".parquet", ".mf4"])
def test_batch_log_formats_with_units_and_sidecar(tmp_path, suffix):
    path = tmp_path / f"run{suffix}"
    summary = run_batch("arterial", dt_s=0.005, log_path=path)
    assert path.exists()
    side = json.loads((tmp_path / f"run{suffix}.json").read_text())
    assert side["software"]["name"] == "shev-dash" and side["summary"]["fuel_g"] == summary["fuel_g"]
    assert {s["name"]: s["unit"] for s in side["signals"]}["vehicle_speed_kmh"] == "km/h"
    n = side["samples"]
    assert n == pytest.approx(291 / 0.01, rel=0.01)
    if suffix == ".parquet":
        import pyarrow.parquet as pq
        table = pq.read_table(path)
        assert table.num_rows == n
        assert table.schema.field("soc").metadata[b"unit"] == b"-"
    if suffix == ".mf4":
        from asammdf import MDF
        sig = MDF(str(path)).get("battery_current_a")
        assert sig.unit == "A" and len(sig.samples) == n and "discharge" in sig.comment


def test_history_is_bounded(default_params):
    from sim_core.cycles import load_cycle
    from sim_core.simulator import Simulator
    h = History(default_params.controller.step_s, 0.01, max_samples=1000)
    sim = Simulator(default_params, load_cycle("arterial"), history=h)
    sim.run(40.0)  # 4000 samples at the 10 ms raster
    assert 500 <= len(h) < 1000
    # halved at 10 s, 20 s and 40 s of simulation: 10 ms -> 80 ms
    assert h.columns["time_s"][0] == pytest.approx(0.001) and h.raster_s == pytest.approx(0.08)
    assert all(len(col) == len(h) for col in h.columns.values())
    assert {s.name for s in SIGNALS} <= set(h.columns)


def test_frozen_copy_is_consistent_while_another_thread_records_and_halves(default_params):
    """Every copy taken during recording (halvings included) has equal columns, each sample
    row from one instant, and the raster its time column shows."""
    import sys
    import threading
    from sim_core.cycles import load_cycle
    from sim_core.history import Signal
    from sim_core.simulator import Simulator
    twin = Signal("time_twin_s", "s", "simulation time again", lambda s: s.time_s)
    h = History(default_params.controller.step_s, 0.01, max_samples=200, extra=(twin,))
    sim = Simulator(default_params, load_cycle("arterial"), history=h)
    recorder = threading.Thread(target=sim.run, args=(60.0,))
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads as often as possible, to meet the races
    try:
        recorder.start()
        copies = []
        while recorder.is_alive():
            copies.append(h.frozen())
        recorder.join()
    finally:
        sys.setswitchinterval(interval)
    copies.append(h.frozen())
    assert h.raster_s > 0.01  # it did halve while the copies were taken
    for copy in copies[1:]:
        n = len(copy)
        assert all(len(col) == n for col in copy.columns.values())
        assert list(copy.columns["time_twin_s"]) == list(copy.columns["time_s"])
        if n > 2:
            steps = {round(b - a, 9) for a, b in zip(copy.columns["time_s"][1:], copy.columns["time_s"][2:])}
            assert steps == {round(copy.raster_s, 9)}
    before = len(copies[-1])
    h.sample(sim)
    assert len(copies[-1]) == before  # a copy, not a view


def test_interrupted_batch_writes_partial_log(tmp_path, monkeypatch):
    from sim_core.simulator import Simulator
    original = Simulator.step
    count = {"n": 0}

    def interrupting(self):
        count["n"] += 1
        if count["n"] == 30000:
            raise KeyboardInterrupt
        original(self)

    monkeypatch.setattr(Simulator, "step", interrupting)
    log = tmp_path / "cut.csv"
    assert main(["run", "--log", str(log)]) == 130
    side = json.loads((tmp_path / "cut.csv.json").read_text())
    assert side["summary"]["interrupted"] and 2900 < side["samples"] < 3100  # 30 s at the 10 ms raster

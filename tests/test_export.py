import json

import numpy as np

import pytest

from sim_core.runspec import RunSpec
from sim_core.history import SIGNALS, History
from shev_dash.studies.batch import run_batch
from shev_dash.cli import main


@pytest.mark.parametrize("suffix", [".csv", ".parquet", ".mf4"])
def test_batch_log_formats_with_units_and_sidecar(tmp_path, suffix):
    path = tmp_path / f"run{suffix}"
    summary = run_batch(RunSpec(dt_s=0.005), log_path=path)
    assert path.exists()
    side = json.loads((tmp_path / f"run{suffix}.json").read_text())
    assert side["software"]["name"] == "shev-dash" and side["summary"]["fuel_g"] == summary["fuel_g"]
    assert {s["name"]: s["unit"] for s in side["signals"]}["vehicle_speed_kmh"] == "km/h"
    n = side["samples"]
    assert n == pytest.approx(291 / 0.01, rel=0.01)
    names = [s["name"] for s in side["signals"]]  # every format: the same column names, units in the sidecar
    if suffix == ".csv":  # the names, then each one's unit from the same catalogue
        head = path.read_text().splitlines()[:3]
        assert head[0].split(",") == names and head[1].split(",") == [s["unit"] for s in side["signals"]]
        assert head[1].startswith("s,km/h,") and float(head[2].split(",")[0]) >= 0.0
    if suffix == ".parquet":
        import pyarrow.parquet as pq
        table = pq.read_table(path)
        assert table.num_rows == n and table.column_names == names
        assert table.schema.field("soc").metadata[b"unit"] == b"-"
    if suffix == ".mf4":
        from asammdf import MDF
        from sim_core.catalogue import LABELS
        mdf = MDF(str(path))
        sig = mdf.get("battery_current_a")
        assert sig.unit == "A" and len(sig.samples) == n and "discharge" in sig.comment
        for name, labels in LABELS.items():  # modes and states by name, as CANape and asammdf's viewer show them
            named = mdf.get(name)
            raw = mdf.get(name, raw=True).samples
            assert set(named.samples.tolist()) <= {text.encode() for text in labels.values()}
            assert [labels[int(v)].encode() for v in raw[:50]] == named.samples[:50].tolist()
        header = mdf.header.comment
        assert "cycle arterial" in header and "strategy fuzzy" in header and "dt_s 0.005" in header, header
        mdf.close()


def test_history_keeps_every_sample_in_blocks_and_a_bounded_window(default_params):
    from sim_core.cycles import load_cycle
    from sim_core.simulator import Simulator
    handed = []
    h = History(default_params.controller.step_s, 0.01, block_rows=100, window_rows=500, sink=handed.append)
    sim = Simulator(default_params, load_cycle("arterial"), history=h)
    sim.run(40.05)  # 4005 samples at the 10 ms raster
    h.flush()
    assert len(h) == 4005 and [len(b) for b in handed] == [100] * 40 + [5]
    times = [row[0] for block in handed for row in block]
    assert times[0] == pytest.approx(0.001) and all(b - a == pytest.approx(0.01) for a, b in zip(times, times[1:]))
    assert h._ring.shape[0] == 500  # the in-memory part is bounded whatever the run's length
    tail = h.tail_array("time_s", 300)
    assert list(tail) == pytest.approx(times[-300:])
    assert list(h.tail_array("time_s", 300, end=4000)) == pytest.approx(times[-305:-5])  # the rows before row 4000
    assert len(h.tail_array("time_s", 300, end=3600)) == 95  # rows before 3505 left the 500-row window
    assert {s.name for s in SIGNALS} <= set(h.index)


def test_plot_points_are_the_same_rows_as_the_window_moves_on():
    """The oscilloscope's points are every stride-th row of the run (rows 0, 2, 4, ... for a
    window of 600 rows on 300 points), whatever the count recorded when read: a redraw
    between two new points would draw the same picture, and a point never changes once drawn."""
    import numpy as np
    from shev_dash.live.traces import thinned_tails
    rows = np.arange(10_000, dtype=float)  # each row's value is its number

    def read(recorded):
        return thinned_tails(lambda name, count, end: rows[max(0, end - count):end], ("row",), 600, 300, recorded)

    newest, traces = read(1000)
    assert newest == 499
    assert list(traces["row"][-3:]) == [994.0, 996.0, 998.0] and traces["row"][0] == 400.0
    again, same = read(999)  # one row less (row 999 is between two points): the same picture
    assert again == newest and np.array_equal(same["row"], traces["row"])
    moved, shifted = read(1001)
    assert moved == 500 and np.array_equal(shifted["row"][:-1], traces["row"][1:]) and shifted["row"][-1] == 1000.0
    short_newest, short = read(5)  # a run 5 rows old: rows 0, 2, 4 on the right, nothing before
    assert short_newest == 2 and list(short["row"][-3:]) == [0.0, 2.0, 4.0] and np.isnan(short["row"][:-3]).all()
    assert read(0)[0] == -1 and np.isnan(read(0)[1]["row"]).all()


def test_window_reads_are_consistent_while_another_thread_records(default_params):
    """Every tail read during recording is a run of consecutive samples, oldest first."""
    import sys
    import threading
    from sim_core.cycles import load_cycle
    from sim_core.simulator import Simulator
    h = History(default_params.controller.step_s, 0.01, window_rows=150, sink=lambda block: None)
    sim = Simulator(default_params, load_cycle("arterial"), history=h)
    reading = threading.Event()

    def record() -> None:  # from when the reads begin (a busy machine ran all 300 before the first)
        reading.wait(10.0)
        sim.run(30.0)  # 3000 samples: the window wraps 20 times

    recorder = threading.Thread(target=record)
    interval = sys.getswitchinterval()
    sys.setswitchinterval(2e-5)  # switch threads often, to meet the races
    reads = []
    try:
        recorder.start()
        reading.set()
        while recorder.is_alive():
            reads.append(h.tail_array("time_s", 120))
        recorder.join()
    finally:
        sys.setswitchinterval(interval)
    assert len(reads) > 10
    for tail in reads:
        if len(tail) > 1:
            steps = {round(b - a, 9) for a, b in zip(tail, tail[1:])}
            assert steps == {0.01}


def test_interrupted_batch_writes_partial_log(tmp_path, monkeypatch):
    from sim_core.history import History
    original = History.sample
    count = {"n": 0}

    def interrupting(self, sim):  # Ctrl-C 30 s into the run (3000 samples of 10 ms)
        count["n"] += 1
        if count["n"] == 3000:
            raise KeyboardInterrupt
        original(self, sim)

    monkeypatch.setattr(History, "sample", interrupting)
    log = tmp_path / "cut.csv"
    assert main(["run", "--log", str(log)]) == 130
    side = json.loads((tmp_path / "cut.csv.json").read_text())
    assert side["summary"]["interrupted"] and 2900 < side["samples"] < 3100  # 30 s at the 10 ms raster


def test_a_mapped_journal_reads_right_from_many_threads_at_once(tmp_path):
    """Eight threads read random row ranges of one journal at once (the replay's refresh,
    its plots and the API's samples share a recording): every read equals the journal read
    whole. It once seeked one shared file position: 'Invalid flatbuffers message'."""
    import random
    import threading
    from shev_dash.io.export import MappedJournal, read_journal
    journal = tmp_path / "log.arrows"
    run_batch(RunSpec(dt_s=0.005), journal_path=journal)
    whole = read_journal(journal)
    names = ("time_s", "vehicle_speed_kmh", "soc", "battery_power_w")
    expected = {name: whole.column(name).to_numpy() for name in names}
    mapped = MappedJournal(journal)
    failures: list = []

    def reader(seed: int) -> None:
        rng = random.Random(seed)
        for _ in range(300):
            start = rng.randrange(0, mapped.num_rows - 1)
            stop = min(mapped.num_rows, start + rng.randrange(1, 3000))
            try:
                got = mapped.rows(names, start, stop)
                if not all(np.array_equal(got[n], expected[n][start:stop]) for n in names):
                    failures.append((seed, start, stop, "different rows"))
            except Exception as exc:  # what the shared position gave: a message read from the middle of another
                failures.append((seed, start, stop, repr(exc)))

    threads = [threading.Thread(target=reader, args=(k,)) for k in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not failures, failures[:5]

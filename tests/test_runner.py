"""The runner's interface (`live.runner.Runner`), which the service and the servers use: the run
session in this process and the one on its board both have every member, with the same
parameters, and both publish the same typed snapshot."""

import inspect
import math

import numpy as np
import pytest

from shev_dash.live.board import BoardRunner
from shev_dash.live.realtime import RealtimeRunner
from shev_dash.live.runner import Runner
from shev_dash.live.snapshot import QUALITY_DTYPE, SIGNAL_DTYPE, SNAPSHOT_DTYPE, Signals, Snapshot, drive_figures, encode, new_record

METHODS = [name for name in dir(Runner) if not name.startswith("_") and inspect.isfunction(inspect.getattr_static(Runner, name))]


@pytest.mark.parametrize("runner_class", [RealtimeRunner, BoardRunner])
def test_each_runner_has_every_method_of_the_protocol_with_its_parameters(runner_class):
    """(Its data and properties are checked on instances: here and in test_board.)"""
    assert len(METHODS) > 10
    for name in METHODS:
        ours = inspect.getattr_static(runner_class, name, None)
        assert ours is not None, f"{runner_class.__name__} lacks {name}"
        theirs = list(inspect.signature(ours).parameters)
        assert theirs == list(inspect.signature(getattr(Runner, name)).parameters), (name, theirs)


def test_the_runner_in_this_process_satisfies_the_protocol_and_shows_a_typed_snapshot():
    runner = RealtimeRunner()
    assert isinstance(runner, Runner)
    snap = runner.snapshot()
    assert isinstance(snap, Snapshot) and snap.status == "ready" and snap.sim_time_s == 0.0
    assert snap.signals.soc == pytest.approx(0.7) and snap.label("mode") == "electric"
    assert runner.snapshot() is snap  # the same object until the next frame


def test_a_snapshot_goes_through_its_record_unchanged():
    """What the loop writes, a reader of the record reads back: text, numbers, None as None,
    the signals and the drive quality."""
    signals = [0.65 if name == "soc" else 1.0 if name == "mode" else math.nan for name in SIGNAL_DTYPE.names]
    figures = {name: 1.0 for name in QUALITY_DTYPE.names} | {"eer_pct": None, "tolerance_violations": 4}
    sent = Snapshot(status="running", reason="", run_id="r0001", cycle=None, time_scale=math.inf, sim_time_s=12.5,
                    steps=1250, overruns=3, drift_ms=None, pedal_source="drive page", signals=Signals._make(signals),
                    drive_quality=drive_figures(figures))
    record = encode(sent)
    assert Snapshot.of(new_record()).status == Snapshot().status
    wire = np.frombuffer(record.tobytes(), SNAPSHOT_DTYPE)  # as the board's page carries it: bytes
    snap = Snapshot.of(wire)
    assert (snap.status, snap.run_id, snap.cycle, snap.sim_time_s, snap.steps, snap.overruns) == ("running", "r0001", None,
                                                                                                  12.5, 1250, 3)
    assert snap.drift_ms is None and snap.pedal_source == "drive page" and snap.time_scale_text == "max"
    assert snap.signals.soc == 0.65 and snap.label("mode") == "hybrid" and math.isnan(snap.signals.fuel_g)
    quality = snap.quality_figures()
    assert quality["eer_pct"] is None and quality["tolerance_violations"] == 4 and quality["er_pct"] == 1.0
    shown = snap.as_json()
    assert shown["mode"] == "hybrid" and shown["time_scale"] == "max" and shown["fuel_g"] is None and shown["soc"] == 0.65

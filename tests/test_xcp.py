"""The rig as an XCP slave, tried with a real master (pyXCP): it connects and finds the A2L's
name; nothing is read before a key from a token unlocks measurement, and nothing is written
before the session token's key unlocks calibration; a calibrated value goes through the rig's
own checks (out of range: refused, the car's kept) into the car, `/api/params` and the change
log; what it measures is the recorder's newest row."""

import socket
import struct

import pytest
from helpers import need, wait_until

from shev_dash.access import AccessPolicy
from shev_dash.io.store import RunStore
from shev_dash.live.realtime import RealtimeRunner
from shev_dash.service.rig import Rig
from shev_dash.xcp.a2l import memory_image
from shev_dash.xcp.slave import CAL_PAG, XcpSlave, key_of

pyxcp_master = need("pyxcp.master")
pyxcp_config = need("pyxcp.config")
XcpResponseError = need("pyxcp.types").XcpResponseError

TOKEN, VIEW = "xcp-test-token-0123456789", "xcp-view-token-0123456789"


@pytest.fixture
def rig(tmp_path):
    runner = RealtimeRunner(store=RunStore(tmp_path / "data"))  # a run's record holds its change log
    rig = Rig(runner)
    slave = XcpSlave(rig, AccessPolicy(TOKEN, view_token=VIEW), udp_port=0)
    yield rig, slave
    runner.stop()
    slave.close()
    rig.shutdown()


def application(slave, token: str, protocol: str = "TCP"):
    """pyXCP's configuration for this slave, made its global one (before any DAQ processor is
    made: one made without it would read pyXCP's settings from the command line)."""
    port = slave.port if protocol == "TCP" else slave.udp_port
    app = pyxcp_config.create_application_from_config(
        {"Transport": {"Eth": {"host": "127.0.0.1", "port": port, "protocol": protocol}},
         "General": {"seed_n_key_function": lambda resource, seed: key_of(token, resource, seed),
                     "disable_error_handling": True}})
    pyxcp_config.set_application(app)
    return app


def master(slave, token: str, policy=None):
    return pyxcp_master.Master("eth", config=application(slave, token), policy=policy)


def collector(chosen, event: int):
    """pyXCP's DAQ processor with one list of the `chosen` measurements on `event`, and the
    list its samples are kept in (each a list of values, in the measurements' order)."""
    daq_stim = need("pyxcp.daq_stim")
    received = []

    class Collect(daq_stim.DaqOnlinePolicy):
        def on_daq_list(self, daq_list, timestamp0, timestamp1, payload):
            received.append(list(payload))

    return Collect([daq_stim.DaqList(name=f"event {event}", event_num=event, stim=False, enable_timestamps=True,
                                     priority=0, prescaler=1,
                                     measurements=[(m.name, m.address, 0, "F64") for m in chosen])]), received


def test_a_master_measures_and_calibrates_through_the_rigs_checks(rig):
    rig, slave = rig
    runner = rig.runner
    image = memory_image(runner.params)
    soc, speed = (next(m for m in image.measurements if m.name == name) for name in ("soc", "vehicle_speed_kmh"))
    mass = image.characteristic("vehicle.mass_kg")
    runner.start(cycle="arterial", time_scale=10.0)
    assert wait_until(lambda: rig.measure.hub.latest("vehicle_speed_kmh") > 5.0, timeout=30)
    with master(slave, TOKEN) as xcp:
        connected = xcp.connect()
        assert connected.maxCto == 248 and connected.resource.calpag and connected.resource.daq
        assert xcp.identifier(1) == "shev_dash"  # the A2L's name
        with pytest.raises(XcpResponseError):
            xcp.shortUpload(8, soc.address)  # locked
        xcp.cond_unlock("daq")
        read = struct.unpack("<d", xcp.shortUpload(8, speed.address))[0]
        assert read > 5.0 and abs(read - rig.measure.hub.latest("vehicle_speed_kmh")) < 10.0  # the newest row's, km/h
        assert struct.unpack("<d", xcp.shortUpload(8, mass.address))[0] == runner.params.vehicle.mass_kg
        with pytest.raises(XcpResponseError):
            xcp.setMta(mass.address)
            xcp.download(struct.pack("<d", 1500.0))  # calibration still locked
        xcp.cond_unlock("calpag")
        xcp.setMta(mass.address)
        xcp.download(struct.pack("<d", 1500.0))
        assert runner.params.vehicle.mass_kg == 1500.0
        assert wait_until(rig.measure.change_log, timeout=5)
        change = rig.measure.change_log()[-1]
        assert (change["key"], change["new"], change["by"].split(" ")[0]) == ("vehicle.mass_kg", 1500.0, "xcp")
        with pytest.raises(XcpResponseError):
            xcp.setMta(mass.address)
            xcp.download(struct.pack("<d", -5.0))  # out of range: the rig's own check refuses it
        assert runner.params.vehicle.mass_kg == 1500.0
        regen = image.characteristic("controller.regen_fraction")
        xcp.setMta(regen.address + 16)
        xcp.download(struct.pack("<d", 0.6))  # one entry of the regen table
        assert runner.params.controller.regen_fraction[2] == 0.6
        assert struct.unpack("<d", xcp.shortUpload(8, regen.address + 16))[0] == 0.6
        xcp.disconnect()


def test_the_view_tokens_key_measures_but_never_calibrates(rig):
    rig, slave = rig
    with master(slave, VIEW) as xcp:
        xcp.connect()
        xcp.cond_unlock("daq")
        mass = memory_image(rig.runner.params).characteristic("vehicle.mass_kg")
        assert struct.unpack("<d", xcp.shortUpload(8, mass.address))[0] == rig.runner.params.vehicle.mass_kg
        with pytest.raises(XcpResponseError):
            xcp.cond_unlock("calpag")  # the view token's key does not open calibration


def test_a_wrong_key_ends_the_session_and_a_stranger_gets_no_answer():
    """Raw packets: before CONNECT nothing is answered; a key of a guessed token is refused."""
    runner = RealtimeRunner()
    rig = Rig(runner)
    slave = XcpSlave(rig, AccessPolicy(TOKEN, view_token=VIEW))
    try:
        with socket.create_connection(("127.0.0.1", slave.port), timeout=5) as s:
            def send(packet: bytes) -> None:
                s.sendall(struct.pack("<HH", len(packet), 0) + packet)

            def receive() -> bytes:
                length, _ = struct.unpack("<HH", s.recv(4))
                return s.recv(length)
            send(bytes([0xF4, 8, 0, 0]) + struct.pack("<I", 0x10000))  # SHORT_UPLOAD before CONNECT
            s.settimeout(0.5)
            with pytest.raises(socket.timeout):
                s.recv(4)
            s.settimeout(5)
            send(b"\xff\x00")
            assert receive()[0] == 0xFF
            send(bytes([0xF8, 0, CAL_PAG]))
            seed = receive()[2:]
            key = key_of("a-guessed-token-0000", CAL_PAG, seed)
            send(bytes([0xF7, len(key)]) + key)
            assert receive() == bytes([0xFE, 0x25])  # ERR_ACCESS_LOCKED
            send(b"\xfd")  # the session ended: no answer until a new CONNECT
            s.settimeout(0.5)
            with pytest.raises(socket.timeout):
                s.recv(4)
    finally:
        runner.stop()
        slave.close()
        rig.shutdown()


@pytest.mark.slow
@pytest.mark.parametrize("protocol", ["TCP", "UDP"])
def test_a_daq_of_twenty_signals_on_the_control_event_holds_every_row_once(rig, protocol):
    """pyXCP's own DAQ processor, on TCP and on UDP: 20 signals on the 10 ms event for 60 s of
    simulated time at 10x; every recorded row from the first sent to the last is there exactly
    once, each value the recorder's to the bit, and the slave lost none."""
    import numpy as np
    rig, slave = rig
    runner = rig.runner
    image = memory_image(runner.params)
    chosen = [next(m for m in image.measurements if m.name == "time_s")]
    chosen += [m for m in image.measurements if m.name != "time_s" and not m.name.startswith("rt_")][:19]
    app = application(slave, VIEW, protocol)  # the view token measures
    collect, received = collector(chosen, event=0)
    with pyxcp_master.Master("eth", config=app, policy=collect) as daq_master:
        daq_master.connect()
        daq_master.cond_unlock("daq")
        collect.setup()
        runner.start(cycle="arterial", time_scale=10.0)
        collect.start()
        assert wait_until(lambda: runner.snapshot().sim_time_s >= 60.0, timeout=60)
        collect.stop()
        daq_master.disconnect()
    runner.stop()
    if protocol == "TCP":
        assert wait_until(lambda: slave.masters == 0, timeout=5) and slave.lost_dtos == 0
    else:
        assert [link.lost_dtos for _, link in slave.udp_sessions.values()] == [0]
    assert len(chosen) == 20 and len(received) > 5000
    sent = np.array(received)
    times = sent[:, 0]
    history = runner.history
    recorded = {m.name: history.tail_array(m.name, len(history)) for m in chosen}
    rows = np.searchsorted(recorded["time_s"], times)
    assert np.array_equal(recorded["time_s"][rows], times)  # each a recorded row's time
    assert np.array_equal(np.diff(rows), np.ones(len(rows) - 1))  # every row from the first to the last, once
    for k, m in enumerate(chosen):
        assert np.array_equal(sent[:, k], recorded[m.name][rows], equal_nan=True), m.name  # to the bit


@pytest.mark.slow
def test_the_plant_event_sends_every_plant_step_and_only_the_plants_signals(rig):
    """20 of the catalogue's signals on the 1 ms plant event for 30 s of simulated time at 3x
    (pyXCP's Python DAQ processor decodes 3000 packets a second beside the runner here):
    every plant step from the first sent to the last is there once, each value the same run's
    to the bit (the same run driven offline, every step recorded: the live run has no other
    input); the slave lost none. The board records every step only while such a list runs. A
    list on the plant event holding one of the rig's own signals is refused when selected."""
    import numpy as np
    from sim_core.cycles import load_cycle
    from sim_core.history import History
    from sim_core.simulator import Simulator
    rig, slave = rig
    runner = rig.runner
    image = memory_image(runner.params)
    chosen = [next(m for m in image.measurements if m.name == "time_s")]
    chosen += [m for m in image.measurements if m.name in ("vehicle_speed_kmh", "motor_torque_nm", "engine_speed_rpm",
                                                            "battery_current_a", "soc", "fuel_g")]
    chosen += [m for m in image.measurements if m not in chosen and not m.name.startswith("rt_")][:20 - len(chosen)]
    chosen.sort(key=lambda m: m.address)  # as pyXCP's DAQ processor lays them out
    app = application(slave, VIEW)
    collect, received = collector(chosen, event=1)
    with pyxcp_master.Master("eth", config=app, policy=collect) as daq_master:
        daq_master.connect()
        daq_master.cond_unlock("daq")
        collect.setup()
        runner.start(cycle="arterial", time_scale=3.0)
        assert runner.sim.step_history is None  # nothing records every step before a list on it runs
        collect.start()
        assert runner.sim.step_history is not None
        assert wait_until(lambda: runner.snapshot().sim_time_s >= 30.0, timeout=60)
        collect.stop()
        assert wait_until(lambda: runner.sim.step_history is None, timeout=5)  # the last list gone: steps no longer kept
        daq_master.disconnect()
    runner.stop()
    assert wait_until(lambda: slave.masters == 0, timeout=5) and slave.lost_dtos == 0
    assert len(chosen) == 20 and len(received) > 25_000
    sent = np.array(received)
    steps = np.round(sent[:, 0] / runner.sim.dt_s).astype(int)
    assert np.array_equal(np.diff(steps), np.ones(len(steps) - 1))  # every plant step from the first to the last, once

    offline = Simulator(runner.params, load_cycle("arterial"), soc0=runner.spec.soc0, dt_s=runner.sim.dt_s)
    offline.step_history = History(offline.dt_s, offline.dt_s, window_rows=steps[-1] + 1, sink=lambda block: None)
    offline.run(steps[-1] * offline.dt_s)
    kept = offline.step_history
    for k, m in enumerate(chosen):
        assert np.array_equal(sent[:, k], kept.tail_array(m.name, len(kept))[steps - 1], equal_nan=True), m.name
    distance = sent[:, [m.name for m in chosen].index("distance_km")]
    moving_steps, moving_periods = np.count_nonzero(np.diff(distance) > 0), np.count_nonzero(np.diff(distance[::10]) > 0)
    assert moving_periods > 500 and moving_steps > 9 * moving_periods  # the plant moves at each step, not each period

    with pyxcp_master.Master("eth", config=application(slave, VIEW)) as other:
        other.connect()
        other.cond_unlock("daq")
        drift = next(m for m in image.measurements if m.name == "rt_drift_ms")
        other.freeDaq()
        other.allocDaq(1)
        other.allocOdt(0, 1)
        other.allocOdtEntry(0, 0, 1)
        other.setDaqPtr(0, 0, 0)
        other.writeDaq(0xFF, 8, 0, drift.address)
        other.setDaqListMode(0x10, 0, 1, 1, 0)
        with pytest.raises(XcpResponseError):
            other.startStopDaqList(2, 0)
        other.disconnect()

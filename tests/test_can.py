"""The controller and the pedals over CAN, on python-can's virtual bus: the whole DBC path gives
the built-in controller's answer, and a silent, corrupt or absent controller leaves a safe car
and a kept log."""

import json
import threading
import uuid

import pytest
from helpers import need, wait_until

can = need("can")
need("cantools")

from sim_core.runspec import RunSpec
from sim_core.cycles import Cycle, load_cycle  # noqa: E402
from sim_core.errors import ParameterError  # noqa: E402
from sim_core.params import load_params  # noqa: E402
from sim_core.simulator import Simulator  # noqa: E402
from shev_dash.studies.batch import run_batch  # noqa: E402
from shev_dash.hil.can_link import DEFAULT_DBC, CanController, CanSchema, PedalReceiver, ReferenceController, loopback_controller  # noqa: E402

pytestmark = pytest.mark.slow  # servers, browsers, clusters or long runs: not in the quick subset


def test_arterial_through_the_dbc_gives_the_builtin_controllers_fuel_and_soc():
    """The first two of ARTERIAL's four micro-trips (144 s, the engine runs), through the DBC's
    frames and without them."""
    params = load_params()
    schema = CanSchema()
    whole = load_cycle("arterial")
    two_trips = Cycle("arterial-2", whole.time_s[:145], whole.speed_kmh[:145], whole.grade_pct[:145])
    link = loopback_controller(params, schema)
    try:
        over_can = run_batch(RunSpec(cycle=two_trips), params, controller=link)
    finally:
        link.close()
    builtin = run_batch(RunSpec(cycle=two_trips), params)
    assert builtin["fuel_g"] > 50.0
    figures = over_can["controller_link"]
    assert figures["steps_without_answer"] == 0 and figures["bad_checksum"] == 0 and figures["safe_state_entries"] == 0
    # The link rounds every value to its DBC count. The fuel follows the APU power command,
    # rounded to `apu` W: relative to the smallest power the strategies command with the
    # engine on (1 kW), that is the rounding's share of the fuel. SOC: one count of soc.
    apu = schema.resolution("CTRL_CMD_1", "apu_power_cmd_w")
    assert over_can["fuel_g"] == pytest.approx(builtin["fuel_g"], rel=apu / 1000.0)
    assert over_can["soc_final"] == pytest.approx(builtin["soc_final"], abs=schema.resolution("PLANT_MEAS_1", "soc"))
    assert over_can["distance_km"] == pytest.approx(builtin["distance_km"], rel=1e-4)
    assert over_can["energy_balance_error_pct"] < 1e-6
    assert over_can["fuel_g"] != builtin["fuel_g"]  # it did go through the rounding of the frames


class Flaky(ReferenceController):
    """The reference controller, silent or sending corrupt frames for some steps."""

    def __init__(self, *args, silent=(), corrupt=()):
        super().__init__(*args)
        self.silent, self.corrupt, self.seen = silent, corrupt, 0
        self.real_send = self.bus.send
        self.bus.send = self._send

    def _answer(self, step, counter):
        self.seen += 1
        if self.seen in self.silent:
            return
        super()._answer(step, counter)

    def _send(self, message):
        if self.seen in self.corrupt:
            data = bytearray(message.data)
            data[0] ^= 0x55
            message = can.Message(arbitration_id=message.arbitration_id, data=bytes(data), is_extended_id=False)
        self.real_send(message)


# How long the plant waits for an answer that does come. A quiet machine answers within 5 ms;
# a loaded CI machine once took more than 20 ms, which the link rightly counted as silence.
ANSWER_WAIT_S = 1.0
# Within a window where the far end is silent by design, each step waits only this long.
SILENCE_WAIT_S = 0.02


def flaky_link(params, **kinds):
    channel = f"test-{uuid.uuid4().hex[:8]}"
    plant_bus, controller_bus = (can.Bus(interface="virtual", channel=channel) for _ in range(2))
    far = Flaky(controller_bus, params, **kinds)
    stop = threading.Event()
    thread = threading.Thread(target=far.serve, args=(stop,), daemon=True)
    thread.start()

    def close():
        stop.set()
        thread.join(2)
        controller_bus.shutdown()

    return CanController(plant_bus, step_s=params.controller.step_s, reply_timeout_s=ANSWER_WAIT_S, hold_s=0.05,
                         on_close=close)


def test_a_silent_controller_is_held_then_the_car_is_made_safe_then_it_recovers():
    params = load_params()
    link = flaky_link(params, silent=range(2501, 2701))  # the steps from 25.00 s to 26.99 s of ARTERIAL, at speed
    sim = Simulator(params, load_cycle("arterial"), controller=link)
    try:
        sim.run(24.99)
        speed_before = sim.vehicle.speed_mps
        assert speed_before > 5.0 and not link.events
        link.reply_timeout_s = SILENCE_WAIT_S
        sim.run(25.03)  # within the 50 ms hold: the last command stands
        assert link.events[-1]["what"] == "holding" and not link.figures()["in_safe_state"]
        sim.run(26.9)
        figures = link.figures()
        assert figures["in_safe_state"] and figures["safe_state_entries"] == 1
        assert not link.cmd.engine_on and link.cmd.apu_power_cmd_w == 0.0 and link.cmd.motor_torque_cmd_nm == 0.0
        assert link.cmd.friction_brake_force_cmd_n == link.safe_brake_force_n
        assert sim.vehicle.speed_mps < speed_before - 1.0  # braking, not coasting on
        assert sim.motor.torque_nm == 0.0 and sim.generator.electrical_power_w <= 0.0
        sim.run(26.98)
        link.reply_timeout_s = ANSWER_WAIT_S  # before the first step answered again (27.00 s)
        sim.run(40.0)
    finally:
        link.close()
    whats = [e["what"] for e in link.events]
    assert whats == ["holding", "safe state", "recovered"], whats
    assert link.figures()["steps_without_answer"] == 200 and not link.figures()["in_safe_state"]


def test_corrupt_answers_are_dropped_counted_and_held_over():
    params = load_params()
    link = flaky_link(params, corrupt={300, 301})
    sim = Simulator(params, load_cycle("arterial"), controller=link)
    try:
        sim.run(6.0)
    finally:
        link.close()
    figures = link.figures()
    assert figures["bad_checksum"] == 6 and figures["steps_without_answer"] == 2  # three frames a step, two steps
    assert figures["safe_state_entries"] == 0  # 20 ms without an answer is within the 50 ms hold
    assert [e["what"] for e in link.events].count("bad frame") == 6


def test_a_dbc_without_a_required_signal_is_named(tmp_path):
    text = DEFAULT_DBC.read_text()
    broken = tmp_path / "ecu.dbc"
    broken.write_text("\n".join(line for line in text.splitlines() if "SG_ soc" not in line))
    with pytest.raises(ParameterError) as missing:
        CanSchema(broken)
    assert missing.value.field == "can-dbc" and "soc" in str(missing.value) and "PLANT_MEAS_1" in str(missing.value)
    with pytest.raises(ParameterError) as absent:
        CanSchema(tmp_path / "nowhere.dbc")
    assert "not found" in str(absent.value)


def test_an_ecus_own_names_through_a_mapping_file(tmp_path):
    text = DEFAULT_DBC.read_text().replace("PLANT_MEAS_1", "VCU_Plant1").replace("vehicle_speed_mps", "VehSpd")
    dbc, mapping = tmp_path / "ecu.dbc", tmp_path / "ecu.toml"
    dbc.write_text(text)
    mapping.write_text('[messages]\nPLANT_MEAS_1 = "VCU_Plant1"\n[signals]\n"PLANT_MEAS_1.vehicle_speed_mps" = "VehSpd"\n')
    with pytest.raises(ParameterError):
        CanSchema(dbc)  # without the mapping its names are not ours
    schema = CanSchema(dbc, mapping)
    frame = schema.encode("PLANT_MEAS_1", {"vehicle_speed_mps": 12.345, "motor_speed_radps": 300.0, "soc": 0.7}, 7)
    name, values, counter = schema.decode(frame)
    assert name == "PLANT_MEAS_1" and counter == 7 and values["vehicle_speed_mps"] == pytest.approx(12.344, abs=0.002)
    params = load_params()
    mapped, plain = loopback_controller(params, schema), loopback_controller(params)
    try:
        runs = [Simulator(params, load_cycle("arterial"), controller=link) for link in (mapped, plain)]
        for sim in runs:
            sim.run(40.0)
        a, b = runs
        assert a.engine.fuel_g == b.engine.fuel_g and a.battery.soc == b.battery.soc  # the same frames, other names
        assert a.vehicle.distance_m > 100.0
    finally:
        mapped.close()
        plain.close()


def test_values_beyond_a_signals_range_are_sent_as_its_end_not_wrapped():
    schema = CanSchema()
    frame = schema.encode("CTRL_CMD_1", {"apu_power_cmd_w": 5e6, "motor_torque_cmd_nm": -5e4, "friction_brake_force_cmd_n": -3.0,
                                         "engine_on": 1}, 1)
    _, values, _ = schema.decode(frame)
    assert values["apu_power_cmd_w"] == 131070 and values["motor_torque_cmd_nm"] == pytest.approx(-655.36)
    assert values["friction_brake_force_cmd_n"] == 0.0


def test_pedals_from_a_pedal_box_drive_the_car():
    from shev_dash.live.realtime import RealtimeRunner
    channel = f"test-{uuid.uuid4().hex[:8]}"
    schema = CanSchema()
    box = can.Bus(interface="virtual", channel=channel)
    runner = RealtimeRunner()
    receiver = PedalReceiver(can.Bus(interface="virtual", channel=channel),
                             lambda a, b: runner.set_pedals(a, b, source="CAN pedal box"), schema)
    try:
        runner.start(cycle=None, driver="manual", time_scale=5.0)
        box.send(schema.encode("DRIVER_PEDALS", {"accel_pedal": 0.5, "brake_pedal": 0.0}, 1))
        assert wait_until(lambda: abs(runner.sim.manual_pedals.accel_pedal - 0.5) < 1e-4)
        bad = schema.encode("DRIVER_PEDALS", {"accel_pedal": 1.0, "brake_pedal": 0.0}, 2)
        box.send(can.Message(arbitration_id=bad.arbitration_id, data=bytes([bad.data[0] ^ 1]) + bytes(bad.data[1:]),
                             is_extended_id=False))
        assert wait_until(lambda: receiver.bad == 1)
        assert abs(runner.sim.manual_pedals.accel_pedal - 0.5) < 1e-4  # the corrupt frame changed nothing
        assert wait_until(lambda: runner.snapshot().signals.vehicle_speed_kmh > 5.0)
        assert runner.snapshot().pedal_source == "CAN pedal box"
    finally:
        runner.stop("test over")
        receiver.close()
        box.shutdown()


def test_run_with_nobody_answering_ends_in_a_safe_car_with_its_log(tmp_path, capsys):
    from shev_dash.cli import main
    cycle = tmp_path / "short.csv"
    cycle.write_text("time_s,speed_kmh\n0,0\n3,30\n6,30\n")
    log = tmp_path / "run.csv"
    assert main(["run", "--cycle", str(cycle), "--controller", "can", "--can-channel", f"nobody-{uuid.uuid4().hex[:6]}",
                 "--can-reply-ms", "0.5", "--log", str(log), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    link = summary["controller_link"]
    assert link["in_safe_state"] and link["safe_state_entries"] == 1 and link["steps_without_answer"] == 600
    assert summary["distance_km"] == 0.0 and summary["fuel_g"] == 0.0  # the car never moved: it was made safe
    sidecar = json.loads((tmp_path / "run.csv.json").read_text())
    assert [e["what"] for e in sidecar["events"] if e.get("kind") == "can"] == ["holding", "safe state"]
    assert len(log.read_text().splitlines()) > 500


def test_a_paced_run_with_the_controller_over_can_reports_the_link():
    from shev_dash.live.realtime import RealtimeRunner
    params = load_params()
    link = loopback_controller(params, reply_timeout_s=0.005)
    runner = RealtimeRunner(params=params, controller=link)
    try:
        runner.start(cycle="arterial", driver="pi", time_scale=2.0)
        assert wait_until(lambda: runner.snapshot().signals.vehicle_speed_kmh > 10.0, timeout=30)
        assert runner.snapshot().controller_link == "ok"
        figures = runner.realtime_figures()["controller_link"]
        assert figures["frames_sent"] > 100 and figures["latency_ms_p50"] < 5.0
    finally:
        runner.stop("test over")
        link.close()


def test_a_bus_that_goes_away_mid_run_leaves_a_safe_car_and_the_run_going():
    params = load_params()
    link = loopback_controller(params)
    sim = Simulator(params, load_cycle("arterial"), controller=link)
    try:
        sim.run(24.99)
        assert sim.vehicle.speed_mps > 5.0
        link.bus.shutdown()  # the adapter is unplugged
        sim.run(30.0)
        figures = link.figures()
        assert figures["bus_failed"] and figures["in_safe_state"]
        assert [e["what"] for e in link.events] == ["bus error", "holding", "safe state"]
        assert link.cmd.friction_brake_force_cmd_n == link.safe_brake_force_n and not link.cmd.engine_on
        assert sim.time_s == pytest.approx(30.0)
    finally:
        link._on_close()

"""The vehicle controller and the pedals over CAN (python-can for the bus, cantools for the
frames), so a real ECU or a pedal box can take their place, as the DS1103's I/O panel let it.

The frames are those of a DBC file (`shev_dash/hil/data/shev_dash.dbc` by default, made from the
bus' signal table by `frames`, or a user's own with a mapping file that names its messages
and signals). Every controller step the plant
sends its measurement (PLANT_MEAS_1..5) and the pedals (DRIVER_PEDALS) with one rolling
counter; the controller answers with CTRL_CMD_1, CTRL_CMD_2 and CTRL_DIAG carrying the same
counter. Each frame has a checksum in its last byte (the DBC's comment says how it is made).

`CanController` is the plant's end: a `signals.Controller` whose `update` sends the frames and
waits (at most `reply_timeout_s` of wall time) for the answer. A missing, stale (wrong
counter) or corrupt (checksum) answer holds the last command for `hold_s` of simulated time;
after that the car goes to a safe state (APU off, motor torque 0, friction brake on) until
valid answers return; a bus that fails (an adapter unplugged) is treated the same way. Each
such event is kept with the figures (frames, losses, latency).

`ReferenceController` is the far end: the built-in controller answering on a bus, so the loop
closes without hardware (`shev-dash controller`, or `loopback_controller` in one process on
python-can's `virtual` bus, through the whole encode/decode path).
"""

from __future__ import annotations

import statistics
import threading
import time
import uuid
from collections import deque
from pathlib import Path

from sim_core.errors import InputError, ParameterError, toml_of
from sim_core.signals import ControlCommand, ControlDiagnostics, DriverOutput, EngineState, PlantMeasurement

from .frames import COMMAND_FRAMES, DIAGNOSTIC_FRAMES, DRIVER_FRAMES, FRAMES, MEASUREMENT_FRAMES

from ..extras import require

DEFAULT_DBC = Path(__file__).resolve().parent / "data" / "shev_dash.dbc"
ANSWER_FRAMES = COMMAND_FRAMES + DIAGNOSTIC_FRAMES  # what the controller answers each measurement with
EVENTS_KEPT = 1000


class BadFrame(Exception):
    """A frame that cannot be taken: its checksum is wrong."""


def frame_checksum(frame_id: int, data: bytes, checksum_byte: int) -> int:
    """255 minus the low byte of the sum of the frame's other bytes and its id's two bytes."""
    total = sum(b for i, b in enumerate(data) if i != checksum_byte) + (frame_id & 0xFF) + ((frame_id >> 8) & 0xFF)
    return 255 - (total & 0xFF)


class CanSchema:
    """The frames of a DBC, under our names: `mapping` (TOML) renames messages
    (`[messages] PLANT_MEAS_1 = "TheirName"`) and signals (`[signals] "PLANT_MEAS_1.vehicle_speed_mps" =
    "VehSpd"`). Every required message and signal must be there: the first one missing is named."""

    def __init__(self, dbc: str | Path | None = None, mapping: str | Path | None = None):
        require("hil")
        import cantools
        path = Path(dbc) if dbc else DEFAULT_DBC
        try:
            self.db = cantools.database.load_file(str(path))
        except FileNotFoundError:
            raise ParameterError("can-dbc", f"file not found: {path}") from None
        except Exception as exc:  # cantools' parse errors: the file is named with the reason
            raise ParameterError("can-dbc", f"cannot read {path}: {exc}") from None
        names = {"messages": {}, "signals": {}}
        if mapping:
            try:
                names.update(toml_of(Path(mapping).read_text(), "can-mapping"))
            except OSError as exc:
                raise ParameterError("can-mapping", f"cannot read {mapping}: {exc}") from None
        self.messages, self.signal_names, self._ours = {}, {}, {}
        for ours, fields in FRAMES.items():
            theirs = names["messages"].get(ours, ours)
            try:
                message = self.db.get_message_by_name(theirs)
            except KeyError:
                raise ParameterError("can-dbc", f"{path.name} has no message {theirs!r} (for {ours})") from None
            present = {s.name for s in message.signals}
            signals = {f: names["signals"].get(f"{ours}.{f}", f) for f in (*fields, "counter", "checksum")}
            for field, signal in signals.items():
                if signal not in present:
                    raise ParameterError("can-dbc", f"message {theirs} of {path.name} lacks the signal {signal!r} ({ours}.{field})")
            checksum = message.get_signal_by_name(signals["checksum"])
            if checksum.length != 8 or checksum.start % 8:
                raise ParameterError("can-dbc", f"{theirs}.{signals['checksum']} must fill one byte")
            self.messages[ours] = message
            self.signal_names[ours] = signals
            self._ours[message.frame_id] = ours
        self._checksum_byte = {ours: self.messages[ours].get_signal_by_name(self.signal_names[ours]["checksum"]).start // 8
                               for ours in FRAMES}
        self._low, self._high = {}, {}
        for ours, fields in FRAMES.items():
            for field in fields:
                signal = self.messages[ours].get_signal_by_name(self.signal_names[ours][field])
                raw_max = (1 << (signal.length - 1)) - 1 if signal.is_signed else (1 << signal.length) - 1
                raw_min = -(1 << (signal.length - 1)) if signal.is_signed else 0
                ends = sorted((raw_min * signal.scale + signal.offset, raw_max * signal.scale + signal.offset))
                low = signal.minimum if signal.minimum is not None else ends[0]
                high = signal.maximum if signal.maximum is not None else ends[1]
                self._low.setdefault(ours, {})[field] = max(low, ends[0])
                self._high.setdefault(ours, {})[field] = min(high, ends[1])

    def encode(self, ours: str, values: dict, counter: int):
        """A python-can Message of frame `ours` with `values` (by our field names)."""
        import can
        message, signals = self.messages[ours], self.signal_names[ours]
        # a value beyond a signal's range is sent as the range's end (never wrapped round)
        physical = {signals[k]: min(max(float(v), self._low[ours][k]), self._high[ours][k]) for k, v in values.items()}
        data = bytearray(message.encode(physical | {signals["counter"]: counter % 16, signals["checksum"]: 0},
                                        scaling=True, strict=False))
        byte = self._checksum_byte[ours]
        data[byte] = frame_checksum(message.frame_id, data, byte)
        return can.Message(arbitration_id=message.frame_id, data=bytes(data), is_extended_id=message.is_extended_frame)

    def decode(self, frame) -> tuple[str, dict, int] | None:
        """(our frame name, values by our field names, counter), None for an id not ours;
        BadFrame for a wrong checksum."""
        ours = self._ours.get(frame.arbitration_id)
        if ours is None:
            return None
        byte = self._checksum_byte[ours]
        data = bytes(frame.data)
        if len(data) <= byte or data[byte] != frame_checksum(frame.arbitration_id, data, byte):
            raise BadFrame(f"{ours}: checksum wrong")
        raw = self.messages[ours].decode(data, decode_choices=False, scaling=True)
        signals = self.signal_names[ours]
        return ours, {field: float(raw[signals[field]]) for field in FRAMES[ours]}, int(raw[signals["counter"]])

    def resolution(self, ours: str, field: str) -> float:
        """One count of a signal, in its unit (what the DBC's scaling quantises to)."""
        return abs(self.messages[ours].get_signal_by_name(self.signal_names[ours][field]).scale)


def receive(bus, schema: CanSchema, stop: threading.Event, wanted: tuple, on_bad, poll_s: float = 0.05):
    """The decoded frames named in `wanted` that arrive on `bus` until `stop` is set; a frame
    with a bad checksum calls `on_bad` and is dropped, other frames are ignored."""
    while not stop.is_set():
        frame = bus.recv(timeout=poll_s)
        if frame is None:
            continue
        try:
            decoded = schema.decode(frame)
        except BadFrame:
            on_bad()
            continue
        if decoded is not None and decoded[0] in wanted:
            yield decoded


def open_bus(interface: str, channel: str):
    """A python-can bus (`virtual`, `socketcan`, and every interface python-can supports)."""
    require("hil")
    import can
    try:
        return can.Bus(interface=interface, channel=channel)
    except Exception as exc:  # python-can raises several kinds (CanInterfaceNotImplementedError, OSError)
        raise InputError("can-interface", f"cannot open {interface} channel {channel!r}: {exc}") from None


class CanController:
    """The plant's end of an external controller (see the module's description)."""

    def __init__(self, bus, schema: CanSchema | None = None, step_s: float = 0.01, reply_timeout_s: float = 0.005,
                 hold_s: float = 0.05, safe_brake_force_n: float = 3000.0, on_close=None):
        self.bus, self.schema = bus, schema or CanSchema()
        self.step_s, self.reply_timeout_s, self.hold_s = step_s, reply_timeout_s, hold_s
        self.safe_brake_force_n = safe_brake_force_n
        self.cmd, self.diagnostics = ControlCommand(), ControlDiagnostics()
        self.events: deque[dict] = deque(maxlen=EVENTS_KEPT)
        self.event_total = 0  # events ever kept (the deque holds the latest)
        self._on_close = on_close
        self.reset()

    def reset(self) -> None:
        self._counter = 0
        self._last_valid_s = 0.0
        self._safe = False
        self._holding = False
        self._bus_failed = False
        self._latency_ms: deque[float] = deque(maxlen=100_000)
        self.frames_sent = self.frames_received = self.lost = self.bad_checksum = self.stale = 0
        self.safe_state_entries = 0
        for name in self.cmd.__slots__:
            setattr(self.cmd, name, 0.0)
        self.cmd.engine_on = False

    def update(self, time_s: float, driver: DriverOutput, m: PlantMeasurement) -> ControlCommand:
        counter = self._counter = (self._counter + 1) % 16
        sent_at = time.perf_counter()
        try:
            for frames, record in ((MEASUREMENT_FRAMES, m), (DRIVER_FRAMES, driver)):
                for frame in frames:
                    self.bus.send(self.schema.encode(frame, {f: float(getattr(record, f)) for f in FRAMES[frame]}, counter))
                    self.frames_sent += 1
            answer = self._await_answer(counter, sent_at + self.reply_timeout_s)
        except Exception as exc:  # python-can's errors, or an OSError: the adapter went away mid-run
            if not self._bus_failed:
                self._event(time_s, "bus error", f"{type(exc).__name__}: {exc}")
            self._bus_failed = True
            answer = None
        if answer is not None:
            self._bus_failed = False
            self._latency_ms.append((time.perf_counter() - sent_at) * 1000.0)
            self._take(answer)
            self._last_valid_s = time_s
            if self._safe or self._holding:
                self._event(time_s, "recovered", "valid commands again")
            self._safe = self._holding = False
        else:
            self.lost += 1
            if time_s - self._last_valid_s > self.hold_s:
                if not self._safe:
                    self.safe_state_entries += 1
                    self._event(time_s, "safe state", f"no valid command for {time_s - self._last_valid_s:.3f} s: "
                                                      "APU off, motor torque 0, friction brake on")
                self._safe = True
                self._safe_command()
            elif not self._holding:
                self._holding = True
                self._event(time_s, "holding", "no valid answer: the last command is held")
        return self.cmd

    def _await_answer(self, counter: int, deadline: float) -> dict | None:
        """The answer's frames with this step's counter, or None when the deadline passes."""
        got: dict[str, dict] = {}
        while True:
            left = deadline - time.perf_counter()
            if left <= 0.0:
                return None
            frame = self.bus.recv(timeout=left)
            if frame is None:
                return None
            try:
                decoded = self.schema.decode(frame)
            except BadFrame as exc:
                self.bad_checksum += 1
                self._event(None, "bad frame", str(exc))
                continue
            if decoded is None:
                continue  # not one of our frames (the bus carries others)
            name, values, frame_counter = decoded
            if name not in ANSWER_FRAMES:
                continue
            self.frames_received += 1
            if frame_counter != counter:
                self.stale += 1  # an answer to an earlier step: too late to use
                continue
            got[name] = values
            if all(f in got for f in ANSWER_FRAMES):
                return got

    def _take(self, answer: dict) -> None:
        for frames, record in ((COMMAND_FRAMES, self.cmd), (DIAGNOSTIC_FRAMES, self.diagnostics)):
            for frame in frames:
                for field, value in answer[frame].items():
                    setattr(record, field, value)
        self.cmd.engine_on = bool(self.cmd.engine_on)

    def _safe_command(self) -> None:
        cmd = self.cmd
        cmd.engine_on = False
        cmd.apu_power_cmd_w = cmd.motor_torque_cmd_nm = cmd.engine_torque_cmd_nm = cmd.engine_speed_cmd_radps = 0.0
        cmd.friction_brake_force_cmd_n = self.safe_brake_force_n

    def _event(self, time_s, what: str, detail: str) -> None:
        self.events.append({"sim_time_s": time_s, "kind": "can", "what": what, "detail": detail})
        self.event_total += 1

    @property
    def state(self) -> str:
        """What the link is doing now, for the displays: ok, holding or safe state."""
        return "safe state" if self._safe else "holding" if self._holding else "ok"

    def figures(self) -> dict:
        """The link's real-time figures: frames, losses, latency (send to whole answer)."""
        lat = sorted(self._latency_ms)
        pick = (lambda q: lat[min(len(lat) - 1, int(q * len(lat)))]) if lat else (lambda q: None)
        return {"frames_sent": self.frames_sent, "frames_received": self.frames_received, "steps_without_answer": self.lost,
                "bad_checksum": self.bad_checksum, "stale_frames": self.stale, "safe_state_entries": self.safe_state_entries,
                "latency_ms_p50": pick(0.5), "latency_ms_p99": pick(0.99), "latency_ms_max": lat[-1] if lat else None,
                "jitter_ms": statistics.pstdev(lat) if len(lat) > 1 else None, "in_safe_state": self._safe,
                "bus_failed": self._bus_failed}

    def close(self) -> None:
        if self._on_close is not None:
            self._on_close()
            self._on_close = None
        self.bus.shutdown()


class ReferenceController:
    """The built-in controller (and strategy) on the far end of a bus: answers each complete
    measurement with its commands. Its time is its own step count times the step."""

    def __init__(self, bus, params, schema: CanSchema | None = None):
        from sim_core.blocks.controller import VehicleController
        self.bus, self.schema = bus, schema or CanSchema()
        self.controller = VehicleController(params)
        self.steps = 0
        self.answered = self.bad_checksum = 0

    def serve(self, stop: threading.Event, poll_s: float = 0.05) -> None:
        pending: dict[int, dict] = {}

        def bad() -> None:
            self.bad_checksum += 1

        asked = MEASUREMENT_FRAMES + DRIVER_FRAMES
        for name, values, counter in receive(self.bus, self.schema, stop, asked, bad, poll_s):
            step = pending.setdefault(counter, {})
            step[name] = values
            if len(step) == len(asked):
                del pending[counter]
                pending = {k: v for k, v in pending.items() if (counter - k) % 16 < 8}  # drop what can no longer complete
                self._answer(step, counter)

    def _answer(self, step: dict, counter: int) -> None:
        m, driver = PlantMeasurement(), DriverOutput()
        for frames, record in ((MEASUREMENT_FRAMES, m), (DRIVER_FRAMES, driver)):
            for frame in frames:
                for field, value in step[frame].items():
                    setattr(record, field, value)
        m.engine_state = EngineState(int(m.engine_state))
        cmd = self.controller.update(self.steps * self.controller.step_s, driver, m)
        self.steps += 1
        for frames, record in ((COMMAND_FRAMES, cmd), (DIAGNOSTIC_FRAMES, self.controller.diagnostics)):
            for frame in frames:
                self.bus.send(self.schema.encode(frame, {f: float(getattr(record, f)) for f in FRAMES[frame]}, counter))
        self.answered += 1


def make_controller(kind: str, params, interface: str = "virtual", channel: str = "shev-dash", dbc=None, mapping=None,
                    hold_s: float = 0.05, reply_timeout_s: float = 0.005) -> "CanController | None":
    """The controller of `--controller`: None for the built-in one, else the CAN link to an
    external controller (`can`) or to the reference controller in this process (`can-loopback`)."""
    if kind == "builtin":
        return None
    schema = CanSchema(dbc, mapping)
    if kind == "can-loopback":
        return loopback_controller(params, schema, hold_s=hold_s)
    if kind != "can":
        raise InputError("controller", f"must be builtin, can or can-loopback, got {kind!r}")
    return CanController(open_bus(interface, channel), schema, step_s=params.controller.step_s,
                         reply_timeout_s=reply_timeout_s, hold_s=hold_s)


def loopback_controller(params, schema: CanSchema | None = None, reply_timeout_s: float = 1.0, **options) -> CanController:
    """A CanController whose answers come from a ReferenceController in a thread of this process,
    over a python-can `virtual` bus of its own (the whole DBC path, no hardware)."""
    import can
    schema = schema or CanSchema()
    channel = f"shev-dash-loopback-{uuid.uuid4().hex[:8]}"
    plant_bus = can.Bus(interface="virtual", channel=channel)
    controller_bus = can.Bus(interface="virtual", channel=channel)
    reference = ReferenceController(controller_bus, params, schema)
    stop = threading.Event()
    thread = threading.Thread(target=reference.serve, args=(stop,), name="shev-can-reference", daemon=True)
    thread.start()

    def close() -> None:
        stop.set()
        thread.join(2.0)
        controller_bus.shutdown()

    return CanController(plant_bus, schema, step_s=params.controller.step_s, reply_timeout_s=reply_timeout_s,
                         on_close=close, **options)


class PedalReceiver:
    """Pedals from a pedal box: each valid DRIVER_PEDALS frame sets the car's pedals
    (`set_pedals(accel, brake)`); bad frames are counted and dropped."""

    def __init__(self, bus, set_pedals, schema: CanSchema | None = None):
        self.bus, self.set_pedals, self.schema = bus, set_pedals, schema or CanSchema()
        self.received = self.bad = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._listen, name="shev-can-pedals", daemon=True)
        self._thread.start()

    def _listen(self) -> None:
        def bad() -> None:
            self.bad += 1

        for _, values, _ in receive(self.bus, self.schema, self._stop, DRIVER_FRAMES, bad):
            try:
                self.set_pedals(min(max(values["accel_pedal"], 0.0), 1.0), min(max(values["brake_pedal"], 0.0), 1.0))
                self.received += 1
            except InputError:
                bad()  # refused by the car (no run, or not manual driving)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.bus.shutdown()

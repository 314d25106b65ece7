"""The CAN frames between the plant, the vehicle controller and a pedal box, made from the bus'
signal table (`sim_core.signals.BUS_SIGNALS`: each signal's frame, bits and scaling) and the
messages' own facts here (id, sender, receivers). The shipped DBC (`data/shev_dash.dbc`) is
`database()` written by cantools (`write_dbc`, `shev-dash controller --write-dbc FILE`); a
test checks the file against the table, so a signal added to the table without a new DBC
fails there.

Every frame carries a 4-bit rolling counter (bits 52-55) and a checksum in its last byte.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

from sim_core.signals import BUS_SIGNALS, CanEncoding, COMMAND_SIGNALS, DRIVER_SIGNALS, MEASURED_SIGNALS

from ..extras import require

COUNTER_BIT, COUNTER_BITS = 52, 4
CHECKSUM_BIT = 56
FRAME_BYTES = 8


class Message(NamedTuple):
    frame_id: int
    sender: str
    receivers: tuple[str, ...]
    comment: str = ""


MESSAGES: dict[str, Message] = {
    "PLANT_MEAS_1": Message(256, "PLANT", ("CONTROLLER",), "Sent by the plant every controller step (10 ms), with "
                                                           "PLANT_MEAS_2..5 and DRIVER_PEDALS of the same counter."),
    "PLANT_MEAS_2": Message(257, "PLANT", ("CONTROLLER",)),
    "PLANT_MEAS_3": Message(258, "PLANT", ("CONTROLLER",)),
    "PLANT_MEAS_4": Message(259, "PLANT", ("CONTROLLER",)),
    "PLANT_MEAS_5": Message(260, "PLANT", ("CONTROLLER",)),
    "DRIVER_PEDALS": Message(272, "PEDALBOX", ("PLANT", "CONTROLLER")),
    "CTRL_CMD_1": Message(512, "CONTROLLER", ("PLANT",), "The controller's commands for the step whose measurement "
                                                         "counter it carries."),
    "CTRL_CMD_2": Message(513, "CONTROLLER", ("PLANT",)),
    "CTRL_DIAG": Message(514, "CONTROLLER", ("PLANT",)),
}
DATABASE_COMMENT = ("shev-dash's frames between the plant, the vehicle controller and a pedal box. Every frame carries a "
                    "4-bit rolling counter (bits 52-55) and a checksum in its last byte: 255 minus the low byte of the sum "
                    "of bytes 0-6 and of the frame id's two bytes. The controller answers each PLANT_MEAS_1 with CTRL_CMD_1, "
                    "CTRL_CMD_2 and CTRL_DIAG carrying the same counter.")


def _carried(signals) -> dict[str, tuple[str, ...]]:
    frames: dict[str, list[str]] = {}
    for sig in signals:
        if sig.can is not None:
            frames.setdefault(sig.can.frame, []).append(sig.name)
    return {frame: tuple(names) for frame, names in frames.items()}


# message -> the bus signals it carries, in the table's order (each also has `counter` and `checksum`)
FRAMES: dict[str, tuple[str, ...]] = {name: _carried(BUS_SIGNALS.values()).get(name, ()) for name in MESSAGES}
MEASUREMENT_FRAMES = tuple(_carried(MEASURED_SIGNALS))
COMMAND_FRAMES = tuple(_carried(COMMAND_SIGNALS))
DRIVER_FRAMES = tuple(_carried(DRIVER_SIGNALS))
DIAGNOSTIC_FRAMES = tuple(name for name in MESSAGES if name not in MEASUREMENT_FRAMES + COMMAND_FRAMES + DRIVER_FRAMES)


def raw_range(can: CanEncoding) -> tuple[float, float]:
    """The physical range a signal's bits can carry, narrowed to its table's low/high."""
    raw_min = -(1 << (can.length - 1)) if can.signed else 0
    raw_max = (1 << (can.length - 1)) - 1 if can.signed else (1 << can.length) - 1
    low, high = sorted(float(f"{raw * can.scale:.12g}") for raw in (raw_min, raw_max))
    return (low if can.low is None else max(low, can.low)), (high if can.high is None else min(high, can.high))


def database():
    """The frames as a cantools database (what the shipped DBC holds)."""
    require("hil")
    from cantools.database.can import Database, Message as CanMessage, Node, Signal
    from cantools.database.conversion import BaseConversion
    messages = []
    for name, message in MESSAGES.items():
        receivers = list(message.receivers)
        signals = []
        for field in FRAMES[name]:
            sig = BUS_SIGNALS[field]
            can = sig.can
            low, high = raw_range(can)
            choices = {int(code): code.label for code in sig.labels} if sig.labels is not None else None
            signals.append(Signal(field, can.start_bit, can.length, is_signed=can.signed,
                                  conversion=BaseConversion.factory(scale=can.scale, offset=0, choices=choices),
                                  minimum=low, maximum=high, unit=sig.unit if sig.unit != "-" else None,
                                  comment=sig.description, receivers=receivers))
        signals.append(Signal("counter", COUNTER_BIT, COUNTER_BITS, minimum=0, maximum=15, receivers=receivers))
        signals.append(Signal("checksum", CHECKSUM_BIT, 8, minimum=0, maximum=255, receivers=receivers))
        messages.append(CanMessage(message.frame_id, name, FRAME_BYTES, signals, senders=[message.sender],
                                   comment=message.comment or None))
    nodes = [Node(node) for node in ("PLANT", "CONTROLLER", "PEDALBOX")]
    db = Database(messages, nodes, version="shev-dash 1")
    return db, DATABASE_COMMENT


def dbc_text() -> str:
    """The DBC file's text: cantools' own, with the database's comment."""
    db, comment = database()
    text = db.as_dbc_string()
    escaped = comment.replace('"', '\\"')
    return text.replace("\nCM_ BO_", f'\nCM_ "{escaped}";\nCM_ BO_', 1)


def write_dbc(path: str | Path) -> Path:
    path = Path(path)
    path.write_text(dbc_text())
    return path

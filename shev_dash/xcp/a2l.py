"""The rig described for a measurement and calibration tool (ASAM MCD-2 MC, an A2L file), made
from the records, so that a new signal or parameter appears in it with no line of its own:

- every recorded signal (`mc.variables.RECORDED_VARIABLES`: the catalogue's and the rig's
  real-time ones) a MEASUREMENT, FLOAT64 with its unit, on the 10 ms control event (the
  recorder's raster);
- every live numeric parameter a CHARACTERISTIC with the limits its declaration checks
  (`ge`/`gt`, `le`/`lt`): a VALUE, or for a table a VAL_BLK, or a CURVE over its axis when it
  has one (`spec(axis=...)`: the regen share over speed), that axis an AXIS_PTS of its own;
- `IF_DATA XCP`: the protocol layer, dynamic DAQ on the 10 ms control event (every recorded
  row, timestamps from the simulated clock) and XCP on TCP and on UDP at the port given.

Addresses are those of a memory image (`memory_image`): measurements from MEASUREMENT_BASE and
characteristics from CHARACTERISTIC_BASE, 8 bytes a value, in the records' order. The structure
follows the standard (ASAP2 1.7.1) as XCPlite's generated files use it; `tests/test_a2l.py`
checks the file with a2ltool (`--strict --check`, the XCP settings read back).
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass

from sim_core.params import SECTIONS

from ..mc.variables import RECORDED_VARIABLES
from . import DEFAULT_XCP_PORT

MEASUREMENT_BASE = 0x0001_0000
CHARACTERISTIC_BASE = 0x0010_0000
VALUE_BYTES = 8  # every value a little-endian float64
UNBOUNDED = 1e12  # the limit written where a declaration gives none (XCPlite's, too)
EVENTS = (("control 10 ms", "control", 10, 6),)  # (name, short name, cycle, unit: 6 = 1 ms)
CONTROL_EVENT = 0  # the recorder's raster: every recorded row
NAME = re.compile(r"[^A-Za-z0-9_.\[\]]")


@dataclass(frozen=True)
class Measurement:
    name: str
    unit: str
    description: str
    address: int


@dataclass(frozen=True)
class Characteristic:
    key: str  # section.name
    unit: str
    description: str
    address: int
    count: int  # 1: a value; more: a table's entries
    low: float
    high: float
    axis: str | None = None  # the key of the AXIS_PTS a curve runs over


@dataclass(frozen=True)
class MemoryImage:
    measurements: tuple[Measurement, ...]
    characteristics: tuple[Characteristic, ...]

    def characteristic(self, key: str) -> Characteristic:
        return next(c for c in self.characteristics if c.key == key)


def _limits(meta) -> tuple[float, float]:
    """The declaration's bounds (an exclusive one as the limit: the write's own check refuses it)."""
    low = next((meta[k] for k in ("ge", "gt") if meta.get(k) is not None), None)
    high = next((meta[k] for k in ("le", "lt") if meta.get(k) is not None), None)
    return (float(low) if low is not None else -UNBOUNDED, float(high) if high is not None else UNBOUNDED)


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def memory_image(params) -> MemoryImage:
    """Where each signal and each live numeric parameter of the car `params` lives for XCP."""
    measurements = tuple(Measurement(v.name, v.unit, v.description, MEASUREMENT_BASE + VALUE_BYTES * k)
                         for k, v in enumerate(RECORDED_VARIABLES))
    characteristics, address = [], CHARACTERISTIC_BASE
    for section, cls in SECTIONS.items():
        record = getattr(params, section)
        for f in dataclasses.fields(cls):
            meta, value = f.metadata, getattr(record, f.name)
            if not meta.get("live"):
                continue
            if isinstance(value, tuple) and value and all(_is_number(v) for v in value):
                count = len(value)
            elif _is_number(value):
                count = 1
            else:
                continue  # a name or a flag: not a number a calibration tool writes
            axis = f"{section}.{meta['axis']}" if meta.get("axis") else None
            characteristics.append(Characteristic(f"{section}.{f.name}", str(meta.get("unit") or ""),
                                                  str(meta.get("doc") or ""), address, count, *_limits(meta), axis))
            address += VALUE_BYTES * count
    return MemoryImage(measurements, tuple(characteristics))


def _text(value: str) -> str:
    return '"' + str(value).replace("\\", "\\\\").replace('"', '\\"').replace("\n", " ") + '"'


def _unit(unit: str) -> str:
    return "" if unit in ("", "-") else unit


def _method(unit: str) -> str:
    shown = _unit(unit)
    return "CM.none" if not shown else "CM." + NAME.sub("_", shown.replace("%", "pct").replace("/", "_per_"))


def _number(value: float) -> str:
    return repr(float(value))


def a2l(params, port: int = DEFAULT_XCP_PORT, address: str = "127.0.0.1", name: str = "shev_dash") -> str:
    """The A2L text of the rig with the car `params`, its XCP slave on `address`:`port` (TCP and
    UDP, the same number, as `serve --xcp` serves them)."""
    image = memory_image(params)
    axes = {c.axis for c in image.characteristics if c.axis}
    lines = ["ASAP2_VERSION 1 71", f"/begin PROJECT {name} {_text('shev-dash: a series hybrid on a real-time rig')}",
             f"/begin HEADER {_text('generated by shev-dash a2l')} VERSION \"1\" /end HEADER",
             f"/begin MODULE {name} {_text('the rig: its signals and live parameters')}",
             "/begin MOD_COMMON \"\" BYTE_ORDER MSB_LAST ALIGNMENT_FLOAT64_IEEE 1 /end MOD_COMMON",
             "/begin RECORD_LAYOUT RL.F64 FNC_VALUES 1 FLOAT64_IEEE ROW_DIR DIRECT /end RECORD_LAYOUT",
             "/begin RECORD_LAYOUT RL.AXIS.F64 AXIS_PTS_X 1 FLOAT64_IEEE INDEX_INCR DIRECT /end RECORD_LAYOUT"]
    units = sorted({m.unit for m in image.measurements} | {c.unit for c in image.characteristics})
    for method in sorted({_method(u) for u in units}):
        unit = next(_unit(u) for u in units if _method(u) == method)
        lines.append(f"/begin COMPU_METHOD {method} {_text(unit or 'no unit')} IDENTICAL \"%.6\" {_text(unit)} /end COMPU_METHOD")
    for m in image.measurements:
        lines.append(f"/begin MEASUREMENT {m.name} {_text(m.description)} FLOAT64_IEEE {_method(m.unit)} 0 0 "
                     f"{-UNBOUNDED:g} {UNBOUNDED:g} ECU_ADDRESS 0x{m.address:08X} "
                     f"/begin IF_DATA XCP /begin DAQ_EVENT FIXED_EVENT_LIST EVENT {CONTROL_EVENT} /end DAQ_EVENT /end IF_DATA "
                     "/end MEASUREMENT")
    for c in image.characteristics:
        limits = f"{_number(c.low)} {_number(c.high)}"
        if c.key in axes:
            lines.append(f"/begin AXIS_PTS {c.key} {_text(c.description)} 0x{c.address:08X} NO_INPUT_QUANTITY RL.AXIS.F64 0 "
                         f"{_method(c.unit)} {c.count} {limits} /end AXIS_PTS")
        elif c.axis is not None:
            axis = image.characteristic(c.axis)
            lines.append(f"/begin CHARACTERISTIC {c.key} {_text(c.description)} CURVE 0x{c.address:08X} RL.F64 0 "
                         f"{_method(c.unit)} {limits} /begin AXIS_DESCR COM_AXIS NO_INPUT_QUANTITY {_method(axis.unit)} "
                         f"{axis.count} {_number(axis.low)} {_number(axis.high)} AXIS_PTS_REF {axis.key} /end AXIS_DESCR "
                         "/end CHARACTERISTIC")
        elif c.count > 1:
            lines.append(f"/begin CHARACTERISTIC {c.key} {_text(c.description)} VAL_BLK 0x{c.address:08X} RL.F64 0 "
                         f"{_method(c.unit)} {limits} MATRIX_DIM {c.count} /end CHARACTERISTIC")
        else:
            lines.append(f"/begin CHARACTERISTIC {c.key} {_text(c.description)} VALUE 0x{c.address:08X} RL.F64 0 "
                         f"{_method(c.unit)} {limits} /end CHARACTERISTIC")
    lines += ["/begin IF_DATA XCP", "/begin PROTOCOL_LAYER",
              "0x0104 1000 2000 0 0 0 0 0 248 1024 BYTE_ORDER_MSB_LAST ADDRESS_GRANULARITY_BYTE",
              *(f"OPTIONAL_CMD {cmd}" for cmd in ("GET_COMM_MODE_INFO", "GET_ID", "SET_MTA", "UPLOAD", "SHORT_UPLOAD",
                                                  "DOWNLOAD", "SHORT_DOWNLOAD", "GET_SEED", "UNLOCK",
                                                  "GET_DAQ_PROCESSOR_INFO", "GET_DAQ_RESOLUTION_INFO", "GET_DAQ_EVENT_INFO",
                                                  "FREE_DAQ", "ALLOC_DAQ", "ALLOC_ODT", "ALLOC_ODT_ENTRY", "SET_DAQ_PTR",
                                                  "WRITE_DAQ", "SET_DAQ_LIST_MODE", "START_STOP_DAQ_LIST",
                                                  "START_STOP_SYNCH", "GET_DAQ_CLOCK")),
              "/end PROTOCOL_LAYER", "/begin DAQ",
              f"DYNAMIC 0 {len(EVENTS)} 0 OPTIMISATION_TYPE_DEFAULT ADDRESS_EXTENSION_FREE "
              "IDENTIFICATION_FIELD_TYPE_RELATIVE_BYTE GRANULARITY_ODT_ENTRY_SIZE_DAQ_BYTE 0xF8 NO_OVERLOAD_INDICATION",
              "/begin TIMESTAMP_SUPPORTED 0x1 SIZE_DWORD UNIT_1US TIMESTAMP_FIXED /end TIMESTAMP_SUPPORTED",
              *(f"/begin EVENT {_text(event)} {_text(short)} {k} DAQ 0xFF {cycle} {unit} 0 /end EVENT"
                for k, (event, short, cycle, unit) in enumerate(EVENTS)),
              "/end DAQ",
              f"/begin XCP_ON_TCP_IP 0x0104 {int(port)} ADDRESS {_text(address)} /end XCP_ON_TCP_IP",
              f"/begin XCP_ON_UDP_IP 0x0104 {int(port)} ADDRESS {_text(address)} /end XCP_ON_UDP_IP",
              "/end IF_DATA", "/end MODULE", "/end PROJECT", ""]
    return "\n".join(lines)

"""The signal bus: the only things the driver, the controller and the plant exchange.

Every signal of the bus is declared once (`BusSignal`, in the tables below): one name, its
unit in it (`vehicle_speed_mps`, `motor_torque_cmd_nm`), the same on the bus record, in the
strategies' inputs, the catalogue (which may show it in another unit: `vehicle_speed_kmh`),
the CAN frames and their DBC and the FMU, which all follow from the tables. Each
record has one writer (Modelica VehicleInterfaces' bus idea:
controller and plant meet only here) and is updated in place (slots, no per-step
allocation). Modes and states are small integers on the bus (`IntEnum`), named only at the
edges (`Mode(code).label`).
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple, Protocol

from .kernel import RecordSpec
from .units import KMH_PER_MPS, RPM_PER_RADPS


class _Named(IntEnum):
    @property
    def label(self) -> str:
        """The lower-case name shown to users and written in logs' legends."""
        return self.name.lower().replace("_", " ")


class Mode(_Named):
    """Working mode of the vehicle controller (the reference paper's electric/hybrid/braking)."""
    ELECTRIC = 0
    HYBRID = 1
    BRAKING = 2


class EngineState(_Named):
    OFF = 0
    CRANKING = 1
    IDLE = 2
    ON = 3


class EngineReason(_Named):
    """Why the controller keeps the engine running (NONE while it is off)."""
    NONE = 0
    DEMAND = 1
    MIN_ON_TIME = 2
    LOW_SOC = 3


class CanEncoding(NamedTuple):
    """How a signal rides in a CAN frame (the DBC's `SG_` line): its message, its bits
    (little-endian) and its scaling, physical = raw * scale. `low`/`high` narrow the
    physical range where the raw one is wider than the quantity (a pedal's 0..1)."""
    frame: str
    start_bit: int
    length: int
    scale: float
    signed: bool = False
    low: float | None = None
    high: float | None = None


class BusSignal(NamedTuple):
    """One signal of the bus, declared once: its name (unit in the name) on the bus record,
    in the strategy inputs, the CAN frame, the DBC and the FMU; its unit and
    description; its CAN frame and scaling; where the catalogue shows it under another unit
    (`shown`: name, unit, factor from this unit); whether strategies read it; the names of
    its codes (`labels`, an IntEnum) if it is a mode or state; `read`, its value off a running
    simulator for the catalogue where that is the plant's own state (`source`, an attribute
    path on the `Simulator`; default: the bus record's last value)."""
    name: str
    unit: str
    description: str
    can: CanEncoding | None  # None: not carried on CAN
    shown: tuple[str, str, float] | None = None
    strategy: bool = False
    labels: type | None = None
    source: str | None = None


def _rpm(name: str) -> tuple[str, str, float]:
    return name.removesuffix("_radps") + "_rpm", "rpm", RPM_PER_RADPS


DRIVER_SIGNALS = (
    BusSignal("accel_pedal", "-", "accelerator pedal 0..1", CanEncoding("DRIVER_PEDALS", 0, 16, 2e-05, low=0.0, high=1.0)),
    BusSignal("brake_pedal", "-", "brake pedal 0..1", CanEncoding("DRIVER_PEDALS", 16, 16, 2e-05, low=0.0, high=1.0)),
)
COMMAND_SIGNALS = (
    BusSignal("engine_on", "-", "engine run command: 1 run (the generator holds the speed command, the engine gives "
                                "the torque command), 0 off", CanEncoding("CTRL_CMD_1", 48, 1, 1.0)),
    BusSignal("engine_torque_cmd_nm", "Nm", "engine torque commanded", CanEncoding("CTRL_CMD_2", 0, 16, 0.01, True)),
    BusSignal("engine_speed_cmd_radps", "rad/s", "shaft speed requested from the generator",
              CanEncoding("CTRL_CMD_2", 16, 16, 0.02), shown=_rpm("engine_speed_cmd_radps")),
    BusSignal("motor_torque_cmd_nm", "Nm", "motor torque commanded", CanEncoding("CTRL_CMD_1", 16, 16, 0.02, True)),
    BusSignal("friction_brake_force_cmd_n", "N", "friction brake force commanded at the wheels",
              CanEncoding("CTRL_CMD_1", 32, 16, 0.5)),
    BusSignal("apu_power_cmd_w", "W", "APU electrical power command", CanEncoding("CTRL_CMD_1", 0, 16, 2.0)),
)
DIAGNOSTIC_SIGNALS = (
    BusSignal("demand_power_w", "W", "demanded DC-bus power (traction + accessories)",
              CanEncoding("CTRL_DIAG", 0, 16, 5.0, True)),
    BusSignal("demand_torque_nm", "Nm", "demanded wheel torque (negative = braking)",
              CanEncoding("CTRL_DIAG", 32, 16, 0.1, True)),
    BusSignal("regen_brake_force_request_n", "N", "regenerative brake force asked of the motor at the wheels", None),
    BusSignal("apu_power_request_w", "W", "APU electrical power the strategy asks for",
              CanEncoding("CTRL_DIAG", 16, 16, 5.0, True)),
    BusSignal("mode", "-", "working mode: 0 electric, 1 hybrid, 2 braking", CanEncoding("CTRL_DIAG", 48, 2, 1.0, high=2.0),
              labels=Mode),
    BusSignal("engine_reason", "-", "why the engine runs: 0 off, 1 demand, 2 minimum on time, 3 low SOC",
              CanEncoding("CTRL_DIAG", 50, 2, 1.0), labels=EngineReason),
)
MEASURED_SIGNALS = (
    BusSignal("vehicle_speed_mps", "m/s", "vehicle speed", CanEncoding("PLANT_MEAS_1", 0, 16, 0.002, True),
              shown=("vehicle_speed_kmh", "km/h", KMH_PER_MPS), strategy=True, source="vehicle.speed_mps"),
    BusSignal("motor_speed_radps", "rad/s", "motor speed", CanEncoding("PLANT_MEAS_1", 16, 16, 0.05, True),
              shown=_rpm("motor_speed_radps"), source="motor.speed_radps"),
    BusSignal("motor_torque_max_nm", "Nm", "motor torque limit, motoring, at its present speed",
              CanEncoding("PLANT_MEAS_2", 0, 16, 0.01)),
    BusSignal("motor_torque_min_nm", "Nm", "motor torque limit, regenerating (negative), at its present speed",
              CanEncoding("PLANT_MEAS_2", 16, 16, 0.02, True)),
    BusSignal("soc", "-", "battery state of charge 0..1", CanEncoding("PLANT_MEAS_1", 32, 16, 2e-05), strategy=True,
              source="battery.soc"),
    BusSignal("battery_voltage_v", "V", "battery terminal voltage", CanEncoding("PLANT_MEAS_2", 32, 16, 0.01),
              source="battery.voltage_v"),
    BusSignal("battery_discharge_limit_w", "W", "battery discharge power limit", CanEncoding("PLANT_MEAS_3", 0, 16, 5.0),
              strategy=True, source="battery.discharge_limit_w"),
    BusSignal("battery_charge_limit_w", "W", "battery charge power limit", CanEncoding("PLANT_MEAS_3", 16, 16, 5.0),
              strategy=True, source="battery.charge_limit_w"),
    BusSignal("engine_state", "-", "engine: 0 off, 1 cranking, 2 idle, 3 on", CanEncoding("PLANT_MEAS_3", 48, 3, 1.0, high=3.0),
              labels=EngineState, source="engine.state"),
    BusSignal("engine_speed_radps", "rad/s", "engine-generator shaft speed", CanEncoding("PLANT_MEAS_3", 32, 16, 0.02),
              shown=_rpm("engine_speed_radps"), source="generator.speed_radps"),
    BusSignal("apu_power_w", "W", "APU (generator) electrical power into the bus", CanEncoding("PLANT_MEAS_4", 0, 16, 5.0, True),
              strategy=True, source="generator.electrical_power_w"),
    BusSignal("accessory_power_w", "W", "accessory electrical load", CanEncoding("PLANT_MEAS_4", 16, 16, 1.0),
              source="accessory_power_w"),
    BusSignal("battery_temperature_c", "degC", "battery pack temperature", CanEncoding("PLANT_MEAS_5", 0, 16, 0.01, True),
              strategy=True, source="battery.temperature_c"),
    BusSignal("engine_coolant_c", "degC", "engine coolant temperature", CanEncoding("PLANT_MEAS_5", 16, 16, 0.01, True),
              strategy=True, source="engine.coolant_c"),
    BusSignal("ambient_c", "degC", "air temperature around the car", CanEncoding("PLANT_MEAS_5", 32, 16, 0.01, True),
              strategy=True, source="params.environment.ambient_c"),
)
BUS_SIGNALS = {sig.name: sig for sig in DRIVER_SIGNALS + COMMAND_SIGNALS + DIAGNOSTIC_SIGNALS + MEASURED_SIGNALS}


def _names(signals) -> tuple[str, ...]:
    return tuple(sig.name for sig in signals)


# Each record's fields are its signals' names; its class for Python code is the record's own
# (`RecordSpec.python_type`), the same fields the kernel reads (booleans, modes and states
# are floats in it, as in logs).
DRIVER_OUTPUT = RecordSpec("DriverOutput", _names(DRIVER_SIGNALS), "Driver -> controller: pedal positions, each 0..1.",
                           __name__)
COMMAND = RecordSpec("ControlCommand", _names(COMMAND_SIGNALS),
                     "Controller -> plant: what the actuators are told to do, nothing else (engine_on: 1 or 0).",
                     __name__)
DIAGNOSTICS = RecordSpec("ControlDiagnostics", _names(DIAGNOSTIC_SIGNALS),
                         "Controller -> recorder and displays: what it decided and why (`mode` a `Mode`, "
                         "`engine_reason` an `EngineReason` code); the plant never reads it.", __name__)
MEASUREMENT = RecordSpec("PlantMeasurement", _names(MEASURED_SIGNALS),
                         "Plant -> controller and driver, as sampled at the end of the last plant step "
                         "(`engine_state` an `EngineState` code).", __name__)
STRATEGY_MEASUREMENTS = _names(sig for sig in MEASURED_SIGNALS if sig.strategy)  # in `StrategyInputs` under these names
DriverOutput = DRIVER_OUTPUT.python_type
ControlCommand = COMMAND.python_type
ControlDiagnostics = DIAGNOSTICS.python_type
PlantMeasurement = MEASUREMENT.python_type


class Controller(Protocol):
    """Anything that can drive the plant: the built-in `VehicleController`, an external ECU
    behind a bus, a user's own. It sees only the driver's pedals and the plant's
    measurement, and answers a command; its diagnostics record may be read after each call."""

    step_s: float
    diagnostics: ControlDiagnostics

    def update(self, time_s: float, driver: DriverOutput, measurement: PlantMeasurement) -> ControlCommand:
        ...

    def reset(self) -> None:
        ...

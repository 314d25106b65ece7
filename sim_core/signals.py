"""The signal bus: the only things the driver, the controller and the plant exchange.

As on a vehicle's CAN bus, a signal's name starts with the component it is about: a
measurement with the sensor it comes from (`batt_soc`), a command with the actuator it goes
to (`mot_trq_cmd_nm`). Each record has one writer (Modelica VehicleInterfaces' bus idea:
controller and plant meet only here) and is updated in place (slots, no per-step
allocation). Modes and states are small integers on the bus (`IntEnum`), named only at the
edges (`Mode(code).label`).
"""

from __future__ import annotations

from enum import IntEnum
from typing import Protocol

from .kernel import RecordSpec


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


# Each signal record is declared once: its class for Python code is the record's own
# (`RecordSpec.python_type`), the same fields the kernel reads (booleans, modes and states
# are floats in it, as in logs).
DRIVER_OUTPUT = RecordSpec("DriverOutput", ("accel_pedal", "brake_pedal"),
                           "Driver -> controller: pedal positions, each 0..1.", __name__)
COMMAND = RecordSpec("ControlCommand", ("eng_on", "eng_trq_cmd_nm", "gen_spd_cmd_radps", "mot_trq_cmd_nm",
                                        "brk_frc_cmd_n", "apu_pwr_cmd_w"),
                     "Controller -> plant: what the actuators are told to do, nothing else (eng_on: 1 or 0).",
                     __name__)
DIAGNOSTICS = RecordSpec("ControlDiagnostics", ("dem_pwr_w", "dem_trq_nm", "regen_frc_req_n", "apu_pwr_req_w", "mode",
                                                "engine_reason"),
                         "Controller -> recorder and displays: what it decided and why (`mode` a `Mode`, "
                         "`engine_reason` an `EngineReason` code); the plant never reads it.", __name__)
MEASUREMENT = RecordSpec("PlantMeasurement", ("veh_spd_mps", "mot_spd_radps", "mot_trq_max_nm", "mot_trq_min_nm",
                                              "batt_soc", "batt_volt_v", "batt_pwr_dis_max_w", "batt_pwr_chg_max_w",
                                              "eng_state", "eng_spd_radps", "gen_pwr_w", "acc_pwr_w", "batt_temp_c",
                                              "eng_clnt_temp_c", "amb_temp_c"),
                         "Plant -> controller and driver, as sampled at the end of the last plant step "
                         "(`eng_state` an `EngineState` code).", __name__)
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

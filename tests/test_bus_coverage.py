"""Every field of the bus between controller and plant crosses every link: the CAN frames (and
the DBC that defines them) and the FMU's variables carry the whole measurement, the pedals and
the command, so a field added to a record cannot be silently left off a link."""

from sim_core.signals import ControlCommand, ControlDiagnostics, DriverOutput, PlantMeasurement


def _carried(frames: dict, names) -> set[str]:
    return {field for name in names for field in frames[name]}


def test_the_can_frames_carry_every_field_of_the_bus_records():
    from shev_dash.hil.can_link import COMMAND_FRAMES, FRAMES, MEASUREMENT_FRAMES
    assert _carried(FRAMES, MEASUREMENT_FRAMES) == set(PlantMeasurement.__slots__)
    assert _carried(FRAMES, COMMAND_FRAMES) == set(ControlCommand.__slots__)
    assert set(FRAMES["DRIVER_PEDALS"]) == set(DriverOutput.__slots__)
    assert set(FRAMES["CTRL_DIAG"]) <= set(ControlDiagnostics.__slots__)


def test_the_shipped_dbc_defines_every_frame_and_signal_the_link_sends():
    from helpers import need
    need("cantools")
    from shev_dash.hil.can_link import FRAMES, CanSchema
    schema = CanSchema()  # refuses a DBC missing any message or signal of FRAMES, naming it
    for message, fields in FRAMES.items():
        for field in fields:
            assert schema.resolution(message, field) > 0.0, (message, field)


def test_the_fmu_has_a_variable_for_every_field_of_the_measurement_and_the_command():
    from helpers import need
    need("pythonfmu")
    from shev_dash.hil.fmu_plant import COMMAND_INPUTS, MEASUREMENT_OUTPUTS
    assert set(MEASUREMENT_OUTPUTS) == set(PlantMeasurement.__slots__)
    assert set(COMMAND_INPUTS) | {"eng_on"} == set(ControlCommand.__slots__)

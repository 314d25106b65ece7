"""One signal table: every signal of the bus is declared once (`sim_core.signals.BUS_SIGNALS`)
and every place that carries it follows from that declaration: the bus records, the
strategies' inputs, the catalogue (logs, snapshot, displays), the CAN frames and the shipped
DBC, the FMU's variables. A signal added to the table that any of them misses fails here, and
so does a measurement `measure` leaves unset or fills from the wrong quantity."""

import math
from operator import attrgetter

import pytest

from sim_core.catalogue import SHOWN_NAME, SIGNALS, UNITS
from sim_core.signals import (BUS_SIGNALS, COMMAND, COMMAND_SIGNALS, DIAGNOSTIC_SIGNALS, DIAGNOSTICS, DRIVER_OUTPUT,
                              DRIVER_SIGNALS, MEASURED_SIGNALS, MEASUREMENT, STRATEGY_MEASUREMENTS)
from sim_core.strategies.base import STRATEGY_INPUTS


def _names(signals):
    return tuple(sig.name for sig in signals)


def test_each_record_is_its_table_and_each_name_is_declared_once():
    assert DRIVER_OUTPUT.fields == _names(DRIVER_SIGNALS)
    assert COMMAND.fields == _names(COMMAND_SIGNALS)
    assert DIAGNOSTICS.fields == _names(DIAGNOSTIC_SIGNALS)
    assert MEASUREMENT.fields == _names(MEASURED_SIGNALS)
    every = _names(DRIVER_SIGNALS + COMMAND_SIGNALS + DIAGNOSTIC_SIGNALS + MEASURED_SIGNALS)
    assert len(every) == len(set(every)) == len(BUS_SIGNALS)


def test_every_bus_signal_is_in_the_catalogue_under_one_name_with_its_unit():
    names = [sig.name for sig in SIGNALS]
    assert len(names) == len(set(names))
    for name, sig in BUS_SIGNALS.items():
        shown = SHOWN_NAME[name]
        assert shown in names, name
        assert UNITS[shown] == (sig.shown[1] if sig.shown else sig.unit)
        # one quantity, one name: a signal shown in another unit keeps its stem
        assert shown.rsplit("_", 1)[0] == name.rsplit("_", 1)[0] if sig.shown else shown == name


def test_the_strategies_read_the_marked_measurements_under_their_own_names():
    assert set(STRATEGY_MEASUREMENTS) <= set(STRATEGY_INPUTS.fields)
    assert set(STRATEGY_MEASUREMENTS) == {sig.name for sig in MEASURED_SIGNALS if sig.strategy}


def test_the_controller_hands_each_marked_measurement_to_the_strategy_unchanged(default_params):
    from sim_core.blocks.controller import VehicleController
    from sim_core.signals import DriverOutput, PlantMeasurement
    controller = VehicleController(default_params)
    m = PlantMeasurement()
    for k, name in enumerate(MEASUREMENT.fields):
        setattr(m, name, 0.5 + k)  # each a value of its own: a field read for another shows
    m.soc, m.engine_state = 0.61, 0.0
    controller.update(0.0, DriverOutput(), m)
    for name in STRATEGY_MEASUREMENTS:
        assert getattr(controller.inputs, name) == getattr(m, name), name


def test_measure_fills_every_measurement_with_the_quantity_the_table_names(default_params):
    from sim_core.cycles import load_cycle
    from sim_core.simulator import Simulator
    sim = Simulator(default_params, load_cycle("arterial"), soc0=0.65)
    sim.run(60.0)
    m = sim.measurement()
    for sig in MEASURED_SIGNALS:
        value = getattr(m, sig.name)
        assert math.isfinite(value), sig.name
        if sig.source is not None:  # the plant's own state: the sensor reads the same quantity in the same unit
            assert value == pytest.approx(float(attrgetter(sig.source)(sim)), rel=1e-6, abs=1e-9), sig.name
    assert m.vehicle_speed_mps > 1.0 and m.motor_torque_max_nm > 0.0 > m.motor_torque_min_nm


def test_the_can_frames_carry_every_bus_signal_that_has_a_frame():
    from shev_dash.hil.frames import COMMAND_FRAMES, DIAGNOSTIC_FRAMES, DRIVER_FRAMES, FRAMES, MEASUREMENT_FRAMES

    def carried(frames):
        return {name for frame in frames for name in FRAMES[frame]}
    assert carried(MEASUREMENT_FRAMES) == set(MEASUREMENT.fields)
    assert carried(COMMAND_FRAMES) == set(COMMAND.fields)
    assert carried(DRIVER_FRAMES) == set(DRIVER_OUTPUT.fields)
    assert carried(DIAGNOSTIC_FRAMES) == {sig.name for sig in DIAGNOSTIC_SIGNALS if sig.can is not None}


def test_the_shipped_dbc_is_the_one_the_table_makes():
    from helpers import need
    need("cantools")
    import cantools
    from shev_dash.hil.can_link import DEFAULT_DBC
    from shev_dash.hil.frames import FRAMES, database
    shipped = cantools.database.load_file(str(DEFAULT_DBC))
    made, _ = database()
    assert sorted(m.name for m in shipped.messages) == sorted(FRAMES)
    for message in made.messages:
        theirs = shipped.get_message_by_name(message.name)
        assert theirs.frame_id == message.frame_id and theirs.senders == message.senders, message.name
        assert sorted(s.name for s in theirs.signals) == sorted(s.name for s in message.signals), message.name
        for sig in message.signals:
            other = theirs.get_signal_by_name(sig.name)
            facts = ("start", "length", "is_signed", "scale", "offset", "minimum", "maximum", "unit", "choices")
            assert ({f: getattr(other, f) for f in facts} == {f: getattr(sig, f) for f in facts}), (message.name, sig.name)


def test_the_fmu_has_a_variable_for_every_measurement_and_command():
    from helpers import need
    need("pythonfmu")
    from shev_dash.hil.fmu_plant import COMMAND_INPUTS, MEASUREMENT_OUTPUTS
    assert set(MEASUREMENT_OUTPUTS) == set(MEASUREMENT.fields)
    assert set(COMMAND_INPUTS) | {"engine_on"} == set(COMMAND.fields)

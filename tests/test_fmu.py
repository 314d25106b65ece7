"""The plant as an FMU: exported with pythonfmu, loaded with fmpy as another tool would, and
driven on ARTERIAL by the built-in driver and controller outside it: the same fuel and SOC as
`shev-dash run`."""

import pytest
from helpers import need

need("pythonfmu")
fmpy = need("fmpy")

from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.fmi2 import FMU2Slave  # noqa: E402

from sim_core.runspec import RunSpec
from sim_core.blocks.controller import VehicleController  # noqa: E402
from sim_core.blocks.driver import PIDriver  # noqa: E402
from sim_core.cycles import load_cycle  # noqa: E402
from sim_core.errors import InputError  # noqa: E402
from sim_core.params import load_params  # noqa: E402
from sim_core.signals import DriverOutput, EngineState, PlantMeasurement  # noqa: E402
from shev_dash.studies.batch import run_batch  # noqa: E402
from shev_dash.hil.fmu import export_fmu  # noqa: E402
from shev_dash.hil.fmu_plant import COMMAND_INPUTS, MEASUREMENT_OUTPUTS  # noqa: E402

pytestmark = pytest.mark.slow  # servers, browsers, clusters or long runs: not in the quick subset


def open_fmu(path):
    description = fmpy.read_model_description(str(path))
    fmu = FMU2Slave(guid=description.guid, unzipDirectory=fmpy.extract(str(path)),
                    modelIdentifier=description.coSimulation.modelIdentifier, instanceName="plant")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    return fmu, {v.name: v.valueReference for v in description.modelVariables}, description


def test_the_plant_fmu_driven_from_outside_gives_what_run_gives(tmp_path):
    params = load_params()
    fmu, refs, description = open_fmu(export_fmu(params, tmp_path / "plant.fmu"))
    assert description.fmiVersion == "2.0" and description.coSimulation is not None
    cycle = load_cycle("arterial")
    speed_ref = cycle.speed_table_mps()
    driver, controller = PIDriver(params.driver), VehicleController(params)
    step = params.controller.step_s
    meas, pedals = PlantMeasurement(), DriverOutput()
    outputs = [refs[name] for name in MEASUREMENT_OUTPUTS]
    inputs = [refs[name] for name in COMMAND_INPUTS]
    try:
        for k in range(round(cycle.duration_s / step)):
            t = k * step
            for name, value in zip(MEASUREMENT_OUTPUTS, fmu.getReal(outputs)):
                setattr(meas, name, value)
            meas.engine_state = EngineState(int(meas.engine_state))
            pedals.accel_pedal, pedals.brake_pedal = driver.update(speed_ref(t), meas.vehicle_speed_mps, step)
            cmd = controller.update(t, pedals, meas)
            fmu.setBoolean([refs["engine_on"]], [bool(cmd.engine_on)])
            fmu.setReal(inputs, [float(getattr(cmd, name)) for name in COMMAND_INPUTS])
            fmu.doStep(currentCommunicationPoint=t, communicationStepSize=step)
        fuel_g, distance_m, soc = fmu.getReal([refs["fuel_g"], refs["distance_m"], refs["soc"]])
    finally:
        fmu.terminate()
        fmu.freeInstance()
    run = run_batch(RunSpec(), params)
    assert fuel_g == pytest.approx(run["fuel_g"], rel=1e-6)
    assert soc == pytest.approx(run["soc_final"], abs=1e-7)
    assert distance_m / 1000.0 == pytest.approx(run["distance_km"], rel=1e-6)


def test_the_pedals_fmu_runs_the_builtin_controller_inside(tmp_path):
    params = load_params()
    fmu, refs, _ = open_fmu(export_fmu(params, tmp_path / "pedals.fmu", inputs="pedals"))
    assert "engine_on" not in refs and {"accel_pedal", "brake_pedal", "mode"} <= refs.keys()
    try:
        fmu.setReal([refs["accel_pedal"], refs["brake_pedal"]], [0.4, 0.0])
        for k in range(1000):  # 10 s of accelerating
            fmu.doStep(currentCommunicationPoint=k * 0.01, communicationStepSize=0.01)
        speed, = fmu.getReal([refs["vehicle_speed_mps"]])
        fmu.setReal([refs["accel_pedal"], refs["brake_pedal"]], [0.0, 0.5])
        for k in range(1000, 1100):
            fmu.doStep(currentCommunicationPoint=k * 0.01, communicationStepSize=0.01)
        braking, mode = fmu.getReal([refs["vehicle_speed_mps"], refs["mode"]])
        # a step that is not whole controller steps is refused
        with pytest.raises(FMICallException):
            fmu.doStep(currentCommunicationPoint=11.0, communicationStepSize=0.015)
    finally:
        fmu.terminate()
        fmu.freeInstance()
    assert speed > 10.0 and braking < speed and mode == 2.0  # 2: braking


def test_export_refuses_what_it_cannot_write(tmp_path):
    with pytest.raises(InputError) as bad:
        export_fmu(load_params(), tmp_path / "plant.zip")
    assert bad.value.field == "out"
    with pytest.raises(InputError) as bad:
        export_fmu(load_params(), tmp_path / "plant.fmu", inputs="torques")
    assert bad.value.field == "inputs"

"""The series-hybrid plant as an FMI 2.0 co-simulation FMU (pythonfmu): the same model as
`shev-dash run`, for another tool (a Modelica or Simulink model, an FMI master) to drive.

`shev-dash fmu export plant.fmu` builds it from this file: the vehicle file and its maps go
into the FMU's resources, `resources/fmu.toml` says which inputs it has:
- `commands` (the default): the controller's commands are the inputs (engine on, its torque,
  the generator's speed, motor torque, friction brake force, and the APU power command for
  the records); the controller runs outside the FMU;
- `pedals`: the accelerator and brake are the inputs, and the built-in controller runs inside.
The outputs are the plant's measurement (the signal bus' `PlantMeasurement`), plus SOC, fuel,
distance and, with pedals, the working mode. The FMU's internal step is the vehicle's plant
step; a communication step must be a whole number of controller steps (10 ms).
"""

from __future__ import annotations

import tomllib
from pathlib import Path

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

from sim_core.signals import BUS_SIGNALS, ControlCommand, PlantMeasurement

# the bus records' own fields: one added to either is an FMU variable with no edit here
COMMAND_INPUTS = tuple(name for name in ControlCommand.__slots__ if name != "engine_on")  # engine_on: a Boolean input
MEASUREMENT_OUTPUTS = PlantMeasurement.__slots__
EXTRA_OUTPUTS = ("fuel_g", "distance_m", "mode")


def described(name: str) -> str:
    """A variable's description: the bus table's, with its unit."""
    sig = BUS_SIGNALS.get(name)
    if sig is None:
        return {"fuel_g": "fuel used [g]", "distance_m": "distance driven [m]"}.get(name, name)
    return f"{sig.description} [{sig.unit}]"


class HeldCommand:
    """A controller that answers with the command last set on the FMU's inputs."""

    def __init__(self, step_s: float):
        from sim_core.signals import ControlCommand, ControlDiagnostics
        self.step_s = step_s
        self.cmd, self.diagnostics = ControlCommand(), ControlDiagnostics()

    def update(self, time_s, driver, measurement):
        return self.cmd

    def reset(self) -> None:
        pass


class ShevPlant(Fmi2Slave):
    author = "shev-dash"
    description = "Series hybrid electric vehicle plant (shev-dash): engine, generator, motor, battery, vehicle body"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        resources = Path(self.resources or ".")
        settings = tomllib.loads((resources / "fmu.toml").read_text())
        self.inputs_kind = settings["inputs"]
        self.soc0 = float(settings.get("soc0", 0.7))
        self.engine_on = False
        self.accel_pedal = self.brake_pedal = 0.0
        for name in COMMAND_INPUTS + MEASUREMENT_OUTPUTS + EXTRA_OUTPUTS:
            setattr(self, name, 0.0)
        if self.inputs_kind == "commands":
            self.register_variable(Boolean("engine_on", causality=Fmi2Causality.input, variability=Fmi2Variability.discrete,
                                           description="run the engine"))
            for name in COMMAND_INPUTS:
                self.register_variable(Real(name, causality=Fmi2Causality.input, description=described(name)))
        else:
            for name in ("accel_pedal", "brake_pedal"):
                self.register_variable(Real(name, causality=Fmi2Causality.input, description="0..1"))
        for name in MEASUREMENT_OUTPUTS + EXTRA_OUTPUTS[:2] + (("mode",) if self.inputs_kind == "pedals" else ()):
            self.register_variable(Real(name, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                                        description=described(name)))
        self._vehicle_file = resources / "vehicle.toml"
        self.sim = None

    def exit_initialization_mode(self):
        from sim_core.params import load_params
        from sim_core.simulator import Simulator
        params = load_params(self._vehicle_file)
        self._held = HeldCommand(params.controller.step_s) if self.inputs_kind == "commands" else None
        self.sim = Simulator(params, None, soc0=self.soc0, driver_mode="manual", controller=self._held)
        self._publish()

    def do_step(self, current_time, step_size):
        sim = self.sim
        per = sim.controller.step_s
        periods = round(step_size / per)
        if periods < 1 or abs(periods * per - step_size) > 1e-9:
            return False  # the step must be whole controller steps
        if self._held is not None:
            cmd = self._held.cmd
            cmd.engine_on = bool(self.engine_on)
            for name in COMMAND_INPUTS:
                setattr(cmd, name, float(getattr(self, name)))
        else:
            sim.set_pedals(min(max(self.accel_pedal, 0.0), 1.0), min(max(self.brake_pedal, 0.0), 1.0))
        steps = periods * sim.steps_per_control
        done = sim.advance(steps)
        self._publish()
        return done == steps

    def _publish(self) -> None:
        m = self.sim.measurement()
        for name in MEASUREMENT_OUTPUTS:
            setattr(self, name, float(getattr(m, name)))
        self.fuel_g = float(self.sim.engine.fuel_g)
        self.distance_m = float(self.sim.vehicle.distance_m)
        self.mode = float(self.sim.diagnostics.mode)

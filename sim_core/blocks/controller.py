"""Vehicle controller (VCU): pedals to torque, braking split, power split, working mode.

Runs every `step_s` (a vehicle control unit's 10 ms) on the plant measurement of the last
plant step, and answers the command record the plant reads (`signals.Controller`). It never
touches the plant's objects: the models it needs (the motor's loss map for the demanded
power, the engine-generator set's operating line, a battery model for ECMS) are its own
copies, built from the same vehicle file.

- Torque demand: T_a = L_a T_max,mot(w); brake demand F_b = L_b F_b,max at the wheels.
- Braking split: regenerative share alpha(v) = F_regen / F_brake from a table over vehicle
  speed (none at a standstill), then limited by the motor's generating torque, the power the
  battery can take and a high-SOC cut-off; the friction brakes take exactly the rest.
  A wheel force F needs a motor torque F r eta_g / i when regenerating (gear losses;
  `vehicle.motor_torque_for_wheel_force_nm`).
- Power split: the strategy answers the APU power; the best-efficiency line turns it into
  an engine torque and a shaft speed.
- Working mode (the one state machine; the diagnostics' `engine_reason` says why the engine runs):

  | mode     | APU | entered when                                                        |
  |----------|-----|---------------------------------------------------------------------|
  | electric | off | hybrid and the strategy asks < `engine_off_power_w`, after the      |
  |          |     | engine ran `engine_min_on_s`, and SOC >= `soc_force_on`             |
  | hybrid   | on  | electric and the strategy asks >= `engine_on_power_w` after the     |
  |          |     | engine was off `engine_min_off_s`; or at once when SOC < soc_force_on |
  | braking  | either | the brake demand is on and the car moves (shown over the two above; |
  |          |     | the engine keeps its on/off state, the strategy sets its power)     |

  The gap between the on and off thresholds and the minimum times are the hysteresis that
  keeps the engine from chattering on and off.
"""

from __future__ import annotations

from dataclasses import dataclass

from typing import Callable

from ..errors import ParameterError
from ..kernel import RecordSpec, TableBank, field_property, kernel_function, locate1, lookup1, value_at1
from ..maps import Table1D
from ..operating_line import OperatingLine
from ..paramspec import require_increasing, require_same_length, spec
from ..signals import (COMMAND, DIAGNOSTICS, ControlCommand, DriverOutput, EngineReason, Mode,
                       PlantMeasurement)
from ..strategies import StrategyContext, build_strategy, get as get_strategy, names as strategy_names
from ..strategies.base import STRATEGY_INPUTS
from ..strategies.kernels import PYTHON_STRATEGY, STRATEGY_RECORDS, builtin_apu_power_w, strategy_code, strategy_records
from ..units import KMH_PER_MPS
from .battery import BATTERY_CONSTANTS, BATTERY_STATE, Battery
from .engine import is_firing
from .motor import MOTOR_CONSTANTS, Motor, motor_electrical_power_w
from .vehicle import motor_torque_for_wheel_force_nm, wheel_force_n


@dataclass(frozen=True)
class ControllerParams:
    step_s: float = spec(0.01, "s", "control period", gt=0, le=1)
    strategy: str = spec("fuzzy", "-", "energy-management strategy", choices=strategy_names)
    regen_speed_kmh: tuple[float, ...] = spec((0.0, 16.1, 96.6, 300.0), "km/h", "speeds of the regen-share table", ge=0, le=1000, live=True)
    regen_fraction: tuple[float, ...] = spec((0.0, 0.5, 0.8, 0.8), "-", "regenerative share alpha(v) of the brake demand", ge=0,
                                             le=1, live=True, axis="regen_speed_kmh")
    regen_soc_max: float = spec(0.95, "-", "no regeneration above this SOC", gt=0, le=1, live=True, search=(0.5, 1.0),
                                label="no regen above SOC")
    apu_power_max_w: float = spec(38000.0, "W", "electrical APU power limit", gt=0, le=1e6, live=True, search=(5000.0, 38000.0),
                                  label="APU limit")
    engine_on_power_w: float = spec(3000.0, "W", "APU request that starts the engine", ge=0, le=1e6, live=True)
    engine_off_power_w: float = spec(1500.0, "W", "APU request below which the engine may stop", ge=0, le=1e6, live=True)
    engine_min_on_s: float = spec(10.0, "s", "minimum time the engine runs once started", ge=0, le=3600, live=True)
    engine_min_off_s: float = spec(5.0, "s", "minimum time the engine stays off once stopped", ge=0, le=3600, live=True)
    soc_force_on: float = spec(0.3, "-", "below this SOC the engine runs whatever the strategy says", ge=0, lt=1, live=True)

    def check(self, section: str) -> None:
        require_same_length(f"{section}.regen_fraction", self.regen_fraction, self.regen_speed_kmh, "regen_speed_kmh")
        require_increasing(f"{section}.regen_speed_kmh", self.regen_speed_kmh)
        if len(self.regen_speed_kmh) < 2:
            raise ParameterError(f"{section}.regen_speed_kmh", "needs at least 2 points")
        if self.regen_speed_kmh[0] != 0.0 or self.regen_fraction[0] != 0.0:
            raise ParameterError(f"{section}.regen_fraction", "the table must start at 0 km/h with share 0 (no regen at standstill)")
        if self.engine_off_power_w > self.engine_on_power_w:
            raise ParameterError(f"{section}.engine_off_power_w", f"must not exceed engine_on_power_w ({self.engine_on_power_w})")


CONTROLLER_STATE = RecordSpec("ControllerState", ("engine_on", "on_since_s", "off_since_s"))
# regen_share: offset of alpha(v) over m/s; line_speed, line_torque: the operating line over APU power
CONTROLLER_CONSTANTS = RecordSpec("ControllerConstants", (
    "step_s", "regen_soc_max", "apu_power_max_w", "engine_on_power_w", "engine_off_power_w", "engine_min_on_s",
    "engine_min_off_s", "soc_force_on", "brake_force_max_n", "wheel_radius_m", "overall_ratio", "gear_efficiency",
    "accessory_power_w", "regen_share", "line_speed", "line_torque", "strategy_code"))
_ELECTRIC, _HYBRID, _BRAKING = int(Mode.ELECTRIC), int(Mode.HYBRID), int(Mode.BRAKING)
_NO_REASON, _DEMAND, _MIN_ON_TIME, _LOW_SOC = (int(EngineReason.NONE), int(EngineReason.DEMAND),
                                               int(EngineReason.MIN_ON_TIME), int(EngineReason.LOW_SOC))


@kernel_function
def controller_demand(s, k, motor_k, tables, pedals, m, cmd, diag, u, time_s):
    """Pedals to motor torque and friction brake (the braking split), the DC-bus power
    demand, and the strategy's inputs `u`."""
    speed = m.vehicle_speed_mps
    w_mot = m.motor_speed_radps
    brake_force = pedals.brake_pedal * k.brake_force_max_n
    if brake_force > 0.0:
        share = lookup1(tables, int(k.regen_share), speed) if m.soc < k.regen_soc_max else 0.0
        regen_req_n = share * brake_force
        # generating, as a magnitude
        torque = -motor_torque_for_wheel_force_nm(-regen_req_n, k.overall_ratio, k.wheel_radius_m, k.gear_efficiency)
        if torque > -m.motor_torque_min_nm:
            torque = -m.motor_torque_min_nm
        absorb_w = m.battery_charge_limit_w - m.apu_power_w + k.accessory_power_w
        if w_mot > 0.0 and torque * w_mot > absorb_w:
            torque = (absorb_w if absorb_w > 0.0 else 0.0) / w_mot
        motor_torque = -torque
        regen_force = -wheel_force_n(-torque, k.overall_ratio, k.wheel_radius_m, k.gear_efficiency)
        cmd.friction_brake_force_cmd_n = brake_force - regen_force
        diag.regen_brake_force_request_n = regen_req_n
        diag.demand_torque_nm = -brake_force * k.wheel_radius_m
    else:
        motor_torque = pedals.accel_pedal * m.motor_torque_max_nm
        cmd.friction_brake_force_cmd_n = 0.0
        diag.regen_brake_force_request_n = 0.0
        diag.demand_torque_nm = wheel_force_n(motor_torque, k.overall_ratio, k.wheel_radius_m, k.gear_efficiency) * k.wheel_radius_m
    cmd.motor_torque_cmd_nm = motor_torque
    if motor_torque or w_mot:
        demand = motor_electrical_power_w(motor_k, tables, w_mot, motor_torque) + k.accessory_power_w
    else:
        demand = k.accessory_power_w
    diag.demand_power_w = demand
    u.time_s, u.dt_s, u.soc, u.demand_power_w, u.vehicle_speed_mps = time_s, k.step_s, m.soc, demand, speed
    u.apu_power_max_w = k.apu_power_max_w
    u.battery_discharge_limit_w, u.battery_charge_limit_w = m.battery_discharge_limit_w, m.battery_charge_limit_w
    u.apu_power_w, u.engine_running = m.apu_power_w, is_firing(int(m.engine_state))
    u.battery_temperature_c, u.engine_coolant_c, u.ambient_c = m.battery_temperature_c, m.engine_coolant_c, m.ambient_c


@kernel_function
def switch_engine(s, k, diag, time_s, request_w, soc):
    """The hysteresis of the working-mode table (module docstring)."""
    if s.engine_on:
        if soc < k.soc_force_on:
            diag.engine_reason = _LOW_SOC
        elif request_w >= k.engine_off_power_w:
            diag.engine_reason = _DEMAND
        elif time_s - s.on_since_s < k.engine_min_on_s:
            diag.engine_reason = _MIN_ON_TIME
        else:
            s.engine_on = 0.0
            diag.engine_reason = _NO_REASON
            s.off_since_s = time_s
    elif soc < k.soc_force_on or (request_w >= k.engine_on_power_w and time_s - s.off_since_s >= k.engine_min_off_s):
        s.engine_on = 1.0
        diag.engine_reason = _LOW_SOC if soc < k.soc_force_on else _DEMAND
        s.on_since_s = time_s


@kernel_function
def controller_decide(s, k, tables, pedals, m, cmd, diag, apu_request_w, time_s):
    """The strategy's APU request clamped to the APU's limit, the engine switched on or off,
    its operating point on the best-efficiency line, and the working mode."""
    top = k.apu_power_max_w
    apu = 0.0 if apu_request_w < 0.0 else top if apu_request_w > top else apu_request_w
    diag.apu_power_request_w = apu
    switch_engine(s, k, diag, time_s, apu, m.soc)
    cmd.engine_on = s.engine_on
    if s.engine_on:
        cmd.apu_power_cmd_w = apu
        i, f = locate1(tables, int(k.line_speed), apu)
        cmd.engine_speed_cmd_radps = value_at1(tables, int(k.line_speed), i, f)
        cmd.engine_torque_cmd_nm = value_at1(tables, int(k.line_torque), i, f)
    else:
        cmd.apu_power_cmd_w = 0.0
        cmd.engine_speed_cmd_radps, cmd.engine_torque_cmd_nm = 0.0, 0.0
    braking = pedals.brake_pedal * k.brake_force_max_n > 0.0 and m.vehicle_speed_mps > 0.0
    diag.mode = _BRAKING if braking else _HYBRID if s.engine_on else _ELECTRIC


@kernel_function
def controller_update(control, cmd, tables, time_s):
    """One control step with a built-in strategy, on the control group's records
    (`VehicleController.kernel_records`): demand, the strategy's answer, decision."""
    s, k, pedals, m, diag = (control.controller, control.controller_constants, control.pedals, control.measurement,
                             control.diagnostics)
    controller_demand(s, k, control.motor_model_constants, tables, pedals, m, cmd, diag, control.strategy_inputs, time_s)
    apu = builtin_apu_power_w(int(k.strategy_code), control, tables)
    controller_decide(s, k, tables, pedals, m, cmd, diag, apu, time_s)


# the controller's members of the kernel's control group (beside the pedals and the
# measurement it reads), and the built-in strategies' records
CONTROLLER_RECORDS = {"controller": CONTROLLER_STATE, "controller_constants": CONTROLLER_CONSTANTS,
                      "motor_model_constants": MOTOR_CONSTANTS, "battery_model": BATTERY_STATE,
                      "battery_model_constants": BATTERY_CONSTANTS, "diagnostics": DIAGNOSTICS,
                      "strategy_inputs": STRATEGY_INPUTS, **STRATEGY_RECORDS}


class VehicleController:
    """The built-in controller (a `signals.Controller`), built from a whole parameter set.
    Its state, constants and tables are kernel records (`sim_core.kernel`); `compiled` makes
    them for the compiled kernel."""

    def __init__(self, params, compiled: bool = False, strategy=None):
        """`strategy`: a strategy object to use instead of the one `params` names (a replayed
        schedule, say): compiled in when it has a built-in kernel and can `place` its tables
        and records in this controller, else called in Python."""
        self.compiled = compiled
        self.bank = TableBank()  # the controller's own tables (never the plant's)
        self.motor_model = Motor(params.motor, params.map_data("motor"), compiled, self.bank)
        self.line = OperatingLine.from_params(params)
        self.battery_model = Battery(params.battery, 0.5, params.map_data("battery"), compiled, self.bank)
        self.s = CONTROLLER_STATE.new(compiled, on_since_s=-1e9, off_since_s=-1e9)
        self.k = CONTROLLER_CONSTANTS.new(compiled)
        self.k.line_speed = self.line.speed.add_to(self.bank)
        self.k.line_torque = self.line.torque.add_to(self.bank)
        self.cmd = COMMAND.new(compiled)
        self.diagnostics = DIAGNOSTICS.new(compiled)
        self.inputs = STRATEGY_INPUTS.new(compiled)
        self._regen_table = None
        self._strategy_tables: list[int] = []
        self.configure(params)
        self._use_strategy(*(self._build_strategy(params) if strategy is None else self._adopt(strategy)))

    def _build_strategy(self, params) -> tuple:
        """(the strategy `params` name, the offsets of the tables it added to the bank, its
        compiled kernel or None)."""
        name = params.controller.strategy
        with self.bank.collecting() as tables:
            strategy = build_strategy(name, StrategyContext(params, self.line, self.battery_model, self.bank, self.compiled))
        return strategy, tables, get_strategy(name).kernel

    def _adopt(self, strategy) -> tuple:
        """`_build_strategy` for a strategy object given to this controller."""
        kernel = getattr(strategy, "kernel", None)
        if kernel is None or not hasattr(strategy, "place"):
            return strategy, [], None
        with self.bank.collecting() as tables:
            strategy = strategy.place(self.bank, self.compiled)
        return strategy, tables, kernel

    def _use_strategy(self, strategy, tables: list[int], kernel) -> None:
        """Drive with `strategy` from now on (compiled in when `kernel` is a built-in strategy's);
        the tables of the one it replaces are released."""
        self.bank.release(self._strategy_tables)
        self.strategy, self._strategy_tables, self.strategy_kernel = strategy, tables, kernel
        self.k.strategy_code = strategy_code(kernel)

    @property
    def builtin_strategy(self) -> bool:
        """Whether the compiled controller can run the strategy (else it is called in Python)."""
        return self.k.strategy_code != PYTHON_STRATEGY

    def kernel_records(self) -> dict:
        """Its records as members of the kernel's control group (`CONTROLLER_RECORDS`)."""
        own = {"controller": self.s, "controller_constants": self.k, "motor_model_constants": self.motor_model.k,
               "battery_model": self.battery_model.s, "battery_model_constants": self.battery_model.k,
               "diagnostics": self.diagnostics, "strategy_inputs": self.inputs}
        return own | (strategy_records(self.strategy, self.strategy_kernel) if self.builtin_strategy else {})

    step_s = field_property("k", "step_s")

    engine_on = field_property("s", "engine_on", bool)

    @property
    def tables(self):
        return self.bank.values

    def configure(self, params) -> None:
        """Apply parameters (also live, between control steps)."""
        p, v, k = params.controller, params.vehicle, self.k
        self.params = params
        self.p = p
        for name in ("step_s", "regen_soc_max", "engine_on_power_w", "engine_off_power_w", "engine_min_on_s",
                     "engine_min_off_s", "soc_force_on"):
            setattr(k, name, getattr(p, name))
        k.apu_power_max_w = min(p.apu_power_max_w, self.line.power_max_w)
        k.brake_force_max_n, k.wheel_radius_m, k.gear_efficiency = v.brake_force_max_n, v.wheel_radius_m, v.gear_efficiency
        k.overall_ratio = v.gear_ratio * v.final_drive_ratio
        k.accessory_power_w = v.accessory_power_w
        regen = (tuple(p.regen_speed_kmh), tuple(p.regen_fraction))
        if regen != self._regen_table:  # a new table (its length may differ) takes the old one's place if it can
            if self._regen_table is not None:
                self.bank.release([int(k.regen_share)])
            self._regen_table = regen
            k.regen_share = Table1D([s / KMH_PER_MPS for s in p.regen_speed_kmh], p.regen_fraction,
                                    name="controller.regen").add_to(self.bank)

    def prepare_params(self, new, sections: set[str]) -> Callable[[], None]:
        """The slow part of a live parameter change now (a strategy that cannot retune, such
        as the fuzzy surface, is rebuilt here); returns the quick part, to call between steps."""
        section = get_strategy(new.controller.strategy).section
        strategy_changed = bool(section) and section in sections
        retune = getattr(self.strategy, "retune", None)
        rebuilt = self._build_strategy(new) if strategy_changed and retune is None else None  # (strategy, tables, kernel)

        def apply() -> None:
            if "battery" in sections:
                self.battery_model.configure(new.battery)
            self.configure(new)
            if rebuilt is not None:
                self._use_strategy(*rebuilt)
            elif strategy_changed:
                retune(getattr(new, section))

        return apply

    def update(self, time_s: float, pedals: DriverOutput, m: PlantMeasurement) -> ControlCommand:
        u = self.inputs
        controller_demand(self.s, self.k, self.motor_model.k, self.tables, pedals, m, self.cmd, self.diagnostics, u, time_s)
        apu = self.strategy.apu_power_w(u)
        controller_decide(self.s, self.k, self.tables, pedals, m, self.cmd, self.diagnostics, apu, time_s)
        return self.cmd

    def reset(self) -> None:
        self.s.engine_on = 0.0
        self.diagnostics.engine_reason = _NO_REASON
        self.s.on_since_s = self.s.off_since_s = -1e9
        self.strategy.reset()

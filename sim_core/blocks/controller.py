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
from ..maps import Table1D
from ..paramspec import require_increasing, require_same_length, spec
from ..signals import (ControlCommand, ControlDiagnostics, DriverOutput, EngineReason, EngineState, Mode,
                       PlantMeasurement)
from ..operating_line import OperatingLine
from ..strategies import StrategyContext, StrategyInputs, build_strategy, get as get_strategy, names as strategy_names
from ..units import KMH_PER_MPS
from .battery import Battery
from .motor import Motor
from .vehicle import motor_torque_for_wheel_force_nm, wheel_force_n


@dataclass(frozen=True)
class ControllerParams:
    step_s: float = spec(0.01, "s", "control period", gt=0, le=1)
    strategy: str = spec("fuzzy", "-", "energy-management strategy", choices=strategy_names)
    regen_speed_kmh: tuple[float, ...] = spec((0.0, 16.1, 96.6, 300.0), "km/h", "speeds of the regen-share table", ge=0, le=1000, live=True)
    regen_fraction: tuple[float, ...] = spec((0.0, 0.5, 0.8, 0.8), "-", "regenerative share alpha(v) of the brake demand", ge=0, le=1, live=True)
    regen_soc_max: float = spec(0.95, "-", "no regeneration above this SOC", gt=0, le=1, live=True)
    apu_power_max_w: float = spec(38000.0, "W", "electrical APU power limit", gt=0, le=1e6, live=True)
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


class VehicleController:
    """The built-in controller (a `signals.Controller`), built from a whole parameter set."""

    __slots__ = ("params", "p", "vehicle", "motor_model", "line", "battery_model", "strategy", "regen_share",
                 "cmd", "diagnostics", "inputs", "engine_on", "on_since_s", "off_since_s", "accessory_power_w",
                 "step_s", "gearing")

    def __init__(self, params):
        self.params = params
        self.motor_model = Motor(params.motor, params.map_data("motor"))
        self.line = OperatingLine.from_params(params)
        self.battery_model = Battery(params.battery, 0.5, params.map_data("battery"))
        self.strategy = self._build_strategy(params)
        self.configure(params)
        self.cmd = ControlCommand()
        self.diagnostics = ControlDiagnostics()
        self.inputs = StrategyInputs()
        self.engine_on = False
        self.on_since_s = self.off_since_s = -1e9

    def _build_strategy(self, params):
        return build_strategy(params.controller.strategy, StrategyContext(params, self.line, self.battery_model))

    def configure(self, params) -> None:
        """Apply parameters (also live, between control steps)."""
        p = params.controller
        self.params = params
        self.p = p
        self.step_s = p.step_s
        self.vehicle = v = params.vehicle
        self.gearing = (v.gear_ratio * v.final_drive_ratio, v.wheel_radius_m, v.gear_efficiency)
        self.accessory_power_w = params.vehicle.accessory_power_w
        self.regen_share = Table1D([v / KMH_PER_MPS for v in p.regen_speed_kmh], p.regen_fraction, name="controller.regen")

    def prepare_params(self, new, sections: set[str]) -> Callable[[], None]:
        """The slow part of a live parameter change now (a strategy that cannot retune, such
        as the fuzzy surface, is rebuilt here); returns the quick part, to call between steps."""
        section = get_strategy(new.controller.strategy).section
        strategy_changed = bool(section) and section in sections
        retune = getattr(self.strategy, "retune", None)
        rebuilt = self._build_strategy(new) if strategy_changed and retune is None else None

        def apply() -> None:
            if "battery" in sections:
                self.battery_model.configure(new.battery)
            self.configure(new)
            if rebuilt is not None:
                self.strategy = rebuilt
            elif strategy_changed:
                retune(getattr(new, section))

        return apply

    def update(self, time_s: float, pedals: DriverOutput, m: PlantMeasurement) -> ControlCommand:
        p, cmd, diag = self.p, self.cmd, self.diagnostics
        speed = m.veh_spd_mps
        w_mot = m.mot_spd_radps
        brake_force = pedals.brake_pedal * self.vehicle.brake_force_max_n
        if brake_force > 0.0:
            share = self.regen_share(speed) if m.batt_soc < p.regen_soc_max else 0.0
            regen_req_n = share * brake_force
            torque = -motor_torque_for_wheel_force_nm(-regen_req_n, *self.gearing)  # generating, as a magnitude
            if torque > -m.mot_trq_min_nm:
                torque = -m.mot_trq_min_nm
            absorb_w = m.batt_pwr_chg_max_w - m.gen_pwr_w + self.accessory_power_w
            if w_mot > 0.0 and torque * w_mot > absorb_w:
                torque = max(0.0, absorb_w) / w_mot
            motor_torque = -torque
            regen_force = -wheel_force_n(-torque, *self.gearing)
            cmd.brk_frc_cmd_n = brake_force - regen_force
            diag.regen_frc_req_n = regen_req_n
            diag.dem_trq_nm = -brake_force * self.vehicle.wheel_radius_m
        else:
            motor_torque = pedals.accel_pedal * m.mot_trq_max_nm
            cmd.brk_frc_cmd_n = 0.0
            diag.regen_frc_req_n = 0.0
            diag.dem_trq_nm = wheel_force_n(motor_torque, *self.gearing) * self.vehicle.wheel_radius_m
        cmd.mot_trq_cmd_nm = motor_torque
        demand = (self.motor_model.electrical_power_at(w_mot, motor_torque) + self.accessory_power_w
                  if (motor_torque or w_mot) else self.accessory_power_w)
        diag.dem_pwr_w = demand

        u = self.inputs
        u.time_s, u.dt_s, u.soc, u.demand_power_w, u.speed_mps = time_s, p.step_s, m.batt_soc, demand, speed
        u.apu_power_max_w = min(p.apu_power_max_w, self.line.power_max_w)
        u.batt_pwr_dis_max_w, u.batt_pwr_chg_max_w = m.batt_pwr_dis_max_w, m.batt_pwr_chg_max_w
        u.apu_power_w, u.engine_running = m.gen_pwr_w, m.eng_state in (EngineState.ON, EngineState.IDLE)
        apu = self.strategy.apu_power_w(u)
        apu = 0.0 if apu < 0.0 else u.apu_power_max_w if apu > u.apu_power_max_w else apu
        diag.apu_pwr_req_w = apu
        self._switch_engine(time_s, apu, m.batt_soc)
        cmd.eng_on = self.engine_on
        cmd.apu_pwr_cmd_w = apu if self.engine_on else 0.0
        if cmd.eng_on:
            cmd.gen_spd_cmd_radps, cmd.eng_trq_cmd_nm = self.line.point(cmd.apu_pwr_cmd_w)
        else:
            cmd.gen_spd_cmd_radps, cmd.eng_trq_cmd_nm = 0.0, 0.0
        diag.mode = Mode.BRAKING if brake_force > 0.0 and speed > 0.0 else Mode.HYBRID if cmd.eng_on else Mode.ELECTRIC
        return cmd

    def _switch_engine(self, time_s: float, request_w: float, soc: float) -> None:
        """The hysteresis of the working-mode table above."""
        p, diag = self.p, self.diagnostics
        if self.engine_on:
            if soc < p.soc_force_on:
                diag.engine_reason = EngineReason.LOW_SOC
            elif request_w >= p.engine_off_power_w:
                diag.engine_reason = EngineReason.DEMAND
            elif time_s - self.on_since_s < p.engine_min_on_s:
                diag.engine_reason = EngineReason.MIN_ON_TIME
            else:
                self.engine_on = False
                diag.engine_reason = EngineReason.NONE
                self.off_since_s = time_s
        elif soc < p.soc_force_on or (request_w >= p.engine_on_power_w and time_s - self.off_since_s >= p.engine_min_off_s):
            self.engine_on = True
            diag.engine_reason = EngineReason.LOW_SOC if soc < p.soc_force_on else EngineReason.DEMAND
            self.on_since_s = time_s

    def reset(self) -> None:
        self.engine_on = False
        self.diagnostics.engine_reason = EngineReason.NONE
        self.on_since_s = self.off_since_s = -1e9
        self.strategy.reset()

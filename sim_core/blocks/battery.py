"""Battery pack, internal-resistance (Rint) model.

Effects modelled: open-circuit voltage and internal resistance as 2-D maps over (SOC,
temperature), separate resistances for charge and discharge; terminal current from the
power demand; discharge power limited by the minimum terminal voltage (and the matched-load
point Voc/2), charge power by the maximum terminal voltage; coulombic efficiency on charge;
SOC by charge counting; the pack's temperature as a lumped thermal mass heated by the ohmic
and coulombic losses and cooled to the air by natural convection, or by a fan above a set
temperature (ADVISOR's `ess_therm`; `blocks.thermal`). Voc and both resistances follow the
temperature through their 2-D maps, and so do the power limits.

Source: the Rint model as in ADVISOR's `ess_rint` and Guzzella & Sciarretta, *Vehicle
Propulsion Systems*, 3rd ed., sec. 4.5: P = Voc I - R I^2 (positive = discharge), so
I = (Voc - sqrt(Voc^2 - 4 R P)) / (2 R);  dSOC/dt = -I_eff / (3600 Q),
I_eff = I when discharging and eta_c I when charging.

The default maps come from a parametric model calibrated to a 12 V lead-acid module:
Voc between its empty and full voltages, a straight line plus a parabolic bow at mid SOC;
discharge resistance rising exponentially towards empty, charge resistance towards full; both scaled with temperature by an Arrhenius
factor exp(B (1/T - 1/T_ref)). Measured maps load from a file (`map_file`).

The default pack's thermal figures are ADVISOR's ESS_PB25 module (11 kg, c_p 660 J/(kg K):
7.26 kJ/K a module, 181.5 kJ/K for the pack; the fan on above `ess_set_tmp` 35 C). Its
conductances are estimates for the module's 0.145 m^2 case (166 x 175 x 125 mm): free
convection h about 5 W/(m^2 K), the fan's air about 20 W/(m^2 K) (Incropera & DeWitt, table
1.1: free convection of gases 2-25, forced 25-250), so 0.73 and 2.9 W/K a module.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

from ..errors import ParameterError
from ..kernel import RecordSpec, field_property, kernel_function, locate2, value_at2
from ..maps import Table2D
from ..paramspec import spec
from .block import Block
from ..units import KELVIN_AT_0C
from .thermal import heat_to_air_w, lumped_temperature_after


@dataclass(frozen=True)
class BatteryParams:
    module_count: int = spec(25, "-", "modules in series", gt=0, le=1000)
    capacity_ah: float = spec(25.0, "Ah", "rated capacity", gt=0, le=2000)
    coulombic_efficiency: float = spec(0.9, "-", "share of the charging current that is stored", gt=0, le=1)
    ocv_empty_v_per_module: float = spec(11.70, "V", "open-circuit voltage of one module at SOC 0", gt=0, le=1000)
    ocv_full_v_per_module: float = spec(12.89, "V", "open-circuit voltage of one module at SOC 1", gt=0, le=1000)
    ocv_bow_v_per_module: float = spec(0.075, "V", "rise of Voc above the straight line at SOC 0.5", ge=0, le=100)
    r_discharge_ohm_per_module: float = spec(0.0118, "ohm", "discharge resistance per module at high SOC and 25 C", gt=0, le=10)
    r_discharge_low_soc_ohm_per_module: float = spec(0.030, "ohm", "extra discharge resistance towards SOC 0", ge=0, le=10)
    r_discharge_low_soc_width: float = spec(0.25, "-", "SOC width of the discharge-resistance rise towards empty", gt=0, le=1)
    r_charge_ohm_per_module: float = spec(0.026, "ohm", "charge resistance per module at mid SOC and 25 C", gt=0, le=10)
    r_charge_full_ohm_per_module: float = spec(0.021, "ohm", "extra charge resistance towards SOC 1", ge=0, le=10)
    r_charge_full_width: float = spec(0.07, "-", "SOC width of the charge-resistance rise towards full", gt=0, le=1)
    resistance_activation_k: float = spec(1500.0, "K", "Arrhenius constant B of the resistance-temperature law", ge=0, le=20000)
    voltage_min_v_per_module: float = spec(9.5, "V", "minimum terminal voltage per module", gt=0, le=1000)
    voltage_max_v_per_module: float = spec(16.5, "V", "maximum terminal voltage per module", gt=0, le=1000)
    temperature_c: float = spec(25.0, "degC", "pack temperature at a warm start (tunable live: sets the pack's temperature now)",
                                ge=-40, le=70, live=True, search=(-20.0, 50.0), label="battery temperature")
    heat_capacity_j_per_k_per_module: float = spec(7260.0, "J/K", "heat capacity of one module (mass times c_p)", gt=0, le=1e6)
    conductance_natural_w_per_k_per_module: float = spec(0.73, "W/K", "heat conductance of one module to the air, fan off",
                                                         ge=0, le=1000)
    conductance_fan_w_per_k_per_module: float = spec(2.9, "W/K", "heat conductance of one module to the air, fan on",
                                                     ge=0, le=1000)
    fan_on_c: float = spec(35.0, "degC", "pack temperature above which the cooling fan runs", ge=-40, le=100)
    fan_hysteresis_k: float = spec(2.0, "K", "the fan stops this far below fan_on_c", ge=0, le=50)
    fan_power_w: float = spec(25.0, "W", "electrical power of the running fan (a load on the bus, with the accessories)",
                              ge=0, le=10000)
    map_file: str = spec("", "path", "optional measured maps (JSON: soc, temperature_c, ocv_v, r_discharge_ohm, r_charge_ohm per module)")

    def check(self, section: str) -> None:
        if self.ocv_full_v_per_module <= self.ocv_empty_v_per_module:
            raise ParameterError(f"{section}.ocv_full_v_per_module", "must exceed ocv_empty_v_per_module")
        if self.voltage_min_v_per_module >= self.ocv_empty_v_per_module:
            raise ParameterError(f"{section}.voltage_min_v_per_module", "must be below the open-circuit voltage at SOC 0")
        if self.voltage_max_v_per_module <= self.ocv_full_v_per_module:
            raise ParameterError(f"{section}.voltage_max_v_per_module", "must exceed the open-circuit voltage at SOC 1")


MAP_SOC = tuple(i / 20 for i in range(21))
# every 5 K over the temperatures a pack may have (battery.temperature_c's bounds): the pack's
# temperature is a state, looked up every plant step, and an evenly spaced axis is located
# arithmetically (`kernel.locate`); 25 C, where the resistances are given, is a grid point
MAP_TEMPERATURES_C = tuple(-40.0 + 5.0 * i for i in range(23))


def arrhenius_factor(p: BatteryParams, temperature_c: float) -> float:
    """exp(B (1/T - 1/T_ref)), T_ref = 25 C: resistance grows as the pack gets colder."""
    return math.exp(p.resistance_activation_k * (1.0 / (temperature_c + KELVIN_AT_0C) - 1.0 / (25.0 + KELVIN_AT_0C)))


@functools.lru_cache(maxsize=16)
def module_maps(p: BatteryParams) -> dict:
    """Per-module Voc and resistance maps over (SOC, temperature) from the parametric model
    (kept for the parameters, which are frozen; read only)."""
    ocv = [[p.ocv_empty_v_per_module + s * (p.ocv_full_v_per_module - p.ocv_empty_v_per_module)
             + 4.0 * p.ocv_bow_v_per_module * s * (1.0 - s) for _ in MAP_TEMPERATURES_C] for s in MAP_SOC]
    r_dis = [[(p.r_discharge_ohm_per_module + p.r_discharge_low_soc_ohm_per_module * math.exp(-s / p.r_discharge_low_soc_width))
              * arrhenius_factor(p, t) for t in MAP_TEMPERATURES_C] for s in MAP_SOC]
    r_chg = [[(p.r_charge_ohm_per_module + p.r_charge_full_ohm_per_module * math.exp((s - 1.0) / p.r_charge_full_width))
              * arrhenius_factor(p, t) for t in MAP_TEMPERATURES_C] for s in MAP_SOC]
    return {"soc": list(MAP_SOC), "temperature_c": list(MAP_TEMPERATURES_C),
            "ocv_v": ocv, "r_discharge_ohm": r_dis, "r_charge_ohm": r_chg}


@kernel_function
def rint_current_a(ocv_v: float, resistance_ohm: float, power_w: float) -> float:
    """Terminal current for a terminal power: root of R I^2 - Voc I + P = 0 nearer zero;
    NaN beyond the matched-load maximum Voc^2 / (4 R), where no current delivers P."""
    disc = ocv_v * ocv_v - 4.0 * resistance_ohm * power_w
    if disc < 0.0:
        return math.nan
    return (ocv_v - math.sqrt(disc)) / (2.0 * resistance_ohm)


@kernel_function
def chemical_power_w(ocv_v: float, current_a: float, coulombic_efficiency: float) -> float:
    """Power drawn from (> 0) or stored in (< 0) the chemistry: Voc I, times eta_c on charge."""
    return ocv_v * current_a * (1.0 if current_a >= 0.0 else coulombic_efficiency)


@kernel_function
def stored_current_a(current_a: float, coulombic_efficiency: float) -> float:
    """The current that changes the stored charge: all of a discharge current, eta_c of a
    charge current (ADVISOR's ess_coulombic_eff)."""
    return current_a if current_a >= 0.0 else current_a * coulombic_efficiency


@kernel_function
def soc_after(soc: float, stored_current_a: float, dt_s: float, capacity_c: float) -> float:
    """Charge counting: SOC - I_stored dt / Q (Q in coulombs)."""
    return soc - stored_current_a * dt_s / capacity_c


@kernel_function
def discharge_power_limit_w(ocv_v: float, r_ohm: float, v_min_v: float) -> float:
    """P at the terminal voltage floor max(V_min, Voc/2): V (Voc - V) / R."""
    v = max(v_min_v, 0.5 * ocv_v)
    return v * (ocv_v - v) / r_ohm


@kernel_function
def charge_power_limit_w(ocv_v: float, r_ohm: float, v_max_v: float) -> float:
    """Charging power (>= 0) that brings the terminal voltage to V_max: V_max (V_max - Voc) / R."""
    return v_max_v * (v_max_v - ocv_v) / r_ohm


def check_soc(value, name: str = "soc0") -> float:
    """The one rule for a state of charge given from outside: a finite number in [0, 1]."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and 0.0 <= value <= 1.0):
        raise ParameterError(name, f"must be a state of charge in [0, 1], got {value!r}")
    return float(value)


BATTERY_STATE = RecordSpec("BatteryState", (
    "soc", "current_a", "voltage_v", "power_w", "ocv_v", "r_discharge_ohm", "r_charge_ohm",
    "discharge_limit_w", "charge_limit_w", "terminal_j", "chemical_j", "ohmic_loss_j", "coulombic_loss_j",
    "temperature_c", "fan_on", "heat_to_air_j"))
# ocv, r_discharge and r_charge: offsets of the pack's maps over (SOC, temperature), sharing their axes
BATTERY_CONSTANTS = RecordSpec("BatteryConstants", ("capacity_c", "v_min_v", "v_max_v", "coulombic_efficiency",
                                                    "ocv", "r_discharge", "r_charge", "heat_capacity_j_per_k",
                                                    "conductance_natural_w_per_k", "conductance_fan_w_per_k",
                                                    "fan_on_c", "fan_off_c", "fan_power_w", "ambient_c"))


@kernel_function
def battery_state_maps(s, k, tables):
    """Voc and both resistances at the present SOC and temperature (one location on the
    shared axes serves all three maps)."""
    cell, ny, fx, fy = locate2(tables, int(k.ocv), s.soc, s.temperature_c)
    s.ocv_v = value_at2(tables, int(k.ocv), cell, ny, fx, fy)
    s.r_discharge_ohm = value_at2(tables, int(k.r_discharge), cell, ny, fx, fy)
    s.r_charge_ohm = value_at2(tables, int(k.r_charge), cell, ny, fx, fy)


@kernel_function
def battery_refresh_limits(s, k):
    """Publish the discharge and charge power limits, as a BMS does at its own rate."""
    s.discharge_limit_w = discharge_power_limit_w(s.ocv_v, s.r_discharge_ohm, k.v_min_v) if s.soc > 0.0 else 0.0
    s.charge_limit_w = charge_power_limit_w(s.ocv_v, s.r_charge_ohm, k.v_max_v) if s.soc < 1.0 else 0.0
    if s.current_a == 0.0:
        s.voltage_v = s.ocv_v


@kernel_function
def battery_fan_power_w(s, k):
    """What the pack's cooling fan draws from the bus now."""
    return k.fan_power_w if s.fan_on else 0.0


@kernel_function
def battery_heat_step(s, k, loss_w, dt_s):
    """The pack's temperature over one step (ADVISOR ess_therm, lumped): C dT/dt = Q_loss -
    G (T - T_air), G the fan's while it runs (on above fan_on_c, off below fan_off_c), natural
    convection's otherwise; books the heat that left."""
    if s.temperature_c > k.fan_on_c:
        s.fan_on = 1.0
    elif s.temperature_c < k.fan_off_c:
        s.fan_on = 0.0
    g = k.conductance_fan_w_per_k if s.fan_on else k.conductance_natural_w_per_k
    to_air_w = heat_to_air_w(g, s.temperature_c, k.ambient_c)
    s.heat_to_air_j += to_air_w * dt_s
    s.temperature_c = lumped_temperature_after(s.temperature_c, loss_w - to_air_w, k.heat_capacity_j_per_k, dt_s)


@kernel_function
def battery_step(s, k, tables, power_w, dt_s):
    """One step at a terminal power (> 0 discharge): Rint current, charge counting, heat, books.
    Returns False (and changes nothing) when no current delivers the power."""
    ocv = s.ocv_v
    r = s.r_discharge_ohm if power_w >= 0.0 else s.r_charge_ohm
    current = rint_current_a(ocv, r, power_w)
    if current != current:
        return False
    eta = k.coulombic_efficiency
    soc = soc_after(s.soc, stored_current_a(current, eta), dt_s, k.capacity_c)
    s.soc = 0.0 if soc < 0.0 else 1.0 if soc > 1.0 else soc
    s.current_a = current
    s.power_w = power_w
    s.voltage_v = ocv - r * current
    s.terminal_j += power_w * dt_s
    s.chemical_j += chemical_power_w(ocv, current, eta) * dt_s
    loss_w = r * current * current
    s.ohmic_loss_j += loss_w * dt_s
    if current < 0.0:
        coulombic_w = -ocv * current * (1.0 - eta)
        s.coulombic_loss_j += coulombic_w * dt_s
        loss_w += coulombic_w
    battery_heat_step(s, k, loss_w, dt_s)
    battery_state_maps(s, k, tables)
    return True


class Battery(Block):
    """Inputs: terminal power demand (W, positive = discharge), the air's temperature.
    Outputs: current, voltage, SOC, the power limits (refreshed by `refresh_limits`), the
    pack's temperature and energy accumulators for the ledger."""

    state_spec, constants_spec = BATTERY_STATE, BATTERY_CONSTANTS

    def __init__(self, p: BatteryParams, soc: float, map_data: dict | None = None, compiled: bool = False,
                 bank=None, ambient_c: float = 25.0):
        """The pack starts at `p.temperature_c` (`set_temperature` places it elsewhere)."""
        super().__init__(compiled, bank)
        self.maps = map_data or module_maps(p)
        n = p.module_count
        self.pack_maps = {key: Table2D(self.maps["soc"], self.maps["temperature_c"],
                                       [[n * v for v in row] for row in self.maps[key]], name=f"battery.{key}")
                          for key in ("ocv_v", "r_discharge_ohm", "r_charge_ohm")}
        k = self.k
        k.ocv, k.r_discharge, k.r_charge = (self.pack_maps[key].add_to(self.bank)
                                            for key in ("ocv_v", "r_discharge_ohm", "r_charge_ohm"))
        self.s.soc = check_soc(soc)
        self.s.temperature_c = p.temperature_c
        self.k.ambient_c = ambient_c
        self.configure(p)

    def configure(self, p: BatteryParams) -> None:
        """Apply parameters (also live; a changed `temperature_c` is placed by the caller with
        `set_temperature`, which knows what the ledger must book)."""
        self.p = p
        n = p.module_count
        k = self.k
        k.capacity_c = p.capacity_ah * 3600.0
        k.v_min_v = p.voltage_min_v_per_module * n
        k.v_max_v = p.voltage_max_v_per_module * n
        k.coulombic_efficiency = p.coulombic_efficiency
        k.heat_capacity_j_per_k = p.heat_capacity_j_per_k_per_module * n
        k.conductance_natural_w_per_k = p.conductance_natural_w_per_k_per_module * n
        k.conductance_fan_w_per_k = p.conductance_fan_w_per_k_per_module * n
        k.fan_on_c, k.fan_off_c = p.fan_on_c, p.fan_on_c - p.fan_hysteresis_k
        k.fan_power_w = p.fan_power_w
        battery_state_maps(self.s, k, self.tables)
        battery_refresh_limits(self.s, k)

    capacity_c = field_property("k", "capacity_c")
    heat_capacity_j_per_k = field_property("k", "heat_capacity_j_per_k")

    def set_soc(self, soc: float) -> None:
        """Place the model at a SOC (a controller's own copy follows the measured SOC)."""
        self.s.soc = soc
        battery_state_maps(self.s, self.k, self.tables)

    def set_temperature(self, temperature_c: float) -> None:
        """Place the pack at a temperature (a start, a live change, a controller's copy)."""
        self.s.temperature_c = temperature_c
        battery_state_maps(self.s, self.k, self.tables)
        battery_refresh_limits(self.s, self.k)

    def set_ambient(self, ambient_c: float) -> None:
        self.k.ambient_c = ambient_c

    def refresh_limits(self) -> None:
        battery_refresh_limits(self.s, self.k)

    def stored_energy_j(self, soc: float) -> float:
        """Chemical energy from empty at the present temperature, Q * integral_0^SOC Voc(s) ds
        (exact for Voc piecewise linear in SOC)."""
        t = self.temperature_c
        ocv = self.pack_maps["ocv_v"]
        xs = ocv.xs
        total = 0.0
        for i in range(len(xs) - 1):
            a, b = xs[i], min(xs[i + 1], soc)
            if b <= a:
                break
            total += 0.5 * (ocv(a, t) + ocv(b, t)) * (b - a)
        return total * self.capacity_c

    def heat_stored_j(self, since_c: float) -> float:
        """Heat the pack holds above its temperature `since_c`: C (T - T_since)."""
        return self.heat_capacity_j_per_k * (self.temperature_c - since_c)

    def step(self, power_w: float, dt_s: float) -> None:
        if not battery_step(self.s, self.k, self.tables, power_w, dt_s):
            raise ValueError(infeasible_power_text(self.s, power_w))


def infeasible_power_text(s, power_w: float) -> str:
    r = s.r_discharge_ohm if power_w >= 0.0 else s.r_charge_ohm
    return f"battery cannot deliver {power_w:.0f} W (maximum {s.ocv_v * s.ocv_v / (4 * r):.0f} W)"

"""Spark-ignition engine of the APU.

Effects modelled: steady torque from a 2-D map over (throttle command, speed) between the
closed-throttle (motoring) curve and the full-load curve; fuel rate from a 2-D map over
(torque, speed), fuel cut when the engine is off or motored; states off / cranking / idle /
on; the coolant's temperature as one lumped thermal mass (`blocks.thermal`) heated by the
coolant's share of the waste heat, cooled to the air and, above the thermostat, through the
radiator; a cold engine burns more fuel at the same torque and speed. The shaft (engine +
generator inertia) is integrated by the generator block, where the shaft equation
J dw/dt = T_e - T_L - c w lives.

Default maps come from physically based models calibrated to the headline figures of a
1.0 L, 41 kW SI engine:
- full-load torque: a parabola through the torque peak and the power peak;
- friction mean effective pressure, Heywood, *Internal Combustion Engine Fundamentals*
  (1988), eq. 13.15: fmep [kPa] = 97 + 15 (N/1000) + 5 (N/1000)^2, N in rpm; closed
  throttle adds a pumping mep; torque = mep V_d / (4 pi) for a four-stroke;
- fuel by the Willans line (Guzzella & Onder, *Introduction to Modeling and Control of IC
  Engine Systems*, 2nd ed., sec. 2.2): P_fuel = (T_e + T_fric) w / eta_ind, with
  eta_ind falling at low speed (heat loss) and full-load enrichment above a torque share.

Warm-up (ADVISOR 2002's `fc_thermal` lumped to one node, as FASTSim 3's `FuelConverterThermal`):
C dT/dt = s (P_fuel - P_brake) - G_air (T - T_air) - G_rad x (T - T_air), with the coolant's share
s of the waste heat (Heywood 1988, sec. 12.1: 17-26 % of the fuel's energy goes to an SI
engine's coolant, about 0.35 of what is not brake work) and the radiator opening x from 0 at
the thermostat to 1 a band above it (FASTSim's thermostat: 5 K). The cold engine's fuel is
ADVISOR's correction `fc_fuel_map_c2h` (cold map over hot) taken as one ratio at its
`fc_cold_tmp` of 20 C, falling linearly in coolant temperature to 1 at the thermostat (and
rising on below 20 C). ADVISOR ships this engine's cold maps empty, so the ratio is an
estimate: friction about twice the warm engine's at 20 C adds about a fifth to the indicated
work at the APU's operating points (Heywood's fmep, eq. 13.15: 15 Nm of friction under
about 68 Nm of brake torque at 20 kW). Set `cold_fuel_ratio` from your engine's cold test.
The default thermal mass: ADVISOR's base engine mass for 41 kW (1.8 kg/kW, 74 kg) at 0.5
kJ/(kg K) with 4 kg of coolant at 3.6 kJ/(kg K), about 51 kJ/K; the thermostat is this
engine file's `fc_tstat` of 96 C.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

from ..errors import ParameterError
from ..kernel import RecordSpec, field_property, kernel_function, locate1, lookup2, value_at1
from ..maps import Table1D, Table2D
from ..paramspec import spec
from .block import Block
from ..signals import EngineState
from ..units import RPM_PER_RADPS
from .thermal import heat_to_air_w, lumped_temperature_after

# The states' codes as the kernel compares them (numba takes plain ints as constants, not an
# IntEnum against a record's float); `EngineState` names them at the edges.
ENGINE_OFF, ENGINE_CRANKING, ENGINE_IDLE, ENGINE_ON = (int(state) for state in EngineState)


@dataclass(frozen=True)
class EngineParams:
    displacement_l: float = spec(1.0, "L", "swept volume V_d", gt=0, le=20)
    power_max_w: float = spec(41000.0, "W", "peak power", gt=0, le=1e6)
    speed_at_power_max_radps: float = spec(596.9, "rad/s", "speed of peak power (also the maximum speed)", gt=0, le=2000)
    torque_peak_nm: float = spec(81.0, "Nm", "peak full-load torque", gt=0, le=5000)
    speed_at_torque_peak_radps: float = spec(364.0, "rad/s", "speed of peak torque", gt=0, le=2000)
    idle_speed_radps: float = spec(104.5, "rad/s", "idle speed; the engine fires above it", gt=0, le=500)
    inertia_kg_m2: float = spec(0.1, "kg m^2", "crankshaft and flywheel inertia", gt=0, le=50)
    indicated_efficiency: float = spec(0.448, "-", "Willans slope: indicated efficiency at high speed", gt=0, le=0.7)
    heat_loss_speed_radps: float = spec(25.0, "rad/s", "speed scale of the low-speed efficiency loss w/(w + w_h)", ge=0, le=1000)
    enrichment_start_fraction: float = spec(0.85, "-", "share of full-load torque above which the mixture enriches", gt=0, le=1)
    enrichment_fuel_gain: float = spec(0.25, "-", "extra fuel share at full load from enrichment", ge=0, le=2)
    friction_mep_kpa: tuple[float, ...] = spec((97.0, 15.0, 5.0), "kPa", "fmep = a + b (N/1000) + c (N/1000)^2, N in rpm", ge=0, le=2000)
    closed_throttle_pumping_mep_kpa: float = spec(70.0, "kPa", "pumping mep added at closed throttle", ge=0, le=200)
    fuel_lhv_j_per_g: float = spec(42600.0, "J/g", "fuel lower heating value (gasoline)", gt=0, le=150000)
    fuel_density_g_per_l: float = spec(749.0, "g/L", "fuel density (gasoline)", gt=0, le=2000)
    map_file: str = spec("", "path", "optional measured maps (JSON: speed_radps, torque_nm, fuel_g_per_s, max_torque_nm)")
    thermostat_c: float = spec(96.0, "degC", "coolant temperature at which the thermostat opens (a warm engine's)",
                               ge=40, le=130)
    thermostat_band_k: float = spec(5.0, "K", "the thermostat is fully open this far above thermostat_c", gt=0, le=50)
    heat_capacity_j_per_k: float = spec(51000.0, "J/K", "heat capacity of the engine and its coolant", gt=0, le=1e7)
    coolant_heat_share: float = spec(0.35, "-", "share of the waste heat (fuel energy less brake work) the coolant takes",
                                     ge=0, le=1)
    conductance_to_air_w_per_k: float = spec(20.0, "W/K", "heat conductance of the engine to the air, radiator shut",
                                             ge=0, le=10000)
    radiator_conductance_w_per_k: float = spec(1000.0, "W/K", "heat conductance of the radiator, fully open",
                                               ge=0, le=100000)
    cold_fuel_ratio: float = spec(1.2, "-", "fuel rate of the engine at cold_reference_c over the warm engine's "
                                            "at the same torque and speed", ge=1, le=5)
    cold_reference_c: float = spec(20.0, "degC", "coolant temperature at which cold_fuel_ratio holds", ge=-40, le=80)

    def check(self, section: str) -> None:
        if self.cold_reference_c >= self.thermostat_c:
            raise ParameterError(f"{section}.cold_reference_c", "must be below thermostat_c")
        if len(self.friction_mep_kpa) != 3:
            raise ParameterError(f"{section}.friction_mep_kpa", "needs three coefficients [a, b, c]")
        if self.speed_at_torque_peak_radps >= self.speed_at_power_max_radps:
            raise ParameterError(f"{section}.speed_at_torque_peak_radps", "must be below speed_at_power_max_radps")
        if self.idle_speed_radps >= self.speed_at_torque_peak_radps:
            raise ParameterError(f"{section}.idle_speed_radps", "must be below speed_at_torque_peak_radps")
        if self.power_max_w / self.speed_at_power_max_radps > self.torque_peak_nm:
            raise ParameterError(f"{section}.power_max_w", "implies more torque at peak power than torque_peak_nm")


def mep_to_torque_nm(mep_kpa: float, displacement_l: float) -> float:
    """Four-stroke torque from mean effective pressure: T = mep V_d / (4 pi) (Heywood eq. 2.19)."""
    return mep_kpa * 1e3 * displacement_l * 1e-3 / (4.0 * math.pi)


def friction_torque_nm(p: EngineParams, speed_radps: float) -> float:
    """Friction torque from Heywood's fmep correlation (eq. 13.15)."""
    krpm = speed_radps * RPM_PER_RADPS / 1000.0
    a, b, c = p.friction_mep_kpa
    return mep_to_torque_nm(a + b * krpm + c * krpm * krpm, p.displacement_l)


def closed_throttle_torque_nm(p: EngineParams, speed_radps: float) -> float:
    """Motoring torque (negative): friction plus closed-throttle pumping."""
    return -(friction_torque_nm(p, speed_radps) + mep_to_torque_nm(p.closed_throttle_pumping_mep_kpa, p.displacement_l))


def full_load_torque_nm(p: EngineParams, speed_radps: float) -> float:
    """Parabola with its vertex at the torque peak, passing through the power peak."""
    t_at_pmax = p.power_max_w / p.speed_at_power_max_radps
    k = (p.torque_peak_nm - t_at_pmax) / (p.speed_at_power_max_radps - p.speed_at_torque_peak_radps) ** 2
    return p.torque_peak_nm - k * (speed_radps - p.speed_at_torque_peak_radps) ** 2


def willans_fuel_rate_g_per_s(p: EngineParams, torque_nm: float, speed_radps: float) -> float:
    """Willans line: fuel power = (T + T_fric) w / eta_ind(w), times the enrichment factor.

    Zero when the engine is motored (T at or below the friction torque): fuel cut.
    """
    friction = friction_torque_nm(p, speed_radps)
    indicated_nm = torque_nm + friction
    if indicated_nm <= 0.0 or speed_radps <= 0.0:
        return 0.0
    eta = p.indicated_efficiency * speed_radps / (speed_radps + p.heat_loss_speed_radps)
    share = torque_nm / full_load_torque_nm(p, speed_radps)
    enrich = 1.0
    if share > p.enrichment_start_fraction:
        enrich += p.enrichment_fuel_gain * (share - p.enrichment_start_fraction) / (1.0 - p.enrichment_start_fraction)
    return indicated_nm * speed_radps / eta * enrich / p.fuel_lhv_j_per_g


@functools.lru_cache(maxsize=16)
def default_maps(p: EngineParams) -> dict:
    """Full-load curve and fuel map on a (speed, torque) grid from the parametric models (kept
    for the parameters, which are frozen: a sweep of the car's mass builds them once; read only)."""
    speeds = [p.idle_speed_radps + (p.speed_at_power_max_radps - p.idle_speed_radps) * i / 24 for i in range(25)]
    torques = [p.torque_peak_nm * i / 30 for i in range(31)]
    fuel = [[willans_fuel_rate_g_per_s(p, t, w) for t in torques] for w in speeds]
    return {"speed_radps": speeds, "torque_nm": torques, "fuel_g_per_s": fuel,
            "max_torque_nm": [full_load_torque_nm(p, w) for w in speeds]}


ENGINE_STATE = RecordSpec("EngineRecord", ("state", "torque_nm", "fuel_rate_g_per_s", "fuel_g", "fuel_j",
                                           "brake_work_j", "starts", "speed_seen_radps", "coolant_c",
                                           "coolant_heat_j", "heat_to_air_j"))
# closed_throttle, full_load: offsets of the end curves over speed (one axis); fuel_map: of the fuel map
ENGINE_CONSTANTS = RecordSpec("EngineConstants", ("idle_speed_radps", "fuel_lhv_j_per_g", "closed_throttle",
                                                  "full_load", "fuel_map", "thermostat_c", "thermostat_band_k",
                                                  "heat_capacity_j_per_k", "coolant_heat_share",
                                                  "conductance_to_air_w_per_k", "radiator_conductance_w_per_k",
                                                  "cold_fuel_ratio", "cold_reference_c", "ambient_c"))


@kernel_function
def cold_fuel_factor(coolant_c, thermostat_c, cold_reference_c, cold_fuel_ratio):
    """ADVISOR's cold-engine fuel correction (module docstring): 1 at and above the
    thermostat, `cold_fuel_ratio` at `cold_reference_c`, linear in coolant temperature."""
    if coolant_c >= thermostat_c:
        return 1.0
    return 1.0 + (cold_fuel_ratio - 1.0) * (thermostat_c - coolant_c) / (thermostat_c - cold_reference_c)


@kernel_function
def radiator_opening(coolant_c, thermostat_c, band_k):
    """The thermostat's opening 0..1: shut below thermostat_c, open in proportion over the band."""
    x = (coolant_c - thermostat_c) / band_k
    return 0.0 if x <= 0.0 else 1.0 if x >= 1.0 else x


@kernel_function
def engine_heat_step(s, k, coolant_heat_w, dt_s):
    """The coolant's temperature over one step (module docstring): the heat in, less what the
    block gives the air and the radiator rejects; books the heat that left."""
    g = k.conductance_to_air_w_per_k + k.radiator_conductance_w_per_k * radiator_opening(s.coolant_c, k.thermostat_c,
                                                                                        k.thermostat_band_k)
    to_air_w = heat_to_air_w(g, s.coolant_c, k.ambient_c)
    s.heat_to_air_j += to_air_w * dt_s
    s.coolant_c = lumped_temperature_after(s.coolant_c, coolant_heat_w - to_air_w, k.heat_capacity_j_per_k, dt_s)


@kernel_function
def is_firing(state):
    """Whether an engine in state `state` (a code) burns fuel and makes torque: on or idling."""
    return state == ENGINE_ON or state == ENGINE_IDLE


@kernel_function
def engine_update(s, k, tables, on_request, torque_cmd_nm, speed_radps):
    """Advance the state machine (off / cranking / idle / on) and return the brake torque at
    this speed; sets the fuel rate (cut when off or motored)."""
    state = int(s.state)
    if not on_request:
        state = ENGINE_OFF
    elif state == ENGINE_OFF:
        state = ENGINE_CRANKING
        s.starts += 1.0
    if state == ENGINE_CRANKING and speed_radps >= k.idle_speed_radps:
        state = ENGINE_ON
    if is_firing(state):
        state = ENGINE_IDLE if torque_cmd_nm <= 0.0 else ENGINE_ON
        if speed_radps < 0.5 * k.idle_speed_radps:
            state = ENGINE_CRANKING  # stalled: the generator has to crank it again
    s.state = state
    firing = is_firing(state)
    # The ECU inverts the torque map at this speed; the map rises with the command, so
    # inverting and then reading it back is the command clamped between its end curves.
    i, f = locate1(tables, int(k.closed_throttle), speed_radps)
    low = value_at1(tables, int(k.closed_throttle), i, f)
    if firing:
        high = value_at1(tables, int(k.full_load), i, f)
        torque = high if torque_cmd_nm > high else low if torque_cmd_nm < low else torque_cmd_nm
    else:
        torque = low
    s.speed_seen_radps = speed_radps
    s.torque_nm = torque
    # overrun (negative torque) cuts the fuel, as an engine ECU does
    if firing and torque >= 0.0:
        s.fuel_rate_g_per_s = lookup2(tables, int(k.fuel_map), speed_radps, torque) * cold_fuel_factor(
            s.coolant_c, k.thermostat_c, k.cold_reference_c, k.cold_fuel_ratio)
    else:
        s.fuel_rate_g_per_s = 0.0
    return torque


@kernel_function
def engine_book(s, k, torque_nm, speed_mean_radps, dt_s):
    """Book fuel and shaft work for the step (torque may be the holding torque at rest);
    returns the heat the coolant takes in this step, W: its share of the fuel power less the
    brake power (a motored engine's friction included)."""
    s.torque_nm = torque_nm
    fuel = s.fuel_rate_g_per_s * dt_s
    s.fuel_g += fuel
    s.fuel_j += fuel * k.fuel_lhv_j_per_g
    brake_w = torque_nm * speed_mean_radps
    s.brake_work_j += brake_w * dt_s
    coolant_heat_w = k.coolant_heat_share * (s.fuel_rate_g_per_s * k.fuel_lhv_j_per_g - brake_w)
    s.coolant_heat_j += coolant_heat_w * dt_s
    return coolant_heat_w


class Engine(Block):
    """Inputs: on/off request, torque command, shaft speed. Outputs: brake torque, fuel rate,
    state; fuel energy and losses for the ledger."""

    state_spec, constants_spec = ENGINE_STATE, ENGINE_CONSTANTS
    COMMANDS = tuple(i / 10 for i in range(11))

    def __init__(self, p: EngineParams, map_data: dict | None = None, compiled: bool = False, bank=None,
                 ambient_c: float = 25.0):
        """The coolant starts at the thermostat (a warm engine; `set_coolant` places it elsewhere)."""
        super().__init__(compiled, bank)
        self.p = p
        self.maps = map_data or default_maps(p)
        speeds = self.maps["speed_radps"]
        self.fuel_map = Table2D(speeds, self.maps["torque_nm"], self.maps["fuel_g_per_s"], name="engine.fuel_map")
        full = self.maps["max_torque_nm"]
        if len(full) != len(speeds):
            raise ParameterError("engine.max_torque_nm", f"has {len(full)} values, the speed axis has {len(speeds)}")
        ct = [closed_throttle_torque_nm(p, w) for w in speeds]
        self.torque_map = Table2D(speeds, self.COMMANDS,
                                  [[c + u * (f - c) for u in self.COMMANDS] for c, f in zip(ct, full)],
                                  name="engine.torque_map")
        self._max_curve = Table1D(speeds, [row[-1] for row in self.torque_map.z], name="engine.full_load")
        k = self.k
        k.idle_speed_radps, k.fuel_lhv_j_per_g = p.idle_speed_radps, p.fuel_lhv_j_per_g
        self._closed_curve = Table1D(speeds, [row[0] for row in self.torque_map.z], name="engine.closed_throttle")
        k.closed_throttle = self._closed_curve.add_to(self.bank)
        k.full_load = self._max_curve.add_to(self.bank)
        k.fuel_map = self.fuel_map.add_to(self.bank)
        for name in ("thermostat_c", "thermostat_band_k", "heat_capacity_j_per_k", "coolant_heat_share",
                     "conductance_to_air_w_per_k", "radiator_conductance_w_per_k", "cold_fuel_ratio", "cold_reference_c"):
            setattr(k, name, getattr(p, name))
        k.ambient_c = ambient_c
        self.s.coolant_c = p.thermostat_c

    @property
    def state(self) -> EngineState:
        return EngineState(int(self.s.state))

    starts = field_property("s", "starts", int)
    heat_capacity_j_per_k = field_property("k", "heat_capacity_j_per_k")

    def set_coolant(self, temperature_c: float) -> None:
        self.s.coolant_c = temperature_c

    def set_ambient(self, ambient_c: float) -> None:
        self.k.ambient_c = ambient_c

    def heat_stored_j(self, since_c: float) -> float:
        """Heat the engine and its coolant hold above `since_c`: C (T - T_since)."""
        return self.heat_capacity_j_per_k * (self.coolant_c - since_c)

    def heat_step(self, coolant_heat_w: float, dt_s: float) -> None:
        engine_heat_step(self.s, self.k, coolant_heat_w, dt_s)

    def max_torque_nm(self, speed_radps: float) -> float:
        return self._max_curve(speed_radps)

    @property
    def throttle(self) -> float:
        """The command that gives the present torque (for display; the ECU's inverse map)."""
        return self.throttle_for_torque(self.torque_nm, self.speed_seen_radps) if is_firing(self.state) else 0.0

    def throttle_for_torque(self, torque_nm: float, speed_radps: float) -> float:
        """Invert the torque map at this speed: the throttle in [0, 1] that gives `torque_nm`,
        saturating at the ends. The map is a line in the command at every speed,
        T = T_closed(w) + u (T_full(w) - T_closed(w)) (its rows are built so, and interpolating
        between two rows keeps it a line), so u = (T - T_closed) / (T_full - T_closed)."""
        low, high = self._closed_curve(speed_radps), self._max_curve(speed_radps)
        if torque_nm <= low or high <= low:
            return 0.0
        return 1.0 if torque_nm >= high else (torque_nm - low) / (high - low)

    def update(self, on_request: bool, torque_cmd_nm: float, speed_radps: float) -> float:
        return engine_update(self.s, self.k, self.tables, on_request, torque_cmd_nm, speed_radps)

    def book(self, torque_nm: float, speed_mean_radps: float, dt_s: float) -> float:
        return engine_book(self.s, self.k, torque_nm, speed_mean_radps, dt_s)

    def efficiency(self, torque_nm: float, speed_radps: float) -> float:
        fuel = self.fuel_map(speed_radps, torque_nm)
        return torque_nm * speed_radps / (fuel * self.p.fuel_lhv_j_per_g) if fuel > 0 else 0.0

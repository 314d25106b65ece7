"""The fuel optimum of a cycle by dynamic programming (Bellman's backward recursion, as in
Sundstroem and Guzzella's DPM): with the cycle known in advance, the APU power sequence that
burns the least fuel and ends at or above a final SOC.

The problem:
- Stages of `step_s` (1 s by default). The DC bus must be given the power the driven cycle
  draws: the motor's electrical power plus the accessories, from a run of the same forward
  model (`bus_demand_w`), averaged over each stage.
- State: SOC on a grid over the allowed window, the engine on or off, and the time since it
  last switched (so the controller's minimum on and off times hold).
- Control: the APU's electrical power, 0 with the engine off, or a level on the engine's
  operating line with it on (`OperatingLine`: the least fuel for each electrical power).
- Battery: the Rint model of the battery block at the stage's start SOC,
  P = Voc I - R I^2 (discharge and charge resistances), charge counting with the coulombic
  efficiency on charge, and the BMS's power limits; a step outside them is infeasible.
- Cost: fuel (g), plus a start's cost when the engine is switched on, measured on the forward
  model at each level (`start_fuel_g`: cranking, idle and the run-up burn fuel and deliver
  less than the level for a few seconds).
- Terminal: SOC at the end >= `soc_final`.
- Heat: none. The pack is held at `battery.temperature_c` and the engine warm (the forward
  model's thermal states are not DP states); compare a run with the optimum of its own mean
  pack temperature (`shev_dash.studies.batch.optimum_figures` does), and expect a cold start's
  gap to include its warm-up.

Infeasible states have an infinite cost. Interpolating the cost-to-go next to them would
spread that infinity into feasible SOC (the leak DPM's boundary line avoids): here the cost-to-go
is interpolated between finite neighbours only, and in the grid cell where the lowest feasible
SOC lies (computed for every stage from maximum charging) the finite neighbour's value is used.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import time
from dataclasses import dataclass

import numpy as np

from .blocks.battery import Battery, rint_current_a, soc_after, stored_current_a
from .blocks.controller import CONTROLLER_CONSTANTS, CONTROLLER_STATE, ControllerParams, switch_engine
from .cache import cache_dir, digest, keep_json, model_sources, read_json
from .catalogue import SIGNALS
from .cycles import Cycle
from .errors import InputError, ParameterError
from .operating_line import OperatingLine
from .maps import MAP_KEYS
from .params import Params
from .runspec import RunSpec
from .signals import DIAGNOSTICS
from .simulator import Simulator

_READ = {sig.name: sig.read for sig in SIGNALS}


def bus_demand_w(params: Params, cycle: Cycle, step_s: float = 1.0, soc0: float = 0.7,
                 cache: bool = True) -> tuple[np.ndarray, float]:
    """(the bus power the driven cycle draws in each stage, W; the distance, km): the motor's
    electrical power plus the accessories, from a forward run of the same car and driver,
    averaged over each stage. In a series hybrid it does not depend on the strategy (only
    through the battery's limits on regeneration). Kept in the disk cache: every solve for the
    car, cycle and start (each final SOC) needs the same demand (unless `cache` is false)."""
    path = _cache_path("optimum-demand", params, cycle=_trace(cycle), soc0=soc0, step_s=step_s) if cache else None
    kept = read_json(path)
    if kept is not None:
        return np.array(kept["demand_w"]), kept["distance_km"]
    sim = Simulator(params, cycle, soc0=soc0)
    per = sim.steps_per_control
    control_s = sim.controller.step_s
    stages = int(round(cycle.duration_s / step_s))
    per_stage = int(round(step_s / control_s))
    if per_stage < 1 or abs(per_stage * control_s - step_s) > 1e-9:
        raise ParameterError("step_s", f"must be a whole number of controller steps ({control_s} s), got {step_s}")
    energy = np.zeros(stages)
    motor, accessories = _READ["motor_power_w"], _READ["accessory_power_w"]
    for k in range(stages * per_stage):
        sim.advance(per)
        energy[k // per_stage] += (motor(sim) + accessories(sim)) * control_s
    demand_w, distance_km = energy / step_s, sim.vehicle.distance_m / 1000.0
    keep_json(path, {"demand_w": demand_w.tolist(), "distance_km": distance_km})
    return demand_w, distance_km


@dataclass
class Battery1D:
    """The battery on the SOC grid: open-circuit voltage, both resistances and the BMS limits."""
    soc: np.ndarray
    ocv_v: np.ndarray
    r_discharge_ohm: np.ndarray
    r_charge_ohm: np.ndarray
    discharge_limit_w: np.ndarray
    charge_limit_w: np.ndarray
    capacity_c: float
    coulombic_efficiency: float

    @classmethod
    def from_params(cls, params: Params, soc: np.ndarray) -> "Battery1D":
        b = Battery(params.battery, 0.5, params.map_data("battery"))
        cols = {name: [] for name in ("ocv_v", "r_discharge_ohm", "r_charge_ohm", "discharge_limit_w", "charge_limit_w")}
        for value in soc:
            b.set_soc(float(value))
            b.refresh_limits()
            for name in cols:
                cols[name].append(getattr(b.s, name))
        return cls(soc, *(np.asarray(cols[n]) for n in cols), b.capacity_c, params.battery.coulombic_efficiency)

    def next_soc(self, soc_index: np.ndarray | slice, power_w: np.ndarray, dt_s: float) -> np.ndarray:
        """SOC after `dt_s` at terminal power `power_w` (> 0 discharge) from the grid points;
        NaN where the power is beyond the limits or no current delivers it. The battery block's
        own functions (`rint_current_a`, `stored_current_a`, `soc_after`), as numpy ufuncs."""
        rint_current, stored_current, after = battery_ufuncs()
        r = np.where(power_w >= 0.0, self.r_discharge_ohm[soc_index], self.r_charge_ohm[soc_index])
        with np.errstate(invalid="ignore"):  # NaN (no current delivers the power) is an answer here
            current = rint_current(self.ocv_v[soc_index], r, power_w)
            nxt = after(self.soc[soc_index], stored_current(current, self.coulombic_efficiency), dt_s, self.capacity_c)
        ok = (power_w <= self.discharge_limit_w[soc_index]) & (-power_w <= self.charge_limit_w[soc_index])
        return np.where(ok, nxt, np.nan)  # NaN also where no current delivers the power


@functools.cache
def battery_ufuncs():
    """The battery block's kernel functions compiled once per process into numpy ufuncs (numba's
    `vectorize`), so that the DP evaluates a whole grid with the forward model's equations."""
    import numba
    return (numba.vectorize(["float64(float64, float64, float64)"])(rint_current_a),
            numba.vectorize(["float64(float64, float64)"])(stored_current_a),
            numba.vectorize(["float64(float64, float64, float64, float64)"])(soc_after))


START_RUN_S = 15  # how long a measured start runs at its level (the run-up is over within a few seconds)


def start_fuel_g(params: Params, line: OperatingLine, powers_w: np.ndarray, cache: bool = True) -> np.ndarray:
    """What a start costs at each APU level, measured on the forward model: the car at rest,
    the built-in controller playing "APU off for 2 s, then `power` for 15 s" (cranking, idle
    and the run-up on the shaft, J dw/dt = T_e - T_L - c w), and the fuel burnt beyond what
    the DP charges for those 15 stages, fuel_rate(P) * 15 s, with the energy the APU fell
    short of P * 15 s valued at the line's best efficiency (so the cost is never overstated).
    At rest only the battery takes the power: a level it cannot absorb (the generator derates,
    the APU ends more than 1 % below the level) takes the cost of the highest level it can.
    Kept in the disk cache by car (unless `cache` is false): every solve for it (each final
    SOC) needs the same costs."""
    from .strategies.schedule import ScheduleStrategy
    path = (_cache_path("optimum-starts", params, powers_w=[float(p) for p in powers_w], run_s=START_RUN_S)
            if cache else None)
    kept = read_json(path)
    if kept is not None:
        return np.array(kept)
    lhv = params.engine.fuel_lhv_j_per_g
    best_g_per_j = 1.0 / (line.best_efficiency(lhv) * lhv)
    costs, measurable = [], 0.0
    for power in map(float, powers_w):
        schedule = ScheduleStrategy(1.0, [0.0, 0.0] + [power] * START_RUN_S)
        rest = Cycle("start", (0.0, 2.0 + START_RUN_S), (0.0, 0.0), (0.0, 0.0))
        sim = Simulator(params, rest, soc0=0.7, strategy=schedule)
        sim.run()
        if _READ["apu_power_w"](sim) < 0.99 * power:
            costs.append(measurable)
            continue
        ledger = sim.energy_ledger()
        burnt_g = ledger["fuel"] / lhv
        shortfall_j = power * START_RUN_S - ledger["apu_electrical"]
        measurable = max(0.0, burnt_g - line.fuel_rate_g_per_s(power) * START_RUN_S + shortfall_j * best_g_per_j)
        costs.append(measurable)
    keep_json(path, costs)
    return np.array(costs)


def solve(params: Params, demand_w: np.ndarray, step_s: float = 1.0, soc0: float = 0.7, soc_final: float = 0.7,
          soc_window: tuple[float, float] = (0.4, 0.9), soc_step: float = 0.00025, apu_levels: int = 24,
          start_cost_g: float | None = None, cache: bool = True) -> dict:
    """The optimum over the stages of `demand_w` (see the module's description); returns the
    fuel, the APU schedule and the SOC trajectory of the best path from `soc0`, engine off.
    The SOC grid is the multiples of `soc_step` inside the window, so windows share their grid
    points: a tighter window only removes paths. `cache`: the start costs from the disk cache."""
    started = time.perf_counter()
    lo, hi = soc_window
    if not 0.0 <= lo < hi <= 1.0:
        raise ParameterError("soc_window", f"must be 0 <= low < high <= 1, got {soc_window}")
    if lo < params.controller.soc_force_on:
        raise ParameterError("soc_window", f"must lie above controller.soc_force_on ({params.controller.soc_force_on}), "
                                           f"where the controller starts the engine whatever is asked, got {soc_window}")
    for name, value in (("soc0", soc0), ("soc_final", soc_final)):
        if not lo <= value <= hi:
            raise ParameterError(name, f"must lie in the SOC window [{lo}, {hi}], got {value}")
    if not 0.0 < soc_step <= (hi - lo) / 4:
        raise ParameterError("soc_step", f"must be > 0 and give at least 5 grid points in the window, got {soc_step}")
    grid = np.arange(math.ceil(lo / soc_step - 1e-9), math.floor(hi / soc_step + 1e-9) + 1) * soc_step
    soc_points = len(grid)
    battery = Battery1D.from_params(params, grid)
    line = OperatingLine.from_params(params)
    apu_max = min(line.power_max_w, params.controller.apu_power_max_w)
    on_powers = np.linspace(0.0, apu_max, apu_levels)
    on_fuel = np.array([line.fuel_rate_g_per_s(float(p)) for p in on_powers]) * step_s
    # the controls: engine off (APU 0), or on at one of the levels
    powers = np.concatenate(([0.0], on_powers))
    fuel = np.concatenate(([0.0], on_fuel))
    engine = np.concatenate(([0], np.ones(apu_levels, dtype=int)))
    start_g = np.concatenate(([0.0], start_fuel_g(params, line, on_powers, cache) if start_cost_g is None
                                      else np.full(apu_levels, float(start_cost_g))))
    min_on = int(math.ceil(params.controller.engine_min_on_s / step_s - 1e-9))
    min_off = int(math.ceil(params.controller.engine_min_off_s / step_s - 1e-9))
    cap = max(min_on, min_off, 1)
    rules = SwitchRules(powers, engine, cap, step_s, params.controller, start_g)
    stages = len(demand_w)
    move_table = rules.table()
    J = np.where(grid >= soc_final - 1e-12, 0.0, np.inf)[None, None, :].repeat(2, 0).repeat(cap + 1, 1)
    boundary = (soc_final, 0.0, hi, 0.0)  # the boundary lines after the last stage: (low SOC, cost, high SOC, cost)
    to_go = [None] * (stages + 1)  # the cost-to-go after each stage, with its boundary
    to_go[stages] = (J, boundary)
    for t in range(stages - 1, -1, -1):
        nxt = battery.next_soc(slice(None), demand_w[t] - powers[:, None], step_s)  # (controls, N)
        # each control's cost from each grid point, with the cost-to-go where it leads, for each
        # (engine state, time since the last switch) after it
        after = _costs_to_go(grid, J, engine, fuel, boundary, nxt)
        J_new = np.full((2, cap + 1, soc_points), np.inf)
        _compiled(_best_moves_into)(after, *move_table, J_new)
        boundary = _boundary(grid, nxt, fuel, boundary)
        J = J_new
        to_go[t] = (J, boundary)
    result = _forward(battery, grid, demand_w, powers, fuel, engine, to_go, soc0, step_s, rules, move_table)
    result.update(solve_s=time.perf_counter() - started, stages=stages, step_s=step_s, soc_points=soc_points, soc_step=soc_step,
                  apu_levels=apu_levels, soc_window=[lo, hi], soc_final_min=soc_final, start_cost_g=start_g.tolist(),
                  memory_mb=sum(j.nbytes for j, _ in to_go) / 1e6)
    return result


def _costs_to_go(grid: np.ndarray, J: np.ndarray, rows: np.ndarray, added: np.ndarray, boundary: tuple,
                 x: np.ndarray) -> np.ndarray:
    """added[c] + the cost-to-go J[rows[c]] (engine state; each tau, N) at the next SOCs x[c]
    (controls, N), as (controls, tau, N): linear between finite grid values; in the cell where
    the low boundary line lies (`boundary`: its SOC and cost-to-go, then the high line's SOC),
    linear between the line and the first finite grid point above it; in the cell of the high
    line, the finite value below it; inf beyond the lines or at NaN. The DP's inner loop,
    compiled (`_costs_to_go_into`): each point is a few comparisons, where numpy made a dozen
    arrays of (controls, tau, N) a stage."""
    soc_b, cost_b, soc_h, _ = boundary
    out = np.empty((x.shape[0], J.shape[1], x.shape[1]))
    _compiled(_costs_to_go_into)(grid, np.ascontiguousarray(J), np.ascontiguousarray(rows, dtype=np.int64),
                                 np.ascontiguousarray(added, dtype=np.float64), float(soc_b), float(cost_b), float(soc_h),
                                 np.ascontiguousarray(x, dtype=np.float64), out)
    return out


def _costs_to_go_into(grid, J, rows, added, soc_b, cost_b, soc_h, x, out):
    """`_costs_to_go`, point by point into `out` (plain loops: numba compiles them). Each
    control's next SOCs are located on the grid first; then each tau's row is read and
    written along the grid (contiguous)."""
    n = grid.shape[0]
    low_edge = max(grid[0], soc_b) - 1e-12
    high_edge = min(grid[n - 1], soc_h) + 1e-12
    boundary_known = math.isfinite(cost_b)
    points = x.shape[1]
    cell = np.empty(points, dtype=np.int64)  # -1: beyond the lines, or NaN
    frac = np.empty(points)
    span = np.empty(points)
    for c in range(x.shape[0]):
        for i in range(points):
            xi = x[c, i]
            if not (xi >= low_edge) or xi > high_edge:
                cell[i] = -1
                continue
            pos = min(max(np.searchsorted(grid, xi, side="right") - 1, 0), n - 2)
            cell[i] = pos
            frac[i] = (xi - grid[pos]) / (grid[pos + 1] - grid[pos])
            span[i] = max(grid[pos + 1] - soc_b, 1e-15)
        values, base = J[rows[c]], added[c]
        for tau in range(values.shape[0]):
            row, into = values[tau], out[c, tau]
            for i in range(points):
                pos = cell[i]
                if pos < 0:
                    into[i] = math.inf
                    continue
                xi = x[c, i]
                lo, hi = row[pos], row[pos + 1]
                lo_ok, hi_ok = math.isfinite(lo), math.isfinite(hi)
                if lo_ok and hi_ok:
                    v = lo + frac[i] * (hi - lo)
                elif hi_ok and boundary_known and xi >= soc_b:
                    v = cost_b + (xi - soc_b) / span[i] * (hi - cost_b)
                elif lo_ok and xi <= soc_h:
                    # below the high line the cost-to-go falls with SOC (more charge, less fuel to
                    # come): the finite grid value below is an upper bound, never an optimistic one
                    v = lo
                else:
                    v = math.inf
                into[i] = base + v


def _best_moves_into(after, controls, taus, extras, start, J_new):
    """The cost-to-go of each state (e, tau) at each grid point: the cheapest of its moves,
    after[control, tau after] + the move's extra cost (compiled by numba)."""
    for e in range(2):
        for tau in range(J_new.shape[1]):
            best = J_new[e, tau]
            best[:] = math.inf
            for m in range(start[e, tau], start[e, tau + 1]):
                row, extra = after[controls[m], taus[m]], extras[m]
                for i in range(best.shape[0]):  # along the grid: contiguous
                    cost = row[i] + extra
                    if cost < best[i]:
                        best[i] = cost


@functools.cache
def _compiled(function):
    """One of the DP's loops compiled by numba, once per process (machine code cached on disk
    beside the kernel's), releasing the interpreter lock while it runs: optima for several runs
    are solved side by side in threads (`run_compare`)."""
    import numba
    from . import compiled  # noqa: F401  (its import names the machine-code cache folder)
    return numba.njit(cache=True, error_model="numpy", nogil=True)(function)


def _boundary(grid: np.ndarray, nxt: np.ndarray, fuel: np.ndarray, boundary_next: tuple) -> tuple:
    """The boundary lines one stage earlier (DPM). Low: the lowest SOC now from which maximum
    charging still reaches the next low line, with its cost-to-go (the charging control's
    fuel plus the next line's). High: the highest SOC now from which the least charging stays
    under the next high line (its cost is not used). Each is linear between the grid points on
    either side of where it lies; inf when no grid point qualifies."""
    soc_b, cost_b, soc_h, cost_h = boundary_next
    index = np.arange(len(grid))
    most = np.argmax(np.where(np.isnan(nxt), -np.inf, nxt), axis=0)
    least = np.argmin(np.where(np.isnan(nxt), np.inf, nxt), axis=0)
    return (*_crossing(grid, nxt[most, index], soc_b, cost_b, fuel[most], low=True),
            *_crossing(grid, nxt[least, index], soc_h, cost_h, fuel[least], low=False))


def _crossing(grid, reach, target, cost_next, fuel, low: bool) -> tuple[float, float]:
    """Where `reach` (the next SOC from each grid point) crosses `target`: the lowest grid SOC
    with reach >= target (low) or the highest with reach <= target (high), refined linearly."""
    ok = np.isfinite(reach) & ((reach >= target) if low else (reach <= target))
    if not ok.any() or not np.isfinite(target):
        return math.inf if low else -math.inf, math.inf
    i = int(np.argmax(ok)) if low else len(grid) - 1 - int(np.argmax(ok[::-1]))
    cost = cost_next + float(fuel[i])
    j = i - 1 if low else i + 1
    if j < 0 or j >= len(grid) or not np.isfinite(reach[j]) or reach[i] == reach[j]:
        return float(grid[i]), cost
    return float(grid[j] + (target - reach[j]) / (reach[i] - reach[j]) * (grid[i] - grid[j])), cost


def _forward(battery, grid, demand_w, powers, fuel, engine, to_go, soc0, step_s, rules: "SwitchRules", move_table):
    """The best path from `soc0`, engine off and free to start: at each stage every allowed
    control is tried from the exact SOC against the next stage's cost-to-go (the first of
    the cheapest, in the order of `rules.moves`)."""
    controls, taus, extras, start = move_table
    soc, e, tau, total, starts = soc0, 0, rules.cap, 0.0, 0
    schedule, socs, engine_on = [], [soc0], []
    for t in range(len(demand_w)):
        J, boundary = to_go[t + 1]
        moves = slice(start[e, tau], start[e, tau + 1])
        cs, taus_after = controls[moves], taus[moves]
        nxt = _next_soc_exact(battery, soc, demand_w[t] - powers[cs], step_s)
        costs = _costs_to_go(grid, J, engine[cs], fuel[cs] + extras[moves], boundary, nxt[:, None])
        costs = costs[np.arange(len(cs)), taus_after, 0]
        best = int(np.argmin(costs)) if len(cs) else 0
        if not len(cs) or not costs[best] < math.inf:
            raise ParameterError("soc_final", f"no APU schedule reaches the final SOC from soc0 (stuck at t = {t * step_s:.0f} s)")
        choice = int(cs[best])
        if engine[choice] == 1 and e == 0:
            starts += 1
            total += rules.start_g[choice]
        e, tau = int(engine[choice]), int(taus_after[best])
        total += fuel[choice]
        soc = float(nxt[best])
        schedule.append(float(powers[choice]))
        engine_on.append(bool(e))
        socs.append(soc)
    return {"fuel_g": total, "starts": starts, "soc_final": soc, "apu_power_w": schedule, "engine_on": engine_on,
            "soc": socs}


@dataclass
class SwitchRules:
    """The controller's own engine switching (`controller.switch_engine`, run on a scratch
    state) as moves between DP states (engine on or off, whole stages since it last switched,
    capped at `cap`): from each state, a control (APU level, engine on or off) is allowed
    when the controller asked for that level would leave the engine so; a start at control c
    costs `start_g[c]`. The SOC it is asked at is above `soc_force_on` (the DP's window lies
    above it: `solve` checks), so the low-SOC start never applies."""
    powers: np.ndarray
    engine: np.ndarray
    cap: int
    step_s: float
    controller: ControllerParams
    start_g: np.ndarray

    def __post_init__(self):
        self._moves = {(e, tau): tuple(self._allowed(e, tau)) for e in (0, 1) for tau in range(self.cap + 1)}

    def table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Every state's moves as flat arrays for the compiled stage: (control, tau after,
        extra cost) of the moves of state (e, tau) at [start[e, tau], start[e, tau + 1])."""
        controls, taus, extras, start = [], [], [], np.zeros((2, self.cap + 2), dtype=np.int64)
        for e in (0, 1):
            for tau in range(self.cap + 1):
                start[e, tau] = len(controls)
                for c, tau2, extra in self.moves(e, tau):
                    controls.append(c)
                    taus.append(tau2)
                    extras.append(extra)
            start[e, self.cap + 1] = len(controls)
        return (np.array(controls, dtype=np.int64), np.array(taus, dtype=np.int64), np.array(extras, dtype=float), start)

    def moves(self, e: int, tau: int) -> tuple:
        """(control, stages since the switch after it, extra cost) of every allowed move."""
        return self._moves[e, tau]

    def _allowed(self, e: int, tau: int):
        p = self.controller
        k = CONTROLLER_CONSTANTS.new(engine_on_power_w=p.engine_on_power_w, engine_off_power_w=p.engine_off_power_w,
                                     engine_min_on_s=p.engine_min_on_s, engine_min_off_s=p.engine_min_off_s,
                                     soc_force_on=p.soc_force_on)
        since_s = -tau * self.step_s
        soc = min(p.soc_force_on + 0.5, 1.0)
        for c, (power, e2) in enumerate(zip(self.powers, self.engine)):
            state = CONTROLLER_STATE.new(engine_on=float(e), on_since_s=since_s, off_since_s=since_s)
            switch_engine(state, k, DIAGNOSTICS.new(), 0.0, float(power), soc)
            if int(state.engine_on) != e2:
                continue
            if e2 == e:
                yield c, min(tau + 1, self.cap), 0.0
            else:
                yield c, 1, float(self.start_g[c]) if e2 else 0.0


def _next_soc_exact(battery: Battery1D, soc: float, power_w: np.ndarray, dt_s: float) -> np.ndarray:
    """One stage from an SOC between grid points at each power of `power_w`: the battery's
    tables interpolated there."""
    fields = {}
    for name in ("ocv_v", "r_discharge_ohm", "r_charge_ohm", "discharge_limit_w", "charge_limit_w"):
        fields[name] = np.array([np.interp(soc, battery.soc, getattr(battery, name))])
    one = Battery1D(np.array([soc]), **fields, capacity_c=battery.capacity_c,
                    coulombic_efficiency=battery.coulombic_efficiency)
    return one.next_soc(slice(None), power_w, dt_s)  # its one point against every power


def optimum(params: Params, spec: RunSpec, *, soc_final: float | None = None, step_s: float = 1.0, cache: bool = True,
            **options) -> dict:
    """The DP optimum of `spec`'s drive (its cycle and repeats, from its start SOC to
    `soc_final`, by default the same) for the car `params` with the spec's changes: the demand
    from a forward run, then `solve`; the figures per 100 km use the forward run's distance.

    The optimum belongs to the car, not to a strategy: the demand run uses the default
    strategy with its default settings whatever `params` choose, so every strategy and every
    trial of a calibration is measured against the same figure. With `cache`, a result (and
    the demand run and start costs it needs) is kept on disk (`sim_core.cache`), named by the
    car, its maps, the cycle, the options and the model's sources; a cached result says
    `"cached": True`. Without it, everything is computed again and nothing is kept."""
    car = optimum_car(spec.params(params))
    cycle, soc0 = spec.drive(), spec.soc0
    if cycle is None:
        raise InputError("cycle", "the optimum is of a cycle: give one")
    soc_final = soc0 if soc_final is None else soc_final
    path = (_cache_path("optimum", car, cycle=_trace(cycle), soc0=soc0, soc_final=soc_final, step_s=step_s,
                        options=options) if cache else None)
    kept = read_json(path)
    if kept is not None:
        return {**kept, "cached": True}
    demand, distance_km = bus_demand_w(car, cycle, step_s, soc0, cache)
    result = solve(car, demand, step_s, soc0=soc0, soc_final=soc_final, cache=cache, **options)
    result["distance_km"] = distance_km
    result["fuel_l_per_100km"] = result["fuel_g"] / car.engine.fuel_density_g_per_l / distance_km * 100.0
    result["cycle"] = cycle.name
    keep_json(path, result)
    return {**result, "cached": False}


def held_car(params: Params, pack_c: float) -> Params:
    """The car for the optimum of a run whose pack averaged `pack_c`: the pack held there (to
    0.01 K, so runs alike share a cached optimum), the engine warm (module docstring: Heat)."""
    return params.with_overrides({"battery.temperature_c": round(pack_c, 2), "environment.start": "warm"})


def optimum_car(params: Params) -> Params:
    """The car of a parameter set without its choice of strategy: the default strategy, and
    every strategy's settings at their defaults."""
    default = ControllerParams().strategy
    return dataclasses.replace(params, strategy_sections={}).with_overrides({"controller.strategy": default})


def gap_to_optimum_pct(fuel_g: float, optimum_fuel_g: float) -> float | None:
    """How much more fuel a run burnt than the optimum from the same start to the same final
    SOC, in %; 0 when both burn nothing, None when only the run burns (no ratio)."""
    if optimum_fuel_g > 0:
        return 100.0 * (fuel_g / optimum_fuel_g - 1.0)
    return 0.0 if fuel_g <= 0 else None


def _cache_path(kind: str, car: Params, **settings):
    """Where a result of `kind` for this car and these settings is kept (None: no cache),
    named by the car, its maps, the settings and the model's sources."""
    folder = cache_dir(kind)
    if folder is None:
        return None
    maps = [json.dumps(car.map_data(section), sort_keys=True) for section in sorted(MAP_KEYS)]
    key = digest(json.dumps({"car": car.to_dict(), **settings}, sort_keys=True, default=str), *maps,
                 *(p.read_bytes() for p in model_sources()))
    return folder / f"{key}.json"


def _trace(cycle: Cycle) -> list:
    return [list(cycle.time_s), list(cycle.speed_kmh), list(cycle.grade_pct)]


def replay_strategy(result: dict):
    """The optimum's APU schedule as a strategy for the built-in controller (the forward model's replay)."""
    from .strategies.schedule import ScheduleStrategy
    return ScheduleStrategy(result["step_s"], result["apu_power_w"])

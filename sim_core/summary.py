"""The figures a batch run reports, computed from the simulator's books."""

from __future__ import annotations

import math

from .simulator import J_PER_KWH, Simulator


def run_summary(sim: Simulator, strategy: str, wall_time_s: float | None = None) -> dict:
    e = sim.energy_ledger()
    st = sim.stats
    distance_km = sim.vehicle.distance_m / 1000.0
    fuel_g = sim.engine.fuel_g
    fuel_l = fuel_g / sim.params.engine.fuel_density_g_per_l
    energy_in = e["fuel"] + max(e["battery_out"], 0.0)
    out = {
        "cycle": sim.cycle.name if sim.cycle else None,
        "strategy": strategy,
        "driver": sim.driver_mode,
        "dt_s": sim.dt_s,
        "controller_step_s": sim.params.controller.step_s,
        "steps": sim.step_count,
        "sim_time_s": round(sim.time_s, 6),
        "wall_time_s": wall_time_s,
        "realtime_factor": (sim.time_s / wall_time_s) if wall_time_s else None,
        "distance_km": distance_km,
        "fuel_g": fuel_g,
        "fuel_l_per_100km": fuel_l / distance_km * 100.0 if distance_km > 0 else None,
        "soc_initial": sim.soc0,
        "soc_final": sim.battery.soc,
        "soc_min": st.soc_min,
        "soc_max": st.soc_max,
        "speed_error_rms_kmh": math.sqrt(st.speed_error_sq_sum / st.samples) if st.samples else None,
        "speed_error_max_kmh": st.speed_error_max_kmh if st.samples else None,
        "engine_starts": sim.engine.starts,
        "energy_kwh": {k: v / J_PER_KWH for k, v in e.items() if k != "residual"},
        "energy_balance_error_pct": 100.0 * abs(e["residual"]) / energy_in if energy_in > 0 else 0.0,
        "params": sim.params.to_dict(),
    }
    return out

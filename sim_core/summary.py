"""The figures a batch run reports, computed from the simulator's books."""

from __future__ import annotations

import math

from .simulator import Simulator
from .units import J_PER_KWH


def run_summary(sim: Simulator, strategy: str, wall_time_s: float | None = None, drive_quality=None) -> dict:
    """`drive_quality`: the run's DriveQuality account, if its trace was followed and recorded."""
    e = sim.energy_ledger()
    st = sim.stats
    distance_km = sim.vehicle.distance_m / 1000.0
    fuel_g = sim.engine.fuel_g
    fuel_l = fuel_g / sim.params.engine.fuel_density_g_per_l
    energy_in = e["fuel"] + max(e["battery_out"], 0.0)
    fuel_corrected_g = soc_corrected_fuel_g(sim, e)
    out = {
        "cycle": sim.cycle.name if sim.cycle else None,
        "strategy": strategy,
        "driver": sim.driver_mode,
        "dt_s": sim.dt_s,
        "kernel": sim.kernel,
        "controller_step_s": sim.params.controller.step_s,
        "steps": sim.step_count,
        "sim_time_s": round(sim.time_s, 6),
        "wall_time_s": wall_time_s,
        "realtime_factor": (sim.time_s / wall_time_s) if wall_time_s else None,
        # the kernel alone: wall_time_s also counts the Python around it (a recorder, the drive quality)
        "kernel_time_s": sim.kernel_time_s,
        "kernel_realtime_factor": (sim.time_s / sim.kernel_time_s) if sim.kernel_time_s else None,
        "distance_km": distance_km,
        "fuel_g": fuel_g,
        "fuel_l_per_100km": fuel_l / distance_km * 100.0 if distance_km > 0 else None,
        "soc_initial": sim.soc0,
        "soc_final": sim.battery.soc,
        # the extremes of the control instants' SOC and of the end's (after the last period's plant steps)
        "soc_min": min(st.soc_min, sim.battery.soc),
        "soc_max": max(st.soc_max, sim.battery.soc),
        "start": sim.params.environment.start,
        "ambient_c": sim.params.environment.ambient_c,
        "battery_temperature_start_c": sim.pack0_c,
        "battery_temperature_mean_c": st.pack_temperature_sum_c / st.control_steps if st.control_steps else sim.battery.temperature_c,
        "battery_temperature_final_c": sim.battery.temperature_c,
        "engine_coolant_start_c": sim.coolant0_c,
        "engine_coolant_final_c": sim.engine.coolant_c,
        "speed_error_rms_kmh": math.sqrt(st.speed_error_sq_sum / st.samples) if st.samples else None,
        "speed_error_max_kmh": st.speed_error_max_kmh if st.samples else None,
        "drive_quality": drive_quality.figures() if drive_quality is not None else None,
        "fuel_corrected_g": fuel_corrected_g,
        "fuel_corrected_l_per_100km": (fuel_corrected_g / sim.params.engine.fuel_density_g_per_l / distance_km * 100.0
                                       if distance_km > 0 else None),
        "engine_starts": sim.engine.starts,
        "apu_energy_kwh": e["apu_electrical"] / J_PER_KWH,
        "regen_energy_kwh": e["regen"] / J_PER_KWH,
        "energy_kwh": {k: v / J_PER_KWH for k, v in e.items() if k != "residual"},
        "energy_balance_error_pct": 100.0 * abs(e["residual"]) / energy_in if energy_in > 0 else 0.0,
        "params": sim.params.to_dict(),
    }
    return out


def soc_corrected_fuel_g(sim: Simulator, e: dict[str, float]) -> float:
    """Fuel corrected to zero change of stored battery energy:
    fuel - dE_batt / (eta_apu LHV), with eta_apu the run's own APU efficiency (electrical
    energy out per fuel energy in) or, if the engine never ran, the best efficiency on the
    operating line. A run that ends with less stored energy is charged the fuel to restore it."""
    lhv = sim.params.engine.fuel_lhv_j_per_g
    if e["fuel"] > 0 and e["apu_electrical"] > 0:
        eta = e["apu_electrical"] / e["fuel"]
    else:
        from .operating_line import OperatingLine
        eta = OperatingLine.from_params(sim.params).best_efficiency(lhv)
    return sim.engine.fuel_g - e["battery_delta"] / (eta * lhv)

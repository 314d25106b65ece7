"""Heat: the air around the car and the lumped thermal masses of the pack and the engine.

Each thermal mass is one node (lumped capacitance: a Biot number well below one, Incropera
& DeWitt, *Fundamentals of Heat and Mass Transfer*, sec. 5.1), as in ADVISOR 2002's
`ess_therm` and FASTSim 3's `RESLumpedThermal` and `FuelConverterThermal`:

    C dT/dt = Q_in - G (T - T_air)

integrated by an explicit Euler step of the plant step (stable while dt << C / G: the
default pack has C / G of hours, the engine with its radiator open about a minute). The
heat that left and the heat still held are both booked, so the ledger can check that the
two add up to the losses that made them.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..kernel import kernel_function
from ..paramspec import spec

STARTS = ("warm", "cold")


@dataclass(frozen=True)
class EnvironmentParams:
    ambient_c: float = spec(25.0, "degC", "air temperature around the car (tunable live)", ge=-40, le=50, live=True,
                            search=(-20.0, 45.0), label="ambient temperature")
    start: str = spec("warm", "-", "warm: the engine at its thermostat temperature, the pack at battery.temperature_c; "
                                   "cold: engine and pack soaked at the ambient temperature", choices=STARTS)


@kernel_function
def heat_to_air_w(conductance_w_per_k, temperature_c, ambient_c):
    """Newton's law of cooling: G (T - T_air), W (negative when the air is warmer)."""
    return conductance_w_per_k * (temperature_c - ambient_c)


@kernel_function
def lumped_temperature_after(temperature_c, net_heat_w, heat_capacity_j_per_k, dt_s):
    """One explicit Euler step of C dT/dt = Q_net: T + Q_net dt / C."""
    return temperature_c + net_heat_w * dt_s / heat_capacity_j_per_k


def start_temperatures_c(environment: EnvironmentParams, pack_c: float, thermostat_c: float) -> tuple[float, float]:
    """(pack, engine coolant) temperatures at the start of a run: a warm start has the engine
    at its thermostat and the pack where the battery parameters put it; a cold start has both
    soaked at the ambient temperature (the FTP's cold phase: a night parked)."""
    if environment.start == "cold":
        return environment.ambient_c, environment.ambient_c
    return pack_c, thermostat_c

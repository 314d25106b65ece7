"""The built-in strategies as the compiled controller calls them: by code, one branch each."""

from __future__ import annotations

from ..kernel import kernel_function
from .base import ECMS, FUZZY, POWER_FOLLOWER, THERMOSTAT
from .ecms import ECMS_CONSTANTS, ECMS_STATE, ecms_apu_power_w
from .fuzzy import FUZZY_CONSTANTS, fuzzy_apu_power_w
from .power_follower import POWER_FOLLOWER_CONSTANTS, POWER_FOLLOWER_STATE, power_follower_apu_power_w
from .thermostat import THERMOSTAT_CONSTANTS, THERMOSTAT_STATE, thermostat_apu_power_w

# the records every built-in strategy keeps, in the order `builtin_apu_power_w` takes them
RECORD_SPECS = (FUZZY_CONSTANTS, THERMOSTAT_STATE, THERMOSTAT_CONSTANTS, POWER_FOLLOWER_STATE,
                POWER_FOLLOWER_CONSTANTS, ECMS_STATE, ECMS_CONSTANTS)


def strategy_records(strategy, compiled: bool) -> tuple:
    """The records `builtin_apu_power_w` takes: the strategy's own where it has them, blank
    ones (never read) for the others."""
    own = [getattr(strategy, attr) for attr in ("s", "k") if hasattr(strategy, attr)]
    records = []
    for spec in RECORD_SPECS:
        match = [r for r in own if type(r) in (spec.python_type, spec.array_type)]
        records.append(match[0] if match else spec.new(compiled))
    return tuple(records)


@kernel_function
def builtin_apu_power_w(code, fuzzy_k, thermostat_s, thermostat_k, follower_s, follower_k, ecms_s, ecms_k,
                        battery_s, battery_k, tables, u):
    """The APU power the built-in strategy `code` asks for (`battery_*`: the controller's
    battery model, which ECMS places at the measured SOC)."""
    if code == FUZZY:
        return fuzzy_apu_power_w(fuzzy_k, tables, u)
    if code == THERMOSTAT:
        return thermostat_apu_power_w(thermostat_s, thermostat_k, u)
    if code == POWER_FOLLOWER:
        return power_follower_apu_power_w(follower_s, follower_k, u)
    if code == ECMS:
        return ecms_apu_power_w(ecms_s, ecms_k, battery_s, battery_k, tables, u)
    return 0.0

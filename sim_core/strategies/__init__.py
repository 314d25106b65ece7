"""Energy-management strategies, selectable by name (`controller.strategy`).

The built-in ones are registered here, each with its parameter record, its factory and the
live parameters the dashboard offers as sliders; `registry` holds the table and loads
strategies from installed packages and users' files.
"""

from __future__ import annotations

from .base import Strategy, StrategyInputs
from .ecms import Ecms, EcmsParams
from .fuzzy import FuzzyParams
from .power_follower import PowerFollower, PowerFollowerParams
from .registry import StrategyContext, StrategyInfo, Tunable, build_strategy, get, names, register, strategies
from .thermostat import Thermostat, ThermostatParams


def _fuzzy(p: FuzzyParams, ctx: StrategyContext):
    from .fuzzy import FuzzyStrategy  # scikit-fuzzy is imported only when used
    return FuzzyStrategy(p, ctx.params.base_dir, ctx.bank, ctx.compiled)


register(StrategyInfo("fuzzy", FuzzyParams, _fuzzy, (
    Tunable("fuzzy.soc_target", "fuzzy SOC target", 0.4, 0.85, 0.01),
    Tunable("fuzzy.membership_scale", "fuzzy membership scale", 0.5, 3.0, 0.05))))
register(StrategyInfo("thermostat", ThermostatParams,
                      lambda p, ctx: Thermostat(p, ctx.params.engine.power_max_w, ctx.params.generator.efficiency,
                                                                ctx.compiled), (
    Tunable("thermostat.soc_on", "thermostat SOC on", 0.2, 0.7, 0.01),
    Tunable("thermostat.soc_off", "thermostat SOC off", 0.5, 0.95, 0.01))))
register(StrategyInfo("power-follower", PowerFollowerParams,
                      lambda p, ctx: PowerFollower(p, ctx.params.engine.power_max_w, ctx.compiled), (
    Tunable("power_follower.soc_lo", "power follower SOC low", 0.2, 0.7, 0.01),
    Tunable("power_follower.soc_hi", "power follower SOC high", 0.5, 0.95, 0.01))))
register(StrategyInfo("ecms", EcmsParams,
                      lambda p, ctx: Ecms(p, ctx.line, ctx.battery, ctx.params.engine.fuel_lhv_j_per_g, ctx.compiled), (
    Tunable("ecms.equivalence_factor", "ECMS factor s0", 1.0, 6.0, 0.05),
    Tunable("ecms.soc_gain", "ECMS SOC gain", 0.0, 100.0, 1.0))))

__all__ = ["Strategy", "StrategyContext", "StrategyInfo", "StrategyInputs", "Tunable", "build_strategy",
           "get", "names", "register", "strategies"]

"""Energy-management strategies, selectable by name (`controller.strategy`).

The built-in ones are registered here, each with its parameter record, its factory and the
live parameters the dashboard offers as sliders; `registry` holds the table and loads
strategies from installed packages and users' files.
"""

from __future__ import annotations

from .base import Strategy, StrategyInputs
from .ecms import ECMS_KERNEL, Ecms, EcmsParams
from .fuzzy import FUZZY_KERNEL, FuzzyParams
from .power_follower import POWER_FOLLOWER_KERNEL, PowerFollower, PowerFollowerParams
from .registry import StrategyContext, StrategyInfo, build_strategy, get, names, register, strategies, tunables
from .thermostat import THERMOSTAT_KERNEL, Thermostat, ThermostatParams


def _fuzzy(p: FuzzyParams, ctx: StrategyContext):
    from .fuzzy import FuzzyStrategy  # scikit-fuzzy is imported only when used
    return FuzzyStrategy(p, ctx.params.base_dir, ctx.bank, ctx.compiled)


register(StrategyInfo("fuzzy", FuzzyParams, _fuzzy, tunables("fuzzy", FuzzyParams, ("soc_target", "membership_scale")),
                      kernel=FUZZY_KERNEL))
register(StrategyInfo("thermostat", ThermostatParams,
                      lambda p, ctx: Thermostat(p, ctx.params.engine.power_max_w, ctx.params.generator.efficiency,
                                                                ctx.compiled),
                      tunables("thermostat", ThermostatParams, ("soc_on", "soc_off")), kernel=THERMOSTAT_KERNEL))
register(StrategyInfo("power-follower", PowerFollowerParams,
                      lambda p, ctx: PowerFollower(p, ctx.params.engine.power_max_w, ctx.compiled),
                      tunables("power_follower", PowerFollowerParams, ("soc_lo", "soc_hi")), kernel=POWER_FOLLOWER_KERNEL))
register(StrategyInfo("ecms", EcmsParams,
                      lambda p, ctx: Ecms(p, ctx.line, ctx.battery, ctx.params.engine.fuel_lhv_j_per_g, ctx.compiled),
                      tunables("ecms", EcmsParams, ("equivalence_factor", "soc_gain")), kernel=ECMS_KERNEL))

__all__ = ["Strategy", "StrategyContext", "StrategyInfo", "StrategyInputs", "build_strategy",
           "get", "names", "register", "strategies", "tunables"]

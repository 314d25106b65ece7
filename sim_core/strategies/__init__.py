"""Energy-management strategies, selectable by name (`controller.strategy`)."""

from __future__ import annotations

from ..errors import ParameterError
from .base import Strategy, StrategyInputs
from .ecms import Ecms
from .power_follower import PowerFollower
from .thermostat import Thermostat

NAMES = ("fuzzy", "thermostat", "power-follower", "ecms")
STRATEGY_SECTIONS = {"fuzzy": "fuzzy", "thermostat": "thermostat", "power-follower": "power_follower", "ecms": "ecms"}


def build_strategy(name: str, params, line, battery) -> Strategy:
    """The strategy called `name`, configured from the parameter set."""
    if name == "thermostat":
        return Thermostat(params.thermostat, params.engine.power_max_w, params.generator.efficiency)
    if name == "power-follower":
        return PowerFollower(params.power_follower, params.engine.power_max_w)
    if name == "ecms":
        return Ecms(params.ecms, line, battery, params.engine.fuel_lhv_j_per_g)
    if name == "fuzzy":
        from .fuzzy import FuzzyStrategy  # scikit-fuzzy is imported only when used
        return FuzzyStrategy(params.fuzzy, params.base_dir)
    raise ParameterError("controller.strategy", f"unknown strategy {name!r} (known: {', '.join(NAMES)})")


__all__ = ["NAMES", "STRATEGY_SECTIONS", "Strategy", "StrategyInputs", "build_strategy"]

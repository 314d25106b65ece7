"""Energy-management strategies, selectable by name."""

from __future__ import annotations

from .base import Strategy, StrategyInputs
from .thermostat import Thermostat


def build_strategy(name: str, params, engine_power_max_w: float, line) -> Strategy:
    """The strategy called `name`, configured from the parameter set."""
    from ..errors import ParameterError
    if name == "thermostat":
        return Thermostat(params.thermostat, engine_power_max_w, params.generator.efficiency)
    raise ParameterError("controller.strategy", f"strategy {name!r} is not available")


__all__ = ["Strategy", "StrategyInputs", "build_strategy"]

"""The built-in strategies as the compiled controller calls them: by code, one branch each.

A new compiled strategy declares its `StrategyKernel` in its own file and names it in its
registration (`StrategyInfo(..., kernel=...)` in `sim_core/strategies/__init__.py`); its code
(its place among the built-in kernels), its records in the kernel's control group and its
branch of `builtin_apu_power_w` follow from that declaration.
"""

from __future__ import annotations

import inspect

from ..kernel import kernel_function
from .base import StrategyKernel
from .registry import built_in_kernels
from .schedule import SCHEDULE_KERNEL

# the package's __init__ has registered the named ones; a schedule is given to a controller
# as an object (`VehicleController(strategy=...)`)
COMPILED_STRATEGIES = built_in_kernels() + (SCHEDULE_KERNEL,)
PYTHON_STRATEGY = -1.0  # the code of a strategy the compiled controller cannot call

# what the kernel hands a strategy's function for each parameter name (see `StrategyKernel`);
# the members are those of the control group (`sim_core.loop.CONTROL`)
_ARGUMENTS = {"s": "control.{slot}_state", "k": "control.{slot}_constants", "battery_s": "control.battery_model",
              "battery_k": "control.battery_model_constants", "tables": "tables", "u": "control.strategy_inputs"}


def _members(kernel: StrategyKernel) -> dict:
    """A strategy kernel's members of the control group: name -> (record, the strategy
    object's attribute that holds it)."""
    own = {f"{kernel.slot}_constants": (kernel.constants, "k")}
    if kernel.state is not None:
        own[f"{kernel.slot}_state"] = (kernel.state, "s")
    return own


STRATEGY_RECORDS = {name: spec for kernel in COMPILED_STRATEGIES for name, (spec, _) in _members(kernel).items()}


def strategy_code(kernel: StrategyKernel | None) -> float:
    """The code the compiled controller calls a strategy with this kernel by, or PYTHON_STRATEGY."""
    return float(COMPILED_STRATEGIES.index(kernel)) if kernel in COMPILED_STRATEGIES else PYTHON_STRATEGY


def strategy_records(strategy, kernel: StrategyKernel) -> dict:
    """The records a compiled strategy brings to the control group, by member name."""
    return {name: getattr(strategy, attr) for name, (_, attr) in _members(kernel).items()}


def _dispatch_source(kernels) -> tuple[str, dict]:
    """`builtin_apu_power_w`'s source, a branch per kernel, and the names it calls."""
    lines = ["def builtin_apu_power_w(code, control, tables):",
             '    """The APU power the built-in strategy `code` asks for, from its records in `control`."""']
    names = {}
    for code, kernel in enumerate(kernels):
        parameters = inspect.signature(kernel.apu_power_w).parameters
        unknown = [p for p in parameters if p not in _ARGUMENTS]
        if unknown:
            raise TypeError(f"{kernel.apu_power_w.__name__}: a strategy kernel's parameters are named from "
                            f"{', '.join(_ARGUMENTS)}; got {', '.join(unknown)}")
        names[f"apu_power_w_{code}"] = kernel.apu_power_w
        arguments = ", ".join(_ARGUMENTS[p].format(slot=kernel.slot) for p in parameters)
        lines += [f"    if code == {code}:", f"        return apu_power_w_{code}({arguments})"]
    lines.append("    return 0.0")
    return "\n".join(lines) + "\n", names


def _dispatch(kernels):
    source, names = _dispatch_source(kernels)
    exec(compile(source, f"<{__name__} dispatch>", "exec"), names)  # generated, as dataclasses write __init__
    return names["builtin_apu_power_w"]


builtin_apu_power_w = kernel_function(_dispatch(COMPILED_STRATEGIES))

"""The one table of energy-management strategies: name -> parameter record and factory.

Everything that lists strategies derives from it: the parameter set's sections
(`sim_core.params.SECTIONS`), the CLI's choices, the API's schema, the dashboard's tuning
widgets and `shev-dash params`. Strategies come from three places:

- built in (`sim_core/strategies/__init__.py` registers them);
- installed packages that declare an entry point in group `shev_dash.strategies` (the object
  it names is a strategy class as below, or a `StrategyInfo`);
- a user's file, `path/to/file.py:ClassName` (`load_file`).

A strategy class needs a `name`, `apu_power_w(u) -> float` (reading `u.soc`,
`u.demand_power_w`, `u.vehicle_speed_mps`, `u.apu_power_max_w`, `u.battery_charge_limit_w`,
`u.battery_discharge_limit_w`, `u.time_s`, `u.dt_s`) and `reset()`. It may declare its parameters
as a nested frozen dataclass `Params` with `spec(...)` fields (a section named after the
strategy, `my-rule` -> `[my_rule]`); it is then built as `cls(params)`, and as
`cls(params, context)` if its `__init__` takes a `context` (a `StrategyContext`). A strategy
with `retune(params)` takes live parameter changes keeping its state; others are rebuilt.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import inspect
import math
import re
import sys
import traceback
import warnings
import zlib
from dataclasses import dataclass, replace
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, Callable

from ..errors import ModelError, ParameterError
from ..paramspec import Slider, slider, slider_range

ENTRY_POINT_GROUP = "shev_dash.strategies"
NAME_PATTERN = re.compile(r"[a-z][a-z0-9-]{0,39}")


class StrategyError(ModelError):
    """A strategy from outside the package failed; the message names its file and line."""


@dataclass(frozen=True)
class StrategyContext:
    """What a strategy may know of the car beyond its own parameters: the whole parameter set,
    and the controller's own models (never the plant's objects): the best-efficiency
    operating line and a battery model to place at the measured SOC (`battery.set_soc`).
    A built-in strategy also puts its tables in the controller's table `bank` and makes its
    records for the `compiled` kernel when asked (`sim_core.kernel`)."""
    params: Any
    line: Any
    battery: Any
    bank: Any = None
    compiled: bool = False


@dataclass(frozen=True)
class StrategyInfo:
    name: str
    params_type: type | None
    build: Callable[[Any, StrategyContext], Any]
    tuning: tuple[Slider, ...] = ()
    origin: str = "built in"
    # how the compiled controller calls it (`base.StrategyKernel`): built-in strategies only,
    # since the compiled loop is cached by the package's own sources; any other runs in Python
    kernel: Any = None

    @property
    def section(self) -> str:
        """The parameter section (`[power_follower]` for `power-follower`), or '' if none."""
        return self.name.replace("-", "_") if self.params_type is not None else ""


_REGISTRY: dict[str, StrategyInfo] = {}
_entry_points_loaded = False


def register(info: StrategyInfo, replace: bool = False) -> StrategyInfo:
    """Add a strategy to the table (a name may be registered again only with `replace`)."""
    if not NAME_PATTERN.fullmatch(info.name):
        raise ParameterError("controller.strategy", f"strategy name {info.name!r} ({info.origin}) must match {NAME_PATTERN.pattern}")
    known = _REGISTRY.get(info.name)
    if known is not None and not replace and known.origin != info.origin:
        raise ParameterError("controller.strategy", f"strategy {info.name!r} from {info.origin} is already defined ({known.origin})")
    if info.params_type is not None and not dataclasses.is_dataclass(info.params_type):
        raise ParameterError(info.origin, f"{info.name}: Params must be a dataclass of spec(...) fields")
    _REGISTRY[info.name] = info
    return info


def built_in_kernels() -> tuple:
    """The kernels of the built-in strategies, in the order they were registered (their codes)."""
    return tuple(info.kernel for info in _REGISTRY.values() if info.kernel is not None and info.origin == "built in")


def strategies() -> tuple[StrategyInfo, ...]:
    _load_entry_points()
    return tuple(_REGISTRY.values())


def names() -> tuple[str, ...]:
    return tuple(info.name for info in strategies())


def get(name: str) -> StrategyInfo:
    _load_entry_points()
    info = _REGISTRY.get(name)
    if info is None:
        raise ParameterError("controller.strategy", f"unknown strategy {name!r} (known: {', '.join(names())})")
    return info


def build_strategy(name: str, context: StrategyContext):
    """The strategy called `name`, configured from the context's parameter set."""
    info = get(name)
    record = getattr(context.params, info.section) if info.section else None
    return info.build(record, context)


def _load_entry_points() -> None:
    global _entry_points_loaded
    if _entry_points_loaded:
        return
    _entry_points_loaded = True
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        origin = f"entry point {ep.name} = {ep.value}"
        try:
            obj = ep.load()
            register(obj if isinstance(obj, StrategyInfo) else from_class(obj, origin))
        except Exception as exc:  # one broken package must not take the built-in strategies with it
            warnings.warn(f"{origin}: not loaded: {exc if isinstance(exc, ParameterError) else _where(exc, None)}",
                          stacklevel=2)


def load_file(ref: str) -> StrategyInfo:
    """Load and register the strategy class named by `path/to/file.py:ClassName`."""
    path_text, sep, class_name = ref.rpartition(":")
    if not sep or not path_text.endswith(".py") or not class_name.isidentifier():
        raise ParameterError("strategy", f"a strategy file is named as path/to/file.py:ClassName, got {ref!r}")
    path = Path(path_text).resolve()
    if not path.is_file():
        raise ParameterError("strategy", f"file not found: {path}")
    cls = getattr(_import(path), class_name, None)
    if cls is None:
        raise ParameterError(str(path), f"defines no {class_name!r}")
    return register(from_class(cls, f"{path}:{class_name}"), replace=True)


def load_directory(folder: Path) -> tuple[list[StrategyInfo], list[ParameterError]]:
    """Register every strategy class of every `*.py` in a folder (a server's data directory);
    a broken file is reported and skipped, the others still load."""
    loaded, errors = [], []
    for path in sorted(Path(folder).resolve().glob("*.py")):
        try:
            module = _import(path)
            for attr, obj in vars(module).items():
                if (inspect.isclass(obj) and obj.__module__ == module.__name__
                        and isinstance(getattr(obj, "name", None), str) and callable(getattr(obj, "apu_power_w", None))):
                    loaded.append(register(from_class(obj, f"{path}:{attr}"), replace=True))
        except ParameterError as exc:
            errors.append(exc)
    return loaded, errors


def _import(path: Path):
    """Run a user's file as a module of its own (registered, since dataclasses look it up)."""
    module_name = f"shev_dash_user_strategy_{path.stem}_{zlib.crc32(str(path).encode()):08x}"
    spec = importlib.util.spec_from_file_location(module_name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module
    try:
        spec.loader.exec_module(module)
    except Exception as exc:
        del sys.modules[module_name]
        raise ParameterError(str(path), _where(exc, path)) from None
    return module


def file_refs() -> tuple[str, ...]:
    """`file.py:ClassName` of every strategy loaded from a file (for worker processes to load too)."""
    return tuple(info.origin for info in _REGISTRY.values() if info.origin.rpartition(":")[0].endswith(".py"))


def from_class(cls, origin: str) -> StrategyInfo:
    """A registry entry for a strategy class (see the module doc for what it must have)."""
    name = getattr(cls, "name", None)
    if not isinstance(name, str):
        raise ParameterError(origin, f"{getattr(cls, '__name__', cls)!r} needs a class attribute `name` (a string)")
    for method in ("apu_power_w", "reset"):
        if not callable(getattr(cls, method, None)):
            raise ParameterError(origin, f"{cls.__name__} needs a method {method}()")
    params_type = getattr(cls, "Params", None)
    takes_context = "context" in inspect.signature(cls).parameters
    source = _source_of(cls, origin)

    def build(record, context):
        args = ([record] if params_type is not None else []) + ([context] if takes_context else [])
        try:
            return _Guarded(cls(*args), source)
        except Exception as exc:
            raise StrategyError(f"{source}: building {cls.__name__} failed: {_where(exc, Path(source.rsplit(':', 1)[0]))}") from None

    return StrategyInfo(name, params_type, build, tunables(name.replace("-", "_"), params_type), origin)


def tunables(section: str, params_type: type | None, names: tuple[str, ...] | None = None) -> tuple[Slider, ...]:
    """The sliders of a strategy's parameters (`names`, or every live float field with a slider
    range), each from its field's own declaration (`paramspec.slider`), labelled with the
    strategy's section."""
    if params_type is None:
        return ()
    fields = {f.name: f for f in dataclasses.fields(params_type)}
    if names is None:
        names = tuple(n for n, f in fields.items()
                      if f.metadata.get("live") and f.type in ("float", float) and slider_range(f) is not None)
    out = []
    for name in names:
        s = slider(f"{section}.{name}", fields[name])
        out.append(replace(s, label=f"{section.replace('_', ' ')} {s.label}"))
    return tuple(out)


class _Guarded:
    """A strategy from outside the package: its failures and non-numbers are reported as
    `StrategyError` naming its file and line instead of a traceback from inside the model."""

    __slots__ = ("inner", "source", "name", "retune")

    def __init__(self, inner, source: str):
        self.inner = inner
        self.source = source
        self.name = inner.name
        self.retune = getattr(inner, "retune", None)

    def apu_power_w(self, u) -> float:
        try:
            value = float(self.inner.apu_power_w(u))
        except Exception as exc:
            raise StrategyError(f"{self.name}: {_where(exc, Path(self.source.rsplit(':', 1)[0]))}") from None
        if not math.isfinite(value):
            raise StrategyError(f"{self.name} ({self.source}): apu_power_w returned {value} at t={u.time_s:.2f} s")
        return value

    def reset(self) -> None:
        self.inner.reset()


def _source_of(cls, origin: str) -> str:
    try:
        return f"{inspect.getsourcefile(cls)}:{inspect.getsourcelines(cls)[1]}"
    except (TypeError, OSError):
        return origin


def _where(exc: BaseException, path: Path | None) -> str:
    """`file:line: Error: message` at the deepest frame in `path` (or the deepest at all)."""
    if isinstance(exc, SyntaxError) and exc.filename:
        return f"{exc.filename}:{exc.lineno}: SyntaxError: {exc.msg}"
    frames = traceback.extract_tb(exc.__traceback__)
    inside = [f for f in frames if path is None or Path(f.filename).resolve() == path.resolve()]
    frame = (inside or frames or [None])[-1]
    at = f"{frame.filename}:{frame.lineno}: " if frame is not None else ""
    return f"{at}{type(exc).__name__}: {exc}"

"""A run's settings in one record: what every front end builds (the command line, the API,
the dashboard) and every runner takes whole (a batch run, a sweep's and a calibration's
points, the DP optimum, the paced runner).

A `RunSpec` names the drive (the cycle, how often, the SOC at the start, the plant step, who
drives), how the model runs (its kernel; a paced run's time scale) and what the run changes
in the car it is given (its strategy, the air's temperature and the start, any other
`section.key`). It is checked whole when it is made: a bad value is an `InputError` naming
its field, before anything runs. The car itself is not in it: a run is the spec applied to a
car (`params(base)`), the live car or a vehicle file.

Each field is declared once with what the front ends need (`FIELDS`): its help, and which
kinds of run take it (`paced`, `batch`, `study`), so a new setting is added here and where
it is used, and the command line's options and the API's request bodies follow.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Callable

from .blocks.battery import check_soc
from .blocks.thermal import STARTS
from .cycles import Cycle, load_cycle
from .errors import InputError
from .params import Params, field_of
from .paramspec import coerce_field
from .simulator import DEFAULT_KERNEL, DRIVER_MODES, KERNELS, check_plant_step

TIME_SCALE_MIN, TIME_SCALE_MAX = 0.1, 10.0
AS_FAST_AS_POSSIBLE = math.inf
MAX_REPEAT = 10_000
PACED, BATCH, STUDY = "paced", "batch", "study"


def check_time_scale(value: Any) -> float:
    """A paced run's time scale: a number in [TIME_SCALE_MIN, TIME_SCALE_MAX], or "max" (as fast
    as the model goes)."""
    if value in ("max", "inf", "fast"):
        return AS_FAST_AS_POSSIBLE
    if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
        raise InputError("time_scale", f"must be a number in [{TIME_SCALE_MIN}, {TIME_SCALE_MAX}] or 'max', got {value!r}")
    if value == math.inf:
        return value
    if not TIME_SCALE_MIN <= value <= TIME_SCALE_MAX:
        raise InputError("time_scale", f"must be in [{TIME_SCALE_MIN}, {TIME_SCALE_MAX}] or 'max', got {value}")
    return float(value)


def _setting(default: Any, doc: str, runs: tuple[str, ...]) -> Any:
    return field(default=default, metadata={"doc": doc, "runs": runs})


def _override_pairs(value: Any) -> tuple[tuple[str, Any], ...]:
    """`section.key` overrides as sorted pairs, each checked as its parameter's declaration
    checks it (a table as a tuple, so the spec stays hashable)."""
    items = value.items() if isinstance(value, dict) else value
    pairs = {}
    for item in items:
        if not (isinstance(item, (tuple, list)) and len(item) == 2 and isinstance(item[0], str)):
            raise InputError("overrides", f"each override is a section.key and its value, got {item!r:.60}")
        key, raw = item
        section = key.partition(".")[0]
        checked = coerce_field(section, field_of(key), list(raw) if isinstance(raw, tuple) else raw)
        pairs[key] = tuple(checked) if isinstance(checked, (list, tuple)) else checked
    return tuple(sorted(pairs.items()))


@dataclass(frozen=True)
class RunSpec:
    cycle: str | Cycle | None = _setting(
        "arterial", "the cycle: a built-in or uploaded name (a file on the command line); none for manual driving",
        (PACED, BATCH, STUDY))
    repeat: int = _setting(1, "the cycle driven this many times back to back", (PACED, BATCH, STUDY))
    soc0: float = _setting(0.7, "state of charge at the start (0..1)", (PACED, BATCH, STUDY))
    dt_s: float = _setting(0.001, "plant step, s (a whole part of the 10 ms control period)", (BATCH, STUDY))
    driver: str = _setting("pi", "who drives: pi (the PI driver follows the cycle), manual, or assist (by hand, "
                                 "with the cycle shown)", (PACED,))
    kernel: str = _setting(DEFAULT_KERNEL, "compiled (numba) or python (the same functions interpreted)", (BATCH,))
    time_scale: float | str = _setting(1.0, f"paced runs: simulated seconds per wall second, {TIME_SCALE_MIN} to "
                                            f"{TIME_SCALE_MAX}, or max", (PACED,))
    strategy: str | None = _setting(None, "energy-management strategy (default: the car's)", (PACED, BATCH, STUDY))
    ambient_c: float | None = _setting(None, "air temperature, degC: environment.ambient_c for this run (default: "
                                             "the car's)", (PACED, BATCH, STUDY))
    start: str | None = _setting(None, "warm (the engine at its thermostat) or cold (engine and pack soaked at the "
                                       "air's temperature): environment.start for this run (default: the car's)",
                                 (PACED, BATCH, STUDY))
    overrides: tuple[tuple[str, Any], ...] = _setting((), "section.key values this run changes in the car", (BATCH, STUDY))

    def __post_init__(self) -> None:
        """Every setting checked by the model's own rule for it; the overrides normalised."""
        from .strategies import names as strategy_names
        set_ = object.__setattr__
        if self.cycle is not None and not isinstance(self.cycle, (str, Cycle)):
            raise InputError("cycle", f"must be a cycle's name, got {self.cycle!r:.60}")
        if isinstance(self.repeat, bool) or not isinstance(self.repeat, int) or not 1 <= self.repeat <= MAX_REPEAT:
            raise InputError("repeat", f"must be a whole number in [1, {MAX_REPEAT}], got {self.repeat!r}")
        set_(self, "soc0", check_soc(self.soc0))
        set_(self, "dt_s", check_plant_step(self.dt_s))
        if self.driver not in DRIVER_MODES:
            raise InputError("driver", f"must be one of {', '.join(DRIVER_MODES)}, got {self.driver!r}")
        if self.cycle is None and self.driver != "manual":
            raise InputError("cycle", f"driver {self.driver!r} needs a cycle (only manual driving runs without one)")
        if self.kernel not in KERNELS:
            raise InputError("kernel", f"must be one of {', '.join(KERNELS)}, got {self.kernel!r}")
        check_time_scale(self.time_scale)
        if self.strategy is not None and self.strategy not in strategy_names():
            raise InputError("strategy", f"must be one of {', '.join(strategy_names())}, got {self.strategy!r}")
        if self.ambient_c is not None:
            set_(self, "ambient_c", coerce_field("environment", field_of("environment.ambient_c"), self.ambient_c))
        if self.start is not None and self.start not in STARTS:
            raise InputError("start", f"must be one of {', '.join(STARTS)}, got {self.start!r}")
        set_(self, "overrides", _override_pairs(self.overrides))

    # ----- what a run takes from it ---------------------------------------------------------

    def changes(self) -> dict[str, Any]:
        """What the run changes in its car, by `section.key`: the overrides, then the air, the
        start and the strategy where the spec names them."""
        out = dict(self.overrides)
        for key, value in (("environment.ambient_c", self.ambient_c), ("environment.start", self.start),
                           ("controller.strategy", self.strategy)):
            if value is not None:
                out[key] = value
        return out

    def params(self, base: Params) -> Params:
        """The car of this run: `base` with the spec's changes."""
        changes = self.changes()
        return base.with_overrides(changes) if changes else base

    def without_changes(self) -> "RunSpec":
        """The same drive with no change to the car (for a car that carries them already)."""
        return dataclasses.replace(self, strategy=None, ambient_c=None, start=None, overrides=())

    def drive(self, load: Callable[[str], Cycle] = load_cycle) -> Cycle | None:
        """The cycle driven, repeats included (`load` turns a name into a cycle: the library's
        names on a server, any file on the command line); None for manual driving."""
        if self.cycle is None:
            return None
        cycle = self.cycle if isinstance(self.cycle, Cycle) else load(self.cycle)
        return cycle.repeated(self.repeat)

    @property
    def cycle_name(self) -> str | None:
        return self.cycle.name if isinstance(self.cycle, Cycle) else self.cycle

    def settings(self) -> dict[str, Any]:
        """The spec as plain values, as a log's header and a run's record name it."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out["cycle"] = self.cycle_name
        out["overrides"] = dict(self.overrides)
        return out


FIELDS = {f.name: f.metadata for f in dataclasses.fields(RunSpec)}  # each setting's help and the runs that take it


def fields_for(run: str) -> tuple[str, ...]:
    """The settings a kind of run takes (`PACED`, `BATCH`, `STUDY`)."""
    return tuple(name for name, meta in FIELDS.items() if run in meta["runs"])

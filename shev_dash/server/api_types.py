"""What the API's routes share: the checked names and values of requests, the strict base
of request bodies, and the shapes of answers (an error that names its field; JSON without
NaN)."""

from __future__ import annotations

import dataclasses
import math
from typing import Annotated, Any, Literal

from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field, PlainValidator, WithJsonSchema, create_model

from sim_core.blocks.thermal import STARTS
from sim_core.params import field_of
from sim_core.paramspec import MAX_TABLE_POINTS
from sim_core.runspec import FIELDS, TIME_SCALE_MAX, TIME_SCALE_MIN, RunSpec, fields_for
from sim_core.simulator import DRIVER_MODES
from sim_core.strategies import names as strategy_names

MAX_UPLOAD_BYTES = 1_000_000  # a cycle file or a parameter set, from the API or the dashboard
MAX_JSON_BYTES = 64 * 1024  # any other request body: refused (413) before it is read further or parsed
UPLOAD_ROUTES = {"/api/cycles": MAX_UPLOAD_BYTES, "/api/datasets/": MAX_UPLOAD_BYTES}  # routes (or their prefix, /) of files


def upload_limit(path: str) -> int:
    """The most bytes a request's body to `path` may have."""
    for route, limit in UPLOAD_ROUTES.items():
        if path == route or (route.endswith("/") and path.startswith(route)):
            return limit
    return MAX_JSON_BYTES
MAX_ERRORS_SHOWN = 10  # a body with many wrong values is answered with the first few
DT_CHOICES = (0.0002, 0.00025, 0.0005, 0.001, 0.002, 0.0025, 0.005, 0.01)  # plant steps that divide the 10 ms control step
CYCLE_PATTERN = r"^[A-Za-z0-9_-]{1,40}$"

CycleName = Annotated[str, Field(pattern=CYCLE_PATTERN, description="a built-in or uploaded cycle (GET /api/cycles)")]


def _strategy_name(value):
    if not isinstance(value, str) or value not in strategy_names():
        raise ValueError(f"must be one of {', '.join(strategy_names())} (GET /api/strategies)")
    return value


class _RegisteredStrategies:
    """The schema lists the strategies registered when it is generated."""

    def __get_pydantic_json_schema__(self, core_schema, handler):
        return {"type": "string", "enum": list(strategy_names()), "description": "a registered strategy (GET /api/strategies)"}


# checked against the strategy registry when a request arrives (a strategy can be added later)
StrategyName = Annotated[str, PlainValidator(_strategy_name), _RegisteredStrategies()]
DriverMode = Literal[DRIVER_MODES]  # type: ignore[valid-type]
SocValue = Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False, description="state of charge (battery.check_soc)")]


# a table parameter's points, cut short at their count before any value is checked
TableValue = Annotated[list[float], Field(max_length=MAX_TABLE_POINTS)]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


def _time_scale(value):
    if value == "max":
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not TIME_SCALE_MIN <= value <= TIME_SCALE_MAX:
        raise ValueError(f"must be a number in [{TIME_SCALE_MIN}, {TIME_SCALE_MAX}] or 'max'")
    return float(value)


TimeScaleValue = Annotated[Any, PlainValidator(_time_scale), WithJsonSchema(
    {"anyOf": [{"type": "number", "minimum": TIME_SCALE_MIN, "maximum": TIME_SCALE_MAX}, {"const": "max"}]})]
_AMBIENT = field_of("environment.ambient_c").metadata  # the range its declaration accepts, stated once there
AmbientC = Annotated[float, Field(ge=_AMBIENT["ge"], le=_AMBIENT["le"], allow_inf_nan=False, description=_AMBIENT["doc"])]
ParamKey = Annotated[str, Field(pattern=r"^[a-z_]+\.[a-z0-9_]+$", description="section.key (GET /api/params)")]
MAX_BATCH_REPEAT = 50

# The network's form of the run spec's settings: each one's type, with the ranges and names the
# schema states (a cycle by name only: no file path comes from the network); a setting without
# an entry here is taken as its field's own type. The kernel stays on this machine's command line.
SPEC_TYPES: dict[str, Any] = {
    "cycle": CycleName | None,
    "repeat": Annotated[int, Field(ge=1, le=MAX_BATCH_REPEAT)],
    "soc0": SocValue,
    "dt_s": Literal[DT_CHOICES],  # type: ignore[valid-type]
    "driver": DriverMode,
    "time_scale": TimeScaleValue,
    "strategy": StrategyName | None,
    "ambient_c": AmbientC | None,
    "start": Literal[STARTS] | None,  # type: ignore[valid-type]
    "overrides": dict[ParamKey, float | bool | TableValue | StrategyName],
}
NOT_FROM_THE_NETWORK = ("kernel",)


class SpecRequest(Strict):
    """A request body of run settings (`spec_request`)."""

    def to_spec(self, **fixed) -> RunSpec:
        """The run spec it asks for (each setting checked by the model's own rule for it)."""
        values = {name: getattr(self, name) for name in FIELDS if name in type(self).model_fields}
        return RunSpec(**{**values, **fixed})


def spec_request(name: str, run: str, defaults: dict | None = None, skip: tuple[str, ...] = (), **extra) -> type[SpecRequest]:
    """The body of a request that starts a `run` (`runspec.PACED`, `BATCH`, `STUDY`): every
    setting the spec declares for it (but `skip`), with the spec's help, and `extra` fields of
    the request's own (`name=(type, Field(...))`, one of the spec's given its own form)."""
    spec = {f.name: f for f in dataclasses.fields(RunSpec)}
    fields = {}
    for setting in fields_for(run):
        if setting in NOT_FROM_THE_NETWORK or setting in skip:
            continue
        kind = SPEC_TYPES.get(setting, spec[setting].type)
        default = (defaults or {}).get(setting, {} if setting == "overrides" else spec[setting].default)
        fields[setting] = (kind, Field(default, description=FIELDS[setting]["doc"]))
    return create_model(name, __base__=SpecRequest, **{**fields, **extra})


def field_error(status: int, field: str, message: str) -> JSONResponse:
    return JSONResponse(status_code=status, content={"detail": [{"loc": [field], "msg": message}]})


def finite(value):
    """JSON has no NaN or infinity: they become null."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite(v) for v in value]
    return value

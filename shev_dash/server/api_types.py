"""What the API's routes share: the checked names and values of requests, the strict base
of request bodies, and the shapes of answers (an error that names its field; JSON without
NaN)."""

from __future__ import annotations

import math
from typing import Annotated, Literal

from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field, PlainValidator

from sim_core.simulator import DRIVER_MODES
from sim_core.strategies import names as strategy_names

MAX_BATCH_SIM_S = 6 * 3600
MAX_UPLOAD_BYTES = 1_000_000  # a cycle file or a parameter set, from the API or the dashboard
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


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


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

"""The API of sweeps and calibrations: jobs like batch runs (submit, status and progress,
cancel, results), their tables and best parameter sets, and loading a best set into the live
car. Requests name parameters, cycles and strategies, which are checked against their lists;
no file path is taken from the network, and the files served are the study's own by id."""

from __future__ import annotations

import json
from typing import Annotated, Literal

from fastapi import APIRouter, Depends, HTTPException, Path as PathParam
from fastapi.responses import FileResponse, Response
from pydantic import Field

from sim_core.params import refuse_paths
from sim_core.runspec import STUDY

from ..extras import require
from ..service.rig import MAX_STUDY_POINTS, MAX_TRIALS, Rig
from ..studies.jobs import QueueFull
from ..studies.study_jobs import STUDY_PATTERN, study_rows
from .api_run import rig
from .api_types import ParamKey, StrategyName, Strict, field_error, finite, spec_request


Value = float | bool | StrategyName
StudyId = Annotated[str, PathParam(pattern=STUDY_PATTERN)]


class Span(Strict):
    start: float = Field(allow_inf_nan=False)
    stop: float = Field(allow_inf_nan=False)
    count: int = Field(ge=1, le=1000)


SEED = (int, Field(0, ge=0, le=2**31 - 1, description="random design or sampler seed"))
SweepRequest = spec_request("SweepRequest", STUDY, skip=("strategy",), seed=SEED, strategies=(
    list[StrategyName], Field(default_factory=list, max_length=16, description="default: the live car's strategy")), vary=(
    dict[ParamKey, Annotated[list[Value], Field(max_length=MAX_STUDY_POINTS)] | Span],
    Field(default_factory=dict, max_length=16, description="section.key: a list of values, or {start, stop, count}")),
    design=(Literal["grid", "random"], "grid"),
    points=(int, Field(20, ge=1, le=MAX_STUDY_POINTS, description="random design: points to draw")),
    optimum=(bool, Field(False, description="also each point's gap to the DP optimum (a solve per car and final SOC, cached)")))
CalibrationRequest = spec_request("CalibrationRequest", STUDY, seed=SEED, strategy=(StrategyName, Field(
    ..., description="the strategy to calibrate")), objective=(Annotated[str, Field(pattern=r"^[a-z_.]+$")],
                                                               "fuel_corrected_l_per_100km"), constraints=(
    list[Annotated[str, Field(max_length=200)]],
    Field(default_factory=list, max_length=16, description='e.g. "soc_min>=0.6", "abs(soc_final-soc_initial)<=0.02"')),
    trials=(int, Field(50, ge=1, le=MAX_TRIALS)), space=(
    dict[ParamKey, Annotated[list[Annotated[float, Field(allow_inf_nan=False)]], Field(min_length=2, max_length=2)]],
    Field(default_factory=dict, max_length=16, description="section.key: [low, high] of a numeric parameter, within its "
                                                           "bounds; replacing or adding to the strategy's own ranges")),
    optimum=(bool, Field(True, description="at the end, the baseline's and the best trial's gaps to the DP optimum")))


router = APIRouter()


def queued(submit) -> dict:
    require("studies")
    try:
        return submit()
    except QueueFull as exc:
        return field_error(429, "study", str(exc))


@router.post("/api/sweeps", status_code=202)
def sweep(req: SweepRequest, the_rig: Rig = Depends(rig)) -> dict:  # type: ignore[valid-type]
    """Queue a sweep: every point of the design run on the Dask cluster; follow it at
    GET /api/studies/{id}, its rows at GET /api/studies/{id}/rows."""
    refuse_paths(req.vary)
    vary = {key: (f"{values.start!r}:{values.stop!r}:{values.count}" if isinstance(values, Span)
                  else ",".join(json.dumps(v) for v in values)) for key, values in req.vary.items()}
    return queued(lambda: the_rig.submit_sweep(req.to_spec(), vary, list(dict.fromkeys(req.strategies)), req.model_dump(),
                                               design=req.design, points=req.points, seed=req.seed, optimum=req.optimum))


@router.post("/api/calibrations", status_code=202)
def calibration(req: CalibrationRequest, the_rig: Rig = Depends(rig)) -> dict:  # type: ignore[valid-type]
    """Queue a calibration (optuna on the Dask cluster); its best parameter set at
    GET /api/studies/{id}/best.toml, or into the live car with POST /api/studies/{id}/apply."""
    refuse_paths(req.space)
    space = [f"{k}={low!r}:{high!r}" for k, (low, high) in req.space.items()]
    return queued(lambda: the_rig.submit_calibration(req.to_spec(), req.objective, req.constraints, req.trials, space,
                                                     req.model_dump(), seed=req.seed, optimum=req.optimum))


def study_or_404(action, study_id: str):
    try:
        return action(study_id)
    except KeyError:
        raise HTTPException(404, detail=[{"loc": ["study_id"], "msg": f"no study {study_id}"}]) from None


@router.get("/api/studies")
def list_studies(the_rig: Rig = Depends(rig)) -> list[dict]:
    return [finite(s) for s in the_rig.studies.list()]


@router.get("/api/studies/{study_id}")
def get_study(study_id: StudyId, the_rig: Rig = Depends(rig)) -> dict:
    studies = the_rig.studies
    return finite({**study_or_404(studies.get, study_id), "dask_dashboard": studies.dashboard_link()})


@router.get("/api/studies/{study_id}/rows")
def rows(study_id: StudyId, the_rig: Rig = Depends(rig)) -> Response:
    table = study_or_404(lambda sid: study_rows(the_rig.studies, sid), study_id)
    return Response(json.dumps(table), media_type="application/json")


def study_file(study_id: str, where, what: str, media_type: str, suffix: str):
    path = study_or_404(where, study_id)
    if not path.exists():
        raise HTTPException(404, detail=[{"loc": ["study_id"], "msg": f"study {study_id} has no {what} (yet)"}])
    return FileResponse(path, media_type=media_type, filename=f"{study_id}{suffix}")


@router.get("/api/studies/{study_id}/table.parquet")
def table(study_id: StudyId, the_rig: Rig = Depends(rig)):
    return study_file(study_id, the_rig.studies.table_path, "table", "application/vnd.apache.parquet", ".parquet")


@router.get("/api/studies/{study_id}/best.toml")
def best(study_id: StudyId, the_rig: Rig = Depends(rig)):
    return study_file(study_id, the_rig.studies.best_file, "best parameter set", "application/toml", ".toml")


@router.post("/api/studies/{study_id}/cancel")
def cancel(study_id: StudyId, the_rig: Rig = Depends(rig)) -> dict:
    return finite(study_or_404(the_rig.studies.cancel, study_id))


@router.post("/api/studies/{study_id}/apply")
def apply(study_id: StudyId, the_rig: Rig = Depends(rig)) -> dict:
    """Load the study's best parameter set into the live car (during a run, its live
    parameters only: a calibration's parameters are live)."""
    best = study_or_404(the_rig.load_best, study_id)
    return {"applied": study_id, "strategy": best.controller.strategy}

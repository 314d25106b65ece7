"""The API of sweeps and calibrations: jobs like batch runs (submit, status and progress,
cancel, results), their tables and best parameter sets, and loading a best set into the live
car. Requests name parameters, cycles and strategies, which are checked against their lists;
no file path is taken from the network, and the files served are the study's own by id."""

from __future__ import annotations

import json
from typing import Annotated, Literal

from fastapi import APIRouter, HTTPException, Path as PathParam
from fastapi.responses import FileResponse, Response
from pydantic import Field

from sim_core.errors import InputError
from sim_core.params import load_params, refuse_paths

from .api_types import DT_CHOICES, MAX_BATCH_SIM_S, CycleName, SocValue, StrategyName, Strict, field_error, finite
from ..studies.design import design_points, parse_constraint, parse_variation
from ..extras import require
from ..studies.study_jobs import STUDY_PATTERN, StudyQueueFull, study_rows

MAX_STUDY_POINTS = 5000
MAX_TRIALS = 2000
ParamKey = Annotated[str, Field(pattern=r"^[a-z_]+\.[a-z0-9_]+$", description="section.key (GET /api/params)")]


Value = float | bool | StrategyName
StudyId = Annotated[str, PathParam(pattern=STUDY_PATTERN)]


class Span(Strict):
    start: float = Field(allow_inf_nan=False)
    stop: float = Field(allow_inf_nan=False)
    count: int = Field(ge=1, le=1000)


class StudySettings(Strict):
    cycle: CycleName = "arterial"
    soc0: SocValue = 0.7
    dt_s: Literal[DT_CHOICES] = 0.001  # type: ignore[valid-type]
    repeat: int = Field(1, ge=1, le=50)
    seed: int = Field(0, ge=0, le=2**31 - 1)
    overrides: dict[ParamKey, Value | list[float]] = Field(
        default_factory=dict, description="section.key: value fixed for every point (no file paths)")


class SweepRequest(StudySettings):
    strategies: list[StrategyName] = Field(default_factory=list, max_length=16,
                                           description="default: the live car's strategy")
    vary: dict[ParamKey, Annotated[list[Value], Field(max_length=MAX_STUDY_POINTS)] | Span] = Field(
        default_factory=dict, max_length=16, description="section.key: a list of values, or {start, stop, count}")
    design: Literal["grid", "random"] = "grid"
    points: int = Field(20, ge=1, le=MAX_STUDY_POINTS, description="random design: points to draw")
    optimum: bool = Field(False, description="also each point's gap to the DP optimum (a solve per car and final SOC, cached)")


class CalibrationRequest(StudySettings):
    strategy: StrategyName
    objective: Annotated[str, Field(pattern=r"^[a-z_.]+$")] = "fuel_corrected_l_per_100km"
    constraints: list[Annotated[str, Field(max_length=200)]] = Field(
        default_factory=list, max_length=16, description='e.g. "soc_min>=0.6", "abs(soc_final-soc_initial)<=0.02"')
    trials: int = Field(50, ge=1, le=MAX_TRIALS)
    space: dict[ParamKey, Annotated[list[Annotated[float, Field(allow_inf_nan=False)]], Field(min_length=2, max_length=2)]] = Field(
        default_factory=dict, max_length=16,
        description="section.key: [low, high] of a numeric parameter, within its bounds; replacing or adding to the "
                    "strategy's own ranges")
    optimum: bool = Field(True, description="at the end, the baseline's and the best trial's gaps to the DP optimum")


def study_routes(svc) -> APIRouter:
    router = APIRouter()
    runner, library, studies = svc.runner, svc.library, svc.studies

    def settings(req: StudySettings):
        cycle = library.load(req.cycle)
        if cycle.duration_s * req.repeat > MAX_BATCH_SIM_S:
            raise InputError("repeat", f"a point would simulate {cycle.duration_s * req.repeat:.0f} s; "
                                       f"the limit is {MAX_BATCH_SIM_S} s")
        refuse_paths(req.overrides)
        params = runner.base_params.with_overrides(dict(req.overrides)) if req.overrides else runner.base_params
        options = {"repeat": req.repeat, "soc0": req.soc0, "dt_s": req.dt_s}
        return params, cycle, options

    def queued(kind: str, request: dict, total: int, work: tuple):
        require("studies")
        try:
            return studies.submit(kind, request, total, work)
        except StudyQueueFull as exc:
            return field_error(429, "study", str(exc))

    @router.post("/api/sweeps", status_code=202)
    def sweep(req: SweepRequest) -> dict:
        """Queue a sweep: every point of the design run on the Dask cluster; follow it at
        GET /api/studies/{id}, its rows at GET /api/studies/{id}/rows."""
        params, cycle, options = settings(req)
        refuse_paths(req.vary)
        variations = []
        for key, spec in req.vary.items():
            text = (f"{spec.start!r}:{spec.stop!r}:{spec.count}" if not isinstance(spec, list)
                    else ",".join(json.dumps(v) for v in spec))
            if isinstance(spec, list) and not spec:
                raise InputError(key, "give at least one value")
            variations.append(parse_variation(f"{key}={text}"))
        names = list(dict.fromkeys(req.strategies)) or [params.controller.strategy]
        points = design_points(variations, names, req.design, req.points, req.seed, limit=MAX_STUDY_POINTS)
        request = req.model_dump()
        return queued("sweep", request, len(points),
                      ("sweep", params, cycle, variations, names, {**options, "design": req.design, "count": req.points,
                                                                   "seed": req.seed, "optimum": req.optimum}))

    @router.post("/api/calibrations", status_code=202)
    def calibration(req: CalibrationRequest) -> dict:
        """Queue a calibration (optuna on the Dask cluster); its best parameter set at
        GET /api/studies/{id}/best.toml, or into the live car with POST /api/studies/{id}/apply."""
        from ..studies.calibrate import search_space
        from ..studies.sweep import figure_keys
        params, cycle, options = settings(req)
        refuse_paths(req.space)
        keys = figure_keys()
        if req.objective not in keys:
            raise InputError("objective", f"unknown figure {req.objective!r} (known: {', '.join(sorted(keys))})")
        constraints = [parse_constraint(text, keys) for text in req.constraints]
        dims = search_space(req.strategy, [f"{k}={low!r}:{high!r}" for k, (low, high) in req.space.items()])
        return queued("calibration", req.model_dump(), req.trials,
                      ("calibration", params, cycle, req.strategy, req.objective, constraints, dims,
                       {**options, "seed": req.seed, "optimum": req.optimum}))

    def study_or_404(action, study_id: str):
        try:
            return action(study_id)
        except KeyError:
            raise HTTPException(404, detail=[{"loc": ["study_id"], "msg": f"no study {study_id}"}]) from None

    @router.get("/api/studies")
    def list_studies() -> list[dict]:
        return [finite(s) for s in studies.list()]

    @router.get("/api/studies/{study_id}")
    def get_study(study_id: StudyId) -> dict:
        return finite({**study_or_404(studies.get, study_id), "dask_dashboard": studies.dashboard_link()})

    @router.get("/api/studies/{study_id}/rows")
    def rows(study_id: StudyId) -> Response:
        table = study_or_404(lambda sid: study_rows(studies, sid), study_id)
        return Response(json.dumps(table), media_type="application/json")

    def study_file(study_id: str, where, what: str, media_type: str, suffix: str):
        path = study_or_404(where, study_id)
        if not path.exists():
            raise HTTPException(404, detail=[{"loc": ["study_id"], "msg": f"study {study_id} has no {what} (yet)"}])
        return FileResponse(path, media_type=media_type, filename=f"{study_id}{suffix}")

    @router.get("/api/studies/{study_id}/table.parquet")
    def table(study_id: StudyId):
        return study_file(study_id, studies.table_path, "table", "application/vnd.apache.parquet", ".parquet")

    @router.get("/api/studies/{study_id}/best.toml")
    def best(study_id: StudyId):
        return study_file(study_id, studies.best_file, "best parameter set", "application/toml", ".toml")

    @router.post("/api/studies/{study_id}/cancel")
    def cancel(study_id: StudyId) -> dict:
        return finite(study_or_404(studies.cancel, study_id))

    @router.post("/api/studies/{study_id}/apply")
    def apply(study_id: StudyId) -> dict:
        """Load the study's best parameter set into the live car (during a run, its live
        parameters only: a calibration's parameters are live)."""
        path = study_or_404(studies.best_file, study_id)
        if not path.exists():
            raise InputError("study_id", f"study {study_id} has no best parameter set")
        best = load_params(path)
        runner.load_params(best)
        return {"applied": study_id, "strategy": best.controller.strategy}

    return router

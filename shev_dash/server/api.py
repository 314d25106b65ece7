"""REST API: the dashboard's control for scripts, plus run history and batch jobs.

OpenAPI at /openapi.json, docs at /docs. The schema states the ranges and names the server
enforces; every bad request gets a 4xx whose detail names the field. Access follows
`security.AccessPolicy`: foreign Hosts and Origins are refused; every request but
/api/health and the pages' scripts and styles needs a token (`Authorization: Bearer <token>`,
or the cookie the URL `serve` printed sets): the view token reads, and every request that can
change anything (POST, PUT, PATCH, DELETE) needs the session token. A page asked for without
one is a page saying how to get in. No CORS headers are sent; every answer has the secure
headers.

Reads cannot disturb the clock: the live state is encoded once per frame and shared by every
poller; traces and log exports of past runs are built in a reader process (encoding or
converting hundreds of thousands of samples holds the interpreter lock) and cached; a
download is streamed from a file opened once, so a newer export renamed into place meanwhile
cannot cut it short. Pedals are handled on the event loop, never queued behind reads.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import multiprocessing
import os
import re
import shutil
import threading
from collections import OrderedDict
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Body, FastAPI, HTTPException, Path as PathParam, Query, Request, WebSocket, WebSocketDisconnect
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse, RedirectResponse, Response, StreamingResponse
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, Field, PlainValidator, ValidationError, WithJsonSchema, create_model

from sim_core.blocks.thermal import STARTS
from sim_core.errors import InputError
from sim_core.params import SECTIONS, refuse_paths
from sim_core.paramspec import describe
from sim_core.strategies import registry, strategies

from .. import __version__
from .api_studies import study_routes
from .api_types import (CYCLE_PATTERN, DT_CHOICES, MAX_BATCH_SIM_S, MAX_UPLOAD_BYTES, CycleName, DriverMode, SocValue, StrategyName,
                        Strict, field_error, finite)
from ..io.export import MEDIA_TYPES, export_journal, sample_at, trace_json
from ..studies.batch_jobs import BatchJobs, QueueFull
from ..io.library import CycleLibrary
from ..io.report import ReportError, run_report_html
from ..live.realtime import DASHBOARD_DIRECT, DRIVE_PAGE_PEDALS, TIME_SCALE_MAX, TIME_SCALE_MIN, RealtimeRunner, RunConfig
from .security import SECURITY_HEADERS, AccessPolicy, how_to_get_in_page, script_hash_policy
from ..extras import MissingExtra
from ..io.store import DiskFull, RunStore, check_run_id
from ..studies.study_jobs import StudyJobs

JOB_PATTERN = r"^b[0-9]{5}$"
RUN_LIST_PATTERN = r"^[0-9-]{19,24}(,[0-9-]{19,24}){0,7}$"
TRACE_CACHE = 32
READ_TIMEOUT_S = 300.0

UNION_TAG = re.compile(r"^(constrained-\w+|literal\[.*\]|function-\w+.*|float|int|bool|str|list\[.*\]|none)$")


def _time_scale(value):
    if value == "max":
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not TIME_SCALE_MIN <= value <= TIME_SCALE_MAX:
        raise ValueError(f"must be a number in [{TIME_SCALE_MIN}, {TIME_SCALE_MAX}] or 'max'")
    return float(value)


TimeScaleValue = Annotated[Any, PlainValidator(_time_scale), WithJsonSchema(
    {"anyOf": [{"type": "number", "minimum": TIME_SCALE_MIN, "maximum": TIME_SCALE_MAX}, {"const": "max"}]})]


def web_dir() -> Path:
    """The installed pages (the project's `web/` folder, packaged as `shev_dash.web`); from a
    source tree that is not installed, `web/` itself."""
    try:
        import shev_dash.web as pages
    except ModuleNotFoundError:
        return Path(__file__).resolve().parents[2] / "web"
    return Path(next(iter(pages.__path__)))


AmbientC = Annotated[float, Field(ge=-40.0, le=50.0, allow_inf_nan=False, description="air temperature, degC")]
Start = Annotated[Literal[STARTS], Field(description="warm: the engine at its thermostat; cold: engine and pack "  # type: ignore[valid-type]
                                                       "soaked at the ambient temperature")]


class RunRequest(Strict):
    cycle: CycleName | None = Field("arterial", description="null for manual driving without a cycle")
    strategy: StrategyName | None = None
    driver: DriverMode = "pi"
    soc0: SocValue = 0.7
    ambient_c: AmbientC | None = Field(None, description="environment.ambient_c for this run and after (default: as set)")
    start: Start | None = Field(None, description="environment.start for this run and after (default: as set)")
    time_scale: TimeScaleValue = Field(1.0, description=f"{TIME_SCALE_MIN} to {TIME_SCALE_MAX}, or 'max' for as fast as possible")


class Pedals(Strict):
    accelerator: float = Field(ge=0.0, le=1.0, allow_inf_nan=False)
    brake: float = Field(ge=0.0, le=1.0, allow_inf_nan=False)


class TimeScale(Strict):
    time_scale: TimeScaleValue


class BatchRequest(Strict):
    cycle: CycleName = "arterial"
    strategy: StrategyName | None = None
    soc0: SocValue = 0.7
    dt_s: Literal[DT_CHOICES] = 0.001  # type: ignore[valid-type]
    repeat: int = Field(1, ge=1, le=50)
    ambient_c: AmbientC | None = Field(None, description="environment.ambient_c (default: the server's)")
    start: Start | None = Field(None, description="environment.start (default: the server's)")
    overrides: dict[Annotated[str, Field(pattern=r"^[a-z_]+\.[a-z0-9_]+$")], float | bool | list[float] | StrategyName] = Field(
        default_factory=dict, description="section.key: value, as `shev-dash run --set` (no file paths)")
    optimum: bool = Field(True, description="also the DP optimum of the car on the cycle and the run's gap to it "
                                            "(cycles up to 3000 s; solved once per car, cycle and final SOC, then cached)")


def environment_overrides(req) -> dict:
    """A request's ambient temperature and start as the `environment` parameters they set."""
    return {f"environment.{key}": value for key, value in (("ambient_c", req.ambient_c), ("start", req.start))
            if value is not None}


def live_params_model() -> type[BaseModel]:
    """The body of PATCH /api/params: every live parameter by its `section.key`, with the
    range its spec declares, so the schema says what the server takes."""
    fields = {}
    for section, cls in SECTIONS.items():
        for f in dataclasses.fields(cls):
            if not f.metadata.get("live"):
                continue
            bounds = {k: f.metadata[k] for k in ("gt", "ge", "lt", "le") if f.metadata.get(k) is not None}
            kind = f.type if isinstance(f.type, str) else f.type.__name__
            if kind == "bool":
                annotation = bool
            elif kind.startswith("tuple"):
                annotation = list[Annotated[float, Field(allow_inf_nan=False, **bounds)]]
            else:
                annotation = Annotated[float, Field(allow_inf_nan=False, **bounds)]
            key = f"{section}.{f.name}"
            fields[f"{section}__{f.name}"] = (annotation | None, Field(None, alias=key, description=f"{f.metadata['doc']} [{f.metadata['unit']}]"))
    return create_model("LiveParameters", __config__=ConfigDict(extra="forbid", strict=True, populate_by_name=False), **fields)



class ReaderPool:
    """One worker process for reads that would hold the interpreter lock for long (traces,
    log conversions); rebuilt if it dies."""

    def __init__(self):
        self._pool: ProcessPoolExecutor | None = None
        self._lock = threading.Lock()

    def call(self, fn, *args):
        for attempt in (1, 2):
            with self._lock:
                if self._pool is None:
                    self._pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"))
                pool = self._pool
            try:
                return pool.submit(fn, *args).result(READ_TIMEOUT_S)
            except BrokenProcessPool:
                with self._lock:
                    if self._pool is pool:
                        self._pool = None
                if attempt == 2:
                    raise

    def shutdown(self) -> None:
        with self._lock:
            if self._pool is not None:
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool = None


class Service:
    """What the routes share: the engine, the run store, the cycle library, the access policy,
    the reader and worker pools, and the caches of encoded answers."""

    def __init__(self, runner: RealtimeRunner, store: RunStore, policy: AccessPolicy, library: CycleLibrary,
                 jobs: BatchJobs, studies: StudyJobs, dashboard_url: str | None):
        self.runner, self.store, self.policy, self.library = runner, store, policy, library
        self.jobs, self.studies, self.dashboard_url = jobs, studies, dashboard_url
        self.readers = ReaderPool()
        self.traces: OrderedDict[tuple, bytes] = OrderedDict()
        self.traces_lock = threading.Lock()
        self.state_cache: dict[str, Any] = {"snapshot": None, "body": b""}

    def run_or_404(self, run_id: str) -> dict:
        check_run_id(run_id)
        try:
            return self.store.get(run_id)
        except KeyError:
            raise HTTPException(404, detail=[{"loc": ["run_id"], "msg": f"no run {run_id}"}]) from None

    def encoded_state(self) -> bytes:
        snap = self.runner.snapshot()
        cache = self.state_cache
        if snap is not cache["snapshot"]:  # replaced whole every frame: encode once per frame
            cache["body"] = json.dumps(finite({**snap, "realtime": self.runner.realtime_figures()})).encode()
            cache["snapshot"] = snap
        return cache["body"]

    def shutdown(self) -> None:
        self.jobs.shutdown()
        self.studies.shutdown()
        self.readers.shutdown()


def no_log(run_id: str) -> HTTPException:
    return HTTPException(404, detail=[{"loc": ["run_id"], "msg": f"run {run_id} has no log"}])


def create_app(runner: RealtimeRunner, store: RunStore, policy: AccessPolicy, library: CycleLibrary | None = None,
               dashboard_url: str | None = None, jobs: BatchJobs | None = None,
               studies: StudyJobs | None = None, token_file: Path | None = None) -> FastAPI:
    """`token_file`: where the page for a browser without a token says the token can be read."""
    library = library or CycleLibrary(store.root / "cycles")
    if runner.cycles is None:
        runner.cycles = library  # the names a client starts a run with are this library's
    svc = Service(runner, store, policy, library, jobs or BatchJobs(store, library.path),
                  studies or StudyJobs(store.root / "studies"), dashboard_url)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI):
        yield
        svc.shutdown()

    # FastAPI's /docs loads Swagger UI from a CDN (a blank page offline); ours is vendored
    app = FastAPI(title="shev-dash", version=__version__, lifespan=lifespan, docs_url=None, redoc_url=None,
                  description="Real-time series-hybrid simulation: run control, live state, run history, batch jobs, "
                              "sweeps and calibrations. "
                              "Every request that changes something needs the session token printed by `shev-dash serve` "
                              "(header `Authorization: Bearer <token>`).")
    _guard(app, policy, token_file)
    for routes in (_live_routes, _control_routes, _cycle_routes, _history_routes, _batch_routes, study_routes):
        app.include_router(routes(svc))
    app.include_router(_page_routes(svc, app))
    app.mount("/web", StaticFiles(directory=web_dir()), name="web")
    app.state.jobs = svc.jobs
    return app


def _guard(app: FastAPI, policy: AccessPolicy, token_file: Path | None) -> None:
    """Errors that name the field, and the access checks every request passes first."""

    @app.exception_handler(InputError)
    async def input_error(request: Request, exc: InputError):
        status = (507 if isinstance(exc, DiskFull) else 501 if isinstance(exc, MissingExtra)
                  else 409 if exc.field == "run" else 422)
        return field_error(status, exc.field, str(exc))

    @app.exception_handler(RequestValidationError)
    async def validation_error(request: Request, exc: RequestValidationError):
        # a union's error carries the member it tried (e.g. "constrained-float") after the
        # field: the detail names the field itself
        details = [{"loc": [str(x) for x in e.get("loc", ()) if not UNION_TAG.match(str(x))], "msg": e.get("msg", ""),
                    "type": e.get("type", "")} for e in exc.errors()]
        return JSONResponse(status_code=422, content={"detail": details})

    @app.middleware("http")
    async def access(request: Request, call_next):
        response = _refusal(request, policy, token_file)
        if response is None:
            response = await call_next(request)
            given = policy.given_token(request.headers, request.url.query)
            if request.method == "GET" and "token" in request.query_params and policy.may_watch(given):
                response.headers["set-cookie"] = policy.set_cookie_header(given)
        for name, value in SECURITY_HEADERS.items():
            response.headers.setdefault(name, value)  # a page with a policy of its own keeps it
        return response


def _is_open(path: str) -> bool:
    """What anyone may fetch: the health check and the pages' scripts, styles and images."""
    return path == "/api/health" or (path.startswith("/web/") and not path.endswith((".html", "/")))


def _is_page(path: str) -> bool:
    return path in ("/", "/drive", "/docs") or (path.startswith("/web/") and path.endswith((".html", "/")))


def _refusal(request: Request, policy: AccessPolicy, token_file: Path | None) -> Response | None:
    """The answer to a request that may not pass, or None."""
    refused = policy.refusal(request.headers.get("host"), request.headers.get("origin"))
    if refused is not None:
        return field_error(*refused)
    path = request.url.path
    if _is_open(path):
        return None
    given = policy.given_token(request.headers, request.url.query)
    if not policy.may_watch(given):
        if _is_page(path):
            return HTMLResponse(how_to_get_in_page("API", str(token_file) if token_file else None), status_code=401)
        return field_error(401, "authorization", "send the session token printed by shev-dash serve "
                                                 "('Authorization: Bearer <token>', or open the URL it printed)")
    if request.method not in ("GET", "HEAD", "OPTIONS") and not policy.token_ok(given):
        return field_error(403, "authorization", "this is the view token: it watches and never drives; "
                                                 "send the session token to change anything")
    return None

def _live_routes(svc: Service) -> APIRouter:
    """The live state: health, the state snapshot (encoded once per frame) and its event stream."""
    router = APIRouter()

    @router.get("/api/health")
    async def health() -> dict:
        return {"status": "ok", "version": __version__, "dashboard": svc.dashboard_url, "control_needs_token": True}

    @router.get("/api/state")
    async def state() -> Response:
        return Response(svc.encoded_state(), media_type="application/json")

    @router.get("/api/stream")
    async def stream(rate_hz: float = Query(10.0, gt=0.0, le=100.0), seconds: float | None = Query(None, gt=0.0, le=86400.0)):
        """Server-sent events: one `data:` line of JSON state per tick."""
        import asyncio

        async def events():
            loop = asyncio.get_running_loop()
            end = None if seconds is None else loop.time() + seconds
            while end is None or loop.time() < end:
                yield b"data: " + svc.encoded_state() + b"\n\n"
                await asyncio.sleep(1.0 / rate_hz)
        return StreamingResponse(events(), media_type="text/event-stream")

    return router


def _control_routes(svc: Service) -> APIRouter:
    """Run control: start, pause, stop, time scale, pedals (HTTP and a websocket), parameters, strategies."""
    router = APIRouter()
    runner, policy, library = svc.runner, svc.policy, svc.library

    @router.post("/api/run")
    def start_run(req: RunRequest | None = None) -> dict:
        req = req or RunRequest()
        if req.cycle is not None:
            library.path(req.cycle)
        environment = environment_overrides(req)
        if environment and runner.status not in ("running", "paused"):
            # the air and the start are the car's parameters: they stay for the runs that follow
            runner.load_params(runner.params.with_overrides(environment))
        run_id = runner.start(RunConfig(cycle=req.cycle, strategy=req.strategy, driver=req.driver, soc0=req.soc0,
                                        time_scale=req.time_scale))
        return {"run_id": run_id, "status": runner.status}

    @router.post("/api/run/{action}")
    def control(action: Literal["pause", "resume", "stop", "reset"]) -> dict:
        {"pause": runner.pause, "resume": runner.resume, "stop": runner.stop, "reset": runner.reset}[action]()
        return {"status": runner.status, "run_id": runner.run_id}

    @router.put("/api/run/time_scale")
    def time_scale(req: TimeScale) -> dict:
        scale = runner.set_time_scale(req.time_scale)
        return {"time_scale": "max" if math.isinf(scale) else scale}

    @router.put("/api/pedals")
    async def pedals(req: Pedals) -> dict:
        runner.set_pedals(req.accelerator, req.brake)
        return {"accelerator": req.accelerator, "brake": req.brake}

    @router.websocket("/api/pedals/ws")
    async def pedals_stream(ws: WebSocket):
        """Pedals at 50-100 Hz from the /drive page: one JSON object {"accelerator", "brake"} per
        message. The HTTP checks do not run for websockets, so they are made here: Host,
        Origin and the token (the page's cookie), else the handshake is refused. A bad message
        is answered with the field at fault; the pedals keep their last good values. A binary
        frame closes the socket with 1003 (unsupported data) and the reason."""
        host, origin = ws.headers.get("host"), ws.headers.get("origin")
        from_dashboard = policy.dashboard_origin_ok(origin)  # its sliders' direct path (web/dashboard.js)
        if not (policy.host_ok(host) and (policy.origin_ok(origin, host) or from_dashboard)
                and policy.token_ok(policy.given_token(ws.headers, ws.url.query))):
            await ws.close(code=1008)
            return
        source = DASHBOARD_DIRECT if from_dashboard else DRIVE_PAGE_PEDALS
        await ws.accept()
        try:
            while True:
                message = await ws.receive()
                if message["type"] == "websocket.disconnect":
                    return
                text = message.get("text")
                if text is None:  # a binary frame: this socket speaks JSON text only
                    await ws.close(code=1003, reason="pedals are JSON text frames: {\"accelerator\": a, \"brake\": b}")
                    return
                try:
                    req = Pedals.model_validate_json(text)
                    runner.set_pedals(req.accelerator, req.brake, source=source)
                except ValidationError as exc:
                    first = exc.errors()[0]
                    await ws.send_json({"error": f"{'.'.join(str(x) for x in first['loc']) or 'message'}: {first['msg']}"})
                except InputError as exc:
                    await ws.send_json({"error": str(exc)})
        except WebSocketDisconnect:
            return

    @router.get("/api/params")
    def get_params() -> dict:
        return {"params": runner.params.to_dict(),
                "schema": {name: describe(cls) for name, cls in SECTIONS.items()}}

    def patch_params(changes=Body(...)) -> dict:
        values = changes.model_dump(by_alias=True, exclude_none=True)
        if not values:
            raise InputError("params", "give at least one section.key: value")
        return {"applied": runner.set_params(values)}

    # the body's model covers the strategies registered when the app is made
    patch_params.__annotations__["changes"] = live_params_model()
    router.patch("/api/params")(patch_params)

    @router.get("/api/strategies")
    def list_strategies() -> list[dict]:
        # a strategy from a file is shown by its file's name: no local path leaves the machine
        return [{"name": info.name, "section": info.section or None, "origin": Path(info.origin).name if ".py:" in info.origin else info.origin,
                 "live": [t.key for t in info.tuning]} for info in strategies()]

    return router


def _cycle_routes(svc: Service) -> APIRouter:
    """The cycle library: list and upload (by name: no path ever comes from the network)."""
    router = APIRouter()
    library = svc.library

    @router.get("/api/cycles")
    def cycles() -> list[dict]:
        return library.summaries()

    @router.post("/api/cycles", status_code=201)
    async def upload_cycle(request: Request, name: str = Query(..., pattern=CYCLE_PATTERN,
                                                               description="name to store the cycle under")) -> dict:
        body = b""
        async for chunk in request.stream():
            body += chunk
            if len(body) > MAX_UPLOAD_BYTES:
                return field_error(413, "body", f"a cycle file may be at most {MAX_UPLOAD_BYTES} bytes")
        try:
            text = body.decode("utf-8")
        except UnicodeDecodeError:
            raise InputError("body", "a cycle file must be UTF-8 text (CSV)") from None
        return library.add(name, text).summary() | {"name": name}

    return router


def _history_routes(svc: Service) -> APIRouter:
    """The run history: runs, their logs (built in the reader processes), reports, traces."""
    router = APIRouter()
    store, readers, traces, traces_lock = svc.store, svc.readers, svc.traces, svc.traces_lock

    @router.get("/api/runs")
    def runs() -> list[dict]:
        return [finite(r) for r in store.list()]

    @router.get("/api/signals")
    def signals() -> list[dict]:
        """Every recorded signal with its unit and meaning (what a trace may ask for)."""
        from sim_core.catalogue import SIGNALS
        return [{"name": sig.name, "unit": sig.unit, "description": sig.description} for sig in SIGNALS]

    @router.get("/api/runs/{run_id}")
    def run(run_id: str) -> dict:
        return finite(svc.run_or_404(run_id))

    @router.get("/api/runs/{run_id}/log")
    def run_log(run_id: str, format: Literal["csv", "parquet", "mf4"] = "csv"):
        """The run's log (a running run's: as far as its journal goes, a second behind)."""
        svc.run_or_404(run_id)
        try:
            path = store.export_file(run_id, format, lambda journal, fmt, target: readers.call(export_journal, journal, fmt, target))
            handle = open(path, "rb")
        except (KeyError, FileNotFoundError):
            raise no_log(run_id) from None
        if store.is_scratch(path):  # built outside a full data directory: gone once opened
            shutil.rmtree(path.parent, ignore_errors=True)
        size = os.fstat(handle.fileno()).st_size

        def chunks():
            with handle:
                while block := handle.read(1 << 20):
                    yield block

        return StreamingResponse(chunks(), media_type=MEDIA_TYPES[format], headers={
            "Content-Length": str(size), "Content-Disposition": f'attachment; filename="shev-{run_id}.{format}"'})

    @router.get("/api/report")
    def report(runs: str = Query(..., pattern=RUN_LIST_PATTERN, description="run ids, comma-separated (up to 8)")) -> Response:
        """A report page (HTML with vector figures) of one run, or a comparison of several."""
        ids = runs.split(",")
        for run_id in ids:
            svc.run_or_404(run_id)
            if not store.journal(run_id).exists():
                raise no_log(run_id)
        try:
            page = readers.call(run_report_html, str(store.root), ids)
        except ReportError as exc:
            raise InputError("runs", str(exc)) from None
        return Response(page, media_type="text/html; charset=utf-8")

    @router.get("/api/runs/{run_id}/trace")
    def run_trace(run_id: str, signals: str = Query("vehicle_speed_kmh,cycle_speed_kmh,soc,battery_power_w,apu_power_w",
                                                    pattern=r"^[a-z0-9_]+(,[a-z0-9_]+){0,39}$"),
                  points: int = Query(1000, ge=10, le=20000)) -> Response:
        svc.run_or_404(run_id)
        journal = store.journal(run_id)
        try:
            size = journal.stat().st_size
        except FileNotFoundError:
            raise no_log(run_id) from None
        key = (run_id, size, signals, points)
        with traces_lock:
            body = traces.get(key)
        if body is None:
            try:
                body = readers.call(trace_json, journal, signals.split(","), points, run_id)
            except FileNotFoundError:
                raise no_log(run_id) from None
            if isinstance(body, tuple):
                raise InputError(*body)
            with traces_lock:
                traces[key] = body
                while len(traces) > TRACE_CACHE:
                    traces.popitem(last=False)
        return Response(body, media_type="application/json")

    @router.get("/api/runs/{run_id}/sample")
    def run_sample(run_id: str, t: float = Query(..., ge=0.0, le=1e7, description="simulated time, s")) -> dict:
        """One recorded sample: every signal at the last row recorded by time `t` (a replay's
        cursor, for scripts)."""
        svc.run_or_404(run_id)
        try:
            return {"run_id": run_id, "t": t, "sample": readers.call(sample_at, store.journal(run_id), t)}
        except FileNotFoundError:
            raise no_log(run_id) from None

    @router.delete("/api/runs/{run_id}")
    def delete_run(run_id: str) -> dict:
        svc.run_or_404(run_id)
        store.delete(run_id)
        return {"deleted": run_id}

    return router


def _batch_routes(svc: Service) -> APIRouter:
    """Batch jobs in worker processes."""
    router = APIRouter()
    runner, library, jobs = svc.runner, svc.library, svc.jobs

    @router.post("/api/batch", status_code=202)
    def batch(req: BatchRequest) -> dict:
        """Queue a batch run (PI driver, as fast as possible); follow it at GET /api/batch/{id}."""
        duration = library.load(req.cycle).duration_s * req.repeat
        if duration > MAX_BATCH_SIM_S:
            raise InputError("repeat", f"the batch would simulate {duration:.0f} s; the limit is {MAX_BATCH_SIM_S} s")
        overrides = dict(req.overrides) | environment_overrides(req)
        refuse_paths(overrides)
        base = runner.base_params
        if req.strategy is not None:
            overrides["controller.strategy"] = req.strategy
        base.with_overrides(overrides)  # every name and value checked now, not in the worker
        try:
            return jobs.submit({"cycle": req.cycle, "strategy": overrides.get("controller.strategy", base.controller.strategy),
                                "soc0": req.soc0, "dt_s": req.dt_s, "repeat": req.repeat, "optimum": req.optimum,
                                "overrides": [f"{k}={json.dumps(v)}" for k, v in overrides.items()],
                                "vehicle": {"params": base.to_dict(), "base_dir": base.base_dir},
                                "strategy_files": registry.file_refs()})
        except QueueFull as exc:
            return field_error(429, "batch", str(exc))

    @router.get("/api/batch")
    def batch_jobs() -> list[dict]:
        return [finite(j) for j in jobs.list()]

    def job_or_404(action, job_id: str) -> dict:
        try:
            return finite(action(job_id))
        except KeyError:
            raise HTTPException(404, detail=[{"loc": ["job_id"], "msg": f"no batch job {job_id}"}]) from None

    @router.get("/api/batch/{job_id}")
    def batch_job(job_id: str = PathParam(pattern=JOB_PATTERN)) -> dict:
        return job_or_404(jobs.get, job_id)

    @router.delete("/api/batch/{job_id}")
    def cancel_batch_job(job_id: str = PathParam(pattern=JOB_PATTERN)) -> dict:
        return job_or_404(jobs.cancel, job_id)

    return router


def _page_routes(svc: Service, app: FastAPI) -> APIRouter:
    """The pages and the offline API docs."""
    router = APIRouter()
    dashboard_url = svc.dashboard_url

    @router.get("/", include_in_schema=False)
    def index():
        return RedirectResponse("/web/index.html")

    @router.get("/drive", include_in_schema=False)
    def drive(request: Request):
        """The pedals page (USB pedals, wheels, gamepads); `?token=` sets the cookie on the way."""
        return RedirectResponse("/web/drive.html")

    @router.get("/docs", include_in_schema=False)
    def docs():
        """The API docs from files shipped with the package (web/vendor/swagger-ui)."""
        vendor = "/web/vendor/swagger-ui"
        page = get_swagger_ui_html(openapi_url=app.openapi_url, title="shev-dash API",
                                   swagger_js_url=f"{vendor}/swagger-ui-bundle.js", swagger_css_url=f"{vendor}/swagger-ui.css",
                                   swagger_favicon_url=f"{vendor}/favicon-32x32.png")
        page.headers["Content-Security-Policy"] = script_hash_policy(page.body.decode())
        return page

    @router.get("/api/dashboard", include_in_schema=False)
    def dashboard() -> dict:
        return {"url": dashboard_url}

    return router

"""REST API: the dashboard's control for scripts, plus run history and batch runs.

OpenAPI at /openapi.json, docs at /docs. Every bad request gets a 4xx whose detail names
the field. Bound beyond loopback, every request that can change a run needs the token
printed at start (`Authorization: Bearer <token>`); reads stay open. No CORS headers are
sent, so other sites' pages cannot script it from a browser.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import re
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, Literal

from fastapi import FastAPI, HTTPException, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, RedirectResponse, StreamingResponse
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, Field

from sim_core.cycles import builtin_names, load_cycle, parse_cycle
from sim_core.errors import InputError
from sim_core.paramspec import describe
from sim_core.params import SECTIONS

from . import __version__
from .export import MEDIA_TYPES
from .realtime import RealtimeRunner, RunConfig
from .security import token_matches
from .store import RunStore, load_log

CYCLE_NAME = re.compile(r"^[A-Za-z0-9_-]{1,40}$")
MAX_CYCLE_BYTES = 1_000_000
MAX_BATCH_SIM_S = 6 * 3600


def web_dir() -> Path:
    """The installed pages (the project's `web/` folder, packaged as `shev_dash.web`); from a
    source tree that is not installed, `web/` itself."""
    try:
        import shev_dash.web as pages
    except ModuleNotFoundError:
        return Path(__file__).resolve().parent.parent / "web"
    return Path(next(iter(pages.__path__)))


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class RunRequest(Strict):
    cycle: str | None = Field("arterial", description="built-in or uploaded cycle name; null for manual driving")
    strategy: Literal["fuzzy", "thermostat", "power-follower", "ecms"] | None = None
    driver: Literal["pi", "manual", "assist"] = "pi"
    soc0: float = Field(0.7, ge=0.0, le=1.0)
    time_scale: float | Literal["max"] = Field(1.0, description="0.1 to 10, or 'max' for as fast as possible")


class Pedals(Strict):
    accelerator: float = Field(ge=0.0, le=1.0, allow_inf_nan=False)
    brake: float = Field(ge=0.0, le=1.0, allow_inf_nan=False)


class TimeScale(Strict):
    time_scale: float | Literal["max"]


class BatchRequest(Strict):
    cycle: str = "arterial"
    strategy: Literal["fuzzy", "thermostat", "power-follower", "ecms"] | None = None
    soc0: float = Field(0.7, ge=0.0, le=1.0)
    dt_s: float = Field(0.001, ge=0.0002, le=0.01)
    repeat: int = Field(1, ge=1, le=50)
    overrides: dict[str, float | int | bool | str | list[float]] = Field(default_factory=dict)


def _batch_job(cycle_path: str, strategy, soc0, dt_s, repeat, overrides):
    from sim_core.errors import InputError as _InputError
    from shev_dash.batch import run_batch
    try:
        return run_batch(cycle_path, strategy=strategy, dt_s=dt_s, repeat=repeat, soc0=soc0,
                         overrides=[f"{k}={json.dumps(v)}" for k, v in overrides.items()])
    except _InputError as exc:
        return {"__error__": [exc.field, str(exc)]}


def create_app(runner: RealtimeRunner, store: RunStore, token: str | None = None,
               dashboard_url: str | None = None) -> FastAPI:
    batch_pool: dict[str, ProcessPoolExecutor] = {}

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI):
        yield
        for pool in batch_pool.values():
            pool.shutdown(wait=False, cancel_futures=True)

    app = FastAPI(title="shev-dash", version=__version__, lifespan=lifespan,
                  description="Real-time series-hybrid simulation: run control, live state, run history, batch runs.")
    cycles_dir = store.root / "cycles"
    cycles_dir.mkdir(exist_ok=True)

    def field_error(status: int, field: str, message: str) -> JSONResponse:
        return JSONResponse(status_code=status, content={"detail": [{"loc": [field], "msg": message}]})

    @app.exception_handler(InputError)
    async def input_error(request: Request, exc: InputError):
        return field_error(422 if exc.field != "run" else 409, exc.field, str(exc))

    @app.exception_handler(RequestValidationError)
    async def validation_error(request: Request, exc: RequestValidationError):
        details = [{"loc": [str(x) for x in e.get("loc", ())], "msg": e.get("msg", ""), "type": e.get("type", "")}
                   for e in exc.errors()]
        return JSONResponse(status_code=422, content={"detail": details})

    @app.middleware("http")
    async def require_token(request: Request, call_next):
        if token and request.method in ("POST", "PUT", "PATCH", "DELETE"):
            given = request.headers.get("authorization", "")
            if not token_matches(f"Bearer {token}", given):
                return field_error(401, "authorization", "this server is bound beyond localhost: send 'Authorization: Bearer <token>' (printed at start)")
        return await call_next(request)

    def resolve_cycle(name: str) -> str:
        if not isinstance(name, str) or not CYCLE_NAME.match(name):
            raise InputError("cycle", f"a cycle name is 1-40 letters, digits, '-' or '_', got {name!r}")
        uploaded = cycles_dir / f"{name}.csv"
        if uploaded.exists():
            return str(uploaded)
        if name in builtin_names():
            return name
        raise InputError("cycle", f"unknown cycle {name!r} (known: {', '.join(all_cycle_names())})")

    def all_cycle_names() -> list[str]:
        return sorted(set(builtin_names()) | {p.stem for p in cycles_dir.glob("*.csv")})

    def run_or_404(run_id: str) -> dict:
        try:
            return store.get(run_id)
        except KeyError:
            raise HTTPException(404, detail=[{"loc": ["run_id"], "msg": f"no run {run_id}"}]) from None

    # ----- health, state, stream -------------------------------------------------------------

    @app.get("/api/health")
    def health() -> dict:
        return {"status": "ok", "version": __version__, "dashboard": dashboard_url, "control_needs_token": bool(token)}

    @app.get("/api/state")
    def state() -> dict:
        snap = dict(runner.snapshot())
        snap["realtime"] = runner.realtime_figures()
        return _finite(snap)

    @app.get("/api/stream")
    async def stream(rate_hz: float = Query(10.0, gt=0.0, le=100.0), seconds: float | None = Query(None, gt=0.0, le=86400.0)):
        """Server-sent events: one `data:` line of JSON state per tick."""
        async def events():
            loop = asyncio.get_running_loop()
            end = None if seconds is None else loop.time() + seconds
            while end is None or loop.time() < end:
                yield f"data: {json.dumps(_finite(runner.snapshot()))}\n\n"
                await asyncio.sleep(1.0 / rate_hz)
        return StreamingResponse(events(), media_type="text/event-stream")

    # ----- run control ---------------------------------------------------------------------------

    @app.post("/api/run")
    def start_run(req: RunRequest | None = None) -> dict:
        req = req or RunRequest()
        cycle = resolve_cycle(req.cycle) if req.cycle is not None else None
        run_id = runner.start(RunConfig(cycle=cycle, strategy=req.strategy, driver=req.driver, soc0=req.soc0,
                                        time_scale=req.time_scale))
        return {"run_id": run_id, "status": runner.status}

    @app.post("/api/run/{action}")
    def control(action: Literal["pause", "resume", "stop", "reset"]) -> dict:
        {"pause": runner.pause, "resume": runner.resume, "stop": runner.stop, "reset": runner.reset}[action]()
        return {"status": runner.status, "run_id": runner.run_id}

    @app.put("/api/run/time_scale")
    def time_scale(req: TimeScale) -> dict:
        scale = runner.set_time_scale(req.time_scale)
        return {"time_scale": "max" if math.isinf(scale) else scale}

    @app.put("/api/pedals")
    def pedals(req: Pedals) -> dict:
        runner.set_pedals(req.accelerator, req.brake)
        return {"accelerator": req.accelerator, "brake": req.brake}

    @app.get("/api/params")
    def get_params() -> dict:
        return {"params": runner.params.to_dict(),
                "schema": {name: describe(cls) for name, cls in SECTIONS.items()}}

    @app.patch("/api/params")
    def patch_params(changes: dict[str, Any]) -> dict:
        return {"applied": runner.set_params(changes)}

    # ----- cycles --------------------------------------------------------------------------------

    @app.get("/api/cycles")
    def cycles() -> list[dict]:
        return [load_cycle(resolve_cycle(n)).summary() | {"name": n} for n in all_cycle_names()]

    @app.post("/api/cycles", status_code=201)
    async def upload_cycle(request: Request, name: str = Query(..., description="name to store the cycle under")) -> dict:
        if not CYCLE_NAME.match(name):
            raise InputError("name", "1-40 letters, digits, '-' or '_'")
        if name in builtin_names():
            raise InputError("name", f"{name!r} is a built-in cycle")
        body = b""
        async for chunk in request.stream():
            body += chunk
            if len(body) > MAX_CYCLE_BYTES:
                return field_error(413, "body", f"a cycle file may be at most {MAX_CYCLE_BYTES} bytes")
        try:
            text = body.decode("utf-8")
        except UnicodeDecodeError:
            raise InputError("body", "a cycle file must be UTF-8 text (CSV)") from None
        cycle = parse_cycle(text, name, source="body")
        (cycles_dir / f"{name}.csv").write_text(text)
        return cycle.summary() | {"name": name}

    # ----- run history -----------------------------------------------------------------------------

    @app.get("/api/runs")
    def runs() -> list[dict]:
        return [_finite(r) for r in store.list()]

    @app.get("/api/runs/{run_id}")
    def run(run_id: str) -> dict:
        return _finite(run_or_404(run_id))

    @app.get("/api/runs/{run_id}/log")
    def run_log(run_id: str, format: Literal["csv", "parquet", "mf4"] = "csv"):
        run_or_404(run_id)
        if run_id == runner.run_id and runner.status in ("running", "paused"):
            runner.checkpoint()
        try:
            path = store.log_file(run_id, format)
        except KeyError:
            raise HTTPException(404, detail=[{"loc": ["run_id"], "msg": f"run {run_id} has no log yet"}]) from None
        return FileResponse(path, media_type=MEDIA_TYPES[format], filename=f"shev-{run_id}.{format}")

    @app.get("/api/runs/{run_id}/trace")
    def run_trace(run_id: str, signals: str = "vehicle_speed_kmh,cycle_speed_kmh,soc,battery_power_w,apu_power_w",
                  points: int = Query(1000, ge=10, le=20000)) -> dict:
        run_or_404(run_id)
        path = store.folder(run_id) / "log.parquet"
        if not path.exists():
            raise HTTPException(404, detail=[{"loc": ["run_id"], "msg": f"run {run_id} has no log yet"}])
        log = load_log(path)
        names = [s for s in signals.split(",") if s]
        unknown = [s for s in names if s not in log.columns]
        if unknown:
            raise InputError("signals", f"unknown signal {unknown[0]!r}")
        n = len(log)
        stride = max(1, n // points)
        out = {"time_s": log.columns["time_s"][::stride]}
        out.update({s: log.columns[s][::stride] for s in names})
        return _finite({"run_id": run_id, "signals": out, "units": {s.name: s.unit for s in log.signals}})

    @app.delete("/api/runs/{run_id}")
    def delete_run(run_id: str) -> dict:
        run_or_404(run_id)
        store.delete(run_id)
        return {"deleted": run_id}

    # ----- batch -------------------------------------------------------------------------------------

    @app.post("/api/batch")
    async def batch(req: BatchRequest) -> dict:
        cycle = resolve_cycle(req.cycle)
        duration = load_cycle(cycle).duration_s * req.repeat
        if duration > MAX_BATCH_SIM_S:
            raise InputError("repeat", f"the batch would simulate {duration:.0f} s; the limit is {MAX_BATCH_SIM_S} s")
        pool = batch_pool.setdefault("pool", ProcessPoolExecutor(max_workers=1))
        # a separate process: the batch cannot take the interpreter lock from the real-time thread
        result = await asyncio.get_running_loop().run_in_executor(
            pool, _batch_job, cycle, req.strategy, req.soc0, req.dt_s, req.repeat, req.overrides)
        if "__error__" in result:
            field, message = result["__error__"]
            return field_error(422, field, message)
        return _finite(result)

    # ----- pages -------------------------------------------------------------------------------------

    @app.get("/", include_in_schema=False)
    def index():
        return RedirectResponse("/web/index.html")

    @app.get("/api/dashboard", include_in_schema=False)
    def dashboard() -> dict:
        return {"url": dashboard_url}

    app.mount("/web", StaticFiles(directory=web_dir()), name="web")
    return app


def _finite(value):
    """JSON has no NaN or infinity: they become null."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value

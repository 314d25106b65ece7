"""REST API: the dashboard's control for scripts, plus run history, batch jobs and studies.

OpenAPI at /openapi.json, docs at /docs. The schema states the ranges and names the server
enforces; every bad request gets a 4xx whose detail names the field. Access follows
`access.AccessPolicy`: foreign Hosts and Origins are refused; every request but /api/health
and the pages' scripts and styles needs a token (`Authorization: Bearer <token>`, or
`?token=` as in the URL `serve` printed; never a cookie): the view token reads, and every
request that can change anything (POST, PUT, PATCH, DELETE) needs the session token. A page
asked for without one is a page saying how to get in. No CORS headers are sent; every answer
has the secure headers.

The routes are thin, one module per area (`api_run`, `api_history`, `api_studies`, `api_mc`): each
gets the rig (`service.rig.Rig`, the use cases the dashboard calls too) through a FastAPI
dependency and turns a request into one call of it.
"""

from __future__ import annotations

import contextlib
import re
import sqlite3
from pathlib import Path

from fastapi import APIRouter, FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse, RedirectResponse, Response
from fastapi.staticfiles import StaticFiles

from sim_core.errors import InputError

from .. import __version__
from ..access import SECURITY_HEADERS, AccessPolicy
from ..extras import MissingExtra
from ..io.store import DiskFull, disk_full
from ..service.rig import Rig
from . import api_history, api_mc, api_run, api_studies
from .api_types import MAX_ERRORS_SHOWN, MAX_JSON_BYTES, field_error, upload_limit
from .security import how_to_get_in_page

UNION_TAG = re.compile(r"^(constrained-\w+|literal\[.*\]|function-\w+.*|float|int|bool|str|list\[.*\]|none)$")


def web_dir() -> Path:
    """The installed pages (the project's `web/` folder, packaged as `shev_dash.web`); from a
    source tree that is not installed, `web/` itself."""
    try:
        import shev_dash.web as pages
    except ModuleNotFoundError:
        return Path(__file__).resolve().parents[2] / "web"
    return Path(next(iter(pages.__path__)))


def create_app(rig: Rig, policy: AccessPolicy, dashboard_url: str | None = None, token_file: Path | None = None) -> FastAPI:
    """`token_file`: where the page for a browser without a token says the token can be read."""
    readers = api_history.Readers()

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI):
        yield
        rig.shutdown()
        readers.shutdown()

    # FastAPI's /docs loads Swagger UI from a CDN (a blank page offline); ours is vendored
    app = FastAPI(title="shev-dash", version=__version__, lifespan=lifespan, docs_url=None, redoc_url=None,
                  description="Real-time series-hybrid simulation: run control, live state, run history, batch jobs, "
                              "sweeps and calibrations. "
                              "Every request that changes something needs the session token printed by `shev-dash serve` "
                              "(header `Authorization: Bearer <token>`).")
    app.state.rig, app.state.policy, app.state.readers = rig, policy, readers
    app.state.live_state, app.state.dashboard_url = api_run.LiveState(rig.runner), dashboard_url
    _guard(app, policy, token_file)
    # a body over MAX_JSON_BYTES (`upload_limit` for files) is refused before it is read
    # whole or parsed: by its Content-Length (`_too_large`), else as it arrives (FastAPI's check)
    for area in (api_run, api_history, api_studies, api_mc):
        app.include_router(area.router, max_body_size=MAX_JSON_BYTES)
    app.include_router(_page_routes(app))
    app.mount("/web", StaticFiles(directory=web_dir()), name="web")
    schema = app.openapi
    app.openapi = lambda: app.openapi_schema or api_run.add_live_parameters_schema(schema())
    return app


def _guard(app: FastAPI, policy: AccessPolicy, token_file: Path | None) -> None:
    """Errors that name the field, and the access checks every request passes first."""

    @app.exception_handler(InputError)
    async def input_error(request: Request, exc: InputError):
        status = (507 if isinstance(exc, DiskFull) else 501 if isinstance(exc, MissingExtra)
                  else 409 if exc.field == "run" else 422)
        return field_error(status, exc.field, str(exc))

    @app.exception_handler(OSError)
    @app.exception_handler(sqlite3.Error)
    async def disk_error(request: Request, exc: Exception):
        """A write the disk refuses for want of room is 507 on every route; any other such
        error stays a server error."""
        if disk_full(exc):
            return field_error(507, "disk", f"the disk of the data directory is full ({getattr(exc, 'strerror', None) or exc}): "
                                            "free some space and try again")
        raise exc

    @app.exception_handler(RequestValidationError)
    async def validation_error(request: Request, exc: RequestValidationError):
        # a union's error carries the member it tried (e.g. "constrained-float") after the
        # field: the detail names the field itself; a body with thousands of wrong values is
        # answered with the first few and their count
        errors = exc.errors()
        details = [{"loc": [str(x) for x in e.get("loc", ()) if not UNION_TAG.match(str(x))], "msg": e.get("msg", ""),
                    "type": e.get("type", "")} for e in errors[:MAX_ERRORS_SHOWN]]
        if len(errors) > MAX_ERRORS_SHOWN:
            details.append({"loc": ["body"], "msg": f"and {len(errors) - MAX_ERRORS_SHOWN} more errors", "type": "more"})
        return JSONResponse(status_code=422, content={"detail": details})



    @app.middleware("http")
    async def access(request: Request, call_next):
        response = _refusal(request, policy, token_file) or _too_large(request)
        if response is None:
            response = await call_next(request)
        for name, value in SECURITY_HEADERS.items():
            response.headers.setdefault(name, value)  # a page with a policy of its own keeps it
        return response


def _too_large(request: Request) -> Response | None:
    """413 naming the body for a request whose Content-Length is over its route's limit,
    before any of it is read. A body without a length is cut off at the same limit as it
    arrives (FastAPI's own check)."""
    try:
        length = int(request.headers.get("content-length", "0"))
    except ValueError:
        return field_error(400, "content-length", "not a number of bytes")
    limit = upload_limit(request.url.path)
    if length > limit:
        return field_error(413, "body", f"the body has {length} bytes; this request may have at most {limit}")
    return None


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

def _page_routes(app: FastAPI) -> APIRouter:
    """The pages and the offline API docs."""
    router = APIRouter()

    def page(path: str, request: Request) -> RedirectResponse:
        """A redirect to one of the pages that keeps `?token=` (the page carries it on)."""
        query = request.url.query
        return RedirectResponse(f"{path}?{query}" if query else path)

    @router.get("/", include_in_schema=False)
    def index(request: Request):
        return page("/web/index.html", request)

    @router.get("/drive", include_in_schema=False)
    def drive(request: Request):
        """The pedals page (USB pedals, wheels, gamepads)."""
        return page("/web/drive.html", request)

    @router.get("/docs", include_in_schema=False)
    def docs():
        """The API docs from files shipped with the package (web/vendor/swagger-ui), started
        by web/docs.js, which sends the page's token with every request Swagger UI makes."""
        vendor = "/web/vendor/swagger-ui"
        return HTMLResponse(
            "<!doctype html><html lang='en'><head><meta charset='utf-8'><title>shev-dash API</title>"
            f"<link rel='stylesheet' href='{vendor}/swagger-ui.css'><link rel='icon' href='{vendor}/favicon-32x32.png'>"
            f"</head><body><div id='swagger-ui' data-openapi='{app.openapi_url}'></div>"
            f"<script src='{vendor}/swagger-ui-bundle.js'></script><script src='/web/docs.js'></script></body></html>")

    @router.get("/api/dashboard", include_in_schema=False)
    def dashboard() -> dict:
        return {"url": app.state.dashboard_url}

    return router

"""The API of the live car: its state (encoded once per frame and shared by every poller) and
its event stream; run control, the time scale and the pedals (HTTP and a websocket, handled on
the event loop, never queued behind reads); the live parameters; the strategies; the cycle
library. Each route checks nothing the service does not: it turns a request into one call of
the rig (`service.rig.Rig`)."""

from __future__ import annotations

import asyncio
import json
import math
from pathlib import Path
from typing import Any, Literal

from fastapi import APIRouter, Body, Depends, Query, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import Response, StreamingResponse
from pydantic import Field, ValidationError

from sim_core.errors import InputError
from sim_core.params import SECTIONS
from sim_core.params import live_params_schema
from sim_core.paramspec import describe
from sim_core.runspec import PACED
from sim_core.strategies import strategies

from .. import __version__
from ..access import AccessPolicy
from ..live.pedals import DASHBOARD_DIRECT, DRIVE_PAGE_PEDALS
from ..service.rig import Rig
from .api_types import CYCLE_PATTERN, UPLOAD_ROUTES, Strict, TimeScaleValue, finite, spec_request

router = APIRouter()

RunRequest = spec_request("RunRequest", PACED)


class Pedals(Strict):
    accelerator: float = Field(ge=0.0, le=1.0, allow_inf_nan=False)
    brake: float = Field(ge=0.0, le=1.0, allow_inf_nan=False)


class TimeScale(Strict):
    time_scale: TimeScaleValue


def rig(request: Request) -> Rig:
    return request.app.state.rig


class LiveState:
    """The live state as the API answers it: encoded once per frame (the snapshot is replaced
    whole every frame), whoever polls."""

    def __init__(self, runner):
        self.runner = runner
        self._snapshot, self._body = None, b""

    def encoded(self) -> bytes:
        snap = self.runner.snapshot()
        if snap is not self._snapshot:
            self._body = json.dumps(finite({**snap.as_json(), "realtime": self.runner.realtime_figures()})).encode()
            self._snapshot = snap
        return self._body


def live_state(request: Request) -> LiveState:
    return request.app.state.live_state


# ----- the live state ------------------------------------------------------------------------------

@router.get("/api/health")
async def health(request: Request) -> dict:
    return {"status": "ok", "version": __version__, "dashboard": request.app.state.dashboard_url, "control_needs_token": True}


@router.get("/api/state")
async def state(live: LiveState = Depends(live_state)) -> Response:
    return Response(live.encoded(), media_type="application/json")


@router.get("/api/stream")
async def stream(rate_hz: float = Query(10.0, gt=0.0, le=100.0), seconds: float | None = Query(None, gt=0.0, le=86400.0),
                 live: LiveState = Depends(live_state)):
    """Server-sent events: one `data:` line of JSON state per tick."""
    async def events():
        loop = asyncio.get_running_loop()
        end = None if seconds is None else loop.time() + seconds
        while end is None or loop.time() < end:
            yield b"data: " + live.encoded() + b"\n\n"
            await asyncio.sleep(1.0 / rate_hz)
    return StreamingResponse(events(), media_type="text/event-stream")


# ----- run control -----------------------------------------------------------------------------------

@router.post("/api/run")
def start_run(req: RunRequest | None = None, the_rig: Rig = Depends(rig)) -> dict:  # type: ignore[valid-type]
    """Start a paced run. Its `ambient_c` and `start` are the car's: they stay for the runs after."""
    run_id = the_rig.start((req or RunRequest()).to_spec())
    return {"run_id": run_id, "status": the_rig.runner.status}


@router.post("/api/run/{action}")
def control(action: Literal["pause", "resume", "stop", "reset"], the_rig: Rig = Depends(rig)) -> dict:
    the_rig.control(action)
    return {"status": the_rig.runner.status, "run_id": the_rig.runner.run_id}


@router.put("/api/run/time_scale")
def time_scale(req: TimeScale, the_rig: Rig = Depends(rig)) -> dict:
    scale = the_rig.set_time_scale(req.time_scale)
    return {"time_scale": "max" if math.isinf(scale) else scale}


@router.put("/api/pedals")
async def pedals(req: Pedals, the_rig: Rig = Depends(rig)) -> dict:
    the_rig.set_pedals(req.accelerator, req.brake, "api")
    return {"accelerator": req.accelerator, "brake": req.brake}


@router.websocket("/api/pedals/ws")
async def pedals_stream(ws: WebSocket):
    """Pedals at 50-100 Hz from the /drive page: one JSON object {"accelerator", "brake"} per
    message. The HTTP checks do not run for websockets, so they are made here: Host, Origin
    and the token (`?token=`, as the pages send it), else the handshake is refused. A bad
    message is answered with the field at fault; the pedals keep their last good values. A
    binary frame closes the socket with 1003 (unsupported data) and the reason."""
    policy: AccessPolicy = ws.app.state.policy
    the_rig: Rig = ws.app.state.rig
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
                the_rig.set_pedals(req.accelerator, req.brake, source)
            except ValidationError as exc:
                first = exc.errors()[0]
                await ws.send_json({"error": f"{'.'.join(str(x) for x in first['loc']) or 'message'}: {first['msg']}"})
            except InputError as exc:
                await ws.send_json({"error": str(exc)})
    except WebSocketDisconnect:
        return


# ----- the car's parameters and strategies -----------------------------------------------------------

@router.get("/api/params")
def get_params(the_rig: Rig = Depends(rig)) -> dict:
    return {"params": the_rig.runner.params.to_dict(), "schema": {name: describe(cls) for name, cls in SECTIONS.items()}}


@router.patch("/api/params", openapi_extra={"requestBody": {"required": True, "content": {
    "application/json": {"schema": {"$ref": "#/components/schemas/LiveParameters"}}}}})
def patch_params(changes: dict[str, Any] = Body(...), the_rig: Rig = Depends(rig)) -> dict:
    """Live parameters by `section.key` (`LiveParameters` lists them with their ranges), each
    checked by its own declaration, in a worker thread (never on the event loop); applied at
    the next step, and answered once applied (up to 2 s), so the next read shows them."""
    return {"applied": the_rig.tune(changes)}


def add_live_parameters_schema(openapi: dict) -> dict:
    """The app's schema with `LiveParameters`: the body of PATCH /api/params, from the
    parameters' declarations (the strategies registered when the schema is made)."""
    openapi.setdefault("components", {}).setdefault("schemas", {})["LiveParameters"] = live_params_schema()
    return openapi


@router.get("/api/strategies")
def list_strategies() -> list[dict]:
    # a strategy from a file is shown by its file's name: no local path leaves the machine
    return [{"name": info.name, "section": info.section or None,
             "origin": Path(info.origin).name if ".py:" in info.origin else info.origin,
             "live": [t.key for t in info.tuning]} for info in strategies()]


# ----- the cycle library ---------------------------------------------------------------------------

@router.get("/api/cycles")
def cycles(the_rig: Rig = Depends(rig)) -> list[dict]:
    return the_rig.library.summaries()


@router.post("/api/cycles", status_code=201, max_body_size=UPLOAD_ROUTES["/api/cycles"], openapi_extra={"requestBody": {
    "required": True, "description": "the cycle file itself (CSV: time_s, speed_kmh[, grade_pct]), not a form",
    "content": {"text/csv": {"schema": {"type": "string"}, "example": "time_s,speed_kmh\n0,0\n10,30\n20,0\n"}}}})
async def upload_cycle(request: Request, name: str = Query(..., pattern=CYCLE_PATTERN, description="name to store the cycle under"),
                       the_rig: Rig = Depends(rig)) -> dict:
    """A cycle file (CSV text, the request's body) stored under `name` (no path ever comes from
    the network): `curl --data-binary @my.csv -H 'Content-Type: text/csv' .../api/cycles?name=my`."""
    if request.headers.get("content-type", "").lower().startswith("multipart/"):
        raise InputError("body", "send the cycle file itself as the body, not as a form: curl --data-binary @FILE.csv "
                                 "-H 'Content-Type: text/csv' ... (not curl -F)")
    body = await request.body()
    try:
        text = body.decode("utf-8")
    except UnicodeDecodeError:
        raise InputError("body", "a cycle file must be UTF-8 text (CSV)") from None
    return the_rig.library.add(name, text).summary() | {"name": name}

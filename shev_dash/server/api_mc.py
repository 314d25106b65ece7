"""The API of the instrument panel (`service.measurement`): every signal with its unit
(`/api/signals`), calculated signals, layouts, data sets with their comparison and DCM
exchange, the triggered recorder (captures), bookmarks and the calibration change log. Names
are checked against their patterns and lists; no file path comes from the network (a layout
or a data set is stored under a checked name in the data directory)."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
from typing import Annotated, Literal

from fastapi import APIRouter, Body, Depends, HTTPException, Path as PathParam, Query, Request
from fastapi.responses import Response
from pydantic import create_model

from sim_core.errors import InputError

from ..mc.captures import CaptureSpec
from ..mc.layouts import NAME as LAYOUT_NAME_PATTERN
from ..service.rig import Rig
from ..xcp import DEFAULT_XCP_PORT
from ..xcp.a2l import a2l
from .api_history import run_or_404
from .api_run import rig
from .api_types import MAX_UPLOAD_BYTES, Strict, finite

router = APIRouter()

LayoutName = Annotated[str, PathParam(pattern=LAYOUT_NAME_PATTERN.pattern)]
SET_PATTERN = r"^[A-Za-z0-9_-]{1,46}$"  # a saved set's name, live, or best-<study id>
SetName = Annotated[str, PathParam(pattern=SET_PATTERN)]
CalculatedName = Annotated[str, PathParam(pattern=r"^[a-z][a-z0-9_]{0,47}$")]
CaptureId = Annotated[str, PathParam(pattern=r"^c[0-9]{5}$")]
TEXT_BODY = {"requestBody": {"required": True, "content": {"text/plain": {"schema": {"type": "string"}}}}}


def who(request: Request) -> str:
    """Who a change is logged as: the API, from this client's address."""
    client = request.client
    return f"api {client.host}" if client else "api"


def not_found(what: str, name: str) -> HTTPException:
    return HTTPException(404, detail=[{"loc": ["path"], "msg": f"no {what} {name!r}"}])


# ----- signals and calculated signals -------------------------------------------------------------

@router.get("/api/signals")
def signals(search: str = Query("", max_length=100, description="words its name, unit or description holds"),
            the_rig: Rig = Depends(rig)) -> list[dict]:
    """Every signal a plot, a display, a calculated signal or a trigger may use, with its unit
    and kind (recorded, drive quality, energy, calculated)."""
    return [v.as_json() for v in the_rig.measure.variables(search)]


class CalculatedBody(Strict):
    expression: str
    unit: str = ""
    description: str = ""


@router.get("/api/calculated")
def calculated(the_rig: Rig = Depends(rig)) -> list[dict]:
    return the_rig.measure.calculated_definitions()


@router.put("/api/calculated/{name}")
def put_calculated(name: CalculatedName, body: CalculatedBody, the_rig: Rig = Depends(rig)) -> dict:
    """A named expression over the recorded signals (see the docs for its functions), with
    its unit; plotted live, in captures, and in the logs of runs started after it."""
    return the_rig.measure.put_calculated(name, body.expression, body.unit, body.description).as_json()


@router.delete("/api/calculated/{name}")
def delete_calculated(name: CalculatedName, the_rig: Rig = Depends(rig)) -> dict:
    try:
        the_rig.measure.remove_calculated(name)
    except KeyError:
        raise not_found("calculated signal", name) from None
    return {"deleted": name}


# ----- layouts -----------------------------------------------------------------------------------

@router.get("/api/layouts")
def layouts(the_rig: Rig = Depends(rig)) -> list[str]:
    return the_rig.measure.layout_names()


@router.get("/api/layouts/{name}")
def get_layout(name: LayoutName, the_rig: Rig = Depends(rig)) -> dict:
    """The layout (JSON), and `missing`: the signals it names that this rig lacks."""
    try:
        layout, missing = the_rig.measure.layout(name)
    except KeyError:
        raise not_found("layout", name) from None
    return {**layout.as_json(), "missing": missing}


@router.put("/api/layouts/{name}")
def put_layout(name: LayoutName, body: dict = Body(...), the_rig: Rig = Depends(rig)) -> dict:
    """Save a layout (plots, displays, calculated signals) under `name` (`default` is built in)."""
    body = {k: v for k, v in body.items() if k not in ("name", "missing")}
    layout, missing = the_rig.measure.save_layout(name, body)
    return {**layout.as_json(), "missing": missing}


@router.delete("/api/layouts/{name}")
def delete_layout(name: LayoutName, the_rig: Rig = Depends(rig)) -> dict:
    try:
        the_rig.measure.delete_layout(name)
    except KeyError:
        raise not_found("layout", name) from None
    return {"deleted": name}


# ----- data sets ----------------------------------------------------------------------------------

@router.get("/api/datasets")
def datasets(the_rig: Rig = Depends(rig)) -> list[dict]:
    """The live set, the saved sets and the best sets of finished calibrations."""
    return the_rig.measure.dataset_list()


@router.get("/api/datasets/compare")
def compare_datasets(a: str = Query(..., pattern=SET_PATTERN), b: str = Query(..., pattern=SET_PATTERN),
                     rtol: float = Query(0.0, ge=0.0, lt=1.0), the_rig: Rig = Depends(rig)) -> dict:
    """The parameters whose values differ, exactly (`rtol` 0) or beyond a relative tolerance."""
    try:
        differ = the_rig.measure.compare_datasets(a, b, rtol)
    except KeyError as exc:
        raise not_found("data set", str(exc.args[0])) from None
    return finite({"a": a, "b": b, "rtol": rtol, "differences": differ})


@router.get("/api/datasets/{name}")
def get_dataset(name: SetName, format: Literal["toml", "dcm"] = "toml", the_rig: Rig = Depends(rig)) -> Response:
    try:
        text = the_rig.measure.dataset_text(name, format)
    except KeyError:
        raise not_found("data set", name) from None
    return Response(text, media_type="text/plain; charset=utf-8",
                    headers={"Content-Disposition": f'attachment; filename="{name}.{format}"'})


@router.put("/api/datasets/{name}", openapi_extra=TEXT_BODY, max_body_size=MAX_UPLOAD_BYTES)
async def put_dataset(name: SetName, request: Request, format: Literal["toml", "dcm"] = "toml",
                      the_rig: Rig = Depends(rig)) -> dict:
    """Import a data set (TOML, whole or in part, or DCM 2.0) on top of the live set, every
    value checked by its declaration; the body is the file itself."""
    try:
        text = (await request.body()).decode("utf-8")
    except UnicodeDecodeError:
        raise InputError("body", "a data set is UTF-8 text") from None
    the_rig.measure.import_dataset(name, text, format)
    return {"saved": name}


@router.post("/api/datasets/{name}/apply")
def apply_dataset(name: SetName, request: Request, the_rig: Rig = Depends(rig)) -> dict:
    """Put the set into the live car whole, between two steps (during a run: its live parameters)."""
    try:
        the_rig.measure.apply_dataset(name, who(request))
    except KeyError:
        raise not_found("data set", name) from None
    return {"applied": name}


@router.post("/api/datasets/{name}/save")
def save_live_dataset(name: SetName, the_rig: Rig = Depends(rig)) -> dict:
    """Keep the live set under `name`."""
    the_rig.measure.save_live_as(name)
    return {"saved": name}


@router.delete("/api/datasets/{name}")
def delete_dataset(name: SetName, the_rig: Rig = Depends(rig)) -> dict:
    try:
        the_rig.measure.delete_dataset(name)
    except KeyError:
        raise not_found("data set", name) from None
    return {"deleted": name}


# ----- captures, bookmarks, the change log ---------------------------------------------------------

def capture_body() -> type[Strict]:
    """The request of a capture: `mc.captures.CaptureSpec`'s fields and defaults, its conditions
    as text (the spec checks each field again, the expressions against the signals)."""
    kinds = {"start": str, "stop": str | None, "float": float, "float | None": float | None, "int": int}
    fields = {f.name: (kinds.get(f.name) or kinds[f.type], ... if f.default is dataclasses.MISSING else f.default)
              for f in dataclasses.fields(CaptureSpec)}
    return create_model("CaptureBody", __base__=Strict, **fields)


CaptureBody = capture_body()


@router.post("/api/captures", status_code=201)
def add_capture(body: CaptureBody, the_rig: Rig = Depends(rig)) -> dict:
    """Arm a capture: when `start` becomes true, the `pre_s` before it (up to 30 s) and the rows
    after, until `duration_s` or `post_s` after `stop`, into a history entry of its own; again
    until `repeat` captures are made."""
    return finite(the_rig.measure.add_capture(body.model_dump()))


@router.get("/api/captures")
def captures(the_rig: Rig = Depends(rig)) -> list[dict]:
    return finite(the_rig.measure.captures())


@router.get("/api/captures/{capture_id}")
def capture(capture_id: CaptureId, the_rig: Rig = Depends(rig)) -> dict:
    """Its state and the history entries it made (`captures`)."""
    try:
        return finite(the_rig.measure.capture(capture_id))
    except KeyError:
        raise not_found("capture", capture_id) from None


@router.delete("/api/captures/{capture_id}")
def cancel_capture(capture_id: CaptureId, the_rig: Rig = Depends(rig)) -> dict:
    try:
        return finite(the_rig.measure.cancel_capture(capture_id))
    except KeyError:
        raise not_found("capture", capture_id) from None


class BookmarkBody(Strict):
    note: str = ""


@router.post("/api/bookmarks", status_code=201)
def bookmark(body: BookmarkBody, request: Request, the_rig: Rig = Depends(rig)) -> dict:
    """Mark the present simulated time with a note: shown on the plots, kept in the run's
    events (its logs, its MF4 as an event, its replay)."""
    return finite(the_rig.measure.bookmark(body.note, who(request)))


@router.get("/api/a2l", response_class=Response, responses={200: {"content": {"text/plain": {}}}})
def a2l_file(port: int = Query(DEFAULT_XCP_PORT, ge=1, le=65535, description="the XCP port the file names"),
             the_rig: Rig = Depends(rig)) -> Response:
    """The rig's A2L for the car as it is now: every signal a MEASUREMENT, every live parameter a
    CHARACTERISTIC with its limits, the XCP events and transport (`shev-dash a2l` prints the same)."""
    return Response(a2l(the_rig.runner.params, port=port), media_type="text/plain; charset=utf-8",
                    headers={"Content-Disposition": 'attachment; filename="shev_dash.a2l"'})


@router.get("/api/params/log")
def change_log(the_rig: Rig = Depends(rig)) -> list[dict]:
    """The live run's calibration changes: time, parameter, old and new value, by whom."""
    return finite(the_rig.measure.change_log())


@router.get("/api/runs/{run_id}/events")
def run_events(run_id: str, format: Literal["json", "csv"] = "json", the_rig: Rig = Depends(rig)):
    """A run's events, beside its CSV and Parquet logs: parameter changes (old, new, by whom),
    bookmarks, triggers, pedals and run control."""
    from ..io.export import EVENTS_FILE, read_events
    run_or_404(the_rig, run_id)
    events = read_events(the_rig.store.folder(run_id) / EVENTS_FILE)
    if format == "json":
        return Response(json.dumps(finite(events)), media_type="application/json")
    out = io.StringIO()
    writer = csv.writer(out)
    writer.writerow(["sim_time_s", "wall_time", "kind", "detail"])
    for e in events:
        writer.writerow([e.get("sim_time_s"), e.get("wall_time"), e.get("kind"),
                         json.dumps({k: v for k, v in e.items() if k not in ("sim_time_s", "wall_time", "kind")}, default=str)])
    return Response(out.getvalue(), media_type="text/csv",
                    headers={"Content-Disposition": f'attachment; filename="shev-{run_id}-events.csv"'})

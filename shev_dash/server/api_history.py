"""The API of the run history and the batch jobs: runs, their logs, traces, samples and
reports, deletion; batch runs queued as jobs. Traces and log exports of past runs are built
in a reader process (encoding or converting hundreds of thousands of samples holds the
interpreter lock) and cached; a download is streamed from a file handed over open, so a
deletion or a newer export meanwhile cannot cut it short."""

from __future__ import annotations

import multiprocessing
import os
import threading
from collections import OrderedDict
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Literal

from fastapi import APIRouter, Depends, HTTPException, Path as PathParam, Query, Request
from fastapi.responses import Response, StreamingResponse
from pydantic import Field

from sim_core.errors import InputError
from sim_core.runspec import BATCH

from ..io.export import MEDIA_TYPES, export_journal, sample_at, trace_json
from ..io.report import ReportError, run_report_html
from ..io.store import check_run_id
from ..lifetime import watch_parent
from ..service.rig import Rig
from ..studies.jobs import QueueFull
from .api_run import rig
from .api_types import field_error, finite, spec_request

router = APIRouter()

JOB_PATTERN = r"^b[0-9]{5}$"
RUN_LIST_PATTERN = r"^[0-9-]{19,24}(,[0-9-]{19,24}){0,7}$"
TRACE_CACHE = 32
READ_TIMEOUT_S = 300.0

BatchRequest = spec_request("BatchRequest", BATCH, optimum=(bool, Field(
    True, description="also the DP optimum of the car on the cycle and the run's gap to it "
                      "(cycles up to 3000 s; solved once per car, cycle and final SOC, then cached)")))


class Readers:
    """One worker process for reads that would hold the interpreter lock for long (traces,
    log conversions), rebuilt if it dies and gone when this process dies (`watch_parent`);
    and the traces it made, kept by run, journal size and request."""

    def __init__(self):
        self._pool: ProcessPoolExecutor | None = None
        self._lock = threading.Lock()
        self.traces: OrderedDict[tuple, bytes] = OrderedDict()
        self.traces_lock = threading.Lock()

    def call(self, fn, *args):
        for attempt in (1, 2):
            with self._lock:
                if self._pool is None:
                    self._pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                                     initializer=watch_parent)
                pool = self._pool
            try:
                return pool.submit(fn, *args).result(READ_TIMEOUT_S)
            except BrokenProcessPool:
                with self._lock:
                    if self._pool is pool:
                        self._pool = None
                if attempt == 2:
                    raise

    def trace(self, key: tuple, build) -> bytes:
        with self.traces_lock:
            body = self.traces.get(key)
        if body is None:
            body = build()
            with self.traces_lock:
                self.traces[key] = body
                while len(self.traces) > TRACE_CACHE:
                    self.traces.popitem(last=False)
        return body

    def shutdown(self) -> None:
        with self._lock:
            if self._pool is not None:
                self._pool.shutdown(wait=True, cancel_futures=True)  # waited for: its queues' semaphores go with it
                self._pool = None


def readers(request: Request) -> Readers:
    return request.app.state.readers


def run_or_404(the_rig: Rig, run_id: str) -> dict:
    check_run_id(run_id)
    try:
        return the_rig.store.get(run_id)
    except KeyError:
        raise HTTPException(404, detail=[{"loc": ["run_id"], "msg": f"no run {run_id}"}]) from None


def no_log(run_id: str) -> HTTPException:
    return HTTPException(404, detail=[{"loc": ["run_id"], "msg": f"run {run_id} has no log"}])


# ----- runs ---------------------------------------------------------------------------------------

@router.get("/api/runs")
def runs(the_rig: Rig = Depends(rig)) -> list[dict]:
    return [finite(r) for r in the_rig.store.list()]


@router.get("/api/runs/{run_id}")
def run(run_id: str, the_rig: Rig = Depends(rig)) -> dict:
    return finite(run_or_404(the_rig, run_id))


@router.get("/api/runs/{run_id}/log")
def run_log(run_id: str, format: Literal["csv", "parquet", "mf4"] = "csv", the_rig: Rig = Depends(rig),
            reads: Readers = Depends(readers)):
    """The run's log (a running run's: as far as its journal goes, a second behind)."""
    run_or_404(the_rig, run_id)
    try:
        handle = the_rig.store.open_export(run_id, format,
                                           lambda journal, fmt, target: reads.call(export_journal, journal, fmt, target))
    except (KeyError, FileNotFoundError):
        raise no_log(run_id) from None
    size = os.fstat(handle.fileno()).st_size

    def chunks():
        with handle:
            while block := handle.read(1 << 20):
                yield block

    return StreamingResponse(chunks(), media_type=MEDIA_TYPES[format], headers={
        "Content-Length": str(size), "Content-Disposition": f'attachment; filename="shev-{run_id}.{format}"'})


@router.get("/api/report")
def report(runs: str = Query(..., pattern=RUN_LIST_PATTERN, description="run ids, comma-separated (up to 8)"),
           the_rig: Rig = Depends(rig), reads: Readers = Depends(readers)) -> Response:
    """A report page (HTML with vector figures) of one run, or a comparison of several."""
    ids = runs.split(",")
    for run_id in ids:
        run_or_404(the_rig, run_id)
        if not the_rig.store.journal(run_id).exists():
            raise no_log(run_id)
    try:
        page = reads.call(run_report_html, str(the_rig.store.root), ids)
    except ReportError as exc:
        raise InputError("runs", str(exc)) from None
    return Response(page, media_type="text/html; charset=utf-8")


@router.get("/api/runs/{run_id}/trace")
def run_trace(run_id: str, signals: str = Query("vehicle_speed_kmh,cycle_speed_kmh,soc,battery_power_w,apu_power_w",
                                                pattern=r"^[a-z0-9_]+(,[a-z0-9_]+){0,39}$"),
              points: int = Query(1000, ge=10, le=20000), the_rig: Rig = Depends(rig),
              reads: Readers = Depends(readers)) -> Response:
    run_or_404(the_rig, run_id)
    journal = the_rig.store.journal(run_id)
    try:
        size = journal.stat().st_size
    except FileNotFoundError:
        raise no_log(run_id) from None

    def build() -> bytes:
        try:
            body = reads.call(trace_json, journal, signals.split(","), points, run_id)
        except FileNotFoundError:
            raise no_log(run_id) from None
        if isinstance(body, tuple):
            raise InputError(*body)
        return body

    return Response(reads.trace((run_id, size, signals, points), build), media_type="application/json")


@router.get("/api/runs/{run_id}/sample")
def run_sample(run_id: str, t: float = Query(..., ge=0.0, le=1e7, description="simulated time, s"),
               the_rig: Rig = Depends(rig), reads: Readers = Depends(readers)) -> dict:
    """One recorded sample: every signal at the last row recorded by time `t` (a replay's
    cursor, for scripts)."""
    run_or_404(the_rig, run_id)
    try:
        return {"run_id": run_id, "t": t, "sample": reads.call(sample_at, the_rig.store.journal(run_id), t)}
    except FileNotFoundError:
        raise no_log(run_id) from None


@router.delete("/api/runs/{run_id}")
def delete_run(run_id: str, the_rig: Rig = Depends(rig)) -> dict:
    run_or_404(the_rig, run_id)
    the_rig.store.delete(run_id)
    return {"deleted": run_id}


# ----- batch jobs --------------------------------------------------------------------------------

@router.post("/api/batch", status_code=202)
def batch(req: BatchRequest, the_rig: Rig = Depends(rig)) -> dict:  # type: ignore[valid-type]
    """Queue a batch run (PI driver, as fast as possible) on the live car's base, checked whole
    now; follow it at GET /api/batch/{id}, its run's summary is the job's result."""
    try:
        return the_rig.submit_batch(req.to_spec(), req.optimum)
    except QueueFull as exc:
        return field_error(429, "batch", str(exc))


@router.get("/api/batch")
def batch_jobs(the_rig: Rig = Depends(rig)) -> list[dict]:
    return [finite(j) for j in the_rig.jobs.list()]


def job_or_404(action, job_id: str) -> dict:
    try:
        return finite(action(job_id))
    except KeyError:
        raise HTTPException(404, detail=[{"loc": ["job_id"], "msg": f"no batch job {job_id}"}]) from None


@router.get("/api/batch/{job_id}")
def batch_job(job_id: str = PathParam(pattern=JOB_PATTERN), the_rig: Rig = Depends(rig)) -> dict:
    return job_or_404(the_rig.jobs.get, job_id)


@router.delete("/api/batch/{job_id}")
def cancel_batch_job(job_id: str = PathParam(pattern=JOB_PATTERN), the_rig: Rig = Depends(rig)) -> dict:
    return job_or_404(the_rig.jobs.cancel, job_id)

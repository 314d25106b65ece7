"""Batch runs as jobs: submitted at once, run in worker processes, followed by status and
progress, cancellable, and recorded in the run store like live runs.

Each job runs in a process of its own (a spawned interpreter: it cannot take the interpreter
lock from the real-time thread, and a worker that dies, however it dies, costs only its own
job; the next job gets a fresh process). At most `workers` run at once and at most
`max_queued` wait (`QueueFull` beyond that). A job's log streams into its run's folder while
it runs, so a cancelled or failed job keeps what it recorded.
"""

from __future__ import annotations

import itertools
import multiprocessing
import resource
import threading
import time
from collections import OrderedDict
from multiprocessing.connection import wait as wait_for_messages

from sim_core.errors import InputError

from ..io.store import RunStore

WORKER_MEMORY_BYTES = 4 << 30
KEEP_FINISHED = 200
PROGRESS_EVERY_S = 0.2


class QueueFull(Exception):
    """No room for another job (the API answers 429)."""


def _worker(conn, spec: dict) -> None:
    """The job's process: run the batch, report progress, obey a cancel, send the outcome."""
    resource.setrlimit(resource.RLIMIT_AS, (WORKER_MEMORY_BYTES, WORKER_MEMORY_BYTES))
    from .batch import Cancelled, optimum_figures, run_batch
    last = [0.0]
    cancelled = [False]

    def progress(fraction: float) -> None:
        now = time.monotonic()
        if now - last[0] >= PROGRESS_EVERY_S:
            last[0] = now
            conn.send(("progress", fraction))

    def should_stop() -> bool:
        while conn.poll():
            if conn.recv() == "cancel":
                cancelled[0] = True
        return cancelled[0]

    box: dict = {}
    try:
        from sim_core.params import params_from_dict, parse_override
        from sim_core.strategies import registry
        for ref in spec.get("strategy_files", ()):  # the server's strategies from files, in this process too
            registry.load_file(ref)
        vehicle = params_from_dict(spec["vehicle"]["params"], base_dir=spec["vehicle"]["base_dir"])
        params = vehicle.with_overrides(dict(parse_override(text) for text in spec["overrides"]))
        summary = run_batch(spec["cycle_path"], params=params, dt_s=spec["dt_s"], repeat=spec["repeat"],
                            soc0=spec["soc0"], journal_path=spec["journal"], progress=progress,
                            should_stop=should_stop, summary_out=box)
        if spec.get("optimum", True):  # the run is whole: its gap to the best any strategy could do
            conn.send(("ran", summary))  # kept at once: the optimum may take a minute
            from sim_core.cycles import load_cycle
            summary.update(optimum_figures(params, load_cycle(spec["cycle_path"]).repeated(spec["repeat"]), summary))
        conn.send(("done", summary))
    except Cancelled as exc:
        conn.send(("cancelled", box.get("summary"), str(exc)))
    except InputError as exc:
        conn.send(("failed", str(exc), exc.field, box.get("summary")))
    except Exception as exc:  # the model failed: the job fails with the reason, the log is kept
        conn.send(("failed", f"{type(exc).__name__}: {exc}", None, box.get("summary")))
    finally:
        conn.close()


class Job:
    __slots__ = ("id", "status", "progress", "run_id", "summary", "error", "request", "_process",
                 "_conn", "_cancel")

    def __init__(self, job_id: str, request: dict):
        self.id, self.request = job_id, request
        self.status, self.progress = "queued", 0.0
        self.run_id = self.summary = self.error = None
        self._process = self._conn = None
        self._cancel = False

    def view(self) -> dict:
        # the whole parameter set is in the run; local file paths stay on this machine
        request = {k: v for k, v in self.request.items() if k not in ("vehicle", "strategy_files")}
        return {"id": self.id, "status": self.status, "progress": round(self.progress, 4), "run_id": self.run_id,
                "error": self.error, "request": request, "summary": self.summary}


class BatchJobs:
    def __init__(self, store: RunStore, cycle_path, workers: int = 1, max_queued: int = 8):
        """`cycle_path(name)` turns a checked cycle name into its file (the cycle library)."""
        self.store = store
        self.cycle_path = cycle_path
        self.workers = workers
        self.max_queued = max_queued
        self._context = multiprocessing.get_context("spawn")
        self._jobs: OrderedDict[str, Job] = OrderedDict()
        self._queue: list[Job] = []
        self._running: list[Job] = []
        self._ids = itertools.count(1)
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._closing = False
        self._thread = threading.Thread(target=self._supervise, name="shev-batch-jobs", daemon=True)
        self._thread.start()

    # ----- requests -----------------------------------------------------------------------------

    def submit(self, request: dict) -> dict:
        with self._lock:
            if self._closing:
                raise QueueFull("the server is shutting down")
            if len(self._queue) >= self.max_queued:
                raise QueueFull(f"{len(self._queue)} jobs are waiting already (at most {self.max_queued})")
            job = Job(f"b{next(self._ids):05d}", request)
            self._jobs[job.id] = job
            self._queue.append(job)
            self._forget_old()
        self._wake.set()
        return job.view()

    def get(self, job_id: str) -> dict:
        with self._lock:
            job = self._jobs.get(job_id)
            if job is None:
                raise KeyError(job_id)
            return job.view()

    def list(self) -> list[dict]:
        with self._lock:
            return [j.view() for j in reversed(self._jobs.values())]

    def cancel(self, job_id: str) -> dict:
        with self._lock:
            job = self._jobs.get(job_id)
            if job is None:
                raise KeyError(job_id)
            if job.status == "queued":
                self._queue.remove(job)
                job.status = "cancelled"
            elif job.status == "running" and not job._cancel:
                job._cancel = True
                try:
                    job._conn.send("cancel")
                except (OSError, ValueError):
                    pass
            return job.view()

    def shutdown(self, timeout_s: float = 4.0) -> None:
        """Cancel what waits, ask what runs to stop (its log is written), end stragglers."""
        with self._lock:
            self._closing = True
            for job in self._queue:
                job.status = "cancelled"
            self._queue.clear()
            running = list(self._running)
        for job in running:
            self.cancel(job.id)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and any(j.status == "running" for j in running):
            time.sleep(0.05)
        for job in running:
            if job._process is not None and job._process.is_alive():
                job._process.terminate()
        self._wake.set()
        self._thread.join(2.0)

    def _forget_old(self) -> None:
        finished = [j for j in self._jobs.values() if j.status in ("done", "failed", "cancelled")]
        for job in finished[:max(0, len(finished) - KEEP_FINISHED)]:
            del self._jobs[job.id]

    # ----- the supervisor thread ---------------------------------------------------------------

    def _supervise(self) -> None:
        while True:
            with self._lock:
                while self._queue and len(self._running) < self.workers and not self._closing:
                    self._launch(self._queue.pop(0))
                conns = {job._conn: job for job in self._running}
                if self._closing and not self._running:
                    return
            if not conns:
                self._wake.wait(0.5)
                self._wake.clear()
                continue
            for conn in wait_for_messages(list(conns), timeout=0.2):
                self._receive(conns[conn])

    def _launch(self, job: Job) -> None:
        req = job.request
        try:
            job.run_id = self.store.new_run(req["cycle"], req["strategy"], "pi", kind="batch")
            parent, child = self._context.Pipe()
            spec = dict(req, cycle_path=str(self.cycle_path(req["cycle"])), journal=str(self.store.journal(job.run_id)))
            job._process = self._context.Process(target=_worker, args=(child, spec), name=f"shev-batch-{job.id}", daemon=True)
            job._process.start()
            child.close()
        except Exception as exc:
            job.status, job.error = "failed", f"could not start the worker: {exc}"
            if job.run_id:
                self.store.set_status(job.run_id, "failed", job.error)
            return
        job._conn = parent
        job.status = "running"
        self._running.append(job)

    def _receive(self, job: Job) -> None:
        try:
            message = job._conn.recv()
        except (EOFError, OSError):
            job._process.join(5.0)
            if job.summary is not None:  # the run was whole; only the optimum after it is missing
                self._end(job, "done", {**job.summary, "optimum_error": "the worker stopped while solving it"}, None)
            else:
                self._end(job, "failed", None, f"the worker stopped without an answer (exit code {job._process.exitcode})")
            return
        kind = message[0]
        if kind == "progress":
            job.progress = message[1]
        elif kind == "ran":
            job.summary, job.progress = message[1], 1.0
            try:
                self.store.save_summary(job.run_id, job.summary, "finished")
            except OSError:
                pass  # written again with the optimum, or reported then
        elif kind == "done":
            self._end(job, "done", message[1], None)
        elif kind == "cancelled":
            self._end(job, "cancelled", message[1], message[2])
        elif kind == "failed":
            self._end(job, "failed", message[3], message[1])

    def _end(self, job: Job, status: str, summary: dict | None, error: str | None) -> None:
        run_status = {"done": "finished"}.get(status, status)
        try:
            if summary is not None:
                self.store.save_summary(job.run_id, summary, run_status, error or "")
            else:
                self.store.set_status(job.run_id, run_status, error or "")
        except OSError as exc:
            error = f"{error or ''} (summary not written: {exc.strerror or exc})".strip()
        with self._lock:
            job.status, job.error = status, error
            job.summary = summary if status == "done" else None
            if status == "done":
                job.progress = 1.0
            if job in self._running:
                self._running.remove(job)
            job._conn.close()
        job._process.join(5.0)  # it exits once it has answered: reap it
        self._wake.set()

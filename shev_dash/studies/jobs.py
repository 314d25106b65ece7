"""Jobs of the server, batch runs and studies alike: submitted at once, queued, run by worker
threads, followed by status and progress, cancellable, and ended with a result or a reason.

A `JobQueue` keeps the jobs and their order; what a job does is its runner's (`run(job)`,
called on a worker thread: a batch run in a process of its own, a study on the Dask
cluster). A runner reports progress with `job.report(done)`, looks at `job.cancel_asked`
between steps, and returns the job's result (or raises: `InputError` fails the job with its
message, `Failed` with its message, any other exception with its type and message). A job
whose runner raises `Cancelled` ends `cancelled`. A job is `queued`, `running`, then
`done`, `failed` or `cancelled` (or `interrupted`, read back from a record the server wrote
before it stopped). At most `max_queued` wait (`QueueFull`, HTTP 429); the oldest finished
ones beyond `keep_finished` are forgotten. `save(job)` (optional) is called at every change,
for a queue whose jobs are records on disk.
"""

from __future__ import annotations

import itertools
import threading
import time
from collections import OrderedDict
from typing import Any, Callable

from sim_core.errors import InputError

ACTIVE = ("queued", "running")
IDLE_POLL_S = 0.5
FINISHED = ("done", "failed", "cancelled", "interrupted")


class QueueFull(Exception):
    """No room for another job (the API answers 429)."""


class Cancelled(Exception):
    """A runner's answer to `job.cancel_asked`: the job ends `cancelled`, with `result` if it
    has one (a batch run's summary so far)."""

    def __init__(self, result: Any = None):
        super().__init__("cancelled")
        self.result = result


class Failed(Exception):
    """A runner's word that its job failed, and why (the message is the job's error as it is)."""


class Job:
    __slots__ = ("id", "kind", "request", "work", "total", "status", "done", "error", "result", "created", "run_id",
                 "cancel_asked", "_queue")

    def __init__(self, job_id: str, kind: str, request: dict, work: Any, total: int, queue: "JobQueue | None" = None):
        self.id, self.kind, self.request, self.work, self.total = job_id, kind, request, work, total
        self.status, self.done, self.error, self.result = "queued", 0.0, None, None
        self.created = time.time()
        self.run_id: str | None = None  # a batch job's run in the run store
        self.cancel_asked = False
        self._queue = queue

    def view(self) -> dict:
        """What a client sees: everything but the work itself."""
        return {"id": self.id, "kind": self.kind, "status": self.status,
                "progress": round(self.done / self.total, 4) if self.total else 0.0, "done": self.done,
                "total": self.total, "error": self.error, "request": self.request, "result": self.result,
                "created": self.created, "run_id": self.run_id}

    def report(self, done: float) -> None:
        """The runner's progress: `done` of `total`."""
        with self._queue.lock:
            self.done = done
            self._queue.changed(self)


class JobQueue:
    def __init__(self, run: Callable[[Job], Any], prefixes: dict[str, str], *, workers: int = 1, max_queued: int = 8,
                 keep_finished: int = 200, save: Callable[[Job], None] | None = None, jobs: tuple[Job, ...] = (),
                 on_idle: Callable[[], None] | None = None, name: str = "shev-jobs"):
        """`prefixes`: the id's letter of each kind of job (`{"batch": "b"}`); `jobs`: those
        read back from records (the ids go on from theirs); `on_idle()` is called every
        IDLE_POLL_S by a worker with nothing to run."""
        self.lock = threading.Lock()
        self._run, self._prefixes, self._save, self._on_idle = run, prefixes, save, on_idle
        self.max_queued, self.keep_finished = max_queued, keep_finished
        self._jobs: OrderedDict[str, Job] = OrderedDict((job.id, job) for job in jobs)
        for job in jobs:
            job._queue = self
        self._queue: list[Job] = []
        self._ids = itertools.count(max((int(j.id[1:]) for j in jobs), default=0) + 1)
        self._wake = threading.Condition(self.lock)
        self._closing = False
        self._workers = [threading.Thread(target=self._serve, name=f"{name}-{k}", daemon=True) for k in range(workers)]
        for worker in self._workers:
            worker.start()

    # ----- requests -----------------------------------------------------------------------------

    def submit(self, kind: str, request: dict, work: Any, total: int = 1) -> dict:
        with self.lock:
            if self._closing:
                raise QueueFull("the server is shutting down")
            if len(self._queue) >= self.max_queued:
                raise QueueFull(f"{len(self._queue)} jobs are waiting already (at most {self.max_queued})")
            job = Job(f"{self._prefixes[kind]}{next(self._ids):05d}", kind, request, work, total, self)
            self._jobs[job.id] = job
            self._queue.append(job)
            self.changed(job)
            self._forget_old()
            self._wake.notify()
            return job.view()

    def get(self, job_id: str) -> dict:
        with self.lock:
            return self.find(job_id).view()

    def find(self, job_id: str) -> Job:
        """(Under the lock.) The job, or KeyError."""
        job = self._jobs.get(job_id) if isinstance(job_id, str) else None
        if job is None:
            raise KeyError(job_id)
        return job

    def list(self) -> list[dict]:
        with self.lock:
            return [job.view() for job in reversed(self._jobs.values())]

    def cancel(self, job_id: str) -> dict:
        """A queued job ends at once; a running one is asked to stop (its runner sees it)."""
        with self.lock:
            job = self.find(job_id)
            if job.status == "queued":
                self._queue.remove(job)
                job.status, job.error = "cancelled", "cancelled"
                self.changed(job)
            elif job.status == "running":
                job.cancel_asked = True
            return job.view()

    def shutdown(self, timeout_s: float = 30.0) -> list[Job]:
        """Cancel what waits and ask what runs to stop; wait up to `timeout_s` for the workers.
        Returns the jobs still running then."""
        with self.lock:
            self._closing = True
            for job in self._queue:
                job.status, job.error = "cancelled", "the server shut down"
                self.changed(job)
            self._queue.clear()
            for job in self._jobs.values():
                if job.status == "running":
                    job.cancel_asked = True
            self._wake.notify_all()
        deadline = time.monotonic() + timeout_s
        for worker in self._workers:
            worker.join(max(0.0, deadline - time.monotonic()))
        with self.lock:
            return [job for job in self._jobs.values() if job.status == "running"]

    @property
    def closing(self) -> bool:
        return self._closing

    # ----- the workers ---------------------------------------------------------------------------

    def changed(self, job: Job) -> None:
        """(Under the lock.) A job's record is rewritten where the queue keeps records."""
        if self._save is not None:
            self._save(job)

    def _serve(self) -> None:
        while True:
            with self.lock:
                if not self._queue and not self._closing:
                    self._wake.wait(IDLE_POLL_S)
                if self._closing:
                    return
                job = self._queue.pop(0) if self._queue else None
                if job is not None:
                    job.status = "running"
                    self.changed(job)
            if job is None:
                if self._on_idle is not None:
                    self._on_idle()
                continue
            try:
                result, status, error = self._run(job), "done", None
            except Cancelled as stopped:
                result, status, error = stopped.result, "cancelled", "cancelled"
            except Failed as exc:
                result, status, error = None, "failed", str(exc)
            except InputError as exc:
                result, status, error = None, "failed", str(exc)
            except Exception as exc:  # the run or the cluster failed as a whole: the job says why
                result, status, error = None, "failed", f"{type(exc).__name__}: {exc}"
            with self.lock:
                job.status, job.error, job.result = status, error, result
                if status == "done":
                    job.done = job.total
                self.changed(job)

    def _forget_old(self) -> None:
        finished = [job for job in self._jobs.values() if job.status in FINISHED]
        for job in finished[:max(0, len(finished) - self.keep_finished)]:
            del self._jobs[job.id]

"""Batch runs as jobs (`jobs.JobQueue`): submitted at once, run in worker processes, followed
by status and progress, cancellable, and recorded in the run store like live runs.

Each job runs in a process of its own (a spawned interpreter: it cannot take the interpreter
lock from the real-time thread, and a worker that dies, however it dies, costs only its own
job; the next job gets a fresh process). At most `workers` run at once and at most
`max_queued` wait (`QueueFull` beyond that). A job's log streams into its run's folder while
it runs, so a cancelled or failed job keeps what it recorded. A job's result is its run's
summary.
"""

from __future__ import annotations

import multiprocessing
import resource
import threading
import time

from sim_core.errors import InputError

from ..io.store import RunStore
from .jobs import Cancelled, Failed, Job, JobQueue

WORKER_MEMORY_BYTES = 4 << 30
KEEP_FINISHED = 200
PROGRESS_EVERY_S = 0.2
ANSWER_POLL_S = 0.2  # the runner looks for a cancel this often while it waits for the worker


def _worker(conn, work: dict) -> None:
    """The job's process: run the batch (`work`: its run spec, the car, the journal, whether
    the optimum follows, the strategies from files), report progress, obey a cancel, send the
    outcome."""
    resource.setrlimit(resource.RLIMIT_AS, (WORKER_MEMORY_BYTES, WORKER_MEMORY_BYTES))
    from .batch import Cancelled as RunCancelled, optimum_figures, run_batch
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
        from sim_core.params import params_from_dict
        from sim_core.strategies import registry
        for ref in work["strategy_files"]:  # the server's strategies from files, in this process too
            registry.load_file(ref)
        run = work["spec"]
        car = params_from_dict(work["vehicle"]["params"], base_dir=work["vehicle"]["base_dir"])
        summary = run_batch(run, car, journal_path=work["journal"], progress=progress, should_stop=should_stop,
                            summary_out=box)
        if work["optimum"]:  # the run is whole: its gap to the best any strategy could do
            conn.send(("ran", summary))  # kept at once: the optimum may take a minute
            summary.update(optimum_figures(run.params(car), run.drive(), summary))
        conn.send(("done", summary))
    except RunCancelled as exc:
        conn.send(("cancelled", box.get("summary"), str(exc)))
    except InputError as exc:
        conn.send(("failed", str(exc), exc.field, box.get("summary")))
    except Exception as exc:  # the model failed: the job fails with the reason, the log is kept
        conn.send(("failed", f"{type(exc).__name__}: {exc}", None, box.get("summary")))
    finally:
        conn.close()


class BatchJobs:
    def __init__(self, store: RunStore, workers: int = 1, max_queued: int = 8):
        self.store = store
        self._context = multiprocessing.get_context("spawn")
        self._processes: dict[str, multiprocessing.Process] = {}
        self._lock = threading.Lock()
        self.queue = JobQueue(self._run, {"batch": "b"}, workers=workers, max_queued=max_queued,
                              keep_finished=KEEP_FINISHED, name="shev-batch-jobs")

    def submit(self, request: dict, work: dict) -> dict:
        """Queue a batch run: `request` is what it shows; `work` holds its `spec` (a RunSpec
        whose cycle is loaded), the car (`vehicle`: its parameters and base folder), whether
        the optimum follows, and the server's strategies from files."""
        return self.queue.submit("batch", request, work)

    def get(self, job_id: str) -> dict:
        return self.queue.get(job_id)

    def list(self) -> list[dict]:
        return self.queue.list()

    def cancel(self, job_id: str) -> dict:
        return self.queue.cancel(job_id)

    def shutdown(self, timeout_s: float = 4.0) -> None:
        """Cancel what waits, ask what runs to stop (its log is written), end stragglers."""
        self.queue.shutdown(timeout_s)
        with self._lock:
            stragglers = list(self._processes.values())
        for process in stragglers:
            if process.is_alive():
                process.terminate()

    # ----- a job on a worker thread ---------------------------------------------------------------

    def _run(self, job: Job):
        spec = job.work["spec"]
        strategy = job.request.get("strategy")
        job.run_id = self.store.new_run(spec.cycle_name, strategy, "pi", kind="batch")
        parent, child = self._context.Pipe()
        work = dict(job.work, journal=str(self.store.journal(job.run_id)))
        process = self._context.Process(target=_worker, args=(child, work), name=f"shev-batch-{job.id}", daemon=True)
        try:
            process.start()
        except Exception as exc:
            self.store.set_status(job.run_id, "failed", f"could not start the worker: {exc}")
            raise Failed(f"could not start the worker: {exc}") from None
        finally:
            child.close()
        with self._lock:
            self._processes[job.id] = process
        try:
            return self._follow(job, parent, process)
        finally:
            parent.close()
            process.join(5.0)  # it exits once it has answered: reap it
            with self._lock:
                self._processes.pop(job.id, None)

    def _follow(self, job: Job, conn, process):
        """The worker's messages until its outcome, the run's record written at the end."""
        summary, cancel_sent = None, False
        while True:
            if job.cancel_asked and not cancel_sent:
                cancel_sent = True
                try:
                    conn.send("cancel")
                except (OSError, ValueError):
                    pass
            if not conn.poll(ANSWER_POLL_S):
                continue
            try:
                message = conn.recv()
            except (EOFError, OSError):
                process.join(5.0)
                if summary is not None:  # the run was whole; only the optimum after it is missing
                    return self._end(job, "finished", {**summary, "optimum_error": "the worker stopped while solving it"})
                why = f"the worker stopped without an answer (exit code {process.exitcode})"
                self._end(job, "failed", None, why)
                raise Failed(why) from None
            kind = message[0]
            if kind == "progress":
                job.report(message[1])
            elif kind == "ran":
                summary = message[1]
                job.report(1.0)
                try:
                    self.store.save_summary(job.run_id, summary, "finished")
                except OSError:
                    pass  # written again with the optimum, or reported then
            elif kind == "done":
                return self._end(job, "finished", message[1])
            elif kind == "cancelled":
                raise Cancelled(self._end(job, "cancelled", message[1], message[2]))
            elif kind == "failed":
                self._end(job, "failed", message[3], message[1])
                raise Failed(message[1])

    def _end(self, job: Job, status: str, summary: dict | None, error: str = "") -> dict | None:
        """The run's record at the end (the summary too where there is one); returns it."""
        try:
            if summary is not None:
                self.store.save_summary(job.run_id, summary, status, error)
            else:
                self.store.set_status(job.run_id, status, error)
        except OSError as exc:
            if status != "finished":
                raise Failed(f"{error} (summary not written: {exc.strerror or exc})".strip()) from None
        return summary

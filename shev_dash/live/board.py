"""The board: the real-time loop in a process of its own, as the DS1103 ran the model while
ControlDesk watched from another computer.

The child process (spawned, never forked from the threaded server) holds the plant, the
controller, the pacing and the recording (`RealtimeRunner`): its only other work is writing
the journal and answering the command channel. Its memory is locked where the system allows
(`lock_memory`), and its loop thread asks for SCHED_FIFO as before. The server, the dashboard, readers, jobs and
studies live in the parent, whose interpreter lock (viser's loop, uvicorn's threads, a
reader's conversion) can no longer delay a frame. They meet in two places:

- **the shared page** (`SharedPage`, `multiprocessing.shared_memory`): the latest state (the
  snapshot's record, `snapshot.SNAPSHOT_DTYPE`, copied as bytes behind a sequence counter that
  is odd while it is written; the real-time figures beside it, four times a second), the pedals
  (the parent writes, the loop takes them at its next frame, no round trip), and the ring of
  recent samples the live plots read (the recorder's own window, `History(ring=...)`);
- **the command channel** (a pipe): start, pause, resume, stop, reset, time scale,
  parameters; each answered with the result or the error (an `InputError` names its field as
  in one process), and with the run's spec and parameter sets, which the parent
  mirrors.

Faults stay on their side: if the child dies, the run it held is recorded `failed` with the
reason and the simulated time its journal reaches (the journal stays readable up to its last
block), and a fresh child takes its place; a run that ends in the child but whose end the
child could not write to the index (a full disk) is recorded by the parent, whose store keeps
the update until the disk takes it (`_record_end`);
if the parent dies (kill -9 included), the child's end of the pipe closes, it stops the run
with its log written whole and exits: no orphan.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import os
import signal
import threading
import time


import numpy as np

from sim_core.catalogue import SIGNALS
from sim_core.errors import InputError
from sim_core.history import ring_rows, ring_tail
from sim_core.params import Params

from sim_core.runspec import RunSpec

from .pedals import API_PEDALS, checked_pedals
from .pacing import realtime_signals
from .traces import preview_speeds, thinned_tails
from .scheduling import DEFAULT_RT_PRIORITY
from .shared_page import STEP_COLUMNS, SharedPage
from .snapshot import Snapshot
from .runner import ACTIVE

START_TIMEOUT_S = 120.0  # a first start compiles nothing (cached), but a loaded machine is slow
WATCH_S = 0.25  # the parent looks for a run's end this often
RECORD_AFTER_S = 2.0  # the child's own write of a run's end has this long to land before the parent writes it


def ring_columns() -> tuple[str, ...]:
    """The recorder's signals, in its column order."""
    return tuple(sig.name for sig in SIGNALS + realtime_signals(lambda: None))


# ----- the child ---------------------------------------------------------------------------------

def _state(runner) -> dict:
    """What the parent mirrors after every command."""
    return {"spec": runner.spec, "params": runner.params, "base_params": runner.base_params,
            "status": runner.status, "reason": runner.reason, "run_id": runner.run_id,
            "seq": int(runner.page.header[0])}


def _start(runner, spec, changes):
    return runner.start(spec, **changes)


ACTIONS = {
    "start": _start,
    "pause": lambda r: r.pause(),
    "resume": lambda r: r.resume(),
    "stop": lambda r, reason: r.stop(reason),
    "reset": lambda r: r.reset(),
    "time_scale": lambda r, value: r.set_time_scale(value),
    "pedals": lambda r, accel, brake, source: r.set_pedals(accel, brake, source=source),
    "params": lambda r, changes, source: r.set_params(changes, source),
    "load_params": lambda r, new, source: r.load_params(new, source),
    "bookmark": lambda r, note, source: r.bookmark(note, source),
    "window": lambda r, since_s: r.window_figures(since_s),
    "record_steps": lambda r, on: r.record_steps(on),
}


def own_session() -> None:
    """A session of its own: the terminal's Ctrl-C and hang-up reach only the parent, which
    stops the board in order (the run's log written first). (Where the kernel groups
    processes by session for the CPU, autogroup, the board also competes as a group of its
    own; with normal scheduling and two browsers on this 2-core machine that made no clear
    difference: max drift 14.7-20.5 ms in its own session, 12.8-42.2 ms as a thread.)"""
    try:
        os.setsid()
    except OSError:
        pass  # a group leader already: it stays in its session


def lock_memory() -> str:
    """mlockall(MCL_CURRENT), as Linux real-time practice has it: the pages the loop has
    mapped once it is set up (interpreter, libraries, compiled kernel, the shared page) are
    never paged out under memory pressure. Not MCL_FUTURE: with it, every later mapping is
    faulted in and locked whole at once, and pyarrow's allocator reserves large ones (RSS
    1.8 GB, and a 445 ms stall at the first run's start, measured). Returns what it got."""
    import ctypes
    import ctypes.util
    import resource
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
        if libc.mlockall(1) == 0:  # MCL_CURRENT
            return "memory locked"
        error = os.strerror(ctypes.get_errno())
    except (OSError, AttributeError):
        return "memory not locked (no mlockall on this system)"
    soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    limit = "unlimited" if soft == resource.RLIM_INFINITY else f"{soft // 1024} kB"
    return f"memory not locked (mlockall: {error}; the memlock limit is {limit}: 'memlock unlimited' in limits.conf grants it)"


def board_main(conn, page_name: str, setup: dict) -> None:
    """The child: the runner on the shared page, serving the command channel until the
    parent says exit or its end of the pipe closes (the parent died)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the parent decides
    own_session()
    from sim_core.strategies import registry
    from ..io.library import CycleLibrary
    from .realtime import RealtimeRunner
    from ..io.store import RunStore
    for ref in setup["strategy_files"]:
        registry.load_file(ref)
    page = SharedPage.attach(page_name, len(ring_columns()))
    store = RunStore(setup["data_dir"], recover=False) if setup["data_dir"] else None
    controller = None
    if setup["controller"] != "builtin":
        from ..hil.can_link import make_controller
        controller = make_controller(setup["controller"], setup["params"], **setup["can"])
    runner = RealtimeRunner(params=setup["params"], store=store, rt_priority=setup["rt_priority"],
                            cycles=CycleLibrary(setup["cycles_dir"]) if setup["cycles_dir"] else None,
                            controller=controller, page=page, **setup["timing"])
    page.runner = runner
    conn.send(("ready", lock_memory(), _state(runner)))
    try:
        while True:
            try:
                kind, args = conn.recv()
            except (EOFError, OSError):
                runner.stop("the server stopped")  # the parent is gone: end the run with its log whole
                return
            if kind == "exit":
                runner.stop(args[0])
                conn.send(("ok", None, _state(runner)))
                return
            try:
                reply = ("ok", ACTIONS[kind](runner, *args), _state(runner))
            except InputError as exc:
                reply = ("error", exc, _state(runner))
            except Exception as exc:  # the parent hears of it, named; the child goes on
                reply = ("error", InputError("board", f"{type(exc).__name__}: {exc}"), _state(runner))
            conn.send(reply)
    finally:
        if controller is not None:
            controller.close()
        page.close()
        # the run is stopped and its log written: skip the interpreter's slow tear-down
        # (numba's, scipy's), so the child is gone promptly after its parent
        os._exit(0)


# ----- the parent --------------------------------------------------------------------------------

class BoardDied(InputError):
    """The real-time process ended while a command waited for it (a fresh one is on its way:
    the caller may try again)."""

    def __init__(self, message: str):
        super().__init__("board", message)

    def __reduce__(self):
        return type(self), (self.message,)


class BoardRunner:
    """The runner the servers drive, with the loop in a child process (see the module doc):
    the same methods and attributes as `RealtimeRunner` where the servers use them."""

    shares_interpreter = False  # the dashboard's feed threads need no real-time priority

    def __init__(self, vehicle: str | None = None, params: Params | None = None, store=None,
                 rt_priority: int = DEFAULT_RT_PRIORITY, cycles=None, controller: str = "builtin", can: dict | None = None,
                 frame_s: float = 0.01, raster_s: float = 0.01, max_lag_s: float = 0.25, checkpoint_s: float = 5.0):
        from sim_core.params import load_params
        from sim_core.strategies import registry
        self.store, self.cycles, self.rt_priority = store, cycles, rt_priority
        self.frame_s, self.raster_s = frame_s, raster_s
        self.pedal_source: tuple[str, float] = ("", 0.0)
        self._setup = {"params": params or load_params(vehicle), "data_dir": str(store.root) if store else None,
                       "rt_priority": rt_priority, "controller": controller, "can": can or {},
                       "strategy_files": registry.file_refs(),
                       "timing": {"frame_s": frame_s, "raster_s": raster_s, "max_lag_s": max_lag_s,
                                  "checkpoint_s": checkpoint_s}}
        self._columns = {name: k for k, name in enumerate(ring_columns())}
        self._lock = threading.Lock()  # one command on the pipe at a time
        self._pedal_lock = threading.Lock()
        self._closing = False
        self._failure: dict | None = None  # the run a dead child held: shown until the next start
        self._failed_shown: tuple = (None, None)
        self._preview = (None, None)
        self._spawn()

    def _spawn(self) -> None:
        setup = {**self._setup, "cycles_dir": str(self.cycles.upload_dir) if self.cycles is not None else None}
        context = multiprocessing.get_context("spawn")
        self.page = SharedPage.create(len(self._columns))
        self._conn, child_end = context.Pipe()
        self.process = context.Process(target=board_main, args=(child_end, self.page.name, setup), name="shev-board",
                                       daemon=True)
        self.process.start()
        child_end.close()
        try:
            if not self._conn.poll(START_TIMEOUT_S):
                self.process.kill()
                raise BoardDied(f"the real-time process did not start within {START_TIMEOUT_S:.0f} s")
            _, self.memory, self._state = self._recv()
        except BaseException:
            self.page.close()
            raise
        self._watch = threading.Thread(target=self._watch_child, args=(self.process, self.page), name="shev-board-watch",
                                       daemon=True)
        self._watch.start()

    def _recv(self):
        try:
            return self._conn.recv()
        except (EOFError, OSError):
            raise BoardDied(self._death_reason(self.process)) from None

    @staticmethod
    def _death_reason(process) -> str:
        process.join(1.0)
        code = process.exitcode
        how = f"signal {-code}" if code is not None and code < 0 else f"exit code {code}"
        return f"the real-time process died ({how})"

    def _watch_child(self, process, page) -> None:
        """A run that ends: recorded if the child could not (`_record_end`). A child that dies:
        its run is failed, with the reason, and a fresh child takes over."""
        ended: dict = {}
        while not multiprocessing.connection.wait([process.sentinel], timeout=WATCH_S):
            self._record_end(page.read_snapshot(), ended)
        if self._closing:
            return
        reason = self._death_reason(process)
        last = page.read_snapshot()
        with self._lock:
            if last.status in ACTIVE and last.run_id and self.store is not None:
                self.store.set_status(last.run_id, "failed", reason, **self._journal_reach(last.run_id))
            self._failure = {"status": "failed", "reason": reason, "run_id": last.run_id}
            page.shm.unlink()  # the dashboard may still read the old page: it is unmapped when let go
            self._setup["params"] = self._state["base_params"]  # the new board keeps what was tuned or loaded
            self._spawn()

    def _record_end(self, snap: Snapshot, ended: dict) -> None:
        """The end of the run in `snap` (status and reason) written to the index by the parent,
        if the child's own write has not landed RECORD_AFTER_S after the run ended (the disk
        refused it: the child's store kept it, and nobody reads the child's store)."""
        run_id, status = snap.run_id, snap.status
        if self.store is None or not run_id or status in ACTIVE or status == "ready":
            return
        if ended.get("run") != (run_id, status):
            ended.update(run=(run_id, status), at=time.monotonic(), done=False)
        if ended["done"] or time.monotonic() - ended["at"] < RECORD_AFTER_S:
            return
        ended["done"] = True
        try:
            if self.store.row(run_id)["status"] in ACTIVE:
                self.store.set_status(run_id, status, snap.reason)
        except KeyError:
            pass  # deleted meanwhile

    def _journal_reach(self, run_id: str) -> dict:
        """The simulated time the run's journal reaches (what the record of a run whose child
        died says), where it has rows."""
        from ..io.export import MappedJournal
        try:
            time_s = MappedJournal(self.store.journal(run_id)).held["time_s"]
        except (OSError, ValueError):
            return {}
        return {"sim_time_s": float(time_s[-1])} if len(time_s) else {}

    def _call(self, kind: str, *args):
        with self._lock:
            if self._closing:
                raise InputError("run", "the server is shutting down")
            try:
                self._conn.send((kind, args))
            except (OSError, ValueError):
                raise BoardDied(self._death_reason(self.process)) from None
            outcome, result, self._state = self._recv()
        if outcome == "error":
            raise result
        return result

    # ----- what the servers call -------------------------------------------------------------

    def start(self, spec: RunSpec | None = None, **changes) -> str | None:
        run_id = self._call("start", spec, changes)
        self._failure = None
        return run_id

    def pause(self) -> None:
        self._call("pause")

    def resume(self) -> None:
        self._call("resume")

    def stop(self, reason: str = "by the user") -> None:
        self._call("stop", reason)

    def reset(self) -> None:
        self._call("reset")
        self._failure = None

    def wait(self, timeout: float | None = None) -> bool:
        end = None if timeout is None else time.monotonic() + timeout
        while self.status in ACTIVE:
            if end is not None and time.monotonic() >= end:
                return False
            time.sleep(0.01)
        return True

    def set_pedals(self, accelerator, brake, source: str = API_PEDALS) -> None:
        accel, brk = checked_pedals(self.spec.driver, accelerator, brake)
        self.pedal_source = (source, time.monotonic())
        if self.status in ACTIVE:  # the loop takes them at its next frame, no round trip
            with self._pedal_lock:
                self.page.write_pedals(accel, brk, source)
        else:
            self._call("pedals", accel, brk, source)

    def set_time_scale(self, value) -> float:
        return self._call("time_scale", value)

    def set_params(self, changes: dict, source: str = "api") -> list[str]:
        return self._call("params", changes, source)

    def load_params(self, new: Params, source: str = "api") -> None:
        self._call("load_params", new, source)

    def bookmark(self, note: str, source: str = "api") -> dict:
        return self._call("bookmark", note, source)

    def window_figures(self, since_s: float) -> dict:
        return self._call("window", since_s)

    def record_steps(self, on: bool) -> None:
        self._call("record_steps", bool(on))

    def close(self, reason: str = "server shut down") -> None:
        """Stop the run (its log written) and end the child."""
        with self._lock:
            self._closing = True
            try:
                self._conn.send(("exit", (reason,)))
                self._conn.poll(60.0) and self._conn.recv()
            except (OSError, EOFError, ValueError):
                pass
        self.process.join(10.0)
        if self.process.is_alive():
            self.process.kill()
        self._conn.close()
        self.page.close()

    # ----- what they read ----------------------------------------------------------------------

    def snapshot(self) -> Snapshot:
        snap = self.page.read_snapshot()
        if self._failure is None:
            return snap
        if self._failed_shown[0] is not snap:
            self._failed_shown = (snap, snap._replace(**self._failure))
        return self._failed_shown[1]

    def _fresh(self, key: str):
        """A run state: the command's answer until the loop has published a newer frame."""
        if self._failure is not None:
            return self._failure[key]
        if int(self.page.header[0]) > self._state["seq"]:
            return getattr(self.page.read_snapshot(), key)
        return self._state[key]

    @property
    def status(self) -> str:
        return self._fresh("status")

    @property
    def reason(self) -> str:
        return self._fresh("reason")

    @property
    def run_id(self) -> str | None:
        return self._fresh("run_id")

    @property
    def spec(self) -> RunSpec:
        return self._state["spec"]

    @property
    def params(self) -> Params:
        return self._state["params"]

    @property
    def base_params(self) -> Params:
        return self._state["base_params"]

    def realtime_figures(self) -> dict:
        return self.page.read_figures()

    @property
    def recorder_columns(self) -> tuple[str, ...]:
        return tuple(self._columns)

    def read_rows(self, first: int) -> tuple[int, np.ndarray]:
        return ring_rows(self.page.ring, self.page.rows, first)

    @property
    def step_columns(self) -> tuple[str, ...]:
        return STEP_COLUMNS

    def read_step_rows(self, first: int) -> tuple[int, np.ndarray]:
        return ring_rows(self.page.step_ring, self.page.step_rows, first)

    def plot_traces(self, names: tuple[str, ...], window_s: float, points: int, upto: int | None = None) -> tuple[int, dict]:
        page, columns = self.page, self._columns
        recorded = int(page.rows[0]) if upto is None else min(upto, int(page.rows[0]))
        return thinned_tails(lambda name, count, end: ring_tail(page.ring, page.rows, columns[name], count, end), names,
                             int(window_s / self.raster_s), points, recorded)

    def cycle_preview(self, offsets_s, at_s: float | None = None) -> tuple:
        spec = self.spec
        key = (spec.cycle_name, spec.repeat)
        if self._preview[0] != key:
            cycle = spec.drive(self.cycles.load) if self.cycles else None
            self._preview = (key, (cycle.speed_table_mps(), cycle.duration_s) if cycle else (None, 0.0))
        table, duration = self._preview[1]
        now_s = self.snapshot().sim_time_s if at_s is None else at_s
        return preview_speeds(table, duration, now_s, offsets_s)

"""The board: the real-time loop in a process of its own, as the DS1103 ran the model while
ControlDesk watched from another computer.

The child process (spawned, never forked from the threaded server) holds the plant, the
controller, the pacing and the recording (`RealtimeRunner`): its only other work is writing
the journal and answering the command channel. Its memory is locked where the system allows
(`lock_memory`), and its loop thread asks for SCHED_FIFO as before. The server, the dashboard, readers, jobs and
studies live in the parent, whose interpreter lock (viser's loop, uvicorn's threads, a
reader's conversion) can no longer delay a frame. They meet in two places:

- **the shared page** (`SharedPage`, `multiprocessing.shared_memory`): the latest state (the
  snapshot, pickled, behind a sequence counter that is odd while it is written), the pedals
  (the parent writes, the loop takes them at its next frame, no round trip), and the ring of
  recent samples the live plots read (the recorder's own window, `History(ring=...)`);
- **the command channel** (a pipe): start, pause, resume, stop, reset, time scale,
  parameters; each answered with the result or the error (an `InputError` names its field as
  in one process), and with the run's configuration and parameter sets, which the parent
  mirrors.

Faults stay on their side: if the child dies, the run it held is recorded `failed` with the
reason (its journal stays readable up to its last block) and a fresh child takes its place;
if the parent dies (kill -9 included), the child's end of the pipe closes, it stops the run
with its log written whole and exits: no orphan.
"""

from __future__ import annotations

import math
import multiprocessing
import multiprocessing.connection
import os
import pickle
import signal
import threading
import time
from multiprocessing import shared_memory

import numpy as np

from sim_core.catalogue import SIGNALS
from sim_core.errors import InputError
from sim_core.history import ring_tail
from sim_core.params import Params

from .realtime import API_PEDALS, PEDAL_SOURCES, RunConfig, checked_pedals, preview_speeds, realtime_signals, thinned_tails
from .scheduling import DEFAULT_RT_PRIORITY

WINDOW_ROWS = 15_000  # the recorder's live window (150 s at the 10 ms raster)
SNAPSHOT_BYTES = 1 << 18
HEADER = 8  # int64 cells: snapshot sequence, snapshot length, ring rows, pedal sequence
FIGURES_EVERY_S = 0.25  # the real-time figures in the snapshot are this fresh
START_TIMEOUT_S = 120.0  # a first start compiles nothing (cached), but a loaded machine is slow
ACTIVE = ("running", "paused")


def ring_columns() -> tuple[str, ...]:
    """The recorder's signals, in its column order."""
    return tuple(sig.name for sig in SIGNALS + realtime_signals(lambda: None))


class SharedPage:
    """What the two processes share, laid out once in one block of shared memory:
    header (int64 x HEADER), pedals (float64 x 4), the snapshot's bytes, the ring."""

    def __init__(self, shm: shared_memory.SharedMemory, columns: int, owner: bool):
        self.shm, self.owner = shm, owner
        buf = shm.buf
        self.header = np.ndarray((HEADER,), np.int64, buf, 0)
        self.pedal_values = np.ndarray((4,), np.float64, buf, HEADER * 8)
        offset = HEADER * 8 + 32
        self.snapshot_bytes = np.ndarray((SNAPSHOT_BYTES,), np.uint8, buf, offset)
        offset += SNAPSHOT_BYTES
        self.ring = np.ndarray((WINDOW_ROWS, columns), np.float64, buf, offset)
        self.rows = self.header[2:3]
        self.runner = None  # the child's runner, for the figures it publishes
        self._figures, self._figures_at = None, -math.inf
        self._pedal_seq_taken = 0
        self._snapshot_seq_read, self._snapshot = -1, {}

    @staticmethod
    def size(columns: int) -> int:
        return HEADER * 8 + 32 + SNAPSHOT_BYTES + WINDOW_ROWS * columns * 8

    @classmethod
    def create(cls, columns: int) -> "SharedPage":
        page = cls(shared_memory.SharedMemory(create=True, size=cls.size(columns)), columns, owner=True)
        page.header[:] = 0
        return page

    @classmethod
    def attach(cls, name: str, columns: int) -> "SharedPage":
        return cls(shared_memory.SharedMemory(name=name), columns, owner=False)

    @property
    def name(self) -> str:
        return self.shm.name

    # ----- the child writes the state, the parent reads it ----------------------------------

    def publish(self, snapshot: dict) -> None:
        """The frame's state, written whole behind an odd sequence (called by the loop)."""
        now = time.monotonic()
        final = snapshot.get("status") not in ACTIVE  # a run's last state carries its last figures
        if self.runner is not None and (final or now - self._figures_at >= FIGURES_EVERY_S):
            self._figures, self._figures_at = self.runner.realtime_figures(), now
        data = pickle.dumps({**snapshot, "realtime": self._figures}, protocol=pickle.HIGHEST_PROTOCOL)
        if len(data) > SNAPSHOT_BYTES:
            raise RuntimeError(f"the state has {len(data)} bytes; the shared page holds {SNAPSHOT_BYTES}")
        header = self.header
        header[0] += 1  # odd: being written
        self.snapshot_bytes[:len(data)] = np.frombuffer(data, np.uint8)
        header[1] = len(data)
        header[0] += 1

    def read_snapshot(self) -> dict:
        """The latest whole state (the same dict object until a newer one is published)."""
        header = self.header
        while True:
            seq = int(header[0])
            if seq == self._snapshot_seq_read:
                return self._snapshot
            if seq % 2:
                time.sleep(0.0001)
                continue
            data = bytes(self.snapshot_bytes[:int(header[1])])
            if int(header[0]) == seq:
                self._snapshot_seq_read, self._snapshot = seq, pickle.loads(data) if data else {}
                return self._snapshot

    # ----- the parent writes pedals, the loop takes them ----------------------------------

    def write_pedals(self, accelerator: float, brake: float, source: str) -> None:
        """(One writer at a time: the caller holds a lock.)"""
        values = self.pedal_values
        values[0], values[1] = accelerator, brake
        values[2] = PEDAL_SOURCES.index(source) if source in PEDAL_SOURCES else 0
        self.header[3] += 1

    def take_pedals(self) -> tuple[float, float, str] | None:
        """Pedals written since the last call, or None."""
        while True:
            seq = int(self.header[3])
            if seq == self._pedal_seq_taken:
                return None
            accel, brake, source = float(self.pedal_values[0]), float(self.pedal_values[1]), int(self.pedal_values[2])
            if int(self.header[3]) == seq:
                self._pedal_seq_taken = seq
                return accel, brake, PEDAL_SOURCES[source]

    def close(self) -> None:
        """Unmap the page (the owner also removes its name). A reader still holding one of its
        arrays keeps the mapping alive until it lets go: that is not an error."""
        self.header = self.pedal_values = self.snapshot_bytes = self.ring = self.rows = None
        try:
            self.shm.close()
        except BufferError:
            pass
        if self.owner:
            try:
                self.shm.unlink()
            except FileNotFoundError:
                pass


# ----- the child ---------------------------------------------------------------------------------

def _state(runner) -> dict:
    """What the parent mirrors after every command."""
    return {"config": runner.config, "params": runner.params, "base_params": runner.base_params,
            "status": runner.status, "reason": runner.reason, "run_id": runner.run_id,
            "seq": int(runner.page.header[0])}


def _start(runner, config, changes):
    return runner.start(config, **changes)


ACTIONS = {
    "start": _start,
    "pause": lambda r: r.pause(),
    "resume": lambda r: r.resume(),
    "stop": lambda r, reason: r.stop(reason),
    "reset": lambda r: r.reset(),
    "time_scale": lambda r, value: r.set_time_scale(value),
    "pedals": lambda r, accel, brake, source: r.set_pedals(accel, brake, source=source),
    "params": lambda r, changes: r.set_params(changes),
    "load_params": lambda r, new: r.load_params(new),
    "window": lambda r, since_s: r.window_figures(since_s),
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
        """A child that dies: its run is failed, with the reason, and a fresh child takes over."""
        multiprocessing.connection.wait([process.sentinel])
        if self._closing:
            return
        reason = self._death_reason(process)
        last = page.read_snapshot()
        with self._lock:
            if last.get("status") in ACTIVE and last.get("run_id") and self.store is not None:
                self.store.set_status(last["run_id"], "failed", reason)
            self._failure = {"status": "failed", "reason": reason, "run_id": last.get("run_id")}
            page.shm.unlink()  # the dashboard may still read the old page: it is unmapped when let go
            self._setup["params"] = self._state["base_params"]  # the new board keeps what was tuned or loaded
            self._spawn()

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

    def start(self, config: RunConfig | None = None, **changes) -> str | None:
        run_id = self._call("start", config, changes)
        self._failure = None
        return run_id

    def pause(self) -> None:
        self._call("pause")

    def resume(self) -> None:
        self._call("resume")

    def stop(self, reason: str = "stopped by the user") -> None:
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
        accel, brk = checked_pedals(self.config.driver, accelerator, brake)
        self.pedal_source = (source, time.monotonic())
        if self.status in ACTIVE:  # the loop takes them at its next frame, no round trip
            with self._pedal_lock:
                self.page.write_pedals(accel, brk, source)
        else:
            self._call("pedals", accel, brk, source)

    def set_time_scale(self, value) -> float:
        return self._call("time_scale", value)

    def set_params(self, changes: dict) -> list[str]:
        return self._call("params", changes)

    def load_params(self, new: Params) -> None:
        self._call("load_params", new)

    def window_figures(self, since_s: float) -> dict:
        return self._call("window", since_s)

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

    def snapshot(self) -> dict:
        snap = self.page.read_snapshot()
        if self._failure is not None:
            return {**snap, **self._failure}
        return snap

    def _fresh(self, key: str):
        """A run state: the command's answer until the loop has published a newer frame."""
        if self._failure is not None:
            return self._failure[key]
        if int(self.page.header[0]) > self._state["seq"]:
            return self.page.read_snapshot().get(key, self._state[key])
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
    def config(self) -> RunConfig:
        return self._state["config"]

    @property
    def params(self) -> Params:
        return self._state["params"]

    @property
    def base_params(self) -> Params:
        return self._state["base_params"]

    def realtime_figures(self) -> dict:
        return self.page.read_snapshot().get("realtime") or {}

    def plot_traces(self, names: tuple[str, ...], window_s: float, points: int) -> tuple[int, dict]:
        page, columns = self.page, self._columns
        return thinned_tails(lambda name, count, end: ring_tail(page.ring, page.rows, columns[name], count, end), names,
                             int(window_s / self.raster_s), points, int(page.rows[0]))

    def cycle_preview(self, offsets_s, at_s: float | None = None) -> tuple:
        config = self.config
        key = (config.cycle, config.repeat)
        if self._preview[0] != key:
            cycle = self.cycles.load(config.cycle).repeated(config.repeat) if config.cycle and self.cycles else None
            self._preview = (key, (cycle.speed_table_mps(), cycle.duration_s) if cycle else (None, 0.0))
        table, duration = self._preview[1]
        now_s = float(self.snapshot().get("sim_time_s", 0.0)) if at_s is None else at_s
        return preview_speeds(table, duration, now_s, offsets_s)

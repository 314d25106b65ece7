"""The block of shared memory the board and its parent meet in (`SharedPage`): laid out once,
written by one side and read by the other without locks, each part behind a sequence counter
that is odd while it is written (a reader that sees it change reads again):

- the latest state: the snapshot's record (`snapshot.SNAPSHOT_DTYPE`), copied as bytes at
  every frame; the real-time figures beside it, pickled four times a second;
- the pedals: the parent writes, the loop takes them at its next frame, no round trip;
- the ring of recent samples the live plots read (the recorder's own window,
  `History(ring=...)`);
- the ring of recent plant steps (the catalogue's signals at every step, while something
  asks for them: XCP's 1 ms event), `step_ring`, its rows counted in `step_rows`.
"""

from __future__ import annotations

import math
import pickle
import time
from multiprocessing import shared_memory

import numpy as np

from sim_core.catalogue import SIGNALS

from .pedals import PEDAL_SOURCES
from .snapshot import SNAPSHOT_BYTES, SNAPSHOT_DTYPE, Snapshot, encode, new_record
from .runner import ACTIVE

WINDOW_ROWS = 15_000  # the recorder's live window (150 s at the 10 ms raster)
STEP_WINDOW_ROWS = 5_000  # the plant steps' window: 5 s at the 1 ms step, 0.5 s of wall time at 10x
STEP_COLUMNS = tuple(sig.name for sig in SIGNALS)  # the plant steps' signals: the catalogue's
FIGURES_BYTES = 1 << 16
HEADER = 8  # int64 cells: snapshot sequence, step rows, ring rows, pedal sequence, figures sequence, figures length
FIGURES_EVERY_S = 0.25  # the real-time figures in the snapshot are this fresh


class SharedPage:
    """What the two processes share, laid out once in one block of shared memory: header
    (int64 x HEADER), pedals (float64 x 4), the snapshot's record, the real-time figures'
    bytes, the ring, the step ring."""

    def __init__(self, shm: shared_memory.SharedMemory, columns: int, owner: bool):
        self.shm, self.owner = shm, owner
        buf = shm.buf
        self.header = np.ndarray((HEADER,), np.int64, buf, 0)
        self.pedal_values = np.ndarray((4,), np.float64, buf, HEADER * 8)
        offset = HEADER * 8 + 32
        self.snapshot_bytes = np.ndarray((SNAPSHOT_BYTES,), np.uint8, buf, offset)
        offset += SNAPSHOT_BYTES
        self.figures_bytes = np.ndarray((FIGURES_BYTES,), np.uint8, buf, offset)
        offset += FIGURES_BYTES
        self.ring = np.ndarray((WINDOW_ROWS, columns), np.float64, buf, offset)
        offset += WINDOW_ROWS * columns * 8
        self.step_ring = np.ndarray((STEP_WINDOW_ROWS, len(STEP_COLUMNS)), np.float64, buf, offset)
        self.rows = self.header[2:3]
        self.step_rows = self.header[1:2]
        self.runner = None  # the child's runner, for the figures it publishes
        self._figures_at = -math.inf
        self._pedal_seq_taken = 0
        self._snapshot_seq_read, self._snapshot = -1, Snapshot()
        self._figures_seq_read, self._figures = -1, {}

    @staticmethod
    def size(columns: int) -> int:
        return HEADER * 8 + 32 + SNAPSHOT_BYTES + FIGURES_BYTES + (WINDOW_ROWS * columns + STEP_WINDOW_ROWS * len(STEP_COLUMNS)) * 8

    @classmethod
    def create(cls, columns: int) -> "SharedPage":
        page = cls(shared_memory.SharedMemory(create=True, size=cls.size(columns)), columns, owner=True)
        page.header[:] = 0
        page.snapshot_bytes[:] = new_record().view(np.uint8)
        return page

    @classmethod
    def attach(cls, name: str, columns: int) -> "SharedPage":
        return cls(shared_memory.SharedMemory(name=name), columns, owner=False)

    @property
    def name(self) -> str:
        return self.shm.name

    # ----- the child writes the state, the parent reads it ----------------------------------

    def publish(self, snap: Snapshot) -> None:
        """The frame's state, copied whole as its record (`snapshot.encode`) behind an odd
        sequence (called by the loop); the real-time figures with it every FIGURES_EVERY_S,
        and with a run's last state."""
        now = time.monotonic()
        record = encode(snap)
        final = snap.status not in ACTIVE
        if self.runner is not None and (final or now - self._figures_at >= FIGURES_EVERY_S):
            self._figures_at = now
            self._write(4, 5, self.figures_bytes, pickle.dumps(self.runner.realtime_figures(), pickle.HIGHEST_PROTOCOL))
        header = self.header
        header[0] += 1  # odd: being written
        self.snapshot_bytes[:] = record.view(np.uint8)
        header[0] += 1

    def _write(self, seq_cell: int, length_cell: int, area: np.ndarray, data: bytes) -> None:
        if len(data) > len(area):
            raise RuntimeError(f"the figures have {len(data)} bytes; the shared page holds {len(area)}")
        header = self.header
        header[seq_cell] += 1
        area[:len(data)] = np.frombuffer(data, np.uint8)
        header[length_cell] = len(data)
        header[seq_cell] += 1

    def read_snapshot(self) -> Snapshot:
        """The latest whole state (the same object until a newer one is published)."""
        if int(self.header[0]) != self._snapshot_seq_read:
            seq, record = self._consistent(0, self.snapshot_bytes.copy)
            self._snapshot_seq_read, self._snapshot = seq, Snapshot.of(record.view(SNAPSHOT_DTYPE))
        return self._snapshot

    def read_figures(self) -> dict:
        """The latest real-time figures the loop published (a dict; empty before the first)."""
        if int(self.header[4]) != self._figures_seq_read:
            seq, data = self._consistent(4, lambda: bytes(self.figures_bytes[:int(self.header[5])]))
            self._figures_seq_read, self._figures = seq, pickle.loads(data) if data else {}
        return self._figures

    def _consistent(self, seq_cell: int, take) -> tuple[int, object]:
        """(its sequence, `take()`) of a part taken while its writer was not writing it: again
        until the sequence is even and the same before and after."""
        header = self.header
        while True:
            seq = int(header[seq_cell])
            if seq % 2:
                time.sleep(0.0001)
                continue
            taken = take()
            if int(header[seq_cell]) == seq:
                return seq, taken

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
        self.header = self.pedal_values = self.snapshot_bytes = self.figures_bytes = self.ring = self.rows = None
        self.step_ring = self.step_rows = None
        try:
            self.shm.close()
        except BufferError:
            pass
        if self.owner:
            try:
                self.shm.unlink()
            except FileNotFoundError:
                pass

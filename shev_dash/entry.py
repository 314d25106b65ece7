"""The console script `shev-dash` and `python -m shev_dash`: the command line, started fast.

- Importing numba and the model makes a few hundred thousand objects, and CPython's cyclic
  collector walks all of them again and again while they are made (about 0.12 s of a 1 s
  warm `shev-dash run`, measured). Nothing made while importing is garbage, so the collector
  waits until the imports are done; then `gc.freeze` moves what they made out of its reach
  for good (the real-time runner does the same to the heap before a paced run).
- numba imports scipy, so two OpenBLAS libraries load, and each starts a thread per core that
  spins waiting for work for a while: 0.3 s of CPU at every start, on the core the simulation
  or a sweep worker would use. The model does no linear algebra, so they get one thread
  (no pool) unless the user set `OPENBLAS_NUM_THREADS`.
"""

from __future__ import annotations

import gc
import os


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    gc.disable()
    try:
        from .cli import main as cli_main
    finally:
        gc.freeze()
        gc.enable()
    return cli_main(argv)

"""The compiled kernel: numba compiles the model's kernel functions into one loop.

Nothing here is physics or control: `drive` takes the records of a `Simulator` (its two
groups, one-element structured arrays, and the two table banks) and calls `loop.drive`,
which numba compiles together with every block's functions. No fastmath: every
floating-point operation is the interpreted kernel's. `error_model="numpy"` drops Python's
division-by-zero checks from the machine code (a zero divisor would give inf or NaN instead
of an exception; the parameters' ranges keep every divisor positive). The machine code is
cached on disk (`sim_core.cache`, or `NUMBA_CACHE_DIR`), so only the first run on a machine
pays the compilation.

`NUMBA_DISABLE_JIT=1` runs this same loop interpreted, for a debugger.
"""

from __future__ import annotations

import os
from pathlib import Path

import numba
import numpy as np
from numba import njit, types
from numba.extending import intrinsic, overload

from . import loop
from .cache import cache_dir, digest, model_sources


def _machine_code_dir() -> str | None:
    """A cache folder named by a hash of every source of the model and numba's version: numba
    itself checks only this file's date, not the blocks' functions it compiles in."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return None  # the user's own choice stands
    folder = cache_dir("numba", digest(numba.__version__, *(p.read_bytes() for p in model_sources())))
    return str(folder) if folder is not None else None


_CODE_DIR = _machine_code_dir()
if _CODE_DIR is not None:
    numba.config.CACHE_DIR = _CODE_DIR  # read when the functions below are declared


COMPILE_EXPECTED = "7-15 s on 2 cores"


def first_build_notice() -> str | None:
    """What to tell a user before the first model is built on this machine (or after a change
    of the model's sources or of numba): the compilation takes a while and says nothing
    itself. None when the machine code is in the cache."""
    folder = numba.config.CACHE_DIR
    if folder and any(Path(folder).rglob("compiled.drive-*.nbi")):
        return None
    where = f" and kept in {folder}" if folder else ""
    return (f"compiling the model for this machine: the first start after an install or an update only, "
            f"{COMPILE_EXPECTED}{where}")


def say_first_build(stream) -> bool:
    """Print `first_build_notice` to `stream`, if there is one (a command-line tool's words:
    the model prints nothing else); whether it did."""
    notice = first_build_notice()
    if notice:
        print(notice, file=stream, flush=True)
    return bool(notice)


def entry_point(dispatcher):
    """The machine code a dispatcher compiled for the one signature a simulator calls it with
    (its records never change type), callable without numba's type dispatch; the dispatcher
    itself when there is not exactly one (or numba interprets, under NUMBA_DISABLE_JIT)."""
    overloads = getattr(dispatcher, "overloads", {})
    if len(overloads) != 1:
        return dispatcher
    return getattr(next(iter(overloads.values())), "entry_point", dispatcher)


def kernel_array(record_array: np.ndarray) -> np.ndarray:
    """A group's array as the loop below takes it: as it is when numba compiles it; as a
    numpy record array under NUMBA_DISABLE_JIT=1, whose elements Python reads by field name."""
    return record_array.view(np.recarray) if numba.config.DISABLE_JIT else record_array


def borrowed(bank: np.ndarray) -> np.ndarray:
    """The table bank as the loop passes it on: itself, interpreted."""
    return bank


@intrinsic
def _float64_pointer(typingctx, address):
    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(signature.return_type))
    return types.CPointer(types.float64)(types.uintp), codegen


@overload(borrowed)
def _borrowed_compiled(bank):
    """Compiled: a view of the bank's memory that owns no reference. numba counts references
    to an owned array at every function it is passed into (an atomic add and subtract on the
    array's header, a dozen times a plant step); a view without an owner has nothing to
    count. The caller's argument keeps the bank alive for as long as the loop runs."""
    def view(bank):
        return numba.carray(_float64_pointer(bank.ctypes.data), bank.shape)
    return view


@njit(cache=True, error_model="numpy", nogil=True)
def drive(plant, control, tables, controller_tables, steps, samples, controller_outside, trace):
    """`loop.drive` on the two groups' arrays, the two table banks and the speed trace (see
    there). It lets go of Python's interpreter lock while it drives: threads drive cars side
    by side (a study's points), and other threads run meanwhile."""
    return loop.drive(plant[0], control[0], borrowed(tables), borrowed(controller_tables), steps, samples,
                      controller_outside, trace)


@njit(cache=True, error_model="numpy")
def drive_holding_the_lock(plant, control, tables, controller_tables, steps, samples, controller_outside, trace):
    """`drive` keeping the interpreter lock, for a paced loop: a thread that let the lock go
    would have to get it back when the kernel returns, from whichever thread took it meanwhile
    (the dashboard's, the API's), waiting up to the interpreter's switch interval (5 ms) once
    more each frame. The paced loop keeps its timing as it was measured: its other threads run
    while it sleeps. It calls `drive`'s machine code: nothing is compiled twice."""
    return drive(plant, control, tables, controller_tables, steps, samples, controller_outside, trace)

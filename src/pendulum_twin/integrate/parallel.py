"""The threading policy of the batch kernels: never slower than one thread.

numba's own ``parallel=True`` loops (workqueue or OpenMP layer) split a loop into one
static chunk per thread and the caller waits for the slowest: when another process
shares one of the cores, the thread on that core finishes its half late (or starts it
a whole scheduler slice late), and a small batch stepped in a tight loop (a vector
environment of 16) ran 43x slower with 2 threads than with 1 (issue 14).  OpenMP's
spinning workers, and torch's in the same process, made it worse.

Here instead every batch kernel is a plain compiled (``nogil``) loop over blocks of
rigs that it *claims* from a shared counter with an atomic fetch-and-add
(:func:`claim`); the calling thread runs the kernel itself and ``num_threads - 1``
helper threads (persistent Python threads, asleep on a lock between calls) run it
beside it.  So

* the calling thread never waits for a helper to *start*: a helper that the
  scheduler has not run yet claims nothing, and the caller does all the blocks;
* the caller waits only for blocks a helper has claimed and not finished (one block,
  a few microseconds of work, unless the helper is preempted inside it);
* which thread integrates which rig never changes a result (each rig is independent
  and its arithmetic the same), so a run is bit-identical whatever the thread count;
* below a size measured per kernel (``serial_below``: benchmarks/bench_threads.py)
  the kernel runs in the calling thread alone, without waking anyone.

No OpenMP runtime, hence no ``OMP_WAIT_POLICY`` to set and no spinning threads.

``num_threads``: None for the process default (:func:`set_default_threads`, initially
every core this process may run on), or 1..cores; anything else is a ParameterError
naming the range.
"""

from __future__ import annotations

import os
import threading
from contextlib import contextmanager

import numba as nb
import numpy as np
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from ..errors import ParameterError

# --- the atomic counter -------------------------------------------------------------------


@intrinsic
def _fetch_add(typingctx, arr, idx, val):
    """Atomically ``old = arr[idx]; arr[idx] += val; return old`` (int64 array)."""
    if not (isinstance(arr, types.Array) and arr.dtype == types.int64):
        return None
    sig = types.int64(arr, types.intp, types.int64)

    def codegen(context, builder, signature, args):
        aryty = signature.args[0]
        ary = context.make_array(aryty)(context, builder, args[0])
        ptr = cgutils.get_item_pointer(context, builder, aryty, ary, [args[1]])
        return builder.atomic_rmw("add", ptr, args[2], "seq_cst")

    return sig, codegen


@nb.njit(cache=True, nogil=True)
def claim(counter, block):
    """Claim the next ``block`` items: returns the first index (>= the total when none
    are left).  ``counter`` (2,) int64: [next item, items done]."""
    return _fetch_add(counter, 0, block)


@nb.njit(cache=True, nogil=True)
def finished(counter, k):
    """Record k more items done."""
    _fetch_add(counter, 1, k)


# --- the thread count ----------------------------------------------------------------------


def cores() -> int:
    """How many cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


_default: int | None = None


def check_num_threads(num_threads, name: str = "num_threads") -> int:
    """The thread count to use: None -> the default; else an int in 1..cores."""
    n = cores()
    if num_threads is None:
        return _default if _default is not None else n
    if isinstance(num_threads, (bool, np.bool_)) or not isinstance(num_threads, (int, np.integer)) \
            or not 1 <= int(num_threads) <= n:
        raise ParameterError(f"{name}={num_threads!r}: expected an integer from 1 to {n} "
                             "(the cores this process may use)", argument=name)
    return int(num_threads)


def set_default_threads(num_threads) -> None:
    """Set the process-wide default thread count (None: every core)."""
    global _default
    _default = None if num_threads is None else check_num_threads(num_threads)


@contextmanager
def use_threads(num_threads):
    """``with use_threads(1): ...``: the default thread count inside the block."""
    global _default
    old = _default
    set_default_threads(num_threads)
    try:
        yield
    finally:
        _default = old


# --- helper threads -------------------------------------------------------------------------


class _Helper(threading.Thread):
    """A persistent worker: runs the job handed to it, asleep on a semaphore in between.

    A job is (kernel, args, event); the event is set once the kernel has returned.  A
    newer job replaces one not yet started (the caller has done that one's blocks).
    """

    def __init__(self):
        super().__init__(daemon=True, name="pendulum-twin-helper")
        self._wake = threading.Semaphore(0)
        self._job = None
        self._lock = threading.Lock()
        self.start()

    def submit(self, kernel, args) -> threading.Event:
        ev = threading.Event()
        with self._lock:
            self._job = (kernel, args, ev)
        self._wake.release()
        return ev

    def run(self):
        while True:
            self._wake.acquire()
            with self._lock:
                job, self._job = self._job, None
            if job is None:
                continue
            kernel, args, ev = job
            try:
                kernel(*args)
            except BaseException:  # noqa: BLE001  (the caller sees the blocks missing)
                pass
            ev.set()


_helpers: list[_Helper] = []
_helpers_lock = threading.Lock()


def _after_fork() -> None:
    """A forked child has none of the parent's threads: it starts its own when needed."""
    global _helpers_lock
    _helpers.clear()
    _helpers_lock = threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork)


def _get_helpers(k: int) -> list[_Helper]:
    with _helpers_lock:
        while len(_helpers) < k:
            _helpers.append(_Helper())
        return _helpers[:k]


def run(kernel, n_items: int, block: int, work_per_item: float, serial_below: float,
        num_threads, *args) -> None:
    """Run ``kernel(counter, block, *args)`` over ``n_items`` items on up to
    ``num_threads`` threads (the caller's among them).

    The kernel claims blocks with :func:`claim` until none are left and records each
    block's items with :func:`finished`.  ``work_per_item * n_items`` (in the kernel's
    own unit, e.g. RK4 steps) below ``serial_below`` runs in the caller alone.
    """
    threads = check_num_threads(num_threads)
    counter = np.zeros(2, dtype=np.int64)
    if threads == 1 or n_items * work_per_item < serial_below or n_items <= block:
        kernel(counter, max(n_items, 1), *args)
        return
    threads = min(threads, -(-n_items // block))
    helpers = _get_helpers(threads - 1)
    events = [h.submit(kernel, (counter, block) + args) for h in helpers]
    kernel(counter, block, *args)
    for ev in events:  # a helper still holds a block: wait for it (asleep, not spinning)
        if counter[1] >= n_items:
            break
        ev.wait()
    if counter[1] < n_items:
        raise RuntimeError(f"batch kernel {getattr(kernel, '__name__', kernel)}: "
                           f"{n_items - counter[1]} of {n_items} items were not done")

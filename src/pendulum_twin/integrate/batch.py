"""Rollouts on the compiled step: one rig, or N rigs on the threads of :mod:`.parallel`.

Every shell of the project (the Lab-1 class, the viewer, the fitter, the controllers,
the environments) advances the rig through these or :func:`.fixed_step.step`.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from ..physics.equations import constants
from . import parallel, simd
from .fixed_step import step_c

jit = nb.njit(cache=True, fastmath=False, error_model="numpy")


@jit
def _finite(x, xd, th, thd, i):
    return (math.isfinite(x) and math.isfinite(xd) and math.isfinite(th)
            and math.isfinite(thd) and math.isfinite(i))


@jit
def rollout_one(p, s0, u, substeps, dt, method, out):
    """One rig: ``len(u)`` command periods of ``substeps`` steps each.

    p (N_PARAMS,), s0 (N_STATE,), u (n_cmd,), out (n_cmd + 1, N_STATE): the state at every
    command boundary.  Returns the index of the first command period that turned
    non-finite (the rows from there on are nan), or -1.
    """
    c = constants(p)
    x, xd, th, thd, i = s0[0], s0[1], s0[2], s0[3], s0[4]
    out[0, 0], out[0, 1], out[0, 2], out[0, 3], out[0, 4] = x, xd, th, thd, i
    for k in range(u.shape[0]):
        uk = u[k]
        for _ in range(substeps):
            x, xd, th, thd, i = step_c(x, xd, th, thd, i, uk, c, dt, method)
        if not _finite(x, xd, th, thd, i):
            out[k + 1:, :] = np.nan
            return k
        out[k + 1, 0], out[k + 1, 1], out[k + 1, 2], out[k + 1, 3], out[k + 1, 4] = x, xd, th, thd, i
    return -1


#: Work (RK4 steps in the whole call) below which a batch runs in the calling thread
#: alone: measured by benchmarks/bench_threads.py (the break-even of 2 threads against
#: 1, quiet and with a busy core, on the 2-core machine of issue 14).
SERIAL_BELOW_STEPS = 20_000


#: RK4 steps of work per claimed block at most (about a millisecond): a helper thread
#: preempted inside a block (its core taken by another process) keeps the caller
#: waiting for at most that, and the last blocks share out evenly.
BLOCK_STEPS = 20_000


def _block(n_rigs: int, work_per_rig: int) -> int:
    """Rigs per claimed block: at most BLOCK_STEPS of work and at least 16 claims in all,
    a multiple of 4 (the vector width), 4 to 256 rigs (a claim bigger than the SIMD block
    of simd.LANES runs as several)."""
    by_work = -(-BLOCK_STEPS // max(int(work_per_rig), 1))
    by_count = -(-n_rigs // 16)
    b = max(4, min(by_work, by_count, 4 * simd.LANES))
    return -(-b // 4) * 4


def rollout_batch(p, s0, u, substeps, dt, method, out, status, num_threads=None):
    """N rigs at once, recording every command boundary.

    p (N, N_PARAMS), s0 (N, N_STATE), u (N, n_cmd), out (N, n_cmd + 1, N_STATE),
    status (N,) int64: as :func:`rollout_one` per rig (bit for bit: the rigs are the
    SIMD axis of :mod:`.simd`).  num_threads: None (the default of :mod:`.parallel`) or
    1..cores; the result does not depend on it.
    """
    work = u.shape[1] * int(substeps)
    n = p.shape[0]
    parallel.run(simd._rollout_blocks, n, _block(n, work), work, SERIAL_BELOW_STEPS, num_threads,
                 p, s0, u, int(substeps), float(dt), int(method), out, status)


def advance_batch(p, s, u, substeps, dt, method, num_threads=None):
    """Advance N rigs in place through ``u.shape[1]`` command periods without recording.

    p (N, N_PARAMS), s (N, N_STATE) updated in place, u (N, n_cmd).  Used by the vector
    environments and the searches, where only the end state of each period matters.
    """
    work = u.shape[1] * int(substeps)
    n = p.shape[0]
    parallel.run(simd._advance_blocks, n, _block(n, work), work, SERIAL_BELOW_STEPS, num_threads,
                 p, s, u, int(substeps), float(dt), int(method))

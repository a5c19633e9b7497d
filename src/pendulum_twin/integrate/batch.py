"""Rollouts on the compiled step: one rig, or N rigs on the threads of :mod:`.parallel`.

Every shell of the project (the Lab-1 class, the viewer, the fitter, the controllers,
the environments) advances the rig through these or :func:`.fixed_step.step`.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from ..physics.equations import constants
from ..physics.layout import N_PARAMS, N_STATE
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


#: Rigs per block of :func:`rollout_rows`: the SIMD width of 4 doubles (a block of more
#: lanes is no faster per lane on this engine, and small blocks share out evenly).
ROWS_BLOCK = 4


@simd.jit
def _rows_blocks(counter, block, order, p, s0, u, u_span, rows, row_span, out_start, substeps, dt, method,
                 out, status):
    """The blocks of :func:`rollout_rows`: block b is rigs order[4 b : 4 b + 4], run by
    :func:`.simd.rollout_block` on a scratch copy of their commands (each padded with
    braking to the block's longest), then each rig's rows gathered into ``out``."""
    n = order.shape[0]
    n_blocks = -(-n // ROWS_BLOCK)
    W = np.empty(simd.N_ROWS * simd.LANES)
    while True:
        lo = parallel.claim(counter, block)
        if lo >= n_blocks:
            break
        top = min(lo + block, n_blocks)
        for b in range(lo, top):
            rigs = order[b * ROWS_BLOCK:min((b + 1) * ROWS_BLOCK, n)]
            m = rigs.shape[0]
            longest = 0
            for j in range(m):
                longest = max(longest, u_span[rigs[j], 1] - u_span[rigs[j], 0])
            pb = np.empty((m, N_PARAMS))
            sb = np.empty((m, N_STATE))
            ub = np.zeros((m, longest))
            for j in range(m):
                r = rigs[j]
                pb[j, :] = p[r, :]
                sb[j, :] = s0[r, :]
                ub[j, :u_span[r, 1] - u_span[r, 0]] = u[u_span[r, 0]:u_span[r, 1]]
            ob = np.empty((m, longest + 1, N_STATE))
            sts = np.empty(m, dtype=np.int64)
            simd.rollout_block(pb, sb, ub, substeps, dt, method, ob, sts, 0, m, W)
            for j in range(m):
                r = rigs[j]
                # a rig padded with braking that blows up only past its own commands is fine
                status[r] = sts[j] if sts[j] < u_span[r, 1] - u_span[r, 0] else -1
                o = out_start[r]
                for q in range(row_span[r, 1] - row_span[r, 0]):
                    out[o + q, :] = ob[j, rows[row_span[r, 0] + q], :]
        parallel.finished(counter, top - lo)


def rollout_rows(p, s0, u, u_span, rows, row_span, out_start, substeps, dt, method, out, status,
                 num_threads=None):
    """N rigs, each with its own commands (of its own length), recorded only at its own rows.

    What the fit needs in one call: every recording's candidates at once, each recording
    with its own command sequence and sample times.

    p (N, N_PARAMS), s0 (N, N_STATE); u (n_u,) float64: all the command sequences one after
    the other, rig n's are ``u[u_span[n, 0]:u_span[n, 1]]`` (rigs may share a span);
    u_span, row_span (N, 2) int64; rows (n_r,) int64: command-boundary indices (0 .. the
    rig's command count, in any order, repeats allowed), rig n's are
    ``rows[row_span[n, 0]:row_span[n, 1]]``; out (n_out, N_STATE): rig n's state at its
    q-th row goes to ``out[out_start[n] + q]``; status (N,) int64: the first command period
    of the rig's own that turned non-finite, or -1 (as :func:`rollout_batch`).

    Each state is bit for bit what :func:`rollout_batch` gives for the rig alone (the same
    block kernel, every lane independent): rigs are sorted by length and run 4 to a block,
    the shorter ones padded with braking whose states are never read, the longest blocks
    first so that the threads finish together.
    """
    u_span = np.ascontiguousarray(u_span, dtype=np.int64)
    n_cmd = u_span[:, 1] - u_span[:, 0]
    order = np.ascontiguousarray(np.argsort(-n_cmd, kind="stable"), dtype=np.int64)
    n_blocks = -(-len(order) // ROWS_BLOCK)
    work = float(np.sum(n_cmd)) * int(substeps) / max(n_blocks, 1)
    parallel.run(_rows_blocks, n_blocks, 1, work, SERIAL_BELOW_STEPS, num_threads, order, p, s0, u, u_span,
                 np.ascontiguousarray(rows, dtype=np.int64), np.ascontiguousarray(row_span, dtype=np.int64),
                 np.ascontiguousarray(out_start, dtype=np.int64), int(substeps), float(dt), int(method), out,
                 status)

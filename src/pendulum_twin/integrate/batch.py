"""Rollouts on the compiled step: one rig, or N rigs in parallel.

Every shell of the project (the Lab-1 class, the viewer, the fitter, the controllers,
the environments) advances the rig through these or :func:`.fixed_step.step`.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from ..physics.equations import constants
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


@nb.njit(cache=True, parallel=True, error_model="numpy")
def rollout_batch(p, s0, u, substeps, dt, method, out, status):
    """N rigs at once (parallel over the leading axis), recording every command boundary.

    p (N, N_PARAMS), s0 (N, N_STATE), u (N, n_cmd), out (N, n_cmd + 1, N_STATE),
    status (N,) int64: as :func:`rollout_one` per rig.
    """
    for n in nb.prange(p.shape[0]):
        status[n] = rollout_one(p[n], s0[n], u[n], substeps, dt, method, out[n])


@nb.njit(cache=True, parallel=True, error_model="numpy")
def advance_batch(p, s, u, substeps, dt, method):
    """Advance N rigs in place through ``u.shape[1]`` command periods without recording.

    p (N, N_PARAMS), s (N, N_STATE) updated in place, u (N, n_cmd).  Used by the vector
    environments and the searches, where only the end state of each period matters.
    """
    for n in nb.prange(p.shape[0]):
        c = constants(p[n])
        x, xd, th, thd, i = s[n, 0], s[n, 1], s[n, 2], s[n, 3], s[n, 4]
        for k in range(u.shape[1]):
            uk = u[n, k]
            for _ in range(substeps):
                x, xd, th, thd, i = step_c(x, xd, th, thd, i, uk, c, dt, method)
        s[n, 0], s[n, 1], s[n, 2], s[n, 3], s[n, 4] = x, xd, th, thd, i

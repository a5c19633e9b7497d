"""The compiled core of a sweep: N rigs through one open-loop command sequence, the
metrics taken on the fly (nothing is recorded, so a chunk of 10^5 runs needs no more
memory than its parameter array).

The rigs run on the batch engine of :mod:`pendulum_twin.integrate`: blocks of
:data:`pendulum_twin.integrate.simd.LANES` rigs advanced step by step by
:func:`pendulum_twin.integrate.simd.steps` (the rigs as the SIMD axis, bit-identical to
:func:`pendulum_twin.integrate.fixed_step.step_c`), the blocks claimed by threads as
:mod:`pendulum_twin.integrate.parallel` hands them out (serial below the measured size
of :data:`pendulum_twin.integrate.batch.SERIAL_BELOW_STEPS`): the policy of
``simulate_batch`` and ``rollout_rows``, not a loop of its own (none of numba's parallel
loops: their static chunks wait for the slowest thread on a shared machine,
integrate/parallel.py).
After every step a pass over the block's lanes updates each rig's metrics.

Metrics of each run, checked after every physics step (the state at ``t = k dt``):

* ``time_to_upright`` [s]: the first time the pendulum is in the upright box of
  :mod:`pendulum_twin.sim.metrics` (``|wrap_angle(theta - pi)| < UPRIGHT_ANGLE`` and
  ``|theta_dot| < UPRIGHT_RATE``, the thresholds given as arguments); inf if never (every
  metric nan if the run turned non-finite);
* ``max_abs_x`` [m]: the largest ``|x|``;
* ``hit_stop``: the cart reached an end stop (``max |x| >= track.half_length * (1 -
  stop_rel)``, :data:`pendulum_twin.sim.metrics.STOP_REL`: the stop holds it there,
  :mod:`pendulum_twin.physics.contact`);
* ``final_energy`` [J]: the energy at the end (MODEL.md; ``-m g l`` hanging at rest);
* ``held``: the state is still in the upright box at the end (controllers).
"""

from __future__ import annotations

import math

import numpy as np

from ..integrate import batch, parallel, simd
from ..integrate.simd import LANES, R_U, R_X
from ..physics.equations import constants, energy_c
from ..physics.layout import P_XMAX, S_TH, S_THD, S_X
from ..sim.metrics import in_upright_box_c

#: Columns of :func:`run_open_loop`'s output, in order.
KERNEL_COLUMNS: tuple[str, ...] = ("time_to_upright", "max_abs_x", "hit_stop", "final_energy", "held")

_L = LANES


@simd.jit
def _metrics_pass(m, W, lo, k1dt, upright_angle, upright_rate, out, bad):
    """After a step (the state at ``t = k1dt``): each live lane of the block's m lanes
    (rigs lo..lo + m) updates its running metrics in ``out`` (columns 0, 1, 4); a lane
    turned non-finite is marked in ``bad`` and parked at rest, so that the block's
    later steps do no event work for it (its row is nan at the end)."""
    for j in range(m):
        if bad[j]:
            continue
        r = lo + j
        x, xd, th, thd = W[R_X * _L + j], W[(R_X + 1) * _L + j], W[(R_X + 2) * _L + j], W[(R_X + 3) * _L + j]
        if not (math.isfinite(x) and math.isfinite(xd) and math.isfinite(th) and math.isfinite(thd)):
            bad[j] = True
            for q in range(5):
                W[(R_X + q) * _L + j] = 0.0
            continue
        ax = abs(x)
        if ax > out[r, 1]:
            out[r, 1] = ax
        inside = in_upright_box_c(th, thd, upright_angle, upright_rate)
        if inside and out[r, 0] == math.inf:
            out[r, 0] = k1dt
        out[r, 4] = 1.0 if inside else 0.0


@simd.jit
def _open_loop_block(p, s0, u, dt, method, upright_angle, upright_rate, stop_rel, out, lo, hi, W, S, bad):
    """Rigs lo..hi (at most LANES) of :func:`run_open_loop` through the shared commands u
    (n_steps,), one physics step each, their metrics into out[lo:hi]."""
    m = hi - lo
    for j in range(m):
        for q in range(5):
            S[j, q] = s0[q]
    simd._load(p[lo:hi], S, 0, m, W)
    for j in range(m):
        bad[j] = False
        r = lo + j
        x, th, thd = s0[S_X], s0[S_TH], s0[S_THD]
        inside = in_upright_box_c(th, thd, upright_angle, upright_rate)
        out[r, 0] = 0.0 if inside else math.inf
        out[r, 1] = abs(x)
        out[r, 4] = 1.0 if inside else 0.0
    for k in range(u.shape[0]):
        uk = u[k]
        for j in range(m):
            W[R_U * _L + j] = uk
        simd.steps(m, W, dt, method, 1)
        _metrics_pass(m, W, lo, (k + 1) * dt, upright_angle, upright_rate, out, bad)
    for j in range(m):
        r = lo + j
        if bad[j]:
            for q in range(out.shape[1]):
                out[r, q] = math.nan
            continue
        c = constants(p[r])
        out[r, 2] = 1.0 if out[r, 1] >= p[r, P_XMAX] * (1.0 - stop_rel) else 0.0
        out[r, 3] = energy_c(W[(R_X + 1) * _L + j], W[(R_X + 2) * _L + j], W[(R_X + 3) * _L + j], c)


@simd.jit
def _open_loop_blocks(counter, block, p, s0, u, dt, method, upright_angle, upright_rate, stop_rel, out):
    """The blocks a thread claims (:func:`pendulum_twin.integrate.parallel.run`)."""
    n = p.shape[0]
    W = np.empty(simd.N_ROWS * LANES)
    S = np.empty((LANES, 5))
    bad = np.zeros(LANES, dtype=np.bool_)
    while True:
        lo = parallel.claim(counter, block)
        if lo >= n:
            break
        top = min(lo + block, n)
        for b in range(lo, top, LANES):
            _open_loop_block(p, s0, u, dt, method, upright_angle, upright_rate, stop_rel, out, b,
                             min(b + LANES, top), W, S, bad)
        parallel.finished(counter, top - lo)


def run_open_loop(p: np.ndarray, s0: np.ndarray, u: np.ndarray, dt: float, method: int,
                  upright_angle: float, upright_rate: float, stop_rel: float, num_threads=None) -> np.ndarray:
    """N rigs from one initial state through one command sequence, scored on the fly.

    p (N, N_PARAMS) parameter arrays; s0 (N_STATE,) the initial state of every rig;
    u (n_steps,) the command [V] of each physics step (shared); dt [s]; method code
    (:data:`pendulum_twin.integrate.fixed_step.METHODS`); upright_angle [rad],
    upright_rate [rad/s]: the upright box; stop_rel: the rounding allowed at a stop
    (:data:`pendulum_twin.sim.metrics.STOP_REL`); num_threads: None (the default of
    :mod:`pendulum_twin.integrate.parallel`) or 1..cores, the result does not depend on
    it.  Returns (N, 5) float64 with :data:`KERNEL_COLUMNS` per rig.
    """
    p = np.ascontiguousarray(p, dtype=np.float64)
    u = np.ascontiguousarray(u, dtype=np.float64)
    n = p.shape[0]
    out = np.empty((n, len(KERNEL_COLUMNS)))
    work = u.shape[0]
    parallel.run(_open_loop_blocks, n, batch._block(n, work), work, batch.SERIAL_BELOW_STEPS, num_threads,
                 p, np.ascontiguousarray(s0, dtype=np.float64), u, float(dt), int(method), float(upright_angle),
                 float(upright_rate), float(stop_rel), out)
    return out

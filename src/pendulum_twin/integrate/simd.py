"""The batch engine with the rigs as the SIMD axis: smooth lanes vectorised, events per lane.

:func:`.fixed_step.step_c` is scalar code full of branches (the friction modes, the
events located inside a step, the impacts), so a loop over rigs around it cannot be
vectorised.  Here a block of ``LANES`` rigs is advanced step by step in four passes
over the lanes, in structure-of-arrays form (each state component, each derived
constant a contiguous row over the block):

1. *sin, cos* of theta (vectorised: :func:`pendulum_twin.physics.trig.sincos_poly`, no libm call; libm, as
   :func:`~pendulum_twin.physics.trig.sincos`, for the rare |theta| >= POLY_MAX), and for a lane with a body at
   rest or the cart at a stop, its modes from
   :func:`pendulum_twin.physics.contact.modes_c` (scalar: a search over mode pairs).
2. *smooth* (vectorised: no call, every branch a select): one RK4 step of
   :func:`.fixed_step.rk4_sc` with the modes fixed (for two sliding bodies the signs
   of their velocities, :func:`_sliding_modes`), through the same compiled equations
   (:mod:`pendulum_twin.physics.equations`).  A lane whose step had an event (a sliding
   body reached zero velocity, the cart reached or passed a stop) or a large theta
   increment is marked slow and keeps its start state; the others take the new state.
3. *margins* (scalar, held lanes only): a held body whose holding margin
   (:func:`pendulum_twin.physics.contact.hold_margins`) is positive at the step's end
   may have broken away inside it: the lane goes back to its start state, slow.
4. *events* (scalar, rare): the slow lanes redo the step with :func:`.fixed_step.step_c`.

The smooth pass performs exactly the arithmetic of ``step_c``'s event-free path (same
functions, same order; no fast-math, so the vectoriser reorders nothing), so the result
is bit-identical to the scalar engine, and hence to itself whatever the blocks or
threads (tests/test_simd.py checks both through friction, stops and impacts).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from ..physics.contact import hold_margins, modes_c
from ..physics.equations import constants
from ..physics.layout import C_FC, C_TAUC, C_XMAX, CONST_NAMES
from ..physics.motor import current_c
from . import parallel
from ..physics.trig import POLY_MAX, sincos_poly
from .fixed_step import (
    ROTATE_SMALL,
    _crossing_fraction,
    end_current,
    rk4_sc,
    start_current,
    step_c,
)

jit = nb.njit(cache=True, fastmath=False, error_model="numpy", nogil=True, boundscheck=False)

N_CONST = len(CONST_NAMES)
assert N_CONST == 22, "physics/layout.py gained a constant: add it to simd._c_at"
#: rk4_sc inlined into the lane loop by numba (LLVM leaves a call, which stops the
#: vectoriser): the same function, compiled once more with inline="always".
_rk4 = nb.njit(inline="always", cache=True, error_model="numpy")(rk4_sc.py_func)
#: Rigs per block (a block's rows stay in L1 across its steps).
LANES = 64


# One flat float64 scratch array per block, a row of LANES values per quantity: the
# constant offsets let LLVM prove the rows never overlap (separate arrays would need
# runtime alias checks, too many for its vectoriser).
L = LANES
R_U, R_S1, R_C1, R_SLOW, R_X = N_CONST, N_CONST + 1, N_CONST + 2, N_CONST + 3, N_CONST + 4
R_HELD, R_SX, R_STH, R_MARGIN, R_X0 = R_X + 5, R_X + 6, R_X + 7, R_X + 8, R_X + 9
N_ROWS = R_X0 + 5


@nb.njit(inline="always", cache=True)
def _c_at(W, j):
    """The constants tuple of lane j."""
    return (W[0 * L + j], W[1 * L + j], W[2 * L + j], W[3 * L + j], W[4 * L + j], W[5 * L + j],
            W[6 * L + j], W[7 * L + j], W[8 * L + j], W[9 * L + j], W[10 * L + j], W[11 * L + j],
            W[12 * L + j], W[13 * L + j], W[14 * L + j], W[15 * L + j], W[16 * L + j], W[17 * L + j],
            W[18 * L + j], W[19 * L + j], W[20 * L + j], W[21 * L + j])


@jit
def _load(p, s, lo, hi, W):
    """Rigs lo..hi of p (N, N_PARAMS), s (N, N_STATE) into the block's rows."""
    for j in range(hi - lo):
        c = constants(p[lo + j])
        for k in range(N_CONST):
            W[k * L + j] = c[k]
        for k in range(5):
            W[(R_X + k) * L + j] = s[lo + j, k]


@jit
def _sincos_pass(m, W):
    """sin and cos of every lane's theta (:func:`pendulum_twin.physics.trig.sincos`, as the scalar step:
    bit-identical), and for a lane with a body at rest or the cart at a stop, its modes
    from :func:`pendulum_twin.physics.contact.modes_c` (scalar: a search over the pairs)."""
    for j in range(m):  # vectorised
        W[R_S1 * L + j], W[R_C1 * L + j] = sincos_poly(W[(R_X + 2) * L + j])
    for j in range(m):
        x, xd, th, thd = W[R_X * L + j], W[(R_X + 1) * L + j], W[(R_X + 2) * L + j], W[(R_X + 3) * L + j]
        if not abs(th) < POLY_MAX:  # a rod spun far round, inf or nan: libm
            W[R_S1 * L + j] = math.sin(th)
            W[R_C1 * L + j] = math.cos(th)
        if xd == 0.0 or thd == 0.0 or not abs(x) < W[C_XMAX * L + j]:
            c = _c_at(W, j)
            u = W[R_U * L + j]
            i = start_current(W[(R_X + 4) * L + j], u, c)
            sx, sth = modes_c(x, xd, th, thd, current_c(xd, i, u, c), c)
            W[R_HELD * L + j] = 1.0
            W[R_SX * L + j] = sx
            W[R_STH * L + j] = sth
        else:
            W[R_HELD * L + j] = 0.0


@nb.njit(inline="always", cache=True)
def _sliding_modes(xd, thd, c):
    """The modes :func:`pendulum_twin.physics.contact.modes_c` gives when both bodies
    move (xd != 0, thd != 0): the sign each slides with, 1 for a body without dry
    friction.  Only used for such lanes; tests/test_simd.py checks it against modes_c."""
    sx = 1.0 if c[C_FC] == 0.0 else (1.0 if xd > 0.0 else (-1.0 if xd < 0.0 else 0.0))
    sth = 1.0 if c[C_TAUC] == 0.0 else (1.0 if thd > 0.0 else (-1.0 if thd < 0.0 else 0.0))
    return sx, sth


@jit
def _smooth_pass(m, W, dt):
    for j in range(m):
        c = _c_at(W, j)
        u = W[R_U * L + j]
        x, xd, th, thd = W[R_X * L + j], W[(R_X + 1) * L + j], W[(R_X + 2) * L + j], W[(R_X + 3) * L + j]
        i = start_current(W[(R_X + 4) * L + j], u, c)
        held = W[R_HELD * L + j] != 0.0
        fx, fth = _sliding_modes(xd, thd, c)
        sx = W[R_SX * L + j] if held else fx
        sth = W[R_STH * L + j] if held else fth
        nx, nxd, nth, nthd, ni, dmax = _rk4(x, xd, th, thd, i, W[R_S1 * L + j], W[R_C1 * L + j], u, c, dt,
                                            sx, sth, True)
        # a lane is done here when its step has no event: no sliding body stops, the cart
        # does not reach (or go past) a stop, no large theta increment; a held body's
        # margin is checked after (_margin_pass); the others redo the step in step_c
        ok = ((held | ((sx != 0.0) & (sth != 0.0)))
              & (dmax < ROTATE_SMALL)
              & (_crossing_fraction(xd, nxd, sx, c[C_FC]) > 1.0)
              & (_crossing_fraction(thd, nthd, sth, c[C_TAUC]) > 1.0)
              & (not abs(nx) > c[C_XMAX]))
        ni = end_current(nxd, ni, u, c)
        W[R_X0 * L + j] = x
        W[(R_X0 + 1) * L + j] = xd
        W[(R_X0 + 2) * L + j] = th
        W[(R_X0 + 3) * L + j] = thd
        W[(R_X0 + 4) * L + j] = i
        W[R_X * L + j] = nx if ok else x
        W[(R_X + 1) * L + j] = nxd if ok else xd
        W[(R_X + 2) * L + j] = nth if ok else th
        W[(R_X + 3) * L + j] = nthd if ok else thd
        W[(R_X + 4) * L + j] = ni if ok else i
        W[R_SLOW * L + j] = 0.0 if ok else 1.0
        W[R_MARGIN * L + j] = 1.0 if (ok & ((sx == 0.0) | (sth == 0.0))) else 0.0


@jit
def _margin_pass(m, W):
    """A lane that stepped with a body held: if at the step's end a held body's margin
    (:func:`pendulum_twin.physics.contact.hold_margins`) is positive, it may have broken
    away inside the step: back to the start state, and step_c redoes it."""
    for j in range(m):
        if W[R_MARGIN * L + j] != 0.0:
            c = _c_at(W, j)
            u = W[R_U * L + j]
            nx, nxd, nth, nthd, ni = (W[R_X * L + j], W[(R_X + 1) * L + j], W[(R_X + 2) * L + j],
                                      W[(R_X + 3) * L + j], W[(R_X + 4) * L + j])
            sx, sth = int(W[R_SX * L + j]), int(W[R_STH * L + j])
            m1x, m1th, _, _ = hold_margins(nx, nxd, nth, nthd, current_c(nxd, ni, u, c), c, sx, sth)
            if m1x > 0.0 or m1th > 0.0:
                for q in range(5):
                    W[(R_X + q) * L + j] = W[(R_X0 + q) * L + j]
                W[R_SLOW * L + j] = 1.0


@jit
def _event_pass(m, W, dt, method):
    for j in range(m):
        if W[R_SLOW * L + j] != 0.0:
            c = _c_at(W, j)
            r = step_c(W[R_X * L + j], W[(R_X + 1) * L + j], W[(R_X + 2) * L + j], W[(R_X + 3) * L + j],
                       W[(R_X + 4) * L + j], W[R_U * L + j], c, dt, method)
            for q in range(5):
                W[(R_X + q) * L + j] = r[q]


@jit
def steps(m, W, dt, method, n):
    """n steps of the m lanes of W with the commands of its R_U row (the smooth pass for
    RK4; other methods go through step_c lane by lane)."""
    for _ in range(n):
        if method == 1:
            _sincos_pass(m, W)
            _smooth_pass(m, W, dt)
            _margin_pass(m, W)
        else:
            for j in range(m):
                W[R_SLOW * L + j] = 1.0
        _event_pass(m, W, dt, method)


@jit
def advance_block(p, s, u, substeps, dt, method, lo, hi, W):
    """Advance rigs lo..hi (at most LANES) of advance_batch's arrays in place."""
    m = hi - lo
    _load(p, s, lo, hi, W)
    for k in range(u.shape[1]):
        for j in range(m):
            W[R_U * L + j] = u[lo + j, k]
        steps(m, W, dt, method, substeps)
    for j in range(m):
        for q in range(5):
            s[lo + j, q] = W[(R_X + q) * L + j]


@jit
def rollout_block(p, s0, u, substeps, dt, method, out, status, lo, hi, W):
    """:func:`pendulum_twin.integrate.batch.rollout_one` for rigs lo..hi (at most LANES):
    out[n] the state at every command boundary, status[n] the first command period that
    turned non-finite (its rows on nan) or -1."""
    m = hi - lo
    _load(p, s0, lo, hi, W)
    for j in range(m):
        status[lo + j] = -1
        for q in range(5):
            out[lo + j, 0, q] = s0[lo + j, q]
    for k in range(u.shape[1]):
        for j in range(m):
            W[R_U * L + j] = u[lo + j, k]
        steps(m, W, dt, method, substeps)
        for j in range(m):
            if status[lo + j] >= 0:
                continue
            ok = True
            for q in range(5):
                ok = ok and math.isfinite(W[(R_X + q) * L + j])
            if ok:
                for q in range(5):
                    out[lo + j, k + 1, q] = W[(R_X + q) * L + j]
            else:
                status[lo + j] = k
                out[lo + j, k + 1:, :] = np.nan
                for q in range(5):  # park the lane at rest (its rows are nan already)
                    W[(R_X + q) * L + j] = 0.0


@jit
def _advance_blocks(counter, block, p, s, u, substeps, dt, method):
    n = p.shape[0]
    W = np.empty(N_ROWS * LANES)
    while True:
        lo = parallel.claim(counter, block)
        if lo >= n:
            break
        top = min(lo + block, n)
        for b in range(lo, top, LANES):
            advance_block(p, s, u, substeps, dt, method, b, min(b + LANES, top), W)
        parallel.finished(counter, top - lo)


@jit
def _rollout_blocks(counter, block, p, s0, u, substeps, dt, method, out, status):
    n = p.shape[0]
    W = np.empty(N_ROWS * LANES)
    while True:
        lo = parallel.claim(counter, block)
        if lo >= n:
            break
        top = min(lo + block, n)
        for b in range(lo, top, LANES):
            rollout_block(p, s0, u, substeps, dt, method, out, status, b, min(b + LANES, top), W)
        parallel.finished(counter, top - lo)


# --- lanes one at a time (the environments fill and drain a block themselves) -----------
@jit
def put_lane(W, j, p, s, u):
    """Lane j of W: the constants of p (N_PARAMS,), the state s (N_STATE,), command u."""
    c = constants(p)
    for k in range(N_CONST):
        W[k * L + j] = c[k]
    for q in range(5):
        W[(R_X + q) * L + j] = s[q]
    W[R_U * L + j] = u


@jit
def get_lane(W, j, s):
    """The state of lane j into s (N_STATE,)."""
    for q in range(5):
        s[q] = W[(R_X + q) * L + j]


@jit
def move_lane(W, src, dst):
    """Copy lane src over lane dst (every row)."""
    for r in range(N_ROWS):
        W[r * L + dst] = W[r * L + src]


@jit
def lane_x_th(W, j):
    """x and theta of lane j."""
    return W[R_X * L + j], W[(R_X + 2) * L + j]


@jit
def set_command(W, j, u):
    W[R_U * L + j] = u


def scratch() -> np.ndarray:
    """A block's scratch array (N_ROWS * LANES)."""
    return np.empty(N_ROWS * LANES)

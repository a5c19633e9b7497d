"""The adaptive reference: scipy's solve_ivp (DOP853, tight tolerances) with events.

Used to validate the fixed-step integrators (convergence order) and as
``method="reference"``.  It evaluates the very same compiled derivative as RK4
(:func:`pendulum_twin.physics.dynamics.derivative_vector`), and resolves the switching
instants exactly instead of to one step:

* the command is piecewise constant: every interval of constant command is integrated
  on its own, so the right-hand side is smooth inside it;
* dry friction: a sliding body stops at an event ``velocity = 0``; a stuck body breaks
  away at an event ``|holding force| = dry limit``;
* end stops: an event ``|x| = x_max`` applies the same impact as the engine; a cart
  pressed against a stop stays there (held) until the force pulls it away.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from ..physics import dynamics
from ..physics.layout import S_TH, S_THD, S_X, S_XD
from ..physics.params import Params
from ..physics.layout import P_FC, P_IND, P_REST, P_TAUC, P_XMAX

RTOL, ATOL = 1e-11, 1e-12


def _holding(state, u, p, sx, sth):
    """Force / torque the dry friction (or the stop) must supply to hold a stuck body."""
    x, xd, th, thd, i = state
    cur = dynamics.motor_current(xd, i, u, p)
    xdd, thdd = dynamics.accelerations(xd, th, thd, cur, p, sx, sth)
    a11, a12, a22, b1, b2 = dynamics.rhs(xd, th, thd, cur, p, 0, 0)
    return b1 - a12 * thdd, b2 - a12 * xdd


def _modes(state, u, p, held):
    x, xd, th, thd, i = state
    sx, sth = dynamics.friction_modes(x, xd, th, thd, dynamics.motor_current(xd, i, u, p), p)
    if held:
        need_x, _ = _holding(state, u, p, 0, sth)
        if need_x * math.copysign(1.0, x) > 0.0:  # still pressed against the stop
            sx = 0
            # re-evaluate the pendulum with the cart held
            if p[P_TAUC] > 0.0 and thd == 0.0:
                _, need_th = _holding(state, u, p, 0, 0)
                sth = 0 if abs(need_th) <= p[P_TAUC] else int(math.copysign(1, need_th))
        else:
            held = False
    return sx, sth, held


def solve_reference(params: Params, s0: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """States at t = k dt, k = 0..len(u), for per-step commands u; shape (len(u) + 1, N_STATE)."""
    p = params.to_array()
    n = len(u)
    out = np.empty((n + 1, len(s0)))
    out[0] = s0
    state = np.array(s0, dtype=float)
    held = abs(state[S_X]) >= p[P_XMAX] and state[S_XD] == 0.0
    k = 0
    while k < n:
        # the run of steps with the same command
        m = k + 1
        while m < n and (u[m] == u[k] or (math.isnan(u[m]) and math.isnan(u[k]))):
            m += 1
        uk = float(u[k])
        if math.isnan(uk):
            state[4] = 0.0
        t, t_end = k * dt, m * dt
        grid = np.arange(k + 1, m + 1) * dt
        while True:
            sx, sth, held = _modes(state, uk, p, held)
            events = _events(p, uk, sx, sth, held, state)
            sol = solve_ivp(lambda _t, y: dynamics.derivative_vector(y, uk, p, sx, sth), (t, t_end), state,
                            method="DOP853", rtol=RTOL, atol=ATOL, dense_output=True,
                            events=[e for e, _ in events] or None)
            t_stop = sol.t[-1]
            sel = (grid > t - 1e-15) & (grid <= t_stop + 1e-15)
            if sel.any():
                idx = np.flatnonzero(sel) + k + 1
                out[idx] = sol.sol(grid[sel]).T
            state = sol.y[:, -1].copy()
            if sol.status != 1:
                break
            fired = [kind for (ev, kind), te in zip(events, sol.t_events) if len(te)]
            for kind in fired:
                held = _apply_event(kind, state, p, held)
            t = t_stop
            grid_left = grid > t
            if not grid_left.any():
                break
        k = m
    if p[P_IND] == 0.0:  # algebraic current, stored as the engine does (under the step's command)
        for j in range(1, n + 1):
            out[j, 4] = dynamics.motor_current(out[j, S_XD], 0.0, float(u[j - 1]), p)
    return out


def _events(p, u, sx, sth, held, state):
    """Event functions (terminal) for the present modes, each with a kind tag."""
    ev = []

    def mk(fun, direction, kind):
        fun.terminal = True
        fun.direction = direction
        ev.append((fun, kind))

    if p[P_FC] > 0.0 and sx != 0:
        mk(lambda t, y: y[S_XD], -sx, "cart_stops")
    if p[P_TAUC] > 0.0 and sth != 0:
        mk(lambda t, y: y[S_THD], -sth, "rod_stops")
    if sx == 0 and not held and p[P_FC] > 0.0:
        mk(lambda t, y: abs(_holding(y, u, p, 0, sth)[0]) - p[P_FC], 1, "cart_breaks")
    if sth == 0:
        mk(lambda t, y: abs(_holding(y, u, p, sx, 0)[1]) - p[P_TAUC], 1, "rod_breaks")
    if held:
        side = math.copysign(1.0, state[S_X])
        mk(lambda t, y: _holding(y, u, p, 0, sth)[0] * side, -1, "leaves_stop")
    else:
        xmax = p[P_XMAX]
        mk(lambda t, y: y[S_X] - xmax, 1, "hits_right")
        mk(lambda t, y: y[S_X] + xmax, -1, "hits_left")
    return ev


def _apply_event(kind: str, state: np.ndarray, p: np.ndarray, held: bool) -> bool:
    if kind == "cart_stops":
        state[S_XD] = 0.0
    elif kind == "rod_stops":
        state[S_THD] = 0.0
    elif kind in ("hits_right", "hits_left"):
        xmax = p[P_XMAX]
        state[S_X] = xmax if kind == "hits_right" else -xmax
        # the same impact as the engine's (see its module docstring)
        dxd = -(1.0 + p[P_REST]) * state[S_XD]
        a11, a12, a22, _, _ = dynamics.rhs(state[S_XD], state[S_TH], state[S_THD], 0.0, p, 1, 1)
        state[S_XD] += dxd
        state[S_THD] -= a12 / a22 * dxd
        held = abs(state[S_XD]) < 1e-12
        if held:
            state[S_XD] = 0.0
    elif kind == "leaves_stop":
        held = False
    return held

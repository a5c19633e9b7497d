"""The adaptive reference: scipy's solve_ivp (DOP853) between events, on the engine's contact code.

Used to validate the fixed-step integrators (convergence order, agreement through the
non-smooth events) and as ``method="reference"``.  It has no mechanics of its own: the
vector field is the compiled one the fixed-step engine integrates
(:func:`pendulum_twin.physics.dynamics.derivative_vector`, i.e.
:func:`~pendulum_twin.physics.equations.deriv_c`), and every non-smooth decision is taken
by the compiled contact code the engine calls (:mod:`pendulum_twin.physics.contact`):
the modes (:func:`~pendulum_twin.physics.contact.modes_c`), the break-away margins
(:func:`~pendulum_twin.physics.contact.hold_margins`) and the impulses
(:func:`~pendulum_twin.physics.contact.stop_body`,
:func:`~pendulum_twin.physics.contact.impact`).  The events are sequenced as
:func:`pendulum_twin.integrate.fixed_step.step_c` sequences them; only each switching
instant is located to the solver's tolerance (brentq on the dense output) instead of
inside one fixed step.

* The command is piecewise constant: every run of equal commands is integrated on its
  own (the modes chosen again at its start), so the right-hand side is smooth inside.
* Between events the contact modes ``(sx, sth)`` are fixed and the terminal events are:
  a sliding body with dry friction reaching zero velocity (``cart_stops``,
  ``rod_stops``); a held body's margin crossing 0 (``cart_breaks``, ``rod_breaks``); the
  cart reaching +/- x_max from inside the track (``hits_right``, ``hits_left``).
* At an event the engine's impulse is applied (a stopping body is brought exactly to
  rest, the cart at a stop gets the impact with restitution e, made plastic when the push
  would bring the rebound back before the engine's step ends) and the modes are chosen
  again with ``modes_c``.  At a break-away the margin is 0 to rounding, so the body breaks
  away the way :func:`hold_margins` says even where ``modes_c`` still calls it held (the
  engine's rule; kept held, the same event would fire again at once, for ever).
* A cart on an end stop and free to move (just rebounded, or leaving it) is integrated,
  as in the engine, without the stop's event to the end of that step, and put back on
  the stop with a plastic impact if it is then beyond it.
* A run of events that make no progress in time (a Painleve-like corner with no
  consistent mode) raises :class:`~pendulum_twin.errors.SimulationError` after
  :data:`MAX_STALLED_EVENTS`, naming the time and the events, instead of looping.

States are (N_STATE,) in SI units (:data:`pendulum_twin.physics.layout.STATE_NAMES`).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from ..errors import SimulationError
from ..physics import dynamics
from ..physics.contact import hold_margins, impact, modes_c, sign, stop_body, wall_side
from ..physics.equations import constants, deriv_c
from ..physics.layout import (
    C_FC,
    C_IND,
    C_REST,
    C_TAUC,
    C_XMAX,
    S_I,
    S_TH,
    S_THD,
    S_X,
    S_XD,
)
from ..physics.motor import current_c
from ..physics.params import Params

#: solve_ivp tolerances: the reference's own error is far below RK4's at any usable dt.
RTOL, ATOL = 1e-11, 1e-12
#: Consecutive events without progress in time after which the run is given up.
MAX_STALLED_EVENTS = 20
#: An event closer than this fraction of dt to the previous one makes no progress.
NO_PROGRESS = 1e-9

#: The engine's order when events coincide: a break-away, then an end stop, then a stop,
#: the cart before the rod (:func:`pendulum_twin.integrate.fixed_step.step_c`).
_PRIORITY = ("cart_breaks", "rod_breaks", "hits_right", "hits_left", "cart_stops", "rod_stops")
_DESCRIPTION = {"cart_stops": "the cart stops", "rod_stops": "the rod stops",
                "cart_breaks": "the cart breaks away", "rod_breaks": "the rod breaks away",
                "hits_right": "the cart hits the +x end stop", "hits_left": "the cart hits the -x end stop"}


def solve_reference(params: Params, s0: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """States at t = k dt [s], k = 0..len(u), for per-step commands u [V] (nan: coast).

    s0: initial state (N_STATE,); returns (len(u) + 1, N_STATE).  With
    ``motor.inductance == 0`` the current slot holds the algebraic current under the
    command of the step leading to each row, as the engine stores it.

    Raises SimulationError when the solver fails or the events make no progress in time.
    """
    p = params.to_array()
    c = constants(p)
    n = len(u)
    out = np.empty((n + 1, len(s0)))
    out[0] = s0
    state = np.array(s0, dtype=float)
    stall = _Stall(dt)
    slop = NO_PROGRESS * dt  # event times are arbitrary: grid points this close count as reached
    k = 0
    while k < n:
        # the run of steps with the same command
        m = k + 1
        while m < n and (u[m] == u[k] or (math.isnan(u[m]) and math.isnan(u[k]))):
            m += 1
        uk = float(u[k])
        if math.isnan(uk) and c[C_IND] > 0.0:
            state[S_I] = 0.0  # coasting opens the bridge: the flyback diodes kill the current at once
        t, t_end = k * dt, m * dt
        grid = np.arange(k + 1, m + 1) * dt
        modes = _modes(state, uk, c)
        while t < t_end - slop:
            t, state, modes = _advance(state, modes, uk, p, c, t, t_end, dt, grid, k, out, stall, slop)
        k = m
    if c[C_IND] == 0.0:  # algebraic current, stored as the engine does (under the step's command)
        for j in range(1, n + 1):
            out[j, S_I] = dynamics.motor_current(out[j, S_XD], 0.0, float(u[j - 1]), p)
    return out


def _advance(state, modes, u, p, c, t, t_end, dt, grid, k, out, stall, slop):
    """Integrate from t [s] in the fixed modes (sx, sth) to the first event (applied) or to
    the interval's end t_end [s]; fills the rows k + 1 + j of ``out`` whose grid times
    ``grid[j]`` it reaches.  p: the packed parameters, c: their constants.  Returns
    (t, state, modes) after it."""
    sx, sth = modes
    xmax = c[C_XMAX]
    # a cart on (or past) an end stop and free to move: as in the engine's step that starts
    # there, no end-stop event up to the step's end (the cart leaves; the push cannot bring
    # a rebound back before then, else the impact was made plastic), clamped there if past it
    on_stop = sx != 0 and abs(state[S_X]) >= xmax
    t_stop = min(t_end, _next_grid(t, dt, slop)) if on_stop else t_end
    events = _events(u, c, sx, sth, walls=not on_stop)
    sol = solve_ivp(lambda _t, y: dynamics.derivative_vector(y, u, p, sx, sth), (t, t_stop), state,
                    method="DOP853", rtol=RTOL, atol=ATOL, dense_output=True,
                    events=[f for f, _ in events] or None)
    if sol.status < 0:
        raise SimulationError(f"reference integrator: solve_ivp failed after t = {t:.6g} s: {sol.message}")
    t_new = float(sol.t[-1])
    sel = (grid >= t - slop) & (grid <= t_new + slop)
    if sel.any():  # the rows at an event's instant are overwritten by the next interval (after it)
        out[np.flatnonzero(sel) + k + 1] = sol.sol(np.clip(grid[sel], t, t_new)).T
    state = sol.y[:, -1].copy()
    if sol.status == 0:  # the interval's end, no event
        if on_stop and abs(state[S_X]) > xmax:  # the engine's end-of-step rule: pushed into it, it stays
            state[S_X] = math.copysign(xmax, state[S_X])
            state[S_XD], state[S_THD] = impact(state[S_X], state[S_XD], state[S_TH], state[S_THD], c, 0.0)
            if sel.any() and grid[sel][-1] >= t_stop - slop:
                out[np.flatnonzero(sel)[-1] + k + 1] = state
        stall.progress()
        return t_stop, state, _modes(state, u, c)
    fired = [kind for (_, kind), te in zip(events, sol.t_events, strict=True) if len(te)]
    kind = min(fired, key=_PRIORITY.index)
    stall.check(t, t_new, kind)
    state, modes = apply_event(kind, state, u, c, sx, sth, _next_grid(t_new, dt, 0.0) - t_new)
    at = np.abs(grid - t_new) <= slop
    if at.any():  # a row at the event's instant holds the state after it, as the engine's
        out[np.flatnonzero(at) + k + 1] = state
    return t_new, state, modes


def _next_grid(t, dt, slop):
    """The first grid time k dt [s] after t + slop (at t itself when it is on the grid and slop = 0)."""
    j = math.ceil((t + slop) / dt)
    while j * dt < t + slop:  # rounding of the division
        j += 1
    return j * dt


def _modes(state, u, c):
    x, xd, th, thd, i = state
    return modes_c(x, xd, th, thd, current_c(xd, i, u, c), c)


def _events(u, c, sx, sth, walls):
    """The terminal event functions g(t, y) for the modes (sx, sth), each with its kind."""
    ev = []

    def add(fun, direction, kind):
        fun.terminal = True
        fun.direction = direction
        ev.append((fun, kind))

    # a sliding body with dry friction comes to rest: its velocity leaves the sign it slides with
    if c[C_FC] > 0.0 and sx != 0:
        add(lambda t, y: y[S_XD], -sx, "cart_stops")
    if c[C_TAUC] > 0.0 and sth != 0:
        add(lambda t, y: y[S_THD], -sth, "rod_stops")
    # a held body (by friction or an end stop) breaks away when its margin crosses 0 upwards
    if sx == 0:
        add(lambda t, y: _margins(y, u, c, sx, sth)[0], 1, "cart_breaks")
    if sth == 0:
        add(lambda t, y: _margins(y, u, c, sx, sth)[1], 1, "rod_breaks")
    # the cart reaches an end stop from inside the track
    if walls and sx != 0:
        xmax = c[C_XMAX]
        add(lambda t, y: y[S_X] - xmax, 1, "hits_right")
        add(lambda t, y: y[S_X] + xmax, -1, "hits_left")
    return ev


def _margins(y, u, c, sx, sth):
    return hold_margins(y[0], y[1], y[2], y[3], current_c(y[1], y[4], u, c), c, sx, sth)


def apply_event(kind, state, u, c, sx, sth, t_left):
    """The engine's response to an event at the located state (N_STATE,): the impulse and
    the modes after it.  sx, sth: the modes up to the event; t_left [s]: the time to the
    end of the engine's step containing the event.  Returns (state, (sx, sth))."""
    x, xd, th, thd, i = state
    if kind in ("cart_breaks", "rod_breaks"):
        cur = current_c(xd, i, u, c)
        _, _, dx, dth = hold_margins(x, xd, th, thd, cur, c, sx, sth)
        nsx, nsth = modes_c(x, xd, th, thd, cur, c)
        # the margin is 0 to rounding here, so modes_c may still call the body held: it
        # breaks away now, the way its margin says (else the same event fires again at once)
        if kind == "cart_breaks" and nsx == 0:
            wall = wall_side(x, xd, c)
            return state, (-wall if wall != 0 else dx, nsth)  # off a stop only away from it
        if kind == "rod_breaks" and nsth == 0:
            return state, (nsx, dth)
        return state, (nsx, nsth)
    new = state.copy()
    if kind in ("hits_right", "hits_left"):
        x = c[C_XMAX] if kind == "hits_right" else -c[C_XMAX]
        rxd, rthd = impact(x, xd, th, thd, c, c[C_REST])
        # a rebound that the push on the cart would bring back within the engine's step is
        # plastic there (else the bounces pile up in a Zeno sequence): the same decision here
        push = deriv_c(x, rxd, th, rthd, i, u, c, sign(rxd) if c[C_FC] > 0.0 else sx, sth)[1]
        if c[C_REST] > 0.0 and abs(rxd) < abs(push) * t_left and push * x > 0.0:
            rxd, rthd = impact(x, xd, th, thd, c, 0.0)
        new[S_X], new[S_XD], new[S_THD] = x, rxd, rthd
    else:
        new[S_XD], new[S_THD] = stop_body(xd, th, thd, c, kind == "cart_stops")
    return new, _modes(new, u, c)


class _Stall:
    """Counts consecutive events that make no progress in time; raises after too many."""

    def __init__(self, dt):
        self.tol = NO_PROGRESS * dt
        self.kinds: list[str] = []

    def progress(self):
        self.kinds = []

    def check(self, t_start, t_event, kind):
        """An event of ``kind`` at t_event [s] in an interval that started at t_start [s]."""
        if t_event - t_start > self.tol + 16 * math.ulp(max(abs(t_event), 1.0)):
            self.kinds = []
            return
        self.kinds.append(kind)
        if len(self.kinds) >= MAX_STALLED_EVENTS:
            seen = [k for n, k in enumerate(self.kinds) if k not in self.kinds[:n]]
            what = " and ".join(_DESCRIPTION[k] for k in seen)
            raise SimulationError(f"reference integrator: no progress at t = {t_event:.6g} s: {what} "
                                  f"again and again ({len(self.kinds)} events at the same instant: "
                                  "chattering); use method rk4")

"""Fixed-step integrators through the non-smooth mechanics: one step of the rig.

Methods (their order declared in :data:`ORDER`, checked by the convergence tests):
semi-implicit Euler (the Lab-1 scheme) and classic RK4.  How the non-smooth parts are
integrated, so that RK4 keeps its order between switching instants:

* Dry friction is a hybrid mode per body (:func:`pendulum_twin.physics.contact.modes_c`),
  fixed inside a step: the vector field is then smooth and RK4 is 4th order.  At a
  step's start a held body breaks away when the force needed to hold it exceeds the
  static limit (both bodies' modes chosen together); when that happens inside a step,
  the instant is located (:func:`_locate_breakaway`) and the step split.  When a sliding
  body's velocity changes sign inside a step, the step is split there (linear
  interpolation of the velocity, then two Newton iterations on the sub-step length for
  RK4: :func:`_locate`): a plastic impulse brings it exactly to rest, the modes are
  chosen again, and the rest of the step follows.  No energy is created there.  With a
  dry coefficient of 0 none of this happens.
* End stops: a step that takes the cart past +/- x_max is split at the instant it reaches
  the stop (located as above), where the impact impulse reverses its velocity
  (restitution e) and the rod's velocity changes by the impulsive coupling; a cart
  resting on a stop and pushed into it stays.
* Inductance: the current is a state, di/dt = (v - R i - k x_dot / r) / L.  Explicit
  integrators need dt well below L / R; coasting sets i = 0 at once (flyback diodes).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from ..physics.contact import hold_margins, impact, modes_c, sign, stop_body
from ..physics.equations import constants, deriv_c, deriv_sc
from ..physics.layout import C_FC, C_IND, C_REST, C_TAUC, C_XMAX, S_THD, S_X, S_XD
from ..physics.motor import current_c
from ..physics.trig import sincos

jit = nb.njit(cache=True, fastmath=False, error_model="numpy")

#: Method names and the codes the compiled step takes.
METHODS = {"euler": 0, "rk4": 1}
EULER, RK4 = METHODS["euler"], METHODS["rk4"]
#: Global order of accuracy of each method (between and through switching instants).
ORDER = {"euler": 1, "rk4": 4}
#: Events (a sliding body reaching zero velocity, the cart reaching an end stop) located
#: inside one step; more are resolved at the step's end (only chattering gets there).
MAX_EVENTS_PER_STEP = 4


#: |d| below which :func:`_rotate` uses its Taylor series (the SIMD lanes need it).
ROTATE_SMALL = 0.05

# Arguments of compiled calls as numpy scalars, not Python literals: a literal is typed
# Literal[...] and numba would compile the callee once more for each (physics.layout.AT_REST)
_CART, _ROD = np.bool_(True), np.bool_(False)
_WALL = np.int64(S_X)


@jit
def _rotate(s, co, d, small=False):
    """(sin, cos) of theta + d from those of theta: exact to rounding for |d| < 0.05.

    The RK4 stages move theta by a small d; a short Taylor series for sin d and cos d
    (truncation below 1e-17 there) is much cheaper than calling sin and cos again.
    ``small=True``: the caller guarantees |d| < 0.05 (or redoes the step otherwise):
    no call of sin and cos, so a loop over rigs vectorises (:mod:`.simd`).
    """
    if not small and abs(d) >= ROTATE_SMALL:
        return s * math.cos(d) + co * math.sin(d), co * math.cos(d) - s * math.sin(d)
    d2 = d * d  # Horner forms of the Taylor series to d^7 and d^8
    sd = d * (1.0 + d2 * (-1.0 / 6.0 + d2 * (1.0 / 120.0 - d2 * (1.0 / 5040.0))))
    cd = 1.0 + d2 * (-0.5 + d2 * (1.0 / 24.0 + d2 * (-1.0 / 720.0 + d2 * (1.0 / 40320.0))))
    return s * cd + co * sd, co * cd - s * sd


@jit
def _integrate(x, xd, th, thd, i, u, c, dt, method, sx, sth):
    """One step of the chosen method with the friction modes held fixed."""
    if method == EULER:
        # semi-implicit Euler, the Lab-1 scheme: velocities first, then positions with the
        # new velocities (symplectic only with the cart held; the coupled mass matrix
        # depends on theta, so there its energy error grows ~ dt t: see docs/validation.md)
        _, xdd, _, thdd, di = deriv_c(x, xd, th, thd, i, u, c, sx, sth)
        nxd = xd + dt * xdd
        nthd = thd + dt * thdd
        return x + dt * nxd, nxd, th + dt * nthd, nthd, i + dt * di
    s1, c1 = sincos(th)
    r = rk4_sc(x, xd, th, thd, i, s1, c1, u, c, dt, sx, sth, False)
    return r[0], r[1], r[2], r[3], r[4]


@jit
def rk4_sc(x, xd, th, thd, i, s1, c1, u, c, dt, sx, sth, small):
    """One classic RK4 step with the modes fixed, given sin and cos of theta.

    Returns the new state and the largest |theta increment| of the stages (``small``:
    as :func:`_rotate`; the step is exact only if that is below ROTATE_SMALL).
    """
    k1x, k1xd, k1th, k1thd, k1i = deriv_sc(x, xd, s1, c1, thd, i, u, c, sx, sth)
    h = 0.5 * dt
    d2 = h * k1th
    s2, c2 = _rotate(s1, c1, d2, small)
    k2x, k2xd, k2th, k2thd, k2i = deriv_sc(x + h * k1x, xd + h * k1xd, s2, c2,
                                            thd + h * k1thd, i + h * k1i, u, c, sx, sth)
    d3 = h * k2th
    s3, c3 = _rotate(s1, c1, d3, small)
    k3x, k3xd, k3th, k3thd, k3i = deriv_sc(x + h * k2x, xd + h * k2xd, s3, c3,
                                            thd + h * k2thd, i + h * k2i, u, c, sx, sth)
    d4 = dt * k3th
    s4, c4 = _rotate(s1, c1, d4, small)
    k4x, k4xd, k4th, k4thd, k4i = deriv_sc(x + dt * k3x, xd + dt * k3xd, s4, c4,
                                            thd + dt * k3thd, i + dt * k3i, u, c, sx, sth)
    w = dt / 6.0
    return (x + w * (k1x + 2.0 * k2x + 2.0 * k3x + k4x),
            xd + w * (k1xd + 2.0 * k2xd + 2.0 * k3xd + k4xd),
            th + w * (k1th + 2.0 * k2th + 2.0 * k3th + k4th),
            thd + w * (k1thd + 2.0 * k2thd + 2.0 * k3thd + k4thd),
            i + w * (k1i + 2.0 * k2i + 2.0 * k3i + k4i),
            max(abs(d2), abs(d3), abs(d4)))


@jit
def _crossing_fraction(v0, v1, s, dry):
    """Fraction of the step at which a sliding body (sign s) reaches zero velocity, or 2."""
    if dry > 0.0 and s != 0 and v1 * s <= 0.0:
        return v0 / (v0 - v1) if v0 != v1 else 0.0
    return 2.0


@jit
def _locate(x, xd, th, thd, i, u, c, dt, method, sx, sth, which, target, frac):
    """Refine the fraction of the step at which state component ``which`` reaches
    ``target``: a velocity its zero (a stop), or x an end stop (an impact).

    ``frac`` comes from linear interpolation over the step, O(dt) off as a fraction (the
    component is not linear in time), which would leave an O(dt^2) state error at every
    event.  Newton's method on the sub-step length (the component after integrating
    frac*dt, its rate there from the same modes' vector field) squares that error at each
    iteration, so two keep the event well inside RK4's own O(dt^4).  Euler is first order
    anyway and keeps the linear fraction (exact for its velocities, linear in the sub-step).
    """
    if method == EULER:
        return frac
    for _ in range(2):
        y = _integrate(x, xd, th, thd, i, u, c, frac * dt, method, sx, sth)
        rate = deriv_c(y[0], y[1], y[2], y[3], y[4], u, c, sx, sth)[which] * dt
        if rate == 0.0:
            break
        new = frac - (y[which] - target) / rate
        if not 0.0 <= new <= 1.0:
            break
        frac = new
    return frac


@jit
def _locate_breakaway(x, xd, th, thd, i, u, c, dt, method, sx, sth, cart, m0, m1):
    """Fraction of the step at which a held body's margin (:func:`hold_margins`) crosses
    zero, m0 <= 0 at the start and m1 > 0 at the end: regula falsi (Illinois), two
    iterations for RK4 (a break-away found only at step starts is up to a step late)."""
    lo, hi, glo, ghi = 0.0, 1.0, m0, m1
    frac = m0 / (m0 - m1)
    if method == EULER:
        return frac
    side = 0
    for _ in range(2):
        y = _integrate(x, xd, th, thd, i, u, c, frac * dt, method, sx, sth)
        mx, mth, _, _ = hold_margins(y[0], y[1], y[2], y[3], current_c(y[1], y[4], u, c), c, sx, sth)
        g = mx if cart else mth
        if g > 0.0:
            hi, ghi = frac, g
            if side == 1:
                glo *= 0.5
            side = 1
        else:
            lo, glo = frac, g
            if side == -1:
                ghi *= 0.5
            side = -1
        frac = lo - glo * (hi - lo) / (ghi - glo)
    return frac


@jit
def step_c(x, xd, th, thd, i, u, c, dt, method):
    """:func:`step` with the constants of :func:`constants` precomputed (the hot path)."""
    i = start_current(i, u, c)
    sx, sth = modes_c(x, xd, th, thd, current_c(xd, i, u, c), c)
    # Events inside the step, earliest first: a sliding body's velocity changes sign (it
    # comes to rest), or the cart reaches an end stop from inside the track.  Integrate up
    # to the event, apply it (stop the body / the impact), choose the modes again and go on
    # with the rest of the step: both bodies can stop, or stop and reverse, in one step.
    xmax = c[C_XMAX]
    h = dt
    for split in range(MAX_EVENTS_PER_STEP + 1):
        nx, nxd, nth, nthd, ni = _integrate(x, xd, th, thd, i, u, c, h, method, sx, sth)
        fx = _crossing_fraction(xd, nxd, sx, c[C_FC])
        fth = _crossing_fraction(thd, nthd, sth, c[C_TAUC])
        fwall, wall = 2.0, 0.0
        if abs(x) < xmax < abs(nx):
            wall = xmax if nx > 0.0 else -xmax
            fwall = (wall - x) / (nx - x)
        fbx = fbth = 2.0  # a held body breaks away inside the step
        m0x = m0th = m1x = m1th = 0.0
        if sx == 0 or sth == 0:
            m1x, m1th, _, _ = hold_margins(nx, nxd, nth, nthd, current_c(nxd, ni, u, c), c, sx, sth)
            if m1x > 0.0 or m1th > 0.0:
                m0x, m0th, _, _ = hold_margins(x, xd, th, thd, current_c(xd, i, u, c), c, sx, sth)
                if m1x > 0.0 >= m0x:
                    fbx = m0x / (m0x - m1x)
                if m1th > 0.0 >= m0th:
                    fbth = m0th / (m0th - m1th)
        first = min(fx, fth, fwall, fbx, fbth)
        if first > 1.0:
            break
        if split == MAX_EVENTS_PER_STEP:  # more events than that: resolved at the step's end
            if fx <= 1.0:
                nxd, nthd = stop_body(nxd, nth, nthd, c, _CART)
            if fth <= 1.0:
                nxd, nthd = stop_body(nxd, nth, nthd, c, _ROD)
            break
        if fbx == first or fbth == first:
            cart = fbx == first
            frac = _locate_breakaway(x, xd, th, thd, i, u, c, h, method, sx, sth, cart,
                                     m0x if cart else m0th, m1x if cart else m1th)
            x, xd, th, thd, i = _integrate(x, xd, th, thd, i, u, c, frac * h, method, sx, sth)
            h *= 1.0 - frac
            _, _, dx, dth = hold_margins(x, xd, th, thd, current_c(xd, i, u, c), c, sx, sth)
            nsx, nsth = modes_c(x, xd, th, thd, current_c(xd, i, u, c), c)
            # at the located instant the margin is 0 to rounding: the body breaks away now
            sx, sth = (dx, nsth) if cart and nsx == 0 else ((nsx, dth) if not cart and nsth == 0 else (nsx, nsth))
            continue
        if fwall == first:
            frac = _locate(x, xd, th, thd, i, u, c, h, method, sx, sth, _WALL, wall, fwall)
            x, xd, th, thd, i = _integrate(x, xd, th, thd, i, u, c, frac * h, method, sx, sth)
            x = wall
            rxd, rthd = impact(x, xd, th, thd, c, c[C_REST])
            # a rebound that the push on the cart would bring back within this step is
            # plastic: the bounces of a cart pushed into a stop would otherwise pile up
            # (a Zeno sequence) with a spurious rebound speed left at every step's end
            push = deriv_c(x, rxd, th, rthd, i, u, c, sign(rxd) if c[C_FC] > 0.0 else sx, sth)[1]
            if c[C_REST] > 0.0 and abs(rxd) < abs(push) * (1.0 - frac) * h and push * x > 0.0:
                rxd, rthd = impact(x, xd, th, thd, c, 0.0)
            xd, thd = rxd, rthd
        else:
            cart = fx <= fth
            frac = _locate(x, xd, th, thd, i, u, c, h, method, sx, sth, S_XD if cart else S_THD, 0.0,
                           fx if cart else fth)
            x, xd, th, thd, i = _integrate(x, xd, th, thd, i, u, c, frac * h, method, sx, sth)
            xd, thd = stop_body(xd, th, thd, c, cart)
        h *= 1.0 - frac
        sx, sth = modes_c(x, xd, th, thd, current_c(xd, i, u, c), c)
    # a cart that starts on an end stop and is pushed into it stays on it
    if nx > xmax or nx < -xmax:
        nx = xmax if nx > 0.0 else -xmax
        nxd, nthd = impact(nx, nxd, nth, nthd, c, 0.0)
    return nx, nxd, nth, nthd, end_current(nxd, ni, u, c)


@jit
def start_current(i, u, c):
    """The current state at a step's start: coasting opens the bridge (i = 0 at once)."""
    if math.isnan(u) and c[C_IND] > 0.0:
        return 0.0
    return i


@jit
def end_current(nxd, ni, u, c):
    """The current state at a step's end (without inductance: the current of the state)."""
    if c[C_IND] == 0.0:
        return current_c(nxd, 0.0, u, c)
    if math.isnan(u):
        return 0.0
    return ni


@jit
def step(x, xd, th, thd, i, u, p, dt, method):
    """Advance one physics step of length dt [s] with command u; returns the new state."""
    return step_c(x, xd, th, thd, i, u, constants(p), dt, method)

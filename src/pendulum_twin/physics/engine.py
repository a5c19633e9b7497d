"""The compiled core: the equations of MODEL.md, written once, and the integrators.

Everything here is numba-compiled (``cache=True``: a second process loads the machine
code from ``__pycache__`` instead of compiling again).  Every shell of the project (the
Lab-1 class, the viewer, the fitter, the controllers, the environments) ends up in
:func:`step` through :func:`rollout_one`, :func:`rollout_batch` or :func:`advance_batch`.

State layout (last axis): ``[x, x_dot, theta, theta_dot, current]`` (``S_*`` constants),
SI units.  With ``motor.inductance == 0`` the current is algebraic; the slot then holds
the current at that state under the command of the step that led to it.

Command ``u`` [V]: the voltage asked of the H-bridge, held for one command period.
``u`` is clipped to the supply, ``v = clip(u / V_s, -1, 1) * (V_s - V_d)`` (a PWM duty
cycle times the bridge's output), so ``u = +inf`` / ``-inf`` is a full pulse and
``u = 0`` is braking (terminals shorted).  ``u = nan`` is coasting (bridge open, i = 0).

How the non-smooth parts are integrated (so that RK4 keeps its order between switching
instants):

* Dry friction is a hybrid mode per body, fixed for the whole step: sliding with the
  sign of the velocity at the step's start (the dry force is then a constant inside the
  step, so the vector field is smooth and RK4 is 4th order), or stuck (the body's
  acceleration is zero and the friction force is whatever holds it).  At the start of a
  step a stuck body breaks away when the force needed to hold it exceeds the dry limit,
  in the direction of that force (both bodies' modes chosen together); when that happens
  inside a step, the instant is located (:func:`_locate_breakaway`) and the step split.  When a sliding body's velocity changes sign inside a
  step, the step is split there (linear interpolation of the velocity, then two Newton
  iterations on the sub-step length for RK4: :func:`_locate`): a plastic impulse on that
  body brings it exactly to rest, the modes are chosen again, and the rest of the step
  follows.  The switching instant is thus located well inside RK4's own order, and no
  energy is created there.  With a dry
  coefficient of 0 none of this happens.
* End stops: a step that takes the cart past +/- x_max is split at the instant it reaches
  the stop (located as the stops above), where an impact impulse on the cart reverses its
  velocity (restitution e) and the pendulum's velocity changes by the impulsive coupling,
  -(m l cos theta / J_p) * delta x_dot; a cart resting on a stop and pushed into it stays.
* Inductance: the current is a state, di/dt = (v - R i - k x_dot / r) / L.  Explicit
  integrators need dt well below L / R; coasting sets i = 0 at once (flyback diodes).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .params import (P_B, P_CD, P_CTH, P_CX, P_FC, P_G, P_I, P_IND, P_J, P_K, P_L, P_M, P_MP,
                     P_R, P_REST, P_RP, P_TAUC, P_VD, P_VS, P_XMAX)

STATE_NAMES = ("x", "x_dot", "theta", "theta_dot", "current")
N_STATE = len(STATE_NAMES)
S_X, S_XD, S_TH, S_THD, S_I = range(N_STATE)

METHODS = {"euler": 0, "rk4": 1}
EULER, RK4 = 0, 1
#: Events (a sliding body reaching zero velocity, the cart reaching an end stop) located
#: inside one step; more are resolved at the step's end (only chattering gets there).
MAX_EVENTS_PER_STEP = 4

_jit = nb.njit(cache=True, fastmath=False, error_model="numpy")


# The per-rig constants the equations use, computed once per step (or once per rig in
# the batch kernels) from the packed parameter vector, so the hot path multiplies
# instead of dividing.  A plain tuple; C_* name its slots.
(C_MEQ, C_ML, C_JP, C_MGL, C_LIN, C_FC, C_CTH, C_TAUC, C_CD, C_KR, C_INVR, C_INVVS, C_VFULL,
 C_IND, C_INVIND, C_R, C_XMAX, C_REST) = range(18)


@_jit
def constants(p):
    """Derived constants of a parameter vector p (N_PARAMS,), as a tuple indexed by C_*."""
    r = p[P_RP]
    ml = p[P_MP] * p[P_L]
    ind = p[P_IND]
    return (p[P_M] + p[P_MP] + p[P_J] / (r * r),      # M_eq
            ml,                                         # m l
            p[P_I] + ml * p[P_L],                       # J_p
            ml * p[P_G],                                # m g l
            p[P_CX] + p[P_B] / (r * r),                 # cart + reflected motor viscous
            p[P_FC], p[P_CTH], p[P_TAUC], p[P_CD],
            p[P_K] / r,                                 # force per amp = back-EMF per m/s
            1.0 / p[P_R],
            1.0 / p[P_VS],
            p[P_VS] - p[P_VD],                          # full drive voltage
            ind, 1.0 / ind if ind > 0.0 else 0.0, p[P_R],
            p[P_XMAX], p[P_REST])


@_jit
def _voltage_c(u, c):
    d = u * c[C_INVVS]
    if d > 1.0:
        d = 1.0
    elif d < -1.0:
        d = -1.0
    return d * c[C_VFULL]


@_jit
def _current_c(xd, i_state, u, c):
    if math.isnan(u):
        return 0.0
    if c[C_IND] > 0.0:
        return i_state
    return (_voltage_c(u, c) - c[C_KR] * xd) * c[C_INVR]


@_jit
def _rhs_c(xd, th, thd, i, c, sx, sth):
    """Mass matrix (a11, a12, a22) and right-hand sides (b1, b2) of MODEL.md's equations.

    sx, sth: dry-friction signs (0 for a stuck body: its dry term is left out here).
    """
    return _rhs_sc(xd, math.sin(th), math.cos(th), thd, i, c, sx, sth)


@_jit
def _rhs_sc(xd, s, co, thd, i, c, sx, sth):
    """:func:`_rhs_c` given sin(theta) and cos(theta)."""
    ml = c[C_ML]
    b1 = c[C_KR] * i - c[C_LIN] * xd - c[C_FC] * sx + ml * s * thd * thd
    b2 = -c[C_MGL] * s - c[C_CTH] * thd - c[C_CD] * thd * abs(thd) - c[C_TAUC] * sth
    return c[C_MEQ], ml * co, c[C_JP], b1, b2


@_jit
def _accel_c(xd, th, thd, i, c, sx, sth):
    return _accel_sc(xd, math.sin(th), math.cos(th), thd, i, c, sx, sth)


@_jit
def _accel_sc(xd, s, co, thd, i, c, sx, sth):
    a11, a12, a22, b1, b2 = _rhs_sc(xd, s, co, thd, i, c, sx, sth)
    if sx != 0 and sth != 0:
        inv_det = 1.0 / (a11 * a22 - a12 * a12)  # > 0 always (MODEL.md)
        return (a22 * b1 - a12 * b2) * inv_det, (a11 * b2 - a12 * b1) * inv_det
    if sx == 0 and sth != 0:
        return 0.0, b2 / a22
    if sth == 0 and sx != 0:
        return b1 / a11, 0.0
    return 0.0, 0.0


@_jit
def _sign(v):
    return 1 if v > 0.0 else (-1 if v < 0.0 else 0)


@_jit
def _modes_consistent(xd, th, thd, i, c, sx, sth, x_rest, th_rest, wall, b1, b2, a12):
    """Whether the modes (sx, sth) are consistent for the bodies at rest: a held body's
    holding force (torque) within its limit (or, for the cart on a stop, pointing into
    it), a sliding one accelerating the way it slides (never into a stop)."""
    xdd, thdd = _accel_c(xd, th, thd, i, c, sx, sth)
    if x_rest:
        if sx == 0:
            need = b1 - a12 * thdd  # force the dry friction (or a stop) must supply to hold the cart
            if abs(need) > c[C_FC] and not (wall != 0 and _sign(need) == wall):
                return False
        elif sx == wall or xdd * sx <= 0.0:
            return False
    if th_rest:
        if sth == 0:
            need = b2 - a12 * xdd  # torque the dry friction must supply to hold the rod
            if abs(need) > c[C_TAUC]:
                return False
        elif thdd * sth <= 0.0:
            return False
    return True


@_jit
def _modes_c(x, xd, th, thd, i, c):
    """Dry-friction modes (sx, sth) for a step from this state: the sign of a sliding
    body's velocity, or, for a body at rest, 0 (held) or the way it breaks away.

    For the bodies at rest the first consistent pair is taken (:func:`_modes_consistent`,
    held preferred): held while the force that holds it, given the other body's
    acceleration in the same modes, is within the limit, else sliding the way it then
    accelerates.  The bodies are coupled (the other's acceleration depends on whether this
    one moves), hence the search over pairs.  A cart at rest on an end stop is also held
    when that force points into the stop (the stop takes it, whatever the dry limit).
    """
    wall = _wall_side(x, xd, c)
    x_rest = xd == 0.0 and (c[C_FC] > 0.0 or wall != 0)
    th_rest = c[C_TAUC] > 0.0 and thd == 0.0
    sx = 1 if c[C_FC] == 0.0 else _sign(xd)
    sth = 1 if c[C_TAUC] == 0.0 else _sign(thd)
    if not (x_rest or th_rest):
        return sx, sth
    a11, a12, a22, b1, b2 = _rhs_c(xd, th, thd, i, c, 0, 0)
    choices = (0, 1, -1)
    for kx in range(3 if x_rest else 1):
        cx = choices[kx] if x_rest else sx
        for kth in range(3 if th_rest else 1):
            cth = choices[kth] if th_rest else sth
            if _modes_consistent(xd, th, thd, i, c, cx, cth, x_rest, th_rest, wall, b1, b2, a12):
                return cx, cth
    # no consistent pair (a Painleve-like corner of the coupled friction): hold the bodies
    # at rest whose holding force is within the limit with the others held too
    xdd, thdd = _accel_c(xd, th, thd, i, c, 0 if x_rest else sx, 0 if th_rest else sth)
    if x_rest:
        need = b1 - a12 * thdd
        sx = 0 if abs(need) <= c[C_FC] or (wall != 0 and _sign(need) == wall) else _sign(need)
    if th_rest:
        need = b2 - a12 * xdd
        sth = 0 if abs(need) <= c[C_TAUC] else _sign(need)
    return sx, sth


@_jit
def _wall_side(x, xd, c):
    """+1 / -1 for a cart at rest on the +x / -x end stop, else 0."""
    if xd == 0.0 and abs(x) >= c[C_XMAX]:
        return 1 if x > 0.0 else -1
    return 0


@_jit
def _hold_margins(x, xd, th, thd, i, c, sx, sth):
    """How far each held body is from breaking away, in the modes (sx, sth): the force
    (torque) that would set it free less its dry limit; <= 0 while held, and -1 for a
    sliding body.  Also the signs the held bodies would break away with.

    A cart held on an end stop is set free only by a force away from the stop."""
    mx, mth, dx, dth = -1.0, -1.0, 0, 0
    if sx != 0 and sth != 0:
        return mx, mth, dx, dth
    a11, a12, a22, b1, b2 = _rhs_c(xd, th, thd, i, c, 0, 0)
    xdd, thdd = _accel_c(xd, th, thd, i, c, sx, sth)
    if sx == 0:
        need = b1 - a12 * thdd
        wall = _wall_side(x, xd, c)
        mx = (-wall * need if wall != 0 else abs(need)) - c[C_FC]
        dx = _sign(need)
    if sth == 0:
        need = b2 - a12 * xdd
        mth = abs(need) - c[C_TAUC]
        dth = _sign(need)
    return mx, mth, dx, dth


@_jit
def _locate_breakaway(x, xd, th, thd, i, u, c, dt, method, sx, sth, cart, m0, m1):
    """Fraction of the step at which a held body's margin (:func:`_hold_margins`) crosses
    zero, m0 <= 0 at the start and m1 > 0 at the end: regula falsi (Illinois), two
    iterations for RK4 (a break-away found only at step starts is up to a step late)."""
    lo, hi, glo, ghi = 0.0, 1.0, m0, m1
    frac = m0 / (m0 - m1)
    if method == EULER:
        return frac
    side = 0
    for _ in range(2):
        y = _integrate(x, xd, th, thd, i, u, c, frac * dt, method, sx, sth)
        mx, mth, _, _ = _hold_margins(y[0], y[1], y[2], y[3], _current_c(y[1], y[4], u, c), c, sx, sth)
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


@_jit
def _deriv_c(x, xd, th, thd, i, u, c, sx, sth):
    return _deriv_sc(x, xd, math.sin(th), math.cos(th), thd, i, u, c, sx, sth)


@_jit
def _rotate(s, co, d):
    """(sin, cos) of theta + d from those of theta: exact to rounding for |d| < 0.05.

    The RK4 stages move theta by a small d; a short Taylor series for sin d and cos d
    (truncation below 1e-17 there) is much cheaper than calling sin and cos again.
    """
    if abs(d) >= 0.05:
        return s * math.cos(d) + co * math.sin(d), co * math.cos(d) - s * math.sin(d)
    d2 = d * d  # Horner forms of the Taylor series to d^7 and d^8
    sd = d * (1.0 + d2 * (-1.0 / 6.0 + d2 * (1.0 / 120.0 - d2 * (1.0 / 5040.0))))
    cd = 1.0 + d2 * (-0.5 + d2 * (1.0 / 24.0 + d2 * (-1.0 / 720.0 + d2 * (1.0 / 40320.0))))
    return s * cd + co * sd, co * cd - s * sd


@_jit
def _deriv_sc(x, xd, s, co, thd, i, u, c, sx, sth):
    cur = _current_c(xd, i, u, c)
    xdd, thdd = _accel_sc(xd, s, co, thd, cur, c, sx, sth)
    di = 0.0
    if c[C_IND] > 0.0 and not math.isnan(u):
        di = (_voltage_c(u, c) - c[C_R] * i - c[C_KR] * xd) * c[C_INVIND]
    return xd, xdd, thd, thdd, di


@_jit
def _integrate(x, xd, th, thd, i, u, c, dt, method, sx, sth):
    """One step of the chosen method with the friction modes held fixed."""
    if method == EULER:
        # semi-implicit Euler, the Lab-1 scheme: velocities first, then positions with the
        # new velocities (symplectic only with the cart held; the coupled mass matrix
        # depends on theta, so there its energy error grows ~ dt t: see docs/validation.md)
        _, xdd, _, thdd, di = _deriv_c(x, xd, th, thd, i, u, c, sx, sth)
        nxd = xd + dt * xdd
        nthd = thd + dt * thdd
        return x + dt * nxd, nxd, th + dt * nthd, nthd, i + dt * di
    s1, c1 = math.sin(th), math.cos(th)
    k1x, k1xd, k1th, k1thd, k1i = _deriv_sc(x, xd, s1, c1, thd, i, u, c, sx, sth)
    h = 0.5 * dt
    s2, c2 = _rotate(s1, c1, h * k1th)
    k2x, k2xd, k2th, k2thd, k2i = _deriv_sc(x + h * k1x, xd + h * k1xd, s2, c2,
                                            thd + h * k1thd, i + h * k1i, u, c, sx, sth)
    s3, c3 = _rotate(s1, c1, h * k2th)
    k3x, k3xd, k3th, k3thd, k3i = _deriv_sc(x + h * k2x, xd + h * k2xd, s3, c3,
                                            thd + h * k2thd, i + h * k2i, u, c, sx, sth)
    s4, c4 = _rotate(s1, c1, dt * k3th)
    k4x, k4xd, k4th, k4thd, k4i = _deriv_sc(x + dt * k3x, xd + dt * k3xd, s4, c4,
                                            thd + dt * k3thd, i + dt * k3i, u, c, sx, sth)
    w = dt / 6.0
    return (x + w * (k1x + 2.0 * k2x + 2.0 * k3x + k4x),
            xd + w * (k1xd + 2.0 * k2xd + 2.0 * k3xd + k4xd),
            th + w * (k1th + 2.0 * k2th + 2.0 * k3th + k4th),
            thd + w * (k1thd + 2.0 * k2thd + 2.0 * k3thd + k4thd),
            i + w * (k1i + 2.0 * k2i + 2.0 * k3i + k4i))


@_jit
def _crossing_fraction(v0, v1, s, dry):
    """Fraction of the step at which a sliding body (sign s) reaches zero velocity, or 2."""
    if dry > 0.0 and s != 0 and v1 * s <= 0.0:
        return v0 / (v0 - v1) if v0 != v1 else 0.0
    return 2.0


@_jit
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
        rate = _deriv_c(y[0], y[1], y[2], y[3], y[4], u, c, sx, sth)[which] * dt
        if rate == 0.0:
            break
        new = frac - (y[which] - target) / rate
        if not 0.0 <= new <= 1.0:
            break
        frac = new
    return frac


@_jit
def _impact(x, xd, th, thd, c, e):
    """The cart on an end stop (x = +/- x_max): if it moves into the stop, the impact
    impulse on the cart reverses its velocity with restitution e, and the rod's velocity
    changes through the impulsive coupling -(m l cos theta / J_p) * delta x_dot."""
    if xd * x > 0.0:
        dxd = -(1.0 + e) * xd
        thd -= c[C_ML] * math.cos(th) / c[C_JP] * dxd
        xd += dxd
    return xd, thd


@_jit
def _stop_body(xd, th, thd, c, cart):
    """Bring one body exactly to rest with a plastic impulse on its own coordinate.

    The other velocity changes through the mass matrix so that the impulse acts on that
    body alone; a plastic impulse never adds kinetic energy.
    """
    a12 = c[C_ML] * math.cos(th)
    # the other body, if it is held by static friction (velocity exactly 0 with a dry
    # term), stays held: its friction takes up the (tiny) impulse.  Passing it on would
    # set it sliding at ~1e-6 m/s, and the two stops would then kick each other every step.
    if cart:
        if thd == 0.0 and c[C_TAUC] > 0.0:
            return 0.0, 0.0
        return 0.0, thd + a12 / c[C_JP] * xd
    if xd == 0.0 and c[C_FC] > 0.0:
        return 0.0, 0.0
    return xd + a12 / c[C_MEQ] * thd, 0.0


@_jit
def step_c(x, xd, th, thd, i, u, c, dt, method):
    """:func:`step` with the constants of :func:`constants` precomputed (the hot path)."""
    if math.isnan(u) and c[C_IND] > 0.0:
        i = 0.0
    sx, sth = _modes_c(x, xd, th, thd, _current_c(xd, i, u, c), c)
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
            m1x, m1th, _, _ = _hold_margins(nx, nxd, nth, nthd, _current_c(nxd, ni, u, c), c, sx, sth)
            if m1x > 0.0 or m1th > 0.0:
                m0x, m0th, _, _ = _hold_margins(x, xd, th, thd, _current_c(xd, i, u, c), c, sx, sth)
                if m1x > 0.0 >= m0x:
                    fbx = m0x / (m0x - m1x)
                if m1th > 0.0 >= m0th:
                    fbth = m0th / (m0th - m1th)
        first = min(fx, fth, fwall, fbx, fbth)
        if first > 1.0:
            break
        if split == MAX_EVENTS_PER_STEP:  # more events than that: resolved at the step's end
            if fx <= 1.0:
                nxd, nthd = _stop_body(nxd, nth, nthd, c, True)
            if fth <= 1.0:
                nxd, nthd = _stop_body(nxd, nth, nthd, c, False)
            break
        if fbx == first or fbth == first:
            cart = fbx == first
            frac = _locate_breakaway(x, xd, th, thd, i, u, c, h, method, sx, sth, cart,
                                     m0x if cart else m0th, m1x if cart else m1th)
            x, xd, th, thd, i = _integrate(x, xd, th, thd, i, u, c, frac * h, method, sx, sth)
            h *= 1.0 - frac
            _, _, dx, dth = _hold_margins(x, xd, th, thd, _current_c(xd, i, u, c), c, sx, sth)
            nsx, nsth = _modes_c(x, xd, th, thd, _current_c(xd, i, u, c), c)
            # at the located instant the margin is 0 to rounding: the body breaks away now
            sx, sth = (dx, nsth) if cart and nsx == 0 else ((nsx, dth) if not cart and nsth == 0 else (nsx, nsth))
            continue
        if fwall == first:
            frac = _locate(x, xd, th, thd, i, u, c, h, method, sx, sth, S_X, wall, fwall)
            x, xd, th, thd, i = _integrate(x, xd, th, thd, i, u, c, frac * h, method, sx, sth)
            x = wall
            rxd, rthd = _impact(x, xd, th, thd, c, c[C_REST])
            # a rebound that the push on the cart would bring back within this step is
            # plastic: the bounces of a cart pushed into a stop would otherwise pile up
            # (a Zeno sequence) with a spurious rebound speed left at every step's end
            push = _deriv_c(x, rxd, th, rthd, i, u, c, _sign(rxd) if c[C_FC] > 0.0 else sx, sth)[1]
            if c[C_REST] > 0.0 and abs(rxd) < abs(push) * (1.0 - frac) * h and push * x > 0.0:
                rxd, rthd = _impact(x, xd, th, thd, c, 0.0)
            xd, thd = rxd, rthd
        else:
            cart = fx <= fth
            frac = _locate(x, xd, th, thd, i, u, c, h, method, sx, sth, S_XD if cart else S_THD, 0.0,
                           fx if cart else fth)
            x, xd, th, thd, i = _integrate(x, xd, th, thd, i, u, c, frac * h, method, sx, sth)
            xd, thd = _stop_body(xd, th, thd, c, cart)
        h *= 1.0 - frac
        sx, sth = _modes_c(x, xd, th, thd, _current_c(xd, i, u, c), c)
    # a cart that starts on an end stop and is pushed into it stays on it
    if nx > xmax or nx < -xmax:
        nx = xmax if nx > 0.0 else -xmax
        nxd, nthd = _impact(nx, nxd, nth, nthd, c, 0.0)
    if c[C_IND] == 0.0:
        ni = _current_c(nxd, 0.0, u, c)
    elif math.isnan(u):
        ni = 0.0
    return nx, nxd, nth, nthd, ni


# -- the same functions on the packed parameter vector (the public interface) ---------

@_jit
def terminal_voltage(u, p):
    """Voltage across the motor terminals [V] for command u [V] (u must not be nan)."""
    return _voltage_c(u, constants(p))


@_jit
def motor_current(xd, i_state, u, p):
    """Armature current [A]: algebraic for L = 0, the state otherwise; 0 when coasting."""
    return _current_c(xd, i_state, u, constants(p))


@_jit
def _rhs(xd, th, thd, i, p, sx, sth):
    """(a11, a12, a22, b1, b2): mass matrix and right-hand sides for friction signs sx, sth."""
    return _rhs_c(xd, th, thd, i, constants(p), sx, sth)


@_jit
def accelerations(xd, th, thd, i, p, sx, sth):
    """(x_ddot, theta_ddot) for current i and friction modes sx, sth in {-1, 0 (stuck), +1}."""
    return _accel_c(xd, th, thd, i, constants(p), sx, sth)


@_jit
def pendulum_acceleration(xdd, th, thd, p):
    """theta_ddot [rad/s^2] when the cart's acceleration xdd [m/s^2] is given.

    The second equation of motion alone, ``J_p thdd = -m l cos(theta) xdd - m g l
    sin(theta) - tau_friction``: the Lab-1 document's Eq. (2)-(5) with MODEL.md's friction
    (stiction included: a rod at rest stays put while the torque needed to hold it is
    within the dry limit).  With the coupled solution's xdd it returns the coupled thdd.
    Used by the Lab-1 kinematic mode, where the cart follows a prescribed profile.
    """
    c = constants(p)
    _, a12, a22, _, b2 = _rhs_c(0.0, th, thd, 0.0, c, 0, 0)
    need = b2 - a12 * xdd  # torque on the rod without its dry friction
    tauc = c[C_TAUC]
    if tauc > 0.0:
        sth = _sign(thd)
        if sth == 0:
            if abs(need) <= tauc:
                return 0.0
            sth = _sign(need)
        need -= tauc * sth
    return need / a22


@_jit
def friction_modes(xd, th, thd, i, p):
    """Dry-friction modes for the next step: sign of sliding, or 0 for stuck.

    A body with dry friction and zero velocity stays stuck while the force needed to hold
    it is within the dry limit; otherwise it breaks away in the direction of that force.
    """
    return _modes_c(0.0, xd, th, thd, i, constants(p))


@_jit
def derivatives(x, xd, th, thd, i, u, p, sx, sth):
    """Time derivatives of the state for command u and fixed friction modes."""
    return _deriv_c(x, xd, th, thd, i, u, constants(p), sx, sth)


@_jit
def step(x, xd, th, thd, i, u, p, dt, method):
    """Advance one physics step of length dt [s] with command u; returns the new state."""
    return step_c(x, xd, th, thd, i, u, constants(p), dt, method)


@_jit
def _finite(x, xd, th, thd, i):
    return (math.isfinite(x) and math.isfinite(xd) and math.isfinite(th)
            and math.isfinite(thd) and math.isfinite(i))


@_jit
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


@_jit
def _energy_c(xd, th, thd, c):
    co = math.cos(th)
    return 0.5 * c[C_MEQ] * xd * xd + c[C_ML] * co * xd * thd + 0.5 * c[C_JP] * thd * thd - c[C_MGL] * co


@_jit
def energy_of(xd, th, thd, p):
    """Mechanical energy of MODEL.md [J] (kinetic incl. the motor rotor, plus potential)."""
    return _energy_c(xd, th, thd, constants(p))


@_jit
def _momentum_c(xd, th, thd, c):
    return c[C_MEQ] * xd + c[C_ML] * math.cos(th) * thd


@_jit
def momentum_of(xd, th, thd, p):
    """Horizontal momentum of MODEL.md [kg m/s], M_eq x_dot + m l cos(theta) theta_dot."""
    return _momentum_c(xd, th, thd, constants(p))


@_jit
def outputs(states, u, p, out):
    """Derived signals for every row of a trajectory.

    states (n, N_STATE), u (n,) the command applied from each row on, p (N_PARAMS,);
    out (n, 6): terminal voltage [V] (nan when coasting), current [A], x_ddot [m/s^2],
    theta_ddot [rad/s^2], energy [J], momentum [kg m/s].  The accelerations are those of
    the friction modes the next step would use.
    """
    c = constants(p)
    for k in range(states.shape[0]):
        x, xd, th, thd, i = states[k, 0], states[k, 1], states[k, 2], states[k, 3], states[k, 4]
        uk = u[k]
        cur = _current_c(xd, i, uk, c)
        sx, sth = _modes_c(x, xd, th, thd, cur, c)
        xdd, thdd = _accel_c(xd, th, thd, cur, c, sx, sth)
        out[k, 0] = np.nan if math.isnan(uk) else _voltage_c(uk, c)
        out[k, 1] = cur
        out[k, 2] = xdd
        out[k, 3] = thdd
        out[k, 4] = _energy_c(xd, th, thd, c)
        out[k, 5] = _momentum_c(xd, th, thd, c)


@_jit
def derivative_vector(state, u, p, sx, sth):
    """d(state)/dt as an array (N_STATE,) for fixed friction modes (for scipy and linearisation)."""
    d = derivatives(state[0], state[1], state[2], state[3], state[4], u, p, sx, sth)
    out = np.empty(5)
    out[0], out[1], out[2], out[3], out[4] = d
    return out

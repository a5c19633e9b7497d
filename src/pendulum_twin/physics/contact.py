"""Contact: which dry-friction mode each body is in, and the impulses (the ONE copy).

A body with dry friction is either sliding (its friction force has the sign of its
velocity) or held (its acceleration is zero and the friction force is whatever holds it,
up to the static limit of :mod:`.friction`).  A cart at rest on an end stop is held by
the stop while pushed into it.  Here:

* :func:`modes_c`: the modes for a step from a state (break-away from rest chosen for both
  bodies together), the end stops included;
* :func:`hold_margins`: how far each held body is from breaking away (the integrator
  locates the instant it crosses zero);
* :func:`stop_body`: the plastic impulse that brings a sliding body to rest;
* :func:`impact`: the end-stop impact with restitution.

The fixed-step integrators (:mod:`pendulum_twin.integrate.fixed_step`) and the adaptive
reference (:mod:`pendulum_twin.integrate.reference`) both call these.
"""

from __future__ import annotations

import math

import numba as nb

from .equations import accel_c, rhs_c
from .friction import cart_static, rod_static
from .layout import AT_REST, C_FC, C_JP, C_MEQ, C_ML, C_TAUC, C_XMAX

jit = nb.njit(cache=True, fastmath=False, error_model="numpy")


@jit
def sign(v):
    return 1 if v > 0.0 else (-1 if v < 0.0 else 0)


@jit
def wall_side(x, xd, c):
    """+1 / -1 for a cart at rest on the +x / -x end stop, else 0."""
    if xd == 0.0 and abs(x) >= c[C_XMAX]:
        return 1 if x > 0.0 else -1
    return 0


@jit
def _modes_consistent(xd, th, thd, i, c, sx, sth, x_rest, th_rest, wall, b1, b2, a12):
    """Whether the modes (sx, sth) are consistent for the bodies at rest: a held body's
    holding force (torque) within its limit (or, for the cart on a stop, pointing into
    it), a sliding one accelerating the way it slides (never into a stop)."""
    xdd, thdd = accel_c(xd, th, thd, i, c, sx, sth)
    if x_rest:
        if sx == 0:
            need = b1 - a12 * thdd  # force the dry friction (or a stop) must supply to hold the cart
            if abs(need) > cart_static(c) and not (wall != 0 and sign(need) == wall):
                return False
        elif sx == wall or xdd * sx <= 0.0:
            return False
    if th_rest:
        if sth == 0:
            need = b2 - a12 * xdd  # torque the dry friction must supply to hold the rod
            if abs(need) > rod_static(c):
                return False
        elif thdd * sth <= 0.0:
            return False
    return True


@jit
def modes_c(x, xd, th, thd, i, c):
    """Dry-friction modes (sx, sth) for a step from this state: the sign of a sliding
    body's velocity, or, for a body at rest, 0 (held) or the way it breaks away.

    For the bodies at rest the first consistent pair is taken (:func:`_modes_consistent`,
    held preferred): held while the force that holds it, given the other body's
    acceleration in the same modes, is within the limit, else sliding the way it then
    accelerates.  The bodies are coupled (the other's acceleration depends on whether this
    one moves), hence the search over pairs.  A cart at rest on an end stop is also held
    when that force points into the stop (the stop takes it, whatever the dry limit).
    """
    wall = wall_side(x, xd, c)
    x_rest = xd == 0.0 and (c[C_FC] > 0.0 or wall != 0)
    th_rest = c[C_TAUC] > 0.0 and thd == 0.0
    sx = 1 if c[C_FC] == 0.0 else sign(xd)
    sth = 1 if c[C_TAUC] == 0.0 else sign(thd)
    if not (x_rest or th_rest):
        return sx, sth
    a11, a12, a22, b1, b2 = rhs_c(xd, th, thd, i, c, AT_REST, AT_REST)
    choices = (0, 1, -1)
    for kx in range(3 if x_rest else 1):
        cx = choices[kx] if x_rest else sx
        for kth in range(3 if th_rest else 1):
            cth = choices[kth] if th_rest else sth
            if _modes_consistent(xd, th, thd, i, c, cx, cth, x_rest, th_rest, wall, b1, b2, a12):
                return cx, cth
    # no consistent pair (a Painleve-like corner of the coupled friction): hold the bodies
    # at rest whose holding force is within the limit with the others held too
    xdd, thdd = accel_c(xd, th, thd, i, c, 0 if x_rest else sx, 0 if th_rest else sth)
    if x_rest:
        need = b1 - a12 * thdd
        sx = 0 if abs(need) <= cart_static(c) or (wall != 0 and sign(need) == wall) else sign(need)
    if th_rest:
        need = b2 - a12 * xdd
        sth = 0 if abs(need) <= rod_static(c) else sign(need)
    return sx, sth


@jit
def hold_margins(x, xd, th, thd, i, c, sx, sth):
    """How far each held body is from breaking away, in the modes (sx, sth): the force
    (torque) that would set it free less its dry limit; <= 0 while held, and -1 for a
    sliding body.  Also the signs the held bodies would break away with.

    A cart held on an end stop is set free only by a force away from the stop."""
    mx, mth, dx, dth = -1.0, -1.0, 0, 0
    if sx != 0 and sth != 0:
        return mx, mth, dx, dth
    a11, a12, a22, b1, b2 = rhs_c(xd, th, thd, i, c, AT_REST, AT_REST)
    xdd, thdd = accel_c(xd, th, thd, i, c, sx, sth)
    if sx == 0:
        need = b1 - a12 * thdd
        wall = wall_side(x, xd, c)
        mx = (-wall * need if wall != 0 else abs(need)) - cart_static(c)
        dx = sign(need)
    if sth == 0:
        need = b2 - a12 * xdd
        mth = abs(need) - rod_static(c)
        dth = sign(need)
    return mx, mth, dx, dth


@jit
def stop_body(xd, th, thd, c, cart):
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


@jit
def impact(x, xd, th, thd, c, e):
    """The cart on an end stop (x = +/- x_max): if it moves into the stop, the impact
    impulse on the cart reverses its velocity with restitution e, and the rod's velocity
    changes through the impulsive coupling -(m l cos theta / J_p) * delta x_dot."""
    if xd * x > 0.0:
        dxd = -(1.0 + e) * xd
        thd -= c[C_ML] * math.cos(th) / c[C_JP] * dxd
        xd += dxd
    return xd, thd

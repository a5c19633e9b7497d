"""The friction law of the two bodies' dry contacts (MODEL.md "Friction", with static friction).

A body sliding with sign ``s`` (its velocity's) feels the kinetic dry force ``s * F_c``;
a held body breaks away only when the force needed to hold it exceeds the static level
``F_s = static_ratio * F_c >= F_c`` (:mod:`.contact`): static friction above the kinetic
one, the stick-slip of a belt-driven cart.  The parameters are ``cart.dry``,
``cart.static_ratio`` and the same under ``pendulum.``; ``static_ratio = 1`` (the
default) is plain Coulomb friction.  Within a step the sign is fixed, so the force is
constant and RK4 keeps its order; viscous friction and air drag are in
:mod:`.equations` (they have no modes).

Why no continuous Stribeck dip (``F_c + (F_s - F_c) exp(-(v / v_s)^2)``): it was built and
measured.  Evaluated in every RK4 stage it made the compiled step 1.35x slower for every
rig, Stribeck or not (the branch alone changes LLVM's inlining of the step; a rational
dip still cost 1.3x), and the sharp static-to-kinetic drop is its limit v_s -> 0.

A smooth approximation for tools that need a differentiable vector field (python-control's
``linearize`` and adaptive solvers, :func:`pendulum_twin.control.statespace.nonlinear_system`
with ``friction="smooth"``): :func:`smooth_sign` in place of the sign, the kinetic level
only (no stiction: a body the exact law holds creeps at about the velocity scale).  The
engine never uses it.

Every other module asks this one: :func:`cart_dry` / :func:`rod_dry` for the dry force
of a sliding body (the equations of motion), :func:`cart_static` / :func:`rod_static` for
the break-away limit of a held one (the contact modes).  A new friction law goes here;
if it needs new parameters, they are added to ``physics/params.py`` (the field),
``physics/layout.py`` (the name, and a ``C_*`` slot if it is derived) and
:func:`pendulum_twin.physics.equations.constants` (one line each).
"""

from __future__ import annotations

import math

import numba as nb

from .layout import C_FC, C_FS, C_TAUC, C_TAUS

jit = nb.njit(cache=True, fastmath=False, error_model="numpy")


@jit
def cart_dry(xd, sx, c):
    """Dry force on the cart [N] sliding with sign sx (0 held: 0) at velocity xd [m/s]."""
    return c[C_FC] * sx


@jit
def rod_dry(thd, sth, c):
    """Dry torque at the pivot [N m] sliding with sign sth (0 held: 0) at rate thd [rad/s]."""
    return c[C_TAUC] * sth


@jit
def cart_static(c):
    """The largest force [N] the cart's dry friction holds it against (break-away limit)."""
    return c[C_FS]


@jit
def rod_static(c):
    """The largest torque [N m] the pivot's dry friction holds the rod against."""
    return c[C_TAUS]


@jit
def smooth_sign(v, scale):
    """A smooth stand-in for ``sign(v)`` [-]: ``tanh((v / scale)^3)``, for the smooth
    approximation of dry friction (``scale`` > 0 in v's unit, m/s or rad/s).

    Analytic, odd, within 1e-12 of the sign for ``|v| > 3.1 scale``, and flat at rest
    (value, slope and curvature 0 at v = 0): the friction adds nothing to a linearisation
    about rest, as :func:`pendulum_twin.physics.dynamics.linearize` leaves it out, instead
    of an arbitrary viscous slope ``F_c / scale`` (plain ``tanh(v / scale)``); its largest
    slope, about ``1.5 / scale`` near ``|v| = 0.85 scale``, sets the stiffness an adaptive
    solver sees.
    """
    r = v / scale
    return math.tanh(r * r * r)

"""The friction law of the two bodies' dry contacts (MODEL.md "Friction", with Stribeck).

A body sliding with sign ``s`` (its velocity's) feels the dry force

    F = s * (F_c + (F_s - F_c) * exp(-(v / v_s)^2))

with ``F_c`` the kinetic (Coulomb) level, ``F_s >= F_c`` the static level (the
break-away limit of a held body, :mod:`.contact`) and ``v_s`` the Stribeck speed.  The
parameters are ``cart.dry``, ``cart.static_ratio = F_s / F_c``,
``cart.stribeck_velocity`` and the same under ``pendulum.``; ``static_ratio = 1`` (the
default) is plain Coulomb friction.  Within a step the sign is fixed, so the force is a
smooth function of the velocity and RK4 keeps its order.  Viscous friction and air drag
are in :mod:`.equations` (they have no modes).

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

from .layout import C_FC, C_FS, C_INVVSTH, C_INVVSX, C_TAUC, C_TAUS

jit = nb.njit(cache=True, fastmath=False, error_model="numpy")


@jit
def sliding_force(v, s, kinetic, static, inv_vs):
    """Dry force [N or N m] on a body sliding with sign s (0 held: 0) at velocity v.

    kinetic, static: the Coulomb and break-away levels; inv_vs: 1 / Stribeck speed.
    With static == kinetic this is exactly ``kinetic * s`` (no exp evaluated).
    """
    if static > kinetic:
        q = v * inv_vs
        return s * (kinetic + (static - kinetic) * math.exp(-q * q))
    return kinetic * s


@jit
def cart_dry(xd, sx, c):
    """Dry force on the cart [N] sliding with sign sx (0 held) at velocity xd [m/s]."""
    return sliding_force(xd, sx, c[C_FC], c[C_FS], c[C_INVVSX])


@jit
def rod_dry(thd, sth, c):
    """Dry torque at the pivot [N m] sliding with sign sth (0 held) at rate thd [rad/s]."""
    return sliding_force(thd, sth, c[C_TAUC], c[C_TAUS], c[C_INVVSTH])


@jit
def cart_static(c):
    """The largest force [N] the cart's dry friction holds it against (break-away limit)."""
    return c[C_FS]


@jit
def rod_static(c):
    """The largest torque [N m] the pivot's dry friction holds the rod against."""
    return c[C_TAUS]

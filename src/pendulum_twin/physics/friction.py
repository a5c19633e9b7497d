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

A new friction law goes here: change :func:`sliding_force` (and, if it has a different
static limit, ``f_s`` / ``tau_s`` in :func:`pendulum_twin.physics.equations.constants`).
"""

from __future__ import annotations

import math

import numba as nb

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

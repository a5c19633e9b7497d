"""The equations of motion of MODEL.md, compiled: the only copy.

The coupled cart-pendulum equations ``M(theta) q_ddot = b`` with the motor's force, the
friction of :mod:`.friction` and the rotor reflected into the cart's mass, for fixed
dry-friction modes ``sx, sth`` (the sign a body slides with, 0 for a held body; which
mode applies is :mod:`.contact`'s job).  Every function takes ``c``, the per-rig
constants of :func:`constants` (indexed by ``C_*`` of :mod:`.layout`), so the hot path
multiplies instead of dividing.  Units SI, state as :data:`.layout.STATE_NAMES`.
"""

from __future__ import annotations

import math

import numba as nb

from .friction import cart_dry, rod_dry
from .layout import (
    C_CD,
    C_CTH,
    C_IND,
    C_INVIND,
    C_JP,
    C_KR,
    C_LIN,
    C_MEQ,
    C_MGL,
    C_ML,
    C_R,
    C_RD,
    P_B,
    P_CD,
    P_CTH,
    P_CX,
    P_FC,
    P_G,
    P_I,
    P_IND,
    P_J,
    P_K,
    P_L,
    P_M,
    P_MP,
    P_R,
    P_REST,
    P_RD,
    P_RP,
    P_STH,
    P_SX,
    P_TAUC,
    P_VD,
    P_VS,
    P_XMAX,
)
from .motor import current_c, voltage_c

jit = nb.njit(cache=True, fastmath=False, error_model="numpy")


@jit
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
            p[P_XMAX], p[P_REST],
            p[P_FC] * p[P_SX],                          # the cart's break-away limit
            p[P_TAUC] * p[P_STH],                       # the pivot's
            p[P_R] + p[P_RD],                           # the circuit's resistance while driving
            1.0 / (p[P_R] + p[P_RD]))


@jit
def rhs_c(xd, th, thd, i, c, sx, sth):
    """Mass matrix (a11, a12, a22) and right-hand sides (b1, b2) of MODEL.md's equations.

    sx, sth: dry-friction signs (0 for a stuck body: its dry term is left out here).
    """
    return rhs_sc(xd, math.sin(th), math.cos(th), thd, i, c, sx, sth)


@jit
def rhs_sc(xd, s, co, thd, i, c, sx, sth):
    """:func:`rhs_c` given sin(theta) and cos(theta)."""
    ml = c[C_ML]
    b1 = (c[C_KR] * i - c[C_LIN] * xd - cart_dry(xd, sx, c)
          + ml * s * thd * thd)
    b2 = (-c[C_MGL] * s - c[C_CTH] * thd - c[C_CD] * thd * abs(thd)
          - rod_dry(thd, sth, c))
    return c[C_MEQ], ml * co, c[C_JP], b1, b2


@jit
def accel_c(xd, th, thd, i, c, sx, sth):
    return accel_sc(xd, math.sin(th), math.cos(th), thd, i, c, sx, sth)


@jit
def accel_sc(xd, s, co, thd, i, c, sx, sth):
    a11, a12, a22, b1, b2 = rhs_sc(xd, s, co, thd, i, c, sx, sth)
    if sx != 0 and sth != 0:
        inv_det = 1.0 / (a11 * a22 - a12 * a12)  # > 0 always (MODEL.md)
        return (a22 * b1 - a12 * b2) * inv_det, (a11 * b2 - a12 * b1) * inv_det
    if sx == 0 and sth != 0:
        return 0.0, b2 / a22
    if sth == 0 and sx != 0:
        return b1 / a11, 0.0
    return 0.0, 0.0


@jit
def deriv_c(x, xd, th, thd, i, u, c, sx, sth):
    return deriv_sc(x, xd, math.sin(th), math.cos(th), thd, i, u, c, sx, sth)


@jit
def deriv_sc(x, xd, s, co, thd, i, u, c, sx, sth):
    cur = current_c(xd, i, u, c)
    xdd, thdd = accel_sc(xd, s, co, thd, cur, c, sx, sth)
    di = 0.0
    if c[C_IND] > 0.0 and not math.isnan(u):
        v = voltage_c(u, c)
        # the bridge driving adds its resistance to the circuit; braking (v = 0) shorts
        # the motor through the low sides: R alone
        di = (v - (c[C_RD] if v != 0.0 else c[C_R]) * i - c[C_KR] * xd) * c[C_INVIND]
    return xd, xdd, thd, thdd, di


@jit
def energy_c(xd, th, thd, c):
    co = math.cos(th)
    return 0.5 * c[C_MEQ] * xd * xd + c[C_ML] * co * xd * thd + 0.5 * c[C_JP] * thd * thd - c[C_MGL] * co


@jit
def momentum_c(xd, th, thd, c):
    return c[C_MEQ] * xd + c[C_ML] * math.cos(th) * thd

"""The DC motor and its H-bridge (MODEL.md "Motor"): voltage and armature current.

``u`` [V] is the voltage asked of the H-bridge, held for one command period.  It is
clipped to the supply, ``v = clip(u / V_s, -1, 1) * (V_s - V_d)`` (a PWM duty cycle times
the bridge's output), so ``u = +inf`` / ``-inf`` is a full pulse and ``u = 0`` braking
(terminals shorted); ``u = nan`` is coasting (bridge open, i = 0).  Driving, the circuit
has the bridge's series resistance ``drive.bridge_resistance`` beside the armature's;
braking shorts the terminals through the bridge's low sides, the armature's alone.  ``c`` is the tuple of
:func:`pendulum_twin.physics.equations.constants`.
"""

from __future__ import annotations

import math

import numba as nb

from .layout import C_IND, C_INVR, C_INVRD, C_INVVS, C_KR, C_VFULL

jit = nb.njit(cache=True, fastmath=False, error_model="numpy")


@jit
def voltage_c(u, c):
    d = u * c[C_INVVS]
    if d > 1.0:
        d = 1.0
    elif d < -1.0:
        d = -1.0
    return d * c[C_VFULL]


@jit
def current_c(xd, i_state, u, c):
    if math.isnan(u):
        return 0.0
    if c[C_IND] > 0.0:
        return i_state
    v = voltage_c(u, c)
    # driving, the bridge's series resistance R_d is in the circuit; braking (v = 0: the
    # terminals shorted through the low sides) it is not
    return (v - c[C_KR] * xd) * (c[C_INVRD] if v != 0.0 else c[C_INVR])

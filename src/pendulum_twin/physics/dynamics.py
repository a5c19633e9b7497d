"""Python-facing physics: energy, momentum, derivatives and linearisation.

Thin wrappers over the compiled equations in :mod:`.engine` (no second copy).
"""

from __future__ import annotations

import math

import numpy as np

from . import engine
from .engine import N_STATE
from .params import P_FC, P_TAUC, Params


def wrap_angle(angle):
    """Angle(s) [rad] wrapped to [-pi, pi) (for theta - pi: the distance from upright)."""
    return (np.asarray(angle) + math.pi) % (2 * math.pi) - math.pi


def swing_energy(theta, theta_dot, params: Params):
    """The rod's own energy about its pivot, above hanging at rest [J] (the cart held):
    ``J_p theta_dot^2 / 2 + m g l (1 - cos theta)``; arrays broadcast.  What a swing-up
    pumps and what sets a swing's amplitude; :func:`energy` is the whole rig's."""
    p = params
    mgl = p.pendulum.mass * p.world.g * p.pendulum.length
    return 0.5 * p.J_p * np.square(theta_dot) + mgl * (1.0 - np.cos(theta))


def _outputs(states, params: Params) -> np.ndarray:
    """engine.outputs for states (..., N_STATE): one compiled loop, (n, 6)."""
    s = np.ascontiguousarray(np.asarray(states, dtype=float).reshape(-1, N_STATE))
    out = np.empty((s.shape[0], 6))
    engine.outputs(s, np.zeros(s.shape[0]), params.to_array(), out)
    return out


def energy(states: np.ndarray, params: Params) -> np.ndarray:
    """Mechanical energy of MODEL.md [J] for states (..., N_STATE)."""
    return _outputs(states, params)[:, 4].reshape(np.shape(states)[:-1])


def momentum(states: np.ndarray, params: Params) -> np.ndarray:
    """Horizontal momentum of MODEL.md, M_eq x_dot + m l cos(theta) theta_dot [kg m/s]."""
    return _outputs(states, params)[:, 5].reshape(np.shape(states)[:-1])


def derivatives(state, command: float, params: Params) -> np.ndarray:
    """d(state)/dt (N_STATE,) at one state for a command [V], dry-friction modes included."""
    s = np.asarray(state, dtype=float)
    p = params.to_array()
    cur = engine.motor_current(s[1], s[4], command, p)
    sx, sth = engine.friction_modes(s[1], s[2], s[3], cur, p)
    return engine.derivative_vector(s, float(command), p, sx, sth)


def linearize(params: Params, theta_eq: float = math.pi, eps: float = 1e-6):
    """Linear model ``d(dx)/dt = A dx + B du`` about the equilibrium at rest at ``theta_eq``.

    The state is ``[x, x_dot, theta, theta_dot]`` (plus ``current`` when
    motor.inductance > 0), the input the terminal voltage [V].  Dry friction is left out
    (it is not differentiable at rest).  Central differences of the compiled derivative.

    Returns (A, B) with shapes (n, n) and (n, 1).
    """
    p = params.to_array()
    p[P_FC] = 0.0
    p[P_TAUC] = 0.0
    n = N_STATE if params.motor.inductance > 0 else 4
    x0 = np.zeros(N_STATE)
    x0[2] = theta_eq
    # the command is the voltage itself: well inside the supply, clip is inactive
    f = lambda s, u: engine.derivative_vector(s, u, p, 1, 1)[:n]
    A = np.empty((n, n))
    for j in range(n):
        d = np.zeros(N_STATE)
        d[j] = eps
        A[:, j] = (f(x0 + d, 0.0) - f(x0 - d, 0.0)) / (2 * eps)
    scale = params.drive.supply_voltage / (params.drive.supply_voltage - params.drive.bridge_drop)
    B = ((f(x0, eps * scale) - f(x0, -eps * scale)) / (2 * eps)).reshape(n, 1)
    return A, B

"""The rig's dynamics as callers see them: accelerations, energy, momentum, linearisation.

Two layers over the compiled equations (:mod:`.equations`, :mod:`.contact`; no second
copy): compiled functions on the packed parameter vector ``p`` (``Params.to_array()``)
for other compiled code and scipy, and numpy functions on :class:`~.params.Params` with
arrays that broadcast.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .contact import modes_c, sign
from .equations import accel_c, constants, deriv_c, energy_c, momentum_c, rhs_c
from .friction import rod_dry, rod_static, smooth_sign
from .layout import AT_REST, C_FC, C_IND, C_INVIND, C_KR, C_R, C_TAUC, N_STATE, P_FC, P_TAUC
from .motor import current_c, voltage_c
from .params import Params

jit = nb.njit(cache=True, fastmath=False, error_model="numpy")


# -- compiled, on the packed parameter vector ----------------------------------------

@jit
def terminal_voltage(u, p):
    """Voltage across the motor terminals [V] for command u [V] (u must not be nan)."""
    return voltage_c(u, constants(p))


@jit
def motor_current(xd, i_state, u, p):
    """Armature current [A]: algebraic for L = 0, the state otherwise; 0 when coasting."""
    return current_c(xd, i_state, u, constants(p))


@jit
def rhs(xd, th, thd, i, p, sx, sth):
    """(a11, a12, a22, b1, b2): mass matrix and right-hand sides for friction signs sx, sth."""
    return rhs_c(xd, th, thd, i, constants(p), sx, sth)


@jit
def accelerations(xd, th, thd, i, p, sx, sth):
    """(x_ddot, theta_ddot) for current i and friction modes sx, sth in {-1, 0 (stuck), +1}."""
    return accel_c(xd, th, thd, i, constants(p), sx, sth)


@jit
def pendulum_acceleration(xdd, th, thd, p):
    """theta_ddot [rad/s^2] when the cart's acceleration xdd [m/s^2] is given.

    The second equation of motion alone, ``J_p thdd = -m l cos(theta) xdd - m g l
    sin(theta) - tau_friction``: the Lab-1 document's Eq. (2)-(5) with MODEL.md's friction
    (stiction included: a rod at rest stays put while the torque needed to hold it is
    within the dry limit).  With the coupled solution's xdd it returns the coupled thdd.
    Used by the Lab-1 kinematic mode, where the cart follows a prescribed profile.
    """
    c = constants(p)
    _, a12, a22, _, b2 = rhs_c(0.0, th, thd, 0.0, c, AT_REST, AT_REST)
    need = b2 - a12 * xdd  # torque on the rod without its dry friction
    if c[C_TAUC] > 0.0:
        sth = sign(thd)
        if sth == 0:
            if abs(need) <= rod_static(c):
                return 0.0
            sth = sign(need)
        need -= rod_dry(thd, sth, c)
    return need / a22


@jit
def friction_modes(x, xd, th, thd, i, p):
    """Contact modes (sx, sth) for the next step: the sign a body slides with, or 0 held.

    A body with dry friction and zero velocity stays held while the force needed to hold
    it is within the static limit; otherwise it breaks away in the direction of that
    force.  A cart at rest on an end stop (|x| >= x_max) is held while pushed into it.
    """
    return modes_c(x, xd, th, thd, i, constants(p))


@jit
def derivative_vector(state, u, p, sx, sth):
    """d(state)/dt as an array (N_STATE,) for fixed friction modes (for scipy and linearisation)."""
    d = deriv_c(state[0], state[1], state[2], state[3], state[4], u, constants(p), sx, sth)
    out = np.empty(5)
    out[0], out[1], out[2], out[3], out[4] = d
    return out


@jit
def smooth_derivative_vector(state, u, p, v_cart, v_rod):
    """d(state)/dt (N_STATE,) with dry friction smoothed: the cart's force
    ``F_c smooth_sign(x_dot, v_cart)``, the pivot's torque ``tau_c smooth_sign(theta_dot,
    v_rod)`` (:func:`.friction.smooth_sign`; v_cart [m/s], v_rod [rad/s] > 0), both bodies
    always free, the end stops left out.  An approximation of the engine's law for tools
    that need a smooth vector field; everything else (motor, viscous terms, drag, the mass
    matrix) is the compiled core's."""
    c = constants(p)
    xd, th, thd, i = state[1], state[2], state[3], state[4]
    cur = current_c(xd, i, u, c)
    # the dry terms left out (signs 0), then the smooth ones added to the right-hand sides
    a11, a12, a22, b1, b2 = rhs_c(xd, th, thd, cur, c, 0.0, 0.0)
    b1 -= c[C_FC] * smooth_sign(xd, v_cart)
    b2 -= c[C_TAUC] * smooth_sign(thd, v_rod)
    inv_det = 1.0 / (a11 * a22 - a12 * a12)
    out = np.empty(5)
    out[0] = xd
    out[1] = (a22 * b1 - a12 * b2) * inv_det
    out[2] = thd
    out[3] = (a11 * b2 - a12 * b1) * inv_det
    out[4] = 0.0
    if c[C_IND] > 0.0 and not math.isnan(u):
        out[4] = (voltage_c(u, c) - c[C_R] * i - c[C_KR] * xd) * c[C_INVIND]
    return out


@jit
def energy_of(xd, th, thd, p):
    """Mechanical energy of MODEL.md [J] (kinetic incl. the motor rotor, plus potential)."""
    return energy_c(xd, th, thd, constants(p))


@jit
def momentum_of(xd, th, thd, p):
    """Horizontal momentum of MODEL.md [kg m/s], M_eq x_dot + m l cos(theta) theta_dot."""
    return momentum_c(xd, th, thd, constants(p))


@jit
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
        cur = current_c(xd, i, uk, c)
        sx, sth = modes_c(x, xd, th, thd, cur, c)
        xdd, thdd = accel_c(xd, th, thd, cur, c, sx, sth)
        out[k, 0] = np.nan if math.isnan(uk) else voltage_c(uk, c)
        out[k, 1] = cur
        out[k, 2] = xdd
        out[k, 3] = thdd
        out[k, 4] = energy_c(xd, th, thd, c)
        out[k, 5] = momentum_c(xd, th, thd, c)


# -- numpy, on Params -------------------------------------------------------------

def swing_energy(theta, theta_dot, params: Params):
    """The rod's own energy about its pivot, above hanging at rest [J] (the cart held):
    ``J_p theta_dot^2 / 2 + m g l (1 - cos theta)``; arrays broadcast.  What a swing-up
    pumps and what sets a swing's amplitude; :func:`energy` is the whole rig's."""
    p = params
    mgl = p.pendulum.mass * p.world.g * p.pendulum.length
    return 0.5 * p.J_p * np.square(theta_dot) + mgl * (1.0 - np.cos(theta))


def _outputs(states, params: Params) -> np.ndarray:
    """:func:`outputs` for states (..., N_STATE) at rest of the driver: (n, 6)."""
    s = np.ascontiguousarray(np.asarray(states, dtype=float).reshape(-1, N_STATE))
    out = np.empty((s.shape[0], 6))
    outputs(s, np.zeros(s.shape[0]), params.to_array(), out)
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
    cur = motor_current(s[1], s[4], command, p)
    sx, sth = friction_modes(s[0], s[1], s[2], s[3], cur, p)
    return derivative_vector(s, float(command), p, sx, sth)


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
    f = lambda s, u: derivative_vector(s, u, p, 1, 1)[:n]
    A = np.empty((n, n))
    for j in range(n):
        d = np.zeros(N_STATE)
        d[j] = eps
        A[:, j] = (f(x0 + d, 0.0) - f(x0 - d, 0.0)) / (2 * eps)
    scale = params.drive.supply_voltage / (params.drive.supply_voltage - params.drive.bridge_drop)
    B = ((f(x0, eps * scale) - f(x0, -eps * scale)) / (2 * eps)).reshape(n, 1)
    return A, B

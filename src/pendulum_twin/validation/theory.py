"""Closed-form results the checks compare the twin with: numbers computed from the
parameters alone, never by simulating.

Every function takes a :class:`~pendulum_twin.physics.params.Params` and states the
conditions under which its result is exact or the approximation it makes (small swings,
cart held, no friction, ...); the check that uses it sets those conditions up.  The
derivations are in docs/validation.md; the symbols are MODEL.md's: m, l the pendulum's mass
and pivot-to-centre length, J_p its inertia about the pivot, M_eq the mass the cart
equation sees, k the motor constant, R its resistance, r the pulley radius.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import quad, simpson
from scipy.special import ellipk

from ..physics.params import Params


# -- the pendulum ------------------------------------------------------------------------
def gravity_torque(p: Params) -> float:
    """m g l [N m]: gravity's torque on the rod held horizontal, the scale of every
    pendulum formula below."""
    return p.pendulum.mass * p.world.g * p.pendulum.length


def reduced_inertia(p: Params) -> float:
    """J_p - (m l)^2 / M_eq [kg m^2]: the rod's inertia near theta = 0 or pi with the cart
    free and its momentum conserved (the cart recoils, so the rod turns more easily)."""
    m, l = p.pendulum.mass, p.pendulum.length
    return p.J_p - (m * l) ** 2 / p.M_eq


def period_held_small(p: Params) -> float:
    """Cart held, small swings: 2 pi sqrt(J_p / (m g l)) [s] (Params.small_swing_period,
    the one home of the formula)."""
    return p.small_swing_period


def period_held(p: Params, amplitude: float) -> float:
    """Cart held, no friction, released at rest from ``amplitude`` [rad]: the exact period
    T = 4 sqrt(J_p / (m g l)) K(k^2), k = sin(amplitude / 2) [s]."""
    return 4.0 * math.sqrt(p.J_p / gravity_torque(p)) * float(ellipk(math.sin(amplitude / 2.0) ** 2))


def period_free(p: Params, amplitude: float) -> float:
    """Cart free, coasting, no friction, zero momentum, released at rest from ``amplitude``
    [rad]: the exact period [s].

    Momentum p = M_eq xd + m l cos(theta) thd = 0 removes xd; the energy is then
    1/2 J(theta) thd^2 - m g l cos(theta) with J(theta) = J_p - (m l cos theta)^2 / M_eq.
    With sin(theta / 2) = k sin(u), k = sin(amplitude / 2):
    T = 4 int_0^{pi/2} sqrt(J(theta(u)) / (m g l)) / sqrt(1 - k^2 sin^2 u) du,
    whose small-swing limit is :func:`period_free_small`.
    """
    m, l = p.pendulum.mass, p.pendulum.length
    mgl = gravity_torque(p)
    k = math.sin(amplitude / 2.0)

    def integrand(u: float) -> float:
        th = 2.0 * math.asin(k * math.sin(u))
        j = p.J_p - (m * l * math.cos(th)) ** 2 / p.M_eq
        return math.sqrt(j / mgl) / math.sqrt(1.0 - (k * math.sin(u)) ** 2)

    # the substitution leaves no singularity at the turning point: quad converges to 1e-13
    return 4.0 * quad(integrand, 0.0, math.pi / 2.0, epsabs=1e-13, epsrel=1e-13)[0]


def period_free_small(p: Params) -> float:
    """Cart free, coasting, no friction, zero momentum, small swings:
    2 pi sqrt((J_p - (m l)^2 / M_eq) / (m g l)) [s]."""
    return 2.0 * math.pi * math.sqrt(reduced_inertia(p) / gravity_torque(p))


def free_swing_rate(p: Params) -> float:
    """sqrt(m g l / (J_p - (m l)^2 / M_eq)) [1/s]: no friction, cart free, the linearised
    rod's angular frequency hanging (theta = 0) and its growth rate upright (theta = pi)."""
    return math.sqrt(gravity_torque(p) / reduced_inertia(p))


def log_decrement(p: Params) -> float:
    """Viscous pivot friction c_theta only, cart held, small swings: the logarithmic
    decrement per period, delta = 2 pi zeta / sqrt(1 - zeta^2),
    zeta = c_theta / (2 sqrt(J_p m g l)) [1 per period]."""
    zeta = p.pendulum.viscous / (2.0 * math.sqrt(p.J_p * gravity_torque(p)))
    return 2.0 * math.pi * zeta / math.sqrt(1.0 - zeta * zeta)


def dry_loss_per_period(p: Params) -> float:
    """Dry pivot torque tau_c only, cart held, small swings: the amplitude drops linearly,
    by 2 tau_c / (m g l) every half swing, so 4 tau_c / (m g l) [rad] per period."""
    return 4.0 * p.pendulum.dry / gravity_torque(p)


def stiction_edge(p: Params) -> float:
    """A rod at rest, cart not pushed, stays put while m g l |sin theta| <= tau_c: the band's
    edge asin(tau_c / (m g l)) [rad]."""
    return math.asin(p.pendulum.dry / gravity_torque(p))


def drag_growth_per_period(p: Params) -> float:
    """Quadratic air drag c_d thd |thd| only, cart held, small swings: 1/amplitude grows by
    (8/3) c_d / J_p [1/rad] per period.

    With theta = A sin(w t) a period dissipates c_d A^3 w^3 int |cos|^3 = (8/3) c_d A^3 w^2
    of E = 1/2 J_p w^2 A^2.
    """
    return 8.0 / 3.0 * p.pendulum.drag / p.J_p


# -- the cart and the motor ------------------------------------------------------------
def terminal_voltage(p: Params, command: float) -> float:
    """The motor's terminal voltage for a PWM command [V]: clip(u / V_s, -1, 1) (V_s - V_d)."""
    vs, vd = p.drive.supply_voltage, p.drive.bridge_drop
    return max(-1.0, min(1.0, command / vs)) * (vs - vd)


def cart_response(p: Params, command: float) -> tuple[float, float]:
    """m = 0, L = 0, no dry friction, a constant command [V]: the cart's first-order speed
    response, (steady speed [m/s], time constant [s]).

    MODEL.md: v_ss = k v r / (k^2 + B R + c_x R r^2), tau = M_eq R r^2 / (k^2 + B R + c_x R r^2),
    v the :func:`terminal_voltage`.
    """
    k, R, B = p.motor.k, p.motor.resistance, p.motor.viscous
    r, cx = p.drive.pulley_radius, p.cart.viscous
    v = terminal_voltage(p, command)
    den = k * k + B * R + cx * R * r * r
    return k * v * r / den, p.M_eq * R * r * r / den


def cart_stopping_distance(p: Params, speed: float) -> float:
    """Cart dry friction F_c only (m = 0, coasting), launched at ``speed`` [m/s]: constant
    deceleration F_c / M_eq, so it stops after speed^2 M_eq / (2 F_c) [m]."""
    return speed * speed * p.M_eq / (2 * p.cart.dry)


def stall_voltage(p: Params, force: float) -> float:
    """The terminal voltage [V] whose current at rest (L = 0: i = v / R) pushes the cart
    with ``force`` [N]: the motor force k i / r, so v = force R r / k."""
    return force * p.motor.resistance * p.drive.pulley_radius / p.motor.k


def current_time_constant(p: Params) -> float:
    """Cart held (no back-EMF), a voltage step: the current rises as 1 - exp(-t R / L);
    L / R [s]."""
    return p.motor.inductance / p.motor.resistance


def steady_current(p: Params, command: float) -> float:
    """Cart held (no back-EMF), a constant command [V]: the current settles at v / R [A],
    v the :func:`terminal_voltage`."""
    return terminal_voltage(p, command) / p.motor.resistance


def armature_heat(p: Params, t: np.ndarray, current: np.ndarray) -> float:
    """The heat int i^2 R dt [J] for a current [A] sampled at times t [s] (Simpson's rule).

    With every friction term 0 and the terminals shorted this is what the motor's braking
    takes from the mechanical energy, less the change of the energy 1/2 L i^2 stored in the
    inductance: E(0) - E(T) = int_0^T i^2 R dt + 1/2 L (i(T)^2 - i(0)^2).
    """
    return float(simpson(current * current * p.motor.resistance, x=t))


def upright_input_gain(p: Params) -> tuple[float, float]:
    """L = 0, the rod upright at rest: the linearised response to the terminal voltage,
    (d x_ddot / d v [m/s^2/V], d theta_ddot / d v [rad/s^2/V]).

    The voltage enters as the force k v / (R r), so B = k / (R r) [J_p, m l] / (M_eq J_p - (m l)^2):
    pushing the cart right tips the upright rod towards +theta.
    """
    m, l = p.pendulum.mass, p.pendulum.length
    gain = p.motor.k / (p.motor.resistance * p.drive.pulley_radius) / (p.M_eq * p.J_p - (m * l) ** 2)
    return gain * p.J_p, gain * m * l

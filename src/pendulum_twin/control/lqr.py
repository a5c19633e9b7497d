"""Continuous-voltage control (the rig driven by PWM): LQR balance and energy swing-up.

The linear model comes from :func:`pendulum_twin.physics.dynamics.linearize` (the full
coupled model with the motor, about upright at rest; state ``[x, x_dot, theta,
theta_dot]`` plus ``current`` when the motor has inductance, input the terminal voltage
[V]).  Gains are the continuous-time LQR ``K = R^-1 B^T P`` with ``P`` from
:func:`scipy.linalg.solve_continuous_are`.

Controllers are callables ``f(t, state) -> command [V]`` for
:func:`pendulum_twin.sim.rollout.simulate` (``inputs=controller, control_dt=...``): a
zero-order hold at ``control_dt`` exactly as a sampled PWM controller.  They use the true
state (a full-state-feedback study); every command is clipped to ``+/- u_max`` (at most
the supply).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import linalg

from ..errors import ParameterError
from ..physics.conventions import wrap_angle
from ..physics.dynamics import derivatives, linearize, swing_energy
from ..physics.layout import S_TH, S_THD, S_X, S_XD
from ..physics.params import Params

#: Bryson's-rule scales of the default LQR weights: the deviations that cost as much as
#: the full supply voltage: x [m], x_dot [m/s], theta [rad], theta_dot [rad/s], current [A].
DEFAULT_SCALES = (0.05, 0.5, 0.05, 1.0, 1.0)


def riccati_residual(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, P: np.ndarray) -> float:
    """Relative residual of the continuous algebraic Riccati equation,
    ``|A'P + PA - PBR^-1B'P + Q| / max(|Q|, |A'P|)`` (Frobenius norms)."""
    res = A.T @ P + P @ A - P @ B @ np.linalg.solve(R, B.T @ P) + Q
    return float(np.linalg.norm(res) / max(np.linalg.norm(Q), np.linalg.norm(A.T @ P)))


def lqr(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray):
    """Continuous LQR: (K (m, n), P (n, n)) minimising the integral of x'Qx + u'Ru."""
    P = linalg.solve_continuous_are(A, B, Q, R)
    K = np.linalg.solve(R, B.T @ P)
    return K, P


@dataclass
class LQRDesign:
    """An LQR balance design about upright.

    Attributes
    ----------
    A (n, n), B (n, 1) : linear model (input: terminal voltage [V]).
    Q (n, n), R (1, 1) : weights.  K (1, n) : gains [V per state unit].  P (n, n) : Riccati
    solution.  poles (n,) : closed-loop eigenvalues of A - B K [1/s].  open_poles (n,) :
    eigenvalues of A.  residual : relative Riccati residual.
    """

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    K: np.ndarray
    P: np.ndarray
    poles: np.ndarray = field(init=False)
    open_poles: np.ndarray = field(init=False)
    residual: float = field(init=False)

    def __post_init__(self) -> None:
        self.poles = np.linalg.eigvals(self.A - self.B @ self.K)
        self.open_poles = np.linalg.eigvals(self.A)
        self.residual = riccati_residual(self.A, self.B, self.Q, self.R, self.P)

    @property
    def stable(self) -> bool:
        return bool(np.all(self.poles.real < 0))

    def summary(self) -> str:
        names = ["x", "x_dot", "theta", "theta_dot", "current"][: self.K.shape[1]]
        gains = ", ".join(f"{n} {g:.4g}" for n, g in zip(names, self.K[0]))
        fmt = lambda ps: ", ".join(f"{p.real:.3g}{p.imag:+.3g}j" if abs(p.imag) > 1e-9 else f"{p.real:.3g}"
                                   for p in sorted(ps, key=lambda z: (z.real, z.imag)))
        return (f"LQR gains [V per SI unit]: {gains}\n"
                f"open-loop poles [1/s]: {fmt(self.open_poles)}\n"
                f"closed-loop poles [1/s]: {fmt(self.poles)}\n"
                f"Riccati residual (relative): {self.residual:.2e}")


def design_lqr(params: Params, scales=DEFAULT_SCALES, u_scale: float | None = None) -> LQRDesign:
    """LQR about upright for ``params`` with Bryson weights ``Q = diag(1 / scales^2)``,
    ``R = 1 / u_scale^2`` (default the supply voltage)."""
    from ..physics.param_checks import check_swing
    check_swing(params, "a balance about upright (LQR)")
    A, B = linearize(params, math.pi)
    n = A.shape[0]
    scales = np.asarray(scales, dtype=float)[:n]
    if np.any(~np.isfinite(scales)) or np.any(scales <= 0):
        raise ParameterError(f"LQR scales {scales.tolist()} must be positive numbers")
    u_scale = params.drive.supply_voltage if u_scale is None else u_scale
    Q = np.diag(1.0 / scales ** 2)
    R = np.array([[1.0 / u_scale ** 2]])
    K, P = lqr(A, B, Q, R)
    return LQRDesign(A, B, Q, R, K, P)


def _command_of_voltage(params: Params) -> float:
    """Command per volt at the terminals (the bridge drop scales the PWM output)."""
    vs, vd = params.drive.supply_voltage, params.drive.bridge_drop
    return vs / (vs - vd)


def deviation(state: np.ndarray, n: int) -> np.ndarray:
    """State deviation from upright at the track centre, (n,) with theta wrapped."""
    d = np.array(state[:n], dtype=float)
    d[S_TH] = wrap_angle(state[S_TH] - math.pi)
    return d


class LQRBalance:
    """``u = -K (state - upright)``, clipped to +/- u_max [V terminal]; callable f(t, state)."""

    def __init__(self, params: Params, design: LQRDesign | None = None, u_max: float | None = None):
        self.params = params
        self.design = design or design_lqr(params)
        self.u_max = min(u_max or params.drive.supply_voltage, params.drive.supply_voltage - params.drive.bridge_drop)
        self._scale = _command_of_voltage(params)

    def voltage(self, state: np.ndarray) -> float:
        v = -float(self.design.K[0] @ deviation(state, self.design.K.shape[1]))
        return float(np.clip(v, -self.u_max, self.u_max))

    def __call__(self, t: float, state: np.ndarray) -> float:
        return self.voltage(state) * self._scale


class EnergySwingUp:
    """Energy pumping (Astrom & Furuta 2000) with cart centring, as a voltage.

    Reference cart acceleration
    ``a = -a_pump sat(k_e (E_up - E) / (m g l)) sign(theta_dot cos theta) - w^2 x - 2 zeta w x_dot``,
    saturated to ``a_max``, where ``E = J_p theta_dot^2 / 2 - m g l cos theta`` is the
    pendulum's energy and ``E_up = m g l``: dE/dt = -m l cos(theta) theta_dot x_ddot (less
    pivot friction), so the first term drives E towards E_up; the centring terms keep the
    cart near the track centre.  The voltage that gives ``a`` comes from the cart equation
    of the full model with the pendulum's reaction eliminated (feedback linearisation of
    the cart: inertia, viscous and dry friction, back-EMF).

    Parameters
    ----------
    params : the model the controller is designed for.
    a_pump : pumping acceleration [m/s^2]; default what the drive gives from rest.
    k_e : gain on the relative energy deficit before saturation (large: bang-bang).
    centring, zeta : natural frequency [rad/s] and damping ratio of the cart's centring.
    a_max : bound on the reference acceleration [m/s^2]; default the drive's from rest.
    overshoot : relative energy target above upright, to cover the pivot friction lost on
        the way up.
    """

    def __init__(self, params: Params, a_pump: float | None = None, k_e: float = 10.0,
                 centring: float = 4.0, zeta: float = 0.7, a_max: float | None = None,
                 overshoot: float = 0.02, u_max: float | None = None):
        p = params
        self.params = params
        self.k_e, self.centring, self.zeta, self.overshoot = k_e, centring, zeta, overshoot
        self.u_max = min(u_max or p.drive.supply_voltage, p.drive.supply_voltage - p.drive.bridge_drop)
        self.mgl = p.pendulum.mass * p.world.g * p.pendulum.length
        r, k, R = p.drive.pulley_radius, p.motor.k, p.motor.resistance
        a_drive = max((k * self.u_max / (R * r) - p.cart.dry) / p.M_eq, 0.0)
        self.a_max = a_drive if a_max is None else a_max
        self.a_pump = a_drive if a_pump is None else a_pump
        self._scale = _command_of_voltage(p)

    def energy(self, state: np.ndarray) -> float:
        """Pendulum energy about the pivot, J_p thd^2 / 2 - m g l cos(theta) [J]."""
        return float(swing_energy(state[S_TH], state[S_THD], self.params)) - self.mgl

    def acceleration(self, state: np.ndarray) -> float:
        """Reference cart acceleration [m/s^2] at ``state``."""
        th, thd, x, xd = state[S_TH], state[S_THD], state[S_X], state[S_XD]
        s = thd * math.cos(th)
        sign = 1.0 if s > 0 else (-1.0 if s < 0 else 1.0)  # at rest: any push starts the swing
        deficit = (self.mgl * (1 + self.overshoot) - self.energy(state)) / self.mgl
        w = self.centring
        a = (-self.a_pump * float(np.clip(self.k_e * deficit, -1.0, 1.0)) * sign
             - w * w * x - 2.0 * self.zeta * w * xd)
        return float(np.clip(a, -self.a_max, self.a_max))

    def voltage_for(self, state: np.ndarray, a: float) -> float:
        """Terminal voltage [V] that gives cart acceleration ``a`` [m/s^2] at ``state``.

        The core's accelerations are affine in the command while the friction modes stay
        the same, so two evaluations of the model (``dynamics.derivatives``, the one copy of
        the equations) at commands on the side of ``a`` give the command for ``a``; a cart
        that even the full supply cannot move gets the full supply."""
        s = np.asarray(state, dtype=float)
        side = 1.0 if a >= derivatives(s, 0.0, self.params)[S_XD] else -1.0
        u1, u2 = 0.5 * side * self.u_max * self._scale, side * self.u_max * self._scale
        a1, a2 = derivatives(s, u1, self.params)[S_XD], derivatives(s, u2, self.params)[S_XD]
        if a1 == a2:
            return side * self.u_max
        v = (u1 + (a - a1) * (u2 - u1) / (a2 - a1)) / self._scale
        return float(np.clip(v, -self.u_max, self.u_max))

    def __call__(self, t: float, state: np.ndarray) -> float:
        return self.voltage_for(state, self.acceleration(state)) * self._scale


class SwingUpBalance:
    """Energy swing-up, switching to LQR near upright (and back if the pendulum falls).

    Switches to balance when ``|wrap_angle(theta - pi)| < catch_angle`` and
    ``|theta_dot| < catch_rate``; back to swing-up when the angle error exceeds
    ``drop_angle``.  ``mode`` is the current mode ("swing" or "balance"); ``switches``
    lists (t, mode) changes.
    """

    def __init__(self, params: Params, design: LQRDesign | None = None, catch_angle: float = 0.3,
                 catch_rate: float = 3.0, drop_angle: float = 0.8, u_max: float | None = None, **swing_options):
        self.balance = LQRBalance(params, design, u_max)
        self.swing = EnergySwingUp(params, u_max=u_max, **swing_options)
        self.catch_angle, self.catch_rate, self.drop_angle = catch_angle, catch_rate, drop_angle
        self.mode = "swing"
        self.switches: list[tuple[float, str]] = []

    def __call__(self, t: float, state: np.ndarray) -> float:
        err = abs(float(wrap_angle(state[S_TH] - math.pi)))
        if self.mode == "swing" and err < self.catch_angle and abs(state[S_THD]) < self.catch_rate:
            self.mode = "balance"
            self.switches.append((t, self.mode))
        elif self.mode == "balance" and err > self.drop_angle:
            self.mode = "swing"
            self.switches.append((t, self.mode))
        return self.balance(t, state) if self.mode == "balance" else self.swing(t, state)

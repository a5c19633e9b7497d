"""The twin as python-control systems (``pip install -e '.[control]'``).

:func:`to_statespace` is the linear model about an equilibrium at rest
(:func:`pendulum_twin.physics.dynamics.linearize`: dry friction left out) with the rig's
two sensors as outputs, linearized from the measurement model of
:mod:`pendulum_twin.physics.sensors`:

- ``encoder`` [counts]: ``-x / encoder_metres_per_count`` (counts grow towards -x);
- ``accel_x`` [counts]: the accelerometer's tangential axis,
  ``k (d theta_ddot + g sin(theta) + x_ddot cos(theta))`` with
  ``k = accel_x_sign * accel_x_gain_ratio * accel_counts_per_g / 9.80665`` and ``d`` the
  accelerometer's radius.  The accelerations come from the model's A and B, so this row
  has a feed-through D: a voltage step kicks the cart at once.

States, inputs and outputs are deviations from the equilibrium (x = 0, at rest,
``theta = theta_eq``, 0 V; the readings' offsets and the equilibrium's own reading left
out); unquantized and unclipped.

:func:`nonlinear_system` is the nonlinear twin, with the same outputs (noise-free,
continuous, clipped to the 12-bit range as the rig's), in one of three forms
(``friction=``):

- ``"smooth"`` (default): a continuous ``control.NonlinearIOSystem`` whose dry friction is
  the smooth approximation :func:`pendulum_twin.physics.friction.smooth_sign`
  (``tanh((v / scale)^3)`` times the kinetic level; :data:`CART_VELOCITY_SCALE`,
  :data:`ROD_VELOCITY_SCALE`), both bodies always free, the end stops left out.  For
  ``control.linearize`` (about rest it gives :func:`~pendulum_twin.physics.dynamics.linearize`'s
  A and B: the law is flat there) and for adaptive solvers.  An approximation: no
  stiction (a body the rig's friction holds creeps at about the velocity scale).
- ``"none"``: the same without dry friction (what ``linearize`` models).
- ``"exact"``: the twin itself as a discrete-time system: each period ``dt`` is the
  compiled fixed-step engine of :mod:`pendulum_twin.integrate` (through
  :class:`~pendulum_twin.device.plant.Plant`: stiction, break-away, the end stops and
  their impacts, RK4), the command held over the period as the rig's firmware holds it.
  ``control.input_output_response`` on it runs at the engine's speed plus
  python-control's per-period overhead (benchmarks/statespace_speed.py).
"""

from __future__ import annotations

import logging
import math

import numpy as np

from ..checks import positive
from ..device.plant import Plant, accelerometer_counts_of
from ..errors import ParameterError, require
from ..physics import dynamics, sensors
from ..physics.layout import N_STATE, P_FC, P_TAUC, S_TH, S_THD, S_X, S_XD, STATE_NAMES
from ..physics.params import Params
from ..physics.sensors import STANDARD_G

log = logging.getLogger(__name__)

#: output names and units of both systems
OUTPUTS: tuple[str, ...] = ("encoder", "accel_x")
OUTPUT_UNITS = {"encoder": "counts", "accel_x": "counts"}
INPUT = "voltage"


def _control():
    return require("control", "control")


def _check_params(params) -> Params:
    if not isinstance(params, Params):
        raise ParameterError(f"params = {params!r}: expected a pendulum_twin Params "
                             "(pendulum_twin.preset('lab1'), load_params(...))", argument="params")
    return params


def _tangential_gain(params: Params) -> float:
    s = params.sensors
    return s.accel_x_sign * s.accel_x_gain_ratio * s.accel_counts_per_g / STANDARD_G


def output_matrices(params: Params, A: np.ndarray, B: np.ndarray, theta_eq: float) -> tuple[np.ndarray, np.ndarray]:
    """(C, D) of the encoder and the tangential accelerometer count for the linear model
    (A, B) about ``theta_eq`` (rows: :data:`OUTPUTS`; columns: A's states; D (2, 1))."""
    n = A.shape[0]
    C = np.zeros((2, n))
    D = np.zeros((2, 1))
    C[0, S_X] = -1.0 / params.sensors.encoder_metres_per_count
    k, d, g, c = _tangential_gain(params), params.sensors.accel_radius, params.world.g, math.cos(theta_eq)
    # f_w = d thdd + g sin(theta) + xdd cos(theta), linearized at rest (xdd = 0)
    C[1] = k * (d * A[S_THD] + c * A[S_XD])
    C[1, S_TH] += k * g * c
    D[1, 0] = k * (d * B[S_THD, 0] + c * B[S_XD, 0])
    return C, D


def to_statespace(params: Params, theta_eq: float = math.pi, name: str = "pendulum_twin"):
    """The linear model about rest at ``theta_eq`` [rad] (pi: upright, 0: hanging) as a
    ``control.StateSpace``.

    States ``x, x_dot, theta, theta_dot`` (and ``current`` when motor.inductance > 0),
    input ``voltage`` (the motor's terminal voltage [V]), outputs ``encoder`` and
    ``accel_x`` [counts] (module docstring).  Its poles are the eigenvalues of
    :func:`~pendulum_twin.physics.dynamics.linearize`'s A.
    """
    ct = _control()
    params = _check_params(params)
    if not (isinstance(theta_eq, (int, float)) and math.isfinite(theta_eq)):
        raise ParameterError(f"theta_eq = {theta_eq!r}: expected a finite angle in radians (pi upright)",
                             argument="theta_eq")
    A, B = dynamics.linearize(params, float(theta_eq))
    C, D = output_matrices(params, A, B, float(theta_eq))
    log.debug("state space about theta = %g rad: %d states", theta_eq, A.shape[0])
    return ct.ss(A, B, C, D, name=name, states=list(STATE_NAMES[:A.shape[0]]), inputs=[INPUT],
                 outputs=list(OUTPUTS))


#: the velocity scales of the smooth friction law (``friction="smooth"``): the cart's [m/s]
#: and the rod's [rad/s]; the law is the exact kinetic force above about 3 scales
CART_VELOCITY_SCALE = 0.05
ROD_VELOCITY_SCALE = 0.05
#: the forms of :func:`nonlinear_system`
FRICTION = ("smooth", "none", "exact")
#: the default period of the exact (discrete-time) system [s] and its engine step [s]
EXACT_DT = 0.01
ENGINE_DT = 1e-3


def nonlinear_system(params: Params, friction: str = "smooth", name: str = "pendulum_twin_nl", *,
                     outputs: str = "sensors",
                     dt: float = EXACT_DT, engine_dt: float = ENGINE_DT,
                     cart_velocity_scale: float = CART_VELOCITY_SCALE,
                     rod_velocity_scale: float = ROD_VELOCITY_SCALE):
    """The nonlinear twin as a python-control ``NonlinearIOSystem`` (module docstring).

    States ``x, x_dot, theta, theta_dot, current`` (all five: with inductance 0 the current
    slot is the algebraic current, as the engine leaves it), input ``voltage`` (the command
    [V] the H-bridge is given, as :func:`~pendulum_twin.physics.dynamics.derivatives` takes
    it; ``"exact"`` takes the engine's floats too: +/-inf a full pulse, nan coasting).

    ``"smooth"`` and ``"none"`` linearised about rest by ``control.linearize`` give
    :func:`~pendulum_twin.physics.dynamics.linearize`'s A and B (tests/test_tools.py checks
    1e-6 at upright); ``"exact"`` is the twin the rest of the package runs, so a
    controller designed on the others can be checked on it.

    Parameters
    ----------
    params : Params
        The rig's parameters.
    friction : {"smooth", "none", "exact"}
        ``"smooth"``: continuous, dry friction smoothed (an approximation: no stiction, the
        end stops left out; for ``control.linearize`` and adaptive solvers);
        ``"none"``: continuous, no dry friction; ``"exact"``: discrete-time with period
        ``dt``, the compiled engine itself.
    name : str
        The system's name.
    outputs : {"sensors", "states"}
        ``"sensors"``: ``encoder`` and ``accel_x`` [counts] (continuous, noise-free,
        clipped); ``"states"``: the five states, for state feedback
        (``control.create_statefbk_iosystem``).
    dt : float
        ``"exact"`` only: the period [s] (the command is held over it); default 10 ms,
        the period of ``Voltage-v0``.
    engine_dt : float
        ``"exact"`` only: the engine's step [s] within a period (``dt`` is rounded to a
        whole number of them: ``substeps = round(dt / engine_dt)``).
    cart_velocity_scale, rod_velocity_scale : float
        ``"smooth"`` only: the scales of :func:`~pendulum_twin.physics.friction.smooth_sign`
        [m/s] and [rad/s].

    Returns
    -------
    control.NonlinearIOSystem
        Continuous (``"smooth"``, ``"none"``) or discrete-time with period ``dt``.
    """
    ct = _control()
    params = _check_params(params)
    if friction not in FRICTION:
        raise ParameterError(f"friction = {friction!r}: expected one of {', '.join(map(repr, FRICTION))}",
                             argument="friction")
    if outputs not in ("sensors", "states"):
        raise ParameterError(f"outputs = {outputs!r}: expected 'sensors' or 'states'", argument="outputs")
    out_names = list(OUTPUTS) if outputs == "sensors" else list(STATE_NAMES)
    if friction == "exact":
        return _exact_system(ct, params, name, dt, engine_dt, outputs == "sensors")
    vc = positive("cart_velocity_scale", cart_velocity_scale, unit="m/s", argument="cart_velocity_scale")
    vr = positive("rod_velocity_scale", rod_velocity_scale, unit="rad/s", argument="rod_velocity_scale")
    p = params.to_array()
    if friction == "none":
        p[P_FC] = 0.0
        p[P_TAUC] = 0.0
    sa = sensors.sensor_array(params)
    g = params.world.g
    mpc = params.sensors.encoder_metres_per_count

    def update(t, x, u, _p=None):
        return dynamics.smooth_derivative_vector(np.asarray(x, dtype=float), float(np.ravel(u)[0]), p, vc, vr)

    def output(t, x, u, _p=None):
        x = np.asarray(x, dtype=float)
        der = dynamics.smooth_derivative_vector(x, float(np.ravel(u)[0]), p, vc, vr)
        ax, _ = sensors.accelerometer_reading(x[S_TH], x[S_THD], der[S_THD], der[S_XD], g, sa, 0.0, 0.0, False)
        return np.array([-x[S_X] / mpc, ax])

    return ct.nlsys(update, output if outputs == "sensors" else None, name=name, states=list(STATE_NAMES),
                    inputs=[INPUT], outputs=out_names)


def _exact_system(ct, params: Params, name: str, dt: float, engine_dt: float, sensors_out: bool):
    dt = positive("dt", dt, unit="s", argument="dt")
    engine_dt = positive("engine_dt", engine_dt, unit="s", argument="engine_dt")
    substeps = max(1, round(dt / engine_dt))
    step = dt / substeps
    plant = Plant(params, dt=step, name=f"the python-control system {name!r}")
    plant.warm_up()
    u1 = np.empty(1)
    rows = np.empty((2, N_STATE))
    mpc = params.sensors.encoder_metres_per_count

    def update(t, x, u, _p=None):
        plant.state[:] = x
        u1[0] = u[0] if np.ndim(u) else u
        plant.predict(u1, rows, substeps)
        return rows[1].copy()

    def output(t, x, u, _p=None):
        s = np.asarray(x, dtype=float)
        ax, _ = accelerometer_counts_of(s, float(u[0] if np.ndim(u) else u), plant.p, plant.sa, 0.0, 0.0, False)
        return np.array([-s[S_X] / mpc, ax])

    log.debug("exact system: %g s periods of %d engine steps of %g s", dt, substeps, step)
    return ct.nlsys(update, output if sensors_out else None, dt=dt, name=name, states=list(STATE_NAMES),
                    inputs=[INPUT], outputs=list(OUTPUTS) if sensors_out else list(STATE_NAMES))

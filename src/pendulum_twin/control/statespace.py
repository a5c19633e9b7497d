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

:func:`nonlinear_system` wraps the compiled core (:func:`pendulum_twin.physics.dynamics.derivatives`,
dry friction and the end stops' holding modes included, the impacts not) as a
``control.NonlinearIOSystem`` with the same outputs, noise-free, continuous and clipped
to the 12-bit range as the rig's.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from ..errors import ParameterError, require
from ..physics import dynamics
from ..physics.layout import S_TH, S_THD, S_X, S_XD, STATE_NAMES
from ..physics.params import Params
from ..physics.sensors import STANDARD_G, accelerometer_counts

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


def nonlinear_system(params: Params, name: str = "pendulum_twin_nl"):
    """The compiled core as a ``control.NonlinearIOSystem``.

    States ``x, x_dot, theta, theta_dot, current`` (all five: with inductance 0 the
    current slot stays as the core leaves it), input ``voltage`` (the command [V] the
    H-bridge is given, as :func:`~pendulum_twin.physics.dynamics.derivatives` takes),
    outputs ``encoder`` and ``accel_x`` [counts] (continuous, noise-free, clipped).
    The dynamics are :func:`dynamics.derivatives` with dry friction; end-stop impacts are
    events of the fixed-step engine and are not part of this vector field.
    """
    ct = _control()
    params = _check_params(params)
    mpc = params.sensors.encoder_metres_per_count

    def update(t, x, u, _p=None):
        return dynamics.derivatives(np.asarray(x, dtype=float), float(np.ravel(u)[0]), params)

    def output(t, x, u, _p=None):
        x = np.asarray(x, dtype=float)
        der = dynamics.derivatives(x, float(np.ravel(u)[0]), params)
        ax, _ = accelerometer_counts(x[S_TH], x[S_THD], der[S_THD], der[S_XD], params, quantize=False)
        return np.array([-x[S_X] / mpc, float(ax)])

    return ct.nlsys(update, output, name=name, states=list(STATE_NAMES), inputs=[INPUT],
                    outputs=list(OUTPUTS))

"""Measurement models (forward: state -> what the rig's sensors read), MODEL.md "Sensors".

Specific force at distance d along the rod, on the rod axes u (pivot -> bob) and w
(tangential, increasing theta):

    f_u = -d thd^2 - g cos(theta) + xdd sin(theta)
    f_w =  d thdd  + g sin(theta) + xdd cos(theta)

The rig's z axis reads -f_u, its x axis reads ``accel_x_sign * accel_x_gain_ratio * f_w``.
Counts are ``round(f / g * counts_per_g + offset)``, clipped to the 12-bit range
[-2048, 2047] (+/-2 g).  The reading is ``accel_delay`` old at its time stamp: callers that
compare with a recording take the state that much earlier (a trajectory-level shift,
:func:`delayed_rows`).
The encoder counts grow towards -x (the rig's left): ``-round(x / metres_per_count)``.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from . import dynamics
from .layout import P_G
from .params import Params

COUNT_MIN, COUNT_MAX = -2048, 2047
#: The g that "counts per g" refers to (the accelerometer's unit, not the world's gravity).
STANDARD_G = 9.80665

# One measurement model, compiled: the scalar functions below are the model; the numpy
# functions further down and every caller (Gymnasium environments, virtual rig, fit,
# Kalman filter) go through them.  The sensor constants travel as a packed vector so a
# compiled loop needs no Params object.

#: Layout of :func:`sensor_array` (the ``[sensors]`` fields a reading needs).
SENSOR_NAMES: tuple[str, ...] = ("accel_radius", "accel_counts_per_g", "accel_x_offset",
                                 "accel_z_offset", "accel_x_sign", "accel_noise",
                                 "encoder_metres_per_count", "accel_x_gain_ratio")
(SA_RADIUS, SA_COUNTS_PER_G, SA_X_OFFSET, SA_Z_OFFSET, SA_X_SIGN, SA_NOISE,
 SA_METRES_PER_COUNT, SA_X_GAIN_RATIO) = range(len(SENSOR_NAMES))


def sensor_array(params: Params) -> np.ndarray:
    """The ``[sensors]`` section packed for the compiled readings, shape (len(SENSOR_NAMES),)."""
    return np.array([getattr(params.sensors, n) for n in SENSOR_NAMES], dtype=np.float64)


@nb.njit(cache=True, error_model="numpy")
def specific_force(theta, theta_dot, theta_ddot, x_ddot, d, g):
    """(f_u, f_w) [m/s^2] at distance d [m] from the pivot along the rod (MODEL.md)."""
    s, c = math.sin(theta), math.cos(theta)
    return (-d * theta_dot * theta_dot - g * c + x_ddot * s,
            d * theta_ddot + g * s + x_ddot * c)


@nb.njit(cache=True, error_model="numpy")
def accelerometer_reading(theta, theta_dot, theta_ddot, x_ddot, g, sa, noise_x, noise_z, quantize):
    """One (x_counts, z_counts) sample of the MMA8452Q, clipped to its 12-bit range (+/-2 g).

    g [m/s^2] the world's gravity; sa the packed sensor constants (:func:`sensor_array`);
    noise_x, noise_z standard-normal draws (scaled here by ``accel_noise``; pass 0 for a
    noise-free reading); quantize: round to whole counts (False keeps the reading
    continuous, for fits and filters; it is clipped either way).
    """
    f_u, f_w = specific_force(theta, theta_dot, theta_ddot, x_ddot, sa[SA_RADIUS], g)
    scale = sa[SA_COUNTS_PER_G] / STANDARD_G
    ax = sa[SA_X_SIGN] * sa[SA_X_GAIN_RATIO] * f_w * scale + sa[SA_X_OFFSET] + sa[SA_NOISE] * noise_x
    az = -f_u * scale + sa[SA_Z_OFFSET] + sa[SA_NOISE] * noise_z
    if quantize:
        ax, az = np.rint(ax), np.rint(az)
    return min(max(ax, COUNT_MIN), COUNT_MAX), min(max(az, COUNT_MIN), COUNT_MAX)


@nb.njit(cache=True, error_model="numpy")
def counts_of_state(x, x_dot, theta, theta_dot, current, u, p, sa, noise_x, noise_z, quantize):
    """(x_counts, z_counts) of the accelerometer showing the state (x, x_dot, theta,
    theta_dot, current) under engine command u: the motor current, the contact modes and
    the accelerations of the core there, through :func:`accelerometer_reading`.

    The one "state -> contact modes -> accelerations -> counts" of the package: the
    device's plant, the controllers' loop and the environments' kernels read through it
    (each passing the state ``accel_delay`` before the sample).  p the packed parameters,
    sa the packed sensor constants; noise_* standard-normal draws.
    """
    cur = dynamics.motor_current(x_dot, current, u, p)
    sx, sth = dynamics.friction_modes(x, x_dot, theta, theta_dot, cur, p)
    xdd, thdd = dynamics.accelerations(x_dot, theta, theta_dot, cur, p, sx, sth)
    return accelerometer_reading(theta, theta_dot, thdd, xdd, p[P_G], sa, noise_x, noise_z, quantize)


@nb.njit(cache=True, error_model="numpy")
def reading_angle(ax, az, sa):
    """The angle the accelerometer shows [rad]: atan2 of the calibrated axes (offsets
    removed, x sign and gain ratio undone).  The true angle only when the rod is at rest."""
    return math.atan2(sa[SA_X_SIGN] * (ax - sa[SA_X_OFFSET]) / sa[SA_X_GAIN_RATIO], az - sa[SA_Z_OFFSET])


@nb.njit(cache=True, error_model="numpy")
def reading_angle_x(ax, sa, g):
    """The angle the tangential axis alone shows [rad] (a log without the z axis): the
    arcsine of the calibrated x count over 1 g.  Valid for |theta| < 90 degrees (the
    arcsine cannot tell theta from pi - theta); nan where the count exceeds 1 g."""
    one_g = sa[SA_COUNTS_PER_G] * sa[SA_X_GAIN_RATIO] * g / STANDARD_G
    q = sa[SA_X_SIGN] * (ax - sa[SA_X_OFFSET]) / one_g
    if q > 1.0 or q < -1.0:
        return math.nan
    return math.asin(q)


@nb.njit(cache=True, error_model="numpy")
def predicted_angle(theta, theta_dot, theta_ddot, x_ddot, g, sa):
    """(angle the noise-free, clipped reading shows [rad], whether an axis is clipped)."""
    ax, az = accelerometer_reading(theta, theta_dot, theta_ddot, x_ddot, g, sa, 0.0, 0.0, False)
    sat = ax <= COUNT_MIN or ax >= COUNT_MAX or az <= COUNT_MIN or az >= COUNT_MAX
    return reading_angle(ax, az, sa), sat


@nb.njit(cache=True, error_model="numpy")
def encoder_reading(x, sa):
    """Encoder count for cart position x [m] (offset 0; counts grow towards -x)."""
    return -np.rint(x / sa[SA_METRES_PER_COUNT])


@nb.njit(cache=True)
def _readings(theta, theta_dot, theta_ddot, x_ddot, g, sa, nx, nz, quantize, out):
    for k in range(theta.shape[0]):
        out[0, k], out[1, k] = accelerometer_reading(theta[k], theta_dot[k], theta_ddot[k], x_ddot[k], g, sa,
                                                     nx[k], nz[k], quantize)


@nb.njit(cache=True)
def _angles(ax, az, sa, out):
    for k in range(ax.shape[0]):
        out[k] = reading_angle(ax[k], az[k], sa)


@nb.njit(cache=True)
def angles_along(states, u, p, sa, out, x_only=False):
    """The angle the accelerometer shows along a trajectory, noise-free and continuous.

    states (n, N_STATE), u (n,) the command applied from each row on, p the packed
    parameters; out (n,) [rad].  The accelerations come from the core
    (:func:`pendulum_twin.physics.dynamics.outputs`), so the reading includes the cart's
    acceleration while driving and braking, the rod's angular acceleration, the
    centripetal term and the clipping at +/-2 g.  ``x_only``: the angle the x axis alone
    shows (:func:`reading_angle_x`), as a log without the z axis records it.
    """
    derived = np.empty((states.shape[0], 6))
    dynamics.outputs(states, u, p, derived)
    g = p[P_G]
    for k in range(states.shape[0]):
        if x_only:
            ax, _ = accelerometer_reading(states[k, 2], states[k, 3], derived[k, 3], derived[k, 2], g, sa,
                                          0.0, 0.0, False)
            out[k] = reading_angle_x(ax, sa, g)
        else:
            out[k], _ = predicted_angle(states[k, 2], states[k, 3], derived[k, 3], derived[k, 2], g, sa)


# --- numpy front ends (arrays broadcast) ------------------------------------------------

def accelerometer_counts(theta, theta_dot, theta_ddot, x_ddot, params: Params,
                         rng: np.random.Generator | None = None, quantize: bool = True):
    """(x_counts, z_counts) the MMA8452Q reads; noise only if a generator is given."""
    arrs = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (theta, theta_dot, theta_ddot, x_ddot)))
    shape = arrs[0].shape
    flat = [np.ascontiguousarray(a).ravel() for a in arrs]
    n = flat[0].size
    sa = sensor_array(params)
    if rng is not None and params.sensors.accel_noise > 0:
        nx, nz = rng.normal(size=n), rng.normal(size=n)
    else:
        nx = nz = np.zeros(n)
    out = np.empty((2, n))
    _readings(*flat, params.world.g, sa, nx, nz, quantize, out)
    return out[0].reshape(shape), out[1].reshape(shape)


def encoder_counts(x, params: Params, offset: float = 0.0):
    """Encoder count for cart position x [m] (counts grow towards -x, the rig's left)."""
    return -np.rint(np.asarray(x) / params.sensors.encoder_metres_per_count) + offset


def accelerometer_from_states(states, u, params: Params, rng: np.random.Generator | None = None,
                              quantize: bool = False):
    """(x_counts, z_counts) the accelerometer reads along a simulated trajectory.

    states (n, N_STATE), u (n,) the command applied from each row on; the accelerations
    come from the compiled core.  Noise (``accel_noise``) only if a generator is given;
    ``quantize=False`` keeps the counts continuous.
    """
    states = np.ascontiguousarray(states, dtype=np.float64)
    derived = np.empty((states.shape[0], 6))
    dynamics.outputs(states, np.ascontiguousarray(u, dtype=np.float64), params.to_array(), derived)
    return accelerometer_counts(states[:, 2], states[:, 3], derived[:, 3], derived[:, 2], params, rng, quantize)


@nb.njit(cache=True)
def _angles_x(ax, sa, g, out):
    for k in range(ax.shape[0]):
        out[k] = reading_angle_x(ax[k], sa, g)


def angle_from_x_counts(ax, params: Params):
    """:func:`reading_angle_x` for an array of x counts (nan past 1 g or where ax is nan)."""
    ax = np.asarray(ax, dtype=np.float64)
    out = np.empty(ax.size)
    _angles_x(np.ascontiguousarray(ax).ravel(), sensor_array(params), params.world.g, out)
    return out.reshape(ax.shape)


def angle_from_counts(ax, az, params: Params):
    """The angle the accelerometer shows [rad] for counts ax, az (arrays broadcast):
    :func:`reading_angle`.  The true angle only at rest; during swings and braking compare
    this for measured and simulated readings alike (MODEL.md "Sensors")."""
    ax, az = np.broadcast_arrays(np.asarray(ax, dtype=np.float64), np.asarray(az, dtype=np.float64))
    out = np.empty(ax.size)
    _angles(np.ascontiguousarray(ax).ravel(), np.ascontiguousarray(az).ravel(), sensor_array(params), out)
    return out.reshape(ax.shape)


def delayed_rows(t, delay: float, dt: float, n_steps: int) -> np.ndarray:
    """Rows of a trajectory on a grid of step dt [s] whose state the accelerometer shows at
    sample times t [s] (from the trajectory's start): ``accel_delay`` earlier, clipped to
    [0, n_steps]."""
    return np.clip(np.round((np.asarray(t, dtype=float) - delay) / dt).astype(np.int64), 0, n_steps)

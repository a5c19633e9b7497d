"""Measurement models (forward: state -> what the rig's sensors read), MODEL.md "Sensors".

Specific force at distance d along the rod, on the rod axes u (pivot -> bob) and w
(tangential, increasing theta):

    f_u = -d thd^2 - g cos(theta) + xdd sin(theta)
    f_w =  d thdd  + g sin(theta) + xdd cos(theta)

The rig's z axis reads -f_u, its x axis reads ``accel_x_sign * f_w``.  Counts are
``round(f / g * counts_per_g + offset)``, clipped to the 12-bit range [-2048, 2047].
The encoder counts grow towards -x (the rig's left): ``-round(x / metres_per_count)``.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .params import Params

COUNT_MIN, COUNT_MAX = -2048, 2047


def specific_force(theta, theta_dot, theta_ddot, x_ddot, d: float, g: float):
    """(f_u, f_w) [m/s^2] at distance d [m] from the pivot; arrays broadcast."""
    s, c = np.sin(theta), np.cos(theta)
    f_u = -d * np.square(theta_dot) - g * c + x_ddot * s
    f_w = d * theta_ddot + g * s + x_ddot * c
    return f_u, f_w


def accelerometer_counts(theta, theta_dot, theta_ddot, x_ddot, params: Params,
                         rng: np.random.Generator | None = None, quantize: bool = True):
    """(x_counts, z_counts) the MMA8452Q reads; noise only if a generator is given."""
    sp = params.sensors
    g = params.world.g
    f_u, f_w = specific_force(theta, theta_dot, theta_ddot, x_ddot, sp.accel_radius, g)
    scale = sp.accel_counts_per_g / 9.80665
    ax = sp.accel_x_sign * f_w * scale + sp.accel_x_offset
    az = -f_u * scale + sp.accel_z_offset
    if rng is not None and sp.accel_noise > 0:
        ax = ax + rng.normal(0.0, sp.accel_noise, np.shape(ax))
        az = az + rng.normal(0.0, sp.accel_noise, np.shape(az))
    if quantize:
        ax = np.clip(np.round(ax), COUNT_MIN, COUNT_MAX)
        az = np.clip(np.round(az), COUNT_MIN, COUNT_MAX)
    return ax, az


def encoder_counts(x, params: Params, offset: float = 0.0):
    """Encoder count for cart position x [m] (counts grow towards -x, the rig's left)."""
    return -np.round(np.asarray(x) / params.sensors.encoder_metres_per_count) + offset


# --- compiled form, for per-step callers (the Gymnasium environments) -----------------
# The same measurement model as accelerometer_counts / encoder_counts above, for one
# sample, callable from numba code.  The sensor constants travel as a packed vector so a
# compiled loop needs no Params object.

#: Layout of :func:`sensor_array` (the ``[sensors]`` fields a reading needs).
SENSOR_NAMES: tuple[str, ...] = ("accel_radius", "accel_counts_per_g", "accel_x_offset",
                                 "accel_z_offset", "accel_x_sign", "accel_noise",
                                 "encoder_metres_per_count", "accel_x_gain_ratio")
(SA_RADIUS, SA_COUNTS_PER_G, SA_X_OFFSET, SA_Z_OFFSET, SA_X_SIGN, SA_NOISE,
 SA_METRES_PER_COUNT, SA_X_GAIN_RATIO) = range(len(SENSOR_NAMES))
#: Fields a [sensors] section may lack (the x/z gain ratio comes with the calibration).
_SENSOR_DEFAULTS = {"accel_x_gain_ratio": 1.0}
#: The g that "counts per g" refers to (the accelerometer's unit, not the world's gravity).
STANDARD_G = 9.80665


def sensor_array(params: Params) -> np.ndarray:
    """The ``[sensors]`` section packed for :func:`accelerometer_reading`, shape (8,)."""
    return np.array([getattr(params.sensors, n, _SENSOR_DEFAULTS.get(n)) for n in SENSOR_NAMES],
                    dtype=np.float64)


@nb.njit(cache=True, error_model="numpy")
def accelerometer_reading(theta, theta_dot, theta_ddot, x_ddot, g, sa, noise_x, noise_z, quantize):
    """One (x_counts, z_counts) sample, as :func:`accelerometer_counts`.

    g [m/s^2] the world's gravity; sa the packed sensor constants (:func:`sensor_array`);
    noise_x, noise_z standard-normal draws (scaled here by ``accel_noise``; pass 0 for a
    noise-free reading); quantize: round and clip to the 12-bit range.
    """
    d = sa[SA_RADIUS]
    s, c = math.sin(theta), math.cos(theta)
    f_u = -d * theta_dot * theta_dot - g * c + x_ddot * s
    f_w = d * theta_ddot + g * s + x_ddot * c
    scale = sa[SA_COUNTS_PER_G] / STANDARD_G
    ax = sa[SA_X_SIGN] * sa[SA_X_GAIN_RATIO] * f_w * scale + sa[SA_X_OFFSET] + sa[SA_NOISE] * noise_x
    az = -f_u * scale + sa[SA_Z_OFFSET] + sa[SA_NOISE] * noise_z
    if quantize:
        ax = min(max(np.rint(ax), COUNT_MIN), COUNT_MAX)
        az = min(max(np.rint(az), COUNT_MIN), COUNT_MAX)
    return ax, az


@nb.njit(cache=True, error_model="numpy")
def encoder_reading(x, sa):
    """Encoder count for cart position x [m], as :func:`encoder_counts` (offset 0)."""
    return -np.rint(x / sa[SA_METRES_PER_COUNT])

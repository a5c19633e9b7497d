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
    ax = sp.accel_x_sign * sp.accel_x_gain_ratio * f_w * scale + sp.accel_x_offset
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


def accelerometer_from_states(states, u, params: Params, quantize: bool = False):
    """(x_counts, z_counts) the accelerometer reads along a simulated trajectory.

    states (n, N_STATE), u (n,) the command applied from each row on.  The accelerations
    come from the compiled core (:func:`pendulum_twin.physics.engine.outputs`), so the
    reading includes the cart's acceleration while driving and braking, the rod's angular
    acceleration and the centripetal term; values are clipped at the 12-bit range
    (+/-2 g).  ``quantize=False`` keeps them continuous (for fitting).
    """
    from . import engine
    states = np.ascontiguousarray(states, dtype=np.float64)
    u = np.ascontiguousarray(u, dtype=np.float64)
    out = np.empty((states.shape[0], 6))
    engine.outputs(states, u, params.to_array(), out)
    return counts_from_kinematics(states[:, 2], states[:, 3], out[:, 3], out[:, 2], params, quantize)


def counts_from_kinematics(theta, theta_dot, theta_ddot, x_ddot, params: Params, quantize: bool = False):
    """(x_counts, z_counts) from the rod's kinematics, with per-axis gains and clipping."""
    sp = params.sensors
    f_u, f_w = specific_force(theta, theta_dot, theta_ddot, x_ddot, sp.accel_radius, params.world.g)
    scale = sp.accel_counts_per_g / 9.80665
    ax = sp.accel_x_sign * sp.accel_x_gain_ratio * f_w * scale + sp.accel_x_offset
    az = -f_u * scale + sp.accel_z_offset
    if quantize:
        ax, az = np.round(ax), np.round(az)
    return np.clip(ax, COUNT_MIN, COUNT_MAX), np.clip(az, COUNT_MIN, COUNT_MAX)


def angle_from_counts(ax, az, params: Params):
    """The angle the accelerometer shows [rad]: atan2 of the calibrated axes.

    The true angle only at rest; during swings and braking compare this for measured and
    simulated readings alike (MODEL.md "Sensors").
    """
    sp = params.sensors
    x = sp.accel_x_sign * (np.asarray(ax, dtype=float) - sp.accel_x_offset) / sp.accel_x_gain_ratio
    z = np.asarray(az, dtype=float) - sp.accel_z_offset
    return np.arctan2(x, z)

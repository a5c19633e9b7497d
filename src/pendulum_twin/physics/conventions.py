"""Conventions every part of the twin shares: angles, the upright region, state names.

theta is 0 hanging and pi upright, increasing counter-clockwise seen from the front
(MODEL.md section 1); it is unwrapped in every trajectory.  Code that needs "how far from
upright" or "which swing" uses these, so that there is one convention in the project.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .layout import STATE_NAMES  # noqa: F401  (re-exported: the names of the state vector)


def wrap_angle(angle):
    """Angle(s) [rad] wrapped to [-pi, pi); arrays broadcast, a float for a float.

    ``wrap_angle(theta - pi)`` is the signed distance from upright, ``wrap_angle(theta)``
    from hanging.
    """
    out = (np.asarray(angle, dtype=float) + math.pi) % (2 * math.pi) - math.pi
    return float(out) if out.ndim == 0 else out


def distance_from_upright(theta):
    """|theta - pi| wrapped to [0, pi] [rad]: 0 upright, pi hanging."""
    return np.abs(wrap_angle(np.asarray(theta, dtype=float) - math.pi))


@nb.njit(cache=True)
def wrap_scalar(a):
    """:func:`wrap_angle` of one float, for compiled code."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi

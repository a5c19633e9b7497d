"""Kick rejection: the largest theta_dot kick at upright a balance controller rejects.

A controller is started upright at rest on the centre of the track with
``theta_dot = kick`` and simulated (:func:`pendulum_twin.sim.rollout.simulate`); it
rejects the kick when the run is in the upright box for good
(:func:`pendulum_twin.sim.metrics.upright_for_good`) before ``duration - 2`` s with the
cart never within ``margin`` (default :data:`~pendulum_twin.sim.metrics.STOP_MARGIN`)
of a stop, and, unless a fall is allowed (a swing-up + balance may swing up again),
never :data:`~pendulum_twin.sim.metrics.FALL_ANGLE` from upright.  ``control balance
--disturbance`` and benchmarks/control_search.py report :func:`largest_kick`.
"""

from __future__ import annotations

import math
from typing import Callable

from ..errors import SimulationError
from ..physics.layout import S_TH
from ..physics.params import Params
from ..sim.metrics import FALL_ANGLE, STOP_MARGIN, from_upright, track_clearance, upright_for_good
from ..sim.rollout import simulate

#: The rejected run must be upright for good this long [s] before its end.
SETTLED_BEFORE_END = 2.0


def kick_rejected(params: Params, controller_factory: Callable, kick: float, duration: float, control_dt: float,
                  margin: float = STOP_MARGIN, allow_fall: bool = False) -> bool:
    """True if ``controller_factory()``, started upright with theta_dot = ``kick`` [rad/s],
    is in the upright box for good before ``duration - 2`` s [s] (the controller called
    every ``control_dt`` s), the cart never within ``margin`` [m] of a stop; unless
    ``allow_fall``, never :data:`~pendulum_twin.sim.metrics.FALL_ANGLE` from upright.
    A run that diverges rejects nothing."""
    try:
        tr = simulate(params, [0.0, 0.0, math.pi, kick], controller_factory(), duration=duration, dt=1e-3,
                      control_dt=control_dt)
    except SimulationError:
        return False
    t_in, _ = upright_for_good(tr.t, tr.states)
    fell = from_upright(tr.states[:, S_TH]).max() >= FALL_ANGLE
    return bool(math.isfinite(t_in) and t_in < duration - SETTLED_BEFORE_END and (allow_fall or not fell)
                and track_clearance(tr.states, params) > margin)


def largest_kick(params: Params, controller_factory: Callable, control_dt: float, duration: float = 8.0,
                 margin: float = STOP_MARGIN, hi: float = 20.0, tol: float = 0.02, allow_fall: bool = False) -> float:
    """Largest initial theta_dot [rad/s] at upright the controller rejects, both signs
    (:func:`kick_rejected`; bisection between 0 and ``hi`` to ``tol`` [rad/s], assuming
    rejection is monotone in the kick, which the docs check by a scan); ``hi`` if even
    that is rejected."""
    def ok(k):
        return all(kick_rejected(params, controller_factory, s * k, duration, control_dt, margin, allow_fall)
                   for s in (1.0, -1.0))
    lo = 0.0
    if ok(hi):
        return hi
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo

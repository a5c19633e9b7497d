"""The compiled core of a sweep: N rigs through one open-loop command sequence, the
metrics taken on the fly (nothing is recorded, so a chunk of 10^5 runs needs no more
memory than its parameter array).

Metrics of each run, checked after every physics step (the state at ``t = k dt``):

* ``time_to_upright`` [s]: the first time the pendulum is in the upright box of
  :mod:`pendulum_twin.control.search` (``|wrap_angle(theta - pi)| < UPRIGHT_ANGLE`` and
  ``|theta_dot| < UPRIGHT_RATE``); inf if never (nan if the run turned non-finite);
* ``max_abs_x`` [m]: the largest ``|x|``;
* ``hit_stop``: the cart reached an end stop (``|x| >= track.half_length``, the stop
  holds it there, :mod:`pendulum_twin.physics.contact`);
* ``final_energy`` [J]: the energy at the end (MODEL.md; ``-m g l`` hanging at rest);
* ``held``: the state is still in the upright box at the end (controllers).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from ..integrate.fixed_step import step_c
from ..physics.conventions import wrap_scalar
from ..physics.equations import constants, energy_c
from ..physics.layout import P_XMAX

#: Columns of :func:`open_loop_metrics`' output, in order.
KERNEL_COLUMNS: tuple[str, ...] = ("time_to_upright", "max_abs_x", "hit_stop", "final_energy", "held")


@nb.njit(cache=True, parallel=True, error_model="numpy")
def open_loop_metrics(p, s0, u, dt, method, upright_angle, upright_rate, out):
    """Run N rigs through one command sequence and score them.

    p (N, N_PARAMS) parameter arrays; s0 (N_STATE,) the initial state of every rig;
    u (n_steps,) the command [V] of each physics step (shared); dt [s]; method code;
    upright_angle [rad], upright_rate [rad/s]: the upright box; out (N, 5) float64,
    written with :data:`KERNEL_COLUMNS` per rig.
    """
    n_steps = u.shape[0]
    for r in nb.prange(p.shape[0]):
        c = constants(p[r])
        xmax = p[r, P_XMAX]
        x, xd, th, thd, i = s0[0], s0[1], s0[2], s0[3], s0[4]
        t_up = math.inf
        max_x = abs(x)
        bad = False
        inside = abs(wrap_scalar(th - math.pi)) < upright_angle and abs(thd) < upright_rate
        if inside:
            t_up = 0.0
        for k in range(n_steps):
            x, xd, th, thd, i = step_c(x, xd, th, thd, i, u[k], c, dt, method)
            if not (math.isfinite(x) and math.isfinite(xd) and math.isfinite(th) and math.isfinite(thd)):
                bad = True
                break
            ax = abs(x)
            if ax > max_x:
                max_x = ax
            inside = abs(wrap_scalar(th - math.pi)) < upright_angle and abs(thd) < upright_rate
            if inside and t_up == math.inf:
                t_up = (k + 1) * dt
        if bad:
            for j in range(out.shape[1]):
                out[r, j] = math.nan
            continue
        out[r, 0] = t_up
        out[r, 1] = max_x
        out[r, 2] = 1.0 if max_x >= xmax * (1.0 - 1e-12) else 0.0
        out[r, 3] = energy_c(xd, th, thd, c)
        out[r, 4] = 1.0 if inside else 0.0


def run_open_loop(p: np.ndarray, s0: np.ndarray, u: np.ndarray, dt: float, method: int,
                  upright_angle: float, upright_rate: float) -> np.ndarray:
    """:func:`open_loop_metrics` on fresh arrays: p (N, N_PARAMS), s0 (N_STATE,), u
    (n_steps,) -> (N, 5) float64 with :data:`KERNEL_COLUMNS`."""
    p = np.ascontiguousarray(p, dtype=np.float64)
    out = np.empty((p.shape[0], len(KERNEL_COLUMNS)))
    open_loop_metrics(p, np.ascontiguousarray(s0, dtype=np.float64), np.ascontiguousarray(u, dtype=np.float64),
                      float(dt), int(method), float(upright_angle), float(upright_rate), out)
    return out

"""One chunk of a sweep: runs ``start`` to ``stop - 1`` of a :class:`~.spec.Spec` -> columns.

Open-loop inputs (keys, actions, voltages, a sequence) run as one compiled batch
(:func:`.kernel.run_open_loop`, on the blocks and threads of :mod:`pendulum_twin.integrate`);
a controller runs each rig through :func:`pendulum_twin.control.base.run` (sampled as the
firmware samples), scored the same way on its trajectory (:mod:`pendulum_twin.sim.metrics`).

``success``: open loop, the upright box was reached; with a controller, it was reached
and the pendulum is still in it at the end (held).
"""

from __future__ import annotations

import math

import numpy as np

from ..integrate.fixed_step import METHODS
from ..sim.metrics import STOP_REL, UPRIGHT_ANGLE, UPRIGHT_RATE, first_time, hit_stop, upright_box
from .kernel import KERNEL_COLUMNS, run_open_loop
from .spec import Spec

#: dtype of each metric column.
DTYPES = {"run": np.int64, "success": np.bool_, "hit_stop": np.bool_, "time_to_upright": np.float64,
          "max_abs_x": np.float64, "final_energy": np.float64}


def _controller_metrics(spec: Spec, p: np.ndarray, values: dict) -> np.ndarray:
    from ..control.base import run as run_controller
    from ..control.catalog import make_controller
    from ..errors import SimulationError
    from ..physics.equations import constants, energy_c
    from ..physics.layout import P_XMAX, S_TH, S_THD, S_X, S_XD

    out = np.full((p.shape[0], len(KERNEL_COLUMNS)), math.nan)
    names = list(values)
    for r in range(p.shape[0]):
        params = spec.base.replace({n: float(values[n][r]) for n in names}) if names else spec.base
        try:
            tr = run_controller(make_controller(spec.controller, params), params, spec.x0, duration=spec.duration,
                                dt=spec.dt, sample_period=spec.control_period, idle=spec.idle)
        except SimulationError:
            continue
        s = tr.states
        inside = upright_box(s)
        max_x = float(np.abs(s[:, S_X]).max())
        c = constants(p[r])
        out[r] = (first_time(tr.t, inside), max_x,
                  float(hit_stop(max_x, p[r, P_XMAX])),
                  energy_c(s[-1, S_XD], s[-1, S_TH], s[-1, S_THD], c), float(inside[-1]))
    return out


def _recording_metrics(spec: Spec, values: dict, n: int) -> dict[str, np.ndarray]:
    """angle rms [rad], max |x| of the prediction [m], stop reached, per run: the recording
    replayed with each run's parameters (:func:`pendulum_twin.identify.replay.replay`)."""
    from ..identify.replay import replay

    rms, max_x, hit = np.full(n, math.nan), np.full(n, math.nan), np.zeros(n, dtype=bool)
    names = list(values)
    for r in range(n):
        params = spec.base.replace({nm: float(values[nm][r]) for nm in names}) if names else spec.base
        res = replay(params, spec.recording)
        rms[r] = res.angle_rms
        x = res.x_pred[np.isfinite(res.x_pred)]
        if x.size:
            max_x[r] = float(np.abs(x).max())
            hit[r] = hit_stop(max_x[r], params.track.half_length)
    return {"angle_rms": rms, "max_abs_x": max_x, "hit_stop": hit}


def compute_chunk(spec: Spec, start: int, stop: int) -> dict[str, np.ndarray]:
    """The rows of runs ``start`` to ``stop - 1``: column name -> array (stop - start,),
    the columns of ``spec.columns``."""
    values = spec.values(start, stop)
    n = stop - start
    cols = {"run": np.arange(start, stop, dtype=np.int64)}
    cols.update(values)
    if spec.recording is not None:
        metrics = _recording_metrics(spec, values, n)
        cols.update({name: metrics[name] for name in spec.metrics})
        return cols
    p = spec.param_arrays(values, n)
    if spec.controller is None:
        m = run_open_loop(p, spec.x0, spec.u, spec.dt, METHODS[spec.method], UPRIGHT_ANGLE, UPRIGHT_RATE,
                          STOP_REL, num_threads=_batch_threads())
    else:
        m = _controller_metrics(spec, p, values)
    k = {name: j for j, name in enumerate(KERNEL_COLUMNS)}
    t_up = m[:, k["time_to_upright"]]
    reached = np.isfinite(t_up)
    if spec.controller is not None:
        reached &= m[:, k["held"]] == 1.0
    metrics = {
        "success": reached,
        "time_to_upright": t_up,
        "max_abs_x": m[:, k["max_abs_x"]],
        "hit_stop": m[:, k["hit_stop"]] == 1.0,
        "final_energy": m[:, k["final_energy"]],
    }
    cols.update({name: metrics[name] for name in spec.metrics})
    return cols


def _batch_threads() -> int | None:
    """The compiled batch's thread count: a Dask worker's threads (a worker of one thread
    must not run its batch on every core beside its neighbours), at most the cores this
    process may use; None (every core, integrate/parallel.py's default) outside a worker."""
    from ..integrate.parallel import cores
    threads = _worker_threads()
    return None if not threads else max(1, min(int(threads), cores()))


def _worker_threads() -> int | None:
    """The thread count of the Dask worker this runs on, or None outside a worker."""
    try:
        from distributed import get_worker
        w = get_worker()
    except (ImportError, ValueError):
        return None
    state = getattr(w, "state", None)
    return getattr(state, "nthreads", None) or getattr(w, "nthreads", None)

"""The stages of the fit: the multi-start screen, the staged least-squares runs, the
initial states.

:func:`_staged` is the driver :func:`pendulum_twin.identify.fit.fit` calls: the starting
points screened on the drive alone (:func:`_screen_starts`), then the first seconds of
every recording, longer, all of it, each stage (:func:`_run_stage`: one
``scipy.optimize.least_squares`` run on a :class:`~pendulum_twin.identify.problem.Problem`,
trust-region reflective, soft-L1 loss so the odd vibration sample does not pull) from the
last, each recording's initial state estimated afresh (:func:`estimate_initial_state`)
before the first and the last.  :func:`_scan_delay` then picks the sensor's delay and
:func:`_add_session_factors` gives pulse recordings their session factors.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math

import numpy as np
from scipy.optimize import least_squares

from ..data.experiment import Experiment, head
from ..errors import ParameterError
from ..physics.params import Params
from ..progress import NO_BAR
from .free import needs_pulses
from .problem import DRIFT_NAMES, Problem, _side_by_side

#: Relative tolerance on the cost and the step of the global fit.  The drive's three
#: parameters lie along a curved valley (k and cart.mass trade off until the stop time
#: tells them apart); at 1e-6 the solver stopped halfway along it.
TOL = 1e-9

#: The same for a fit of the pendulum alone (no drive name free): a swing's cost has no
#: such valley; below 1e-6 the solver spent its evaluations on steps that change nothing.
PENDULUM_TOL = 1e-6
#: The last stage (the initial states estimated afresh under the fitted values) is skipped
#: when the fresh states do not lower the cost of the stage before (over every sample too)
#: by more than this fraction and that stage converged: it would start where that stage
#: stopped and end there (one that ran out of evaluations goes on from where it stopped).  With PENDULUM_TOL, a
#: single swing's fit simulates 1.2-3.3x fewer rigs and its values move by at most 0.07
#: of their sigmas (``python benchmarks/fit_start.py --stopping``).
FRESH_GAIN = 1e-3

#: The most evaluations each starting point gets in :func:`_screen_starts`: enough to rank
#: them, and the first stage goes on from the winner.  On shared/data/rig and on the
#: synthetic drives of tests/test_fit_robust.py the same start wins as after 25 (the
#: stages' budget), and the fitted values move by at most 3 % of a sigma; 25 each made the
#: screening a third of the whole fit's work.
SCREEN_NFEV = 8

#: Sensor latencies tried [s] (the reading is a few ms older than its time stamp: it shows
#: in the first sample after a pulse, which still sees the drive's acceleration).
DELAY_SCAN = (0.0, 0.002, 0.004, 0.006, 0.008, 0.010)


@contextlib.contextmanager
def _step(bar, label: str):
    """One step of the bar: ``label`` shown while it runs, counted when it ends."""
    bar.set_postfix_str(label, refresh=True)
    yield
    bar.update(1)


def estimate_initial_state(exp: Experiment, params: Params, max_nfev: int = 30,
                           window: float | None = 3.0) -> tuple[np.ndarray, float]:
    """The recording's initial-state unknowns (and sensor zero) for fixed parameters.

    A least-squares fit of only the local parameters (see :mod:`.experiment`), started
    from a few initial rates (the measured one scaled by 0.7, 1 and 1.3) for a release by
    hand, where a wrong start can end in a neighbouring swing; on a recording longer than
    twice ``window`` seconds, those starts on its first ``window`` seconds, then the whole
    recording from the best of them alone.  Returns (local values, cost).
    """
    starts = [exp.local_init]
    if window is not None and exp.t[-1] - exp.t[0] > 2 * window:
        # first the start alone (a model that drifts in phase later on must not pull the
        # initial state to a neighbouring swing), then the whole recording from there: the
        # rates were tried on the window (from the raw guess, the whole recording's solves
        # ended in the window's minimum, within 0.2 % of its cost, or a costlier one on
        # the swings of shared/data/rig and synthetic releases, and took two thirds of
        # the time)
        local, _ = estimate_initial_state(head(exp, window), params, max_nfev, window=None)
        starts = [local]
    elif "theta_dot0" in exp.local_names:
        i = exp.local_names.index("theta_dot0")
        for f in (0.7, 1.3):
            z = exp.local_init.copy()
            z[i] *= f
            starts.append(z)

    def solve(init):
        problem = Problem([exp], params, ())
        problem.locals = [init.copy()]
        sol = least_squares(problem.residuals, problem.x0(), jac=problem.jacobian, loss="soft_l1",
                            f_scale=3.0, x_scale="jac", max_nfev=max_nfev, xtol=1e-6, ftol=1e-6)
        return problem.unpack(sol.x)[1][0], float(sol.cost)

    return min(_side_by_side(solve, starts), key=lambda fit: fit[1])  # the first of equal costs


def _initial_states(exps, inits, params: Params, max_nfev: int) -> list[np.ndarray]:
    """:func:`estimate_initial_state` of every experiment from ``inits`` (its locals'
    starting values) under ``params``, side by side."""
    return _side_by_side(lambda pair: estimate_initial_state(dataclasses.replace(pair[0], local_init=pair[1].copy()),
                                                             params, max_nfev=max_nfev)[0], zip(exps, inits))


def _run_stage(exps, stage, current, free, max_nfev, bar, label="stage"):
    """One least-squares run over ``exps`` (their first ``stage`` seconds; None: all of
    it) from ``current``; returns (solution, problem, fitted Params or None when not
    physical, the locals per experiment)."""
    sub = [head(e, stage) if stage else e for e in exps]
    problem = Problem(sub, current, free)
    problem.progress, problem.label = bar, label
    z0 = problem.x0()
    lo, hi = problem.bounds()
    z0 = np.clip(z0, lo + 1e-12, hi - 1e-12)
    tol = TOL if any(needs_pulses(n) for n in free) else PENDULUM_TOL
    with _step(bar, label):
        sol = least_squares(problem.residuals, z0, jac=problem.jacobian, bounds=(lo, hi),
                            loss="soft_l1", f_scale=3.0, x_scale="jac", max_nfev=max_nfev,
                            xtol=tol, ftol=tol)
    problem.progress = NO_BAR  # what is evaluated after (the delay scan) is another step
    g, locs = problem.unpack(sol.x)
    try:
        params = problem.params_of(g)
    except ParameterError:
        params = None
    return sol, problem, params, locs


def _screen_starts(exps, init0, starts, free, stage, max_nfev, bar):
    """Fit the drive alone (with the initial states) from every starting point, on the
    first stage of the pulse recordings; returns
    ([(label, cost, evaluations)], the cheapest start's label, its values with the drive
    so fitted).  A start whose drive makes the cart stick keeps its cost (nothing moves,
    nothing changes): another start wins."""
    drive = tuple(n for n in free if needs_pulses(n))
    idx = [j for j, e in enumerate(exps) if e.rec.pulses]
    if not drive or not idx:
        drive, idx = tuple(free), list(range(len(exps)))
    tried, best = [], None
    for label, p0 in starts:
        # the initial states from their measured guesses, fitted with the drive (a pulse
        # recording starts at rest: the rod's angle and the sensor's zero)
        sub = [dataclasses.replace(exps[j], local_init=init0[j].copy()) for j in idx]
        sol, problem, params, _ = _run_stage(sub, stage, p0, drive, max_nfev, bar, f"start '{label}'")
        cost = float(sol.cost) if params is not None and np.isfinite(sol.cost) else math.inf
        tried.append((label, cost, problem.n_eval))
        if best is None or cost < best[0]:
            best = (cost, label, params if params is not None else p0)
    return tried, best[1], best[2]


def _staged(exps, init0, starts, free, passes, max_nfev, bar):
    """The stages of :func:`~.fit.fit` (``passes``: seconds of each recording per stage, the
    last None: all of it, with the initial states estimated afresh before it; skipped
    when those do not lower the cost, :func:`_fresh_states_help`, and the stage before
    converged), after the starts are screened; returns (the last stage's solution, its problem with
    ``n_eval`` counting every stage's rigs, [(start, cost)], the start kept)."""
    # staged: the first seconds of every recording, then longer, then all of it, each
    # stage starting from the last (an oscillation fitted over its whole length at once
    # is easily caught in a neighbouring minimum, off by a swing); and a last pass over
    # everything with each recording's initial state estimated afresh (from its measured
    # guess) under the fitted parameters: the states estimated under the starting values
    # can hold the solver in a neighbouring minimum (a drive started 20-50 % off stops
    # there at twice the cost).  With several starting points, the drive alone is first
    # fitted from each (:func:`_screen_starts`) and the cheapest goes through the stages.
    n_eval = 0
    tried, chosen, current = [], starts[0][0], starts[0][1]
    if len(starts) > 1:
        tried, chosen, current = _screen_starts(exps, init0, starts, free, passes[0], min(max_nfev, SCREEN_NFEV), bar)
        n_eval += sum(n for *_, n in tried)
        tried = [(label, c) for label, c, _ in tried]
    for n_pass, stage in enumerate(passes):
        last = n_pass == len(passes) - 1
        if n_pass == 0 or last:
            # every recording's initial state from its measured guess, fitted under the
            # values so far (the starting ones; then the fitted ones)
            with _step(bar, "initial states"):
                fresh = _initial_states(exps, init0, current, max_nfev=15)
            if last and n_pass and stage is None and passes[n_pass - 1] is None:
                n_eval += len(exps)
                if not _fresh_states_help(problem, sol, fresh):
                    if sol.status != 0:  # it converged: the last stage would start and end there
                        bar.update(1)
                        break
                    fresh = [e.local_init for e in exps]  # it ran out: go on from where it stopped
            for e, local in zip(exps, fresh):
                e.local_init = local
        label = f"stage {n_pass + 1}/{len(passes)} ({'all' if stage is None else f'first {stage:g} s'})"
        sol, problem, params, locs = _run_stage(exps, stage, current, free, max_nfev, bar, label)
        n_eval += problem.n_eval
        if params is None:
            break
        current = params
        for e, loc in zip(exps, locs):
            e.local_init = loc.copy()
    problem.n_eval = n_eval
    return sol, problem, tried, chosen


def _fresh_states_help(problem: Problem, sol, fresh) -> bool:
    """Whether the initial states ``fresh`` (one local vector per experiment of
    ``problem``) lower the cost of the solution ``sol`` of ``problem`` (the stage over
    every sample) by more than :data:`FRESH_GAIN` of it, the globals kept."""
    z = np.array(sol.x, dtype=float)
    for j, sl in enumerate(problem.local_slices):
        z[sl] = fresh[j] / problem._lscale(j)
    r = problem.residuals(z)
    cost = 0.5 * 9.0 * float(np.sum(2.0 * (np.sqrt(1.0 + (r / 3.0) ** 2) - 1.0)))  # soft_l1, f_scale 3
    return cost < (1.0 - FRESH_GAIN) * float(sol.cost)


def _add_session_factors(exps, free) -> None:
    """Give every pulse cluster a drive and a friction factor (local unknowns started at 1,
    one pair per cluster: a recording is one session), when the drive is fitted and two
    or more recordings have pulses."""
    pulses = [e for e in exps if e.kind == "pulses"]
    if len({e.rec.name for e in pulses}) < 2 or not any(n in free for n in ("motor.k", "cart.dry")):
        return
    for e in pulses:
        if DRIFT_NAMES[0] not in e.local_names:
            e.local_names = tuple(e.local_names) + DRIFT_NAMES
            e.local_init = np.concatenate([e.local_init, [1.0, 1.0]])


def _scan_delay(problem: Problem, z, free) -> str:
    """Pick sensors.accel_delay from DELAY_SCAN by the fit's cost (recordings with pulses only).

    The delay moves readings between grid points, so it is scanned, not differentiated;
    the other parameters and the initial states stay at the fit's values.
    """
    if "sensors.accel_delay" in free or not any(e.rec.pulses for e in problem.exps):
        return ""
    costs = []
    base = problem.base
    for d in DELAY_SCAN:
        problem.base = base.replace({"sensors.accel_delay": d})
        r = problem.residuals(z)
        costs.append(float(np.sum(2 * (np.sqrt(1 + (r / 3.0) ** 2) - 1)) * 9.0 / 2))
    k = int(np.argmin(costs))
    problem.base = base.replace({"sensors.accel_delay": DELAY_SCAN[k]})
    return (f"sensors.accel_delay = {1e3 * DELAY_SCAN[k]:.0f} ms, scanned over "
            + ", ".join(f"{1e3 * d:.0f}" for d in DELAY_SCAN) + " ms (cost " + ", ".join(f"{c:.4g}" for c in costs) + ")")

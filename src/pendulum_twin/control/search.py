"""Open-loop swing-up with the rig's discrete pulses: sequence search on the batched engine.

A *sequence* is a list of ``(start [s], signed pulse length [ms])`` pulses, each a full
supply pulse followed by braking, exactly what the firmware does for a key press
(:func:`pendulum_twin.sim.schedule.from_pulses`).  Two encodings of the search space:

* ``"presses"`` (Lab 1): at most ``max_presses`` key presses at free times.  Genome
  ``[gap_1, level_1, gap_2, level_2, ...]``: ``gap_j`` [s] is the time from press j-1
  (or t = 0) to press j, ``level_j`` in [-4.5, 4.5] rounds to a signed pulse of
  ``50 * level`` ms (0: no press, so "at most").  A press that arrives while a pulse is
  still driving waits for its end, as on the rig.
* ``"actions"`` (Lab 4): one of the 9 Lab actions every ``action_period`` (0.2 s); the
  genome is one level per slot (the signed level, not the Lab's index, so that
  neighbouring values are neighbouring pulses; the mapping to the index is one-to-one).

Press times are put on the command grid ``grid`` (5 ms, Lab 4's dt), so a sequence
replays exactly through :func:`pendulum_twin.sim.rollout.simulate` at any physics step
that divides it.  A whole population (times the robustness parameter sets) is one call
of the compiled batched engine (:func:`pendulum_twin.sim.rollout.simulate_batch`).

Objective (minimised): the first time the pendulum is in the *upright box* of
:mod:`pendulum_twin.sim.metrics` (``|wrap_angle(theta - pi)| < UPRIGHT_ANGLE = 0.1 rad`` and
``|theta_dot| < UPRIGHT_RATE = 1 rad/s``); a sequence that never gets there scores
``horizon + min_t d(t)`` with ``d`` :func:`~pendulum_twin.sim.metrics.box_distance`
(``max(|wrap_angle(theta - pi)| / 0.1, |theta_dot| / 1)``, >= 1 outside the box), so near
misses rank above far misses.
A cart that comes within ``track_margin`` of an end stop before reaching upright is
penalised (1 s per cm) and does not count as a success: the rig must not hit its stops.

Search methods, all with the same evaluation budget and deterministic for a seed:
:func:`genetic` (the Lab's genetic algorithm: tournament selection, one-point crossover,
mutation, elitism; ``fitness="lab"`` scores max |theta| and stops at pi as the Lab's
code), :func:`cross_entropy` (Gaussian cross-entropy method) and
:func:`differential_evolution` (scipy's, vectorised: one batch per generation).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..checks import positive
from ..device.commands import ACTION_PULSES, key_for_pulse
from ..errors import ParameterError, ScheduleError
from ..physics.layout import P_XMAX, S_TH, S_X
from ..physics.params import Params, stack
from ..progress import progress_bar
from ..sim.metrics import box_distance
from ..sim.rollout import simulate_batch
from ..sim.schedule import from_pulses

#: Pulse lengths are multiples of this [ms] (the rig's keys and the Lab's actions).
PULSE_UNIT_MS = 50
#: Largest |level| (4 * 50 ms = 200 ms, the longest key).
MAX_LEVEL = 4
#: Cost of coming within the track margin of a stop [s per metre of intrusion].
STOP_PENALTY = 100.0


@dataclass
class PulseProblem:
    """A pulse-sequence search problem.

    Parameters
    ----------
    params : nominal parameter set (its ``track.half_length`` sets the stops).
    encoding : ``"presses"`` or ``"actions"``.
    max_presses : presses in the genome (``"presses"``).
    horizon : simulated time per candidate [s]; upright later than this is a failure.
    action_period : seconds between Lab actions (``"actions"``).
    max_gap : largest time between two presses [s] (``"presses"``).
    grid : command period [s]: press times are rounded to it, states are checked on it.
    dt : physics step [s] (must divide ``grid``).
    track_margin : distance to keep from the end stops [m].
    param_sets : (K, N_PARAMS) parameter arrays every candidate is run on (the cost is
        the mean over them); default the nominal set alone.
    """

    params: Params
    encoding: str = "presses"
    max_presses: int = 10
    horizon: float = 4.0
    action_period: float = 0.2
    max_gap: float = 1.0
    grid: float = 0.005
    dt: float = 1e-3
    track_margin: float = 0.02
    param_sets: np.ndarray | None = None
    evaluations: int = field(default=0, init=False)

    def __post_init__(self) -> None:
        if self.encoding not in ("presses", "actions"):
            raise ScheduleError(f"encoding '{self.encoding}' is not one of presses, actions")
        if self.encoding == "presses" and not (isinstance(self.max_presses, (int, np.integer)) and self.max_presses >= 1):
            raise ScheduleError(f"max_presses = {self.max_presses!r}: expected an integer >= 1")
        for name in ("horizon", "action_period", "max_gap", "grid", "dt"):
            positive(name, getattr(self, name), unit="s", error=ScheduleError)
        self.substeps = int(round(self.grid / self.dt))
        if self.substeps < 1 or abs(self.substeps * self.dt - self.grid) > 1e-9:
            raise ScheduleError(f"dt = {self.dt} s must divide the command grid {self.grid} s")
        if (PULSE_UNIT_MS / 1000) / self.grid % 1 > 1e-9 and abs((PULSE_UNIT_MS / 1000) / self.grid % 1 - 1) > 1e-9:
            raise ScheduleError(f"grid = {self.grid} s must divide the {PULSE_UNIT_MS} ms pulse unit")
        self.n_cmd = int(round(self.horizon / self.grid))
        if self.param_sets is None:
            self.param_sets = stack(self.params)
        self.param_sets = np.ascontiguousarray(stack(self.param_sets))
        if self.track_margin < 0 or self.track_margin >= self.params.track.half_length:
            raise ParameterError(f"track_margin = {self.track_margin} m must be in [0, track.half_length = "
                                 f"{self.params.track.half_length} m)")
        if self.encoding == "presses":
            lo = np.tile([0.0, -MAX_LEVEL - 0.5], self.max_presses)
            hi = np.tile([self.max_gap, MAX_LEVEL + 0.5], self.max_presses)
        else:
            n = int(math.ceil(self.horizon / self.action_period - 1e-9))
            lo, hi = np.full(n, -MAX_LEVEL - 0.5), np.full(n, MAX_LEVEL + 0.5)
        # just inside the upper bound so that rounding never gives MAX_LEVEL + 1
        self.lower, self.upper = lo, hi - 1e-9 * (hi - lo)

    @property
    def dim(self) -> int:
        return self.lower.size

    @property
    def integer_genes(self) -> np.ndarray:
        """Boolean mask of the genes that are pulse levels."""
        mask = np.ones(self.dim, dtype=bool)
        if self.encoding == "presses":
            mask[0::2] = False
        return mask

    # -- decoding ------------------------------------------------------------------
    def pulses_arrays(self, genomes: np.ndarray):
        """Decode genomes (S, dim) -> start grid index (S, P), length in grid steps (S, P),
        sign (S, P) of every pulse as it is driven (after queueing; sign 0: no pulse)."""
        z = np.atleast_2d(np.asarray(genomes, dtype=float))
        if z.shape[1] != self.dim:
            raise ScheduleError(f"genomes have {z.shape[1]} genes; this problem has {self.dim}")
        z = np.clip(z, self.lower, self.upper)
        unit = int(round(PULSE_UNIT_MS / 1000 / self.grid))
        if self.encoding == "presses":
            press = np.rint(np.cumsum(z[:, 0::2], axis=1) / self.grid).astype(np.int64)
            level = np.rint(z[:, 1::2]).astype(np.int64)
        else:
            n = z.shape[1]
            press = np.broadcast_to(np.rint(np.arange(n) * self.action_period / self.grid).astype(np.int64),
                                    z.shape).copy()
            level = np.rint(z).astype(np.int64)
        length = np.abs(level) * unit
        start = np.empty_like(press)
        busy = np.full(z.shape[0], -1, dtype=np.int64)
        for j in range(press.shape[1]):  # the firmware's queue: a press waits for the running pulse
            start[:, j] = np.maximum(press[:, j], busy)
            busy = np.where(length[:, j] > 0, start[:, j] + length[:, j], busy)
        return start, length, np.sign(level)

    def commands(self, genomes: np.ndarray) -> np.ndarray:
        """Motor commands (S, n_cmd), one per grid period: +/-inf driving, 0 braking."""
        start, length, sign = self.pulses_arrays(genomes)
        k = np.arange(self.n_cmd)
        u = np.zeros((start.shape[0], self.n_cmd))
        for j in range(start.shape[1]):
            on = (k >= start[:, j, None]) & (k < start[:, j, None] + length[:, j, None]) & (sign[:, j, None] != 0)
            u = np.where(on, np.where(sign[:, j, None] > 0, np.inf, -np.inf), u)
        return u

    def pulses(self, genome: np.ndarray, until: float | None = None) -> list[tuple[float, int]]:
        """The pulses of one genome as ``[(start [s], signed ms), ...]`` (no overlaps),
        those starting before ``until`` [s] (default: the horizon)."""
        start, length, sign = self.pulses_arrays(genome)
        until = self.horizon if until is None else until
        out = []
        for s, n, g in zip(start[0], length[0], sign[0]):
            t = round(float(s) * self.grid, 6)
            if g != 0 and t < until - 1e-12:
                out.append((t, int(g * n * round(self.grid * 1000))))
        return out

    # -- evaluation ----------------------------------------------------------------
    def rollouts(self, genomes: np.ndarray, param_sets: np.ndarray | None = None) -> np.ndarray:
        """States (S * K, n_cmd + 1, N_STATE) of every genome on every parameter set
        (genome-major), one compiled batched call."""
        ps = self.param_sets if param_sets is None else stack(param_sets)
        u = self.commands(genomes)
        s, k = u.shape[0], ps.shape[0]
        p = np.repeat(ps[None], s, axis=0).reshape(s * k, -1) if k > 1 else ps
        u = np.repeat(u, k, axis=0) if k > 1 else u
        return simulate_batch(p, None, u, dt=self.dt, substeps=self.substeps, method="rk4")

    def assess(self, states: np.ndarray, xmax: np.ndarray | float | None = None):
        """Score rollouts (M, n + 1, N_STATE): (cost (M,), success (M,), time_to_upright (M,)
        [s, inf if never], max |theta| (M,))."""
        xmax = self.params.track.half_length if xmax is None else xmax
        xmax = np.broadcast_to(np.asarray(xmax, dtype=float), states.shape[:1])
        d = box_distance(states)
        inside = d < 1.0
        reached = inside.any(axis=1)
        first = np.where(reached, inside.argmax(axis=1), states.shape[1] - 1)
        k = np.arange(states.shape[1])
        before = k[None, :] <= first[:, None]
        intrusion = np.where(before, np.abs(states[:, :, S_X]) - (xmax[:, None] - self.track_margin), 0.0)
        intrusion = np.maximum(intrusion.max(axis=1), 0.0)
        success = reached & (intrusion <= 0.0)
        t_up = np.where(success, first * self.grid, np.inf)
        cost = np.where(reached, first * self.grid, self.horizon + d.min(axis=1)) + STOP_PENALTY * intrusion
        cost = np.where(reached & ~success, np.maximum(cost, self.horizon + 1.0), cost)
        max_theta = np.abs(states[:, :, S_TH]).max(axis=1)
        return cost, success, t_up, max_theta

    def evaluate(self, genomes: np.ndarray, fitness: str = "time") -> np.ndarray:
        """Cost of every genome (S,), the mean over the problem's parameter sets.

        ``fitness="time"``: the objective of this module; ``"lab"``: the Lab GA's score,
        minus max |theta| (capped at pi, where the Lab's search stops).
        """
        z = np.atleast_2d(genomes)
        states = self.rollouts(z)
        k = self.param_sets.shape[0]
        self.evaluations += z.shape[0]
        cost, _, _, max_theta = self.assess(states, np.repeat(self.param_sets[:, P_XMAX][None], z.shape[0], 0).ravel())
        if fitness == "lab":
            cost = -np.minimum(max_theta, math.pi)
        elif fitness != "time":
            raise ScheduleError(f"fitness '{fitness}' is not one of time, lab")
        return cost.reshape(z.shape[0], k).mean(axis=1)


# -- search methods ------------------------------------------------------------------

@dataclass
class SearchResult:
    """Outcome of one search.

    Attributes
    ----------
    method : name of the method.
    genome : (dim,) best genome found.
    cost : its cost (mean over the problem's parameter sets) [s].
    history : (n, 3) rows ``[evaluations, best cost so far, wall seconds]``, one per
        generation.
    seconds : wall time of the search [s].
    cpu_seconds : processor time of the search, all threads [s] (on a shared machine the
        wall time also counts the other jobs).
    """

    method: str
    genome: np.ndarray
    cost: float
    history: np.ndarray
    seconds: float
    cpu_seconds: float = math.nan


class _Tracker:
    """Evaluates populations, keeps the best genome and the history, and moves the
    progress bar: ``total`` is the number of rollouts the method will evaluate."""

    def __init__(self, problem: PulseProblem, fitness: str = "time", total: int = 0, progress: bool = False,
                 name: str = "search"):
        self.problem, self.fitness = problem, fitness
        self.best_cost, self.best = math.inf, None
        self.rows: list[list[float]] = []
        self.t0, self.c0 = time.perf_counter(), time.process_time()
        self.used = 0
        self.bar = progress_bar(total, name, progress, unit="rollout")

    def __call__(self, pop: np.ndarray) -> np.ndarray:
        cost = self.problem.evaluate(pop, self.fitness)
        self.used += len(pop)
        self.bar.update(len(pop))
        j = int(np.argmin(cost))
        if cost[j] < self.best_cost:
            self.best_cost, self.best = float(cost[j]), np.array(pop[j], dtype=float)
        return cost

    def log(self) -> None:
        self.rows.append([self.used, self.best_cost, time.perf_counter() - self.t0])

    def result(self, method: str) -> SearchResult:
        self.bar.close()  # (a Lab GA that reached pi stops short of its total)
        return SearchResult(method, self.best, self.best_cost, np.array(self.rows),
                            time.perf_counter() - self.t0, time.process_time() - self.c0)


def _initial(problem: PulseProblem, rng: np.random.Generator, n: int, init: np.ndarray | None,
             init_spread: float = 0.1) -> np.ndarray:
    pop = rng.uniform(problem.lower, problem.upper, size=(n, problem.dim))
    if init is not None:
        init = np.atleast_2d(init)
        m = min(len(init), n)
        pop[:m] = init[:m]
        # the rest of the population scattered around the seeds
        width = init_spread * (problem.upper - problem.lower)
        for i in range(m, n):
            pop[i] = np.clip(init[i % m] + rng.normal(0.0, 1.0, problem.dim) * width, problem.lower, problem.upper)
    return pop


def genetic(problem: PulseProblem, seed: int = 0, evaluations: int = 20_000, pop_size: int = 200,
            elite: int = 4, tournament: int = 3, crossover: float = 0.9, mutation: float | None = None,
            fitness: str = "time", init: np.ndarray | None = None, progress: bool = False) -> SearchResult:
    """The Lab's genetic algorithm on the batched engine.

    Tournament selection, one-point crossover (at press boundaries), per-gene mutation
    (random reset half of the time as the Lab's, a Gaussian step of a tenth of the range
    otherwise) and elitism.  With ``fitness="lab"`` the score is max |theta| and the
    search stops as soon as a candidate reaches pi, as in the Lab's code.

    Parameters
    ----------
    problem : the problem; seed : random seed; evaluations : budget (rollouts of a
    genome on all the problem's parameter sets); pop_size, elite, tournament : sizes;
    crossover : probability per child; mutation : probability per gene (default 1.5/dim);
    init : optional (m, dim) genomes to seed the population with.
    progress : a progress bar of the rollouts on stderr (:mod:`pendulum_twin.progress`).
    """
    rng = np.random.default_rng(seed)
    generations = max(0, (evaluations - pop_size) // (pop_size - elite))  # the loop's condition below
    track = _Tracker(problem, fitness, pop_size + generations * (pop_size - elite), progress,
                     "lab-ga" if fitness == "lab" else "ga")
    pm = 1.5 / problem.dim if mutation is None else mutation
    block = 2 if problem.encoding == "presses" else 1
    pop = _initial(problem, rng, pop_size, init)
    cost = track(pop)
    track.log()
    width = problem.upper - problem.lower
    while track.used + pop_size - elite <= evaluations:
        if fitness == "lab" and track.best_cost <= -math.pi:
            break
        order = np.argsort(cost, kind="stable")
        n_child = pop_size - elite
        contenders = rng.integers(0, pop_size, size=(2 * n_child, tournament))
        winners = contenders[np.arange(2 * n_child), np.argmin(cost[contenders], axis=1)]
        a, b = pop[winners[:n_child]], pop[winners[n_child:]]
        cut = rng.integers(1, problem.dim // block + 1, size=n_child) * block
        do = rng.random(n_child) < crossover
        take_b = (np.arange(problem.dim)[None, :] >= cut[:, None]) & do[:, None]
        child = np.where(take_b, b, a)
        mut = rng.random(child.shape) < pm
        reset = rng.random(child.shape) < 0.5
        fresh = rng.uniform(problem.lower, problem.upper, size=child.shape)
        step = child + rng.normal(0.0, 0.1, size=child.shape) * width
        child = np.where(mut, np.where(reset, fresh, step), child)
        child = np.clip(child, problem.lower, problem.upper)
        child_cost = track(child)
        pop = np.concatenate([pop[order[:elite]], child])
        cost = np.concatenate([cost[order[:elite]], child_cost])
        track.log()
    return track.result("lab-ga" if fitness == "lab" else "ga")


def cross_entropy(problem: PulseProblem, seed: int = 0, evaluations: int = 20_000, pop_size: int = 200,
                  elite_frac: float = 0.1, smoothing: float = 0.7, min_std: float = 0.02,
                  init: np.ndarray | None = None, progress: bool = False) -> SearchResult:
    """Cross-entropy method: a diagonal Gaussian refitted to the elite of each generation.

    ``smoothing`` blends the new mean/std with the old; ``min_std`` (fraction of each
    gene's range) keeps it exploring.  ``init`` (one genome) centres the first
    distribution with a narrow spread (a refinement start).  ``progress``: a bar of the
    rollouts on stderr.
    """
    rng = np.random.default_rng(seed)
    track = _Tracker(problem, total=(evaluations // pop_size) * pop_size, progress=progress, name="cem")
    width = problem.upper - problem.lower
    if init is None:
        mean, std = 0.5 * (problem.lower + problem.upper), 0.5 * width
    else:
        mean, std = np.atleast_2d(init)[0].astype(float), 0.1 * width
    n_elite = max(2, int(round(elite_frac * pop_size)))
    while track.used + pop_size <= evaluations:
        pop = np.clip(mean + std * rng.standard_normal((pop_size, problem.dim)), problem.lower, problem.upper)
        if track.best is not None:
            pop[0] = track.best  # keep the best ever in the sample (elitism)
        cost = track(pop)
        elite_idx = np.argsort(cost, kind="stable")[:n_elite]
        mean = smoothing * pop[elite_idx].mean(axis=0) + (1 - smoothing) * mean
        std = smoothing * pop[elite_idx].std(axis=0) + (1 - smoothing) * std
        std = np.maximum(std, min_std * width)
        track.log()
    return track.result("cem")


def differential_evolution(problem: PulseProblem, seed: int = 0, evaluations: int = 20_000,
                           pop_size: int = 200, init: np.ndarray | None = None,
                           progress: bool = False) -> SearchResult:
    """scipy's differential evolution (best1bin), vectorised: each generation is one batch.
    ``progress``: a bar of the rollouts on stderr."""
    from scipy.optimize import differential_evolution as scipy_de

    rng = np.random.default_rng(seed)
    pop0 = _initial(problem, rng, pop_size, init)
    maxiter = max(1, evaluations // pop_size - 1)
    # the initial population, then maxiter generations (tol = 0: scipy never stops early)
    track = _Tracker(problem, total=(maxiter + 1) * pop_size, progress=progress, name="de")

    def cost(x):  # scipy passes (dim, S) with vectorized=True
        return track(np.asarray(x).T)

    def callback(*_args, **_kw):
        track.log()

    scipy_de(cost, list(zip(problem.lower, problem.upper)), init=pop0, maxiter=maxiter, tol=0.0, atol=0.0,
             polish=False, vectorized=True, updating="deferred", rng=np.random.default_rng(seed),
             callback=callback, mutation=(0.5, 1.0), recombination=0.7)
    return track.result("de")


METHODS = {"ga": genetic, "cem": cross_entropy, "de": differential_evolution}


def search(problem: PulseProblem, method: str = "cem", seed: int = 0, evaluations: int = 20_000,
           **options) -> SearchResult:
    """Run one method by name (``ga``, ``lab-ga``, ``cem``, ``de``); ``options`` are the
    method's keywords (``pop_size``, ``init``, ``progress``: a bar of the rollouts on stderr)."""
    if method == "lab-ga":
        return genetic(problem, seed=seed, evaluations=evaluations, fitness="lab", **options)
    try:
        fn = METHODS[method]
    except KeyError:
        raise ScheduleError(f"search method '{method}' is not one of lab-ga, {', '.join(METHODS)}") from None
    return fn(problem, seed=seed, evaluations=evaluations, **options)


# -- robustness ----------------------------------------------------------------------

#: Parameters varied by :func:`sample_params`: length, friction and drive.
SPREAD_NAMES = ("pendulum.length", "cart.viscous", "cart.dry", "pendulum.viscous", "pendulum.dry",
                "pendulum.drag", "motor.k", "drive.supply_voltage")


def sample_params(base: Params, n: int, spread: float = 0.03, seed: int = 1,
                  names: tuple[str, ...] = SPREAD_NAMES) -> list[Params]:
    """``n`` parameter sets around ``base``: each of ``names`` multiplied by its own factor
    ``1 + spread * z``, z standard normal truncated to [-2, 2] (seeded, reproducible)."""
    if not (math.isfinite(spread) and 0 <= spread < 0.5):
        raise ParameterError(f"spread = {spread!r}: expected a relative standard deviation in [0, 0.5)")
    rng = np.random.default_rng(seed)
    z = np.clip(rng.standard_normal((n, len(names))), -2.0, 2.0)
    base_values = np.array([base.get(nm) for nm in names])
    return [base.replace(dict(zip(names, base_values * (1 + spread * zi)))) for zi in z]


@dataclass
class Replay:
    """A sequence replayed on many parameter sets.

    Attributes: success (K,) bool, time_to_upright (K,) [s] (inf: never), cost (K,).
    """

    success: np.ndarray
    time_to_upright: np.ndarray
    cost: np.ndarray

    @property
    def rate(self) -> float:
        return float(self.success.mean())


@dataclass
class ReplayTask:
    """The robustness replay of one genome as a chunked task (picklable: what a sweep's
    workers are sent): ``task(start, stop)`` runs the genome on parameter sets ``start`` to
    ``stop - 1`` and returns ``{"success": (n,) bool, "time_to_upright": (n,) [s],
    "cost": (n,)}``.  Every set is scored on its own, so any chunking gives the same rows.

    Attributes: problem, genome (dim,), param_sets (K, N_PARAMS).
    """

    problem: PulseProblem
    genome: np.ndarray
    param_sets: np.ndarray

    @property
    def n_runs(self) -> int:
        return int(self.param_sets.shape[0])

    @property
    def n_steps(self) -> int:
        """Physics steps of one run."""
        return int(self.problem.n_cmd * self.problem.substeps)

    def __call__(self, start: int, stop: int) -> dict[str, np.ndarray]:
        ps = self.param_sets[start:stop]
        states = self.problem.rollouts(np.atleast_2d(self.genome), ps)
        cost, success, t_up, _ = self.problem.assess(states, ps[:, P_XMAX])
        return {"success": success, "time_to_upright": t_up, "cost": cost}


def replay(problem: PulseProblem, genome: np.ndarray, param_sets, executor=None) -> Replay:
    """Run one genome on every parameter set of ``param_sets`` (list of Params or array).

    ``executor``: how the runs are spread, a callable ``executor(task, n_runs) -> {column:
    (n_runs,) array}`` for a :class:`ReplayTask` (e.g. a sweep's chunks on a Dask cluster,
    :func:`pendulum_twin.sweep.execute.executor`); default: one batch in this process.
    """
    task = ReplayTask(problem, np.asarray(genome, dtype=float), stack(param_sets))
    cols = task(0, task.n_runs) if executor is None else executor(task, task.n_runs)
    return Replay(np.asarray(cols["success"], dtype=bool), np.asarray(cols["time_to_upright"], dtype=float),
                  np.asarray(cols["cost"], dtype=float))


def keys_of(pulses: list[tuple[float, int]]) -> list[list]:
    """``[[time_s, key], ...]`` for a sequence file (the rig's keys a s d f ; l k j)."""
    return [[round(t, 6), key_for_pulse(ms)] for t, ms in pulses]


def action_indices(problem: PulseProblem, genome: np.ndarray) -> list[int]:
    """The Lab action index (0-8) of every slot of an ``"actions"`` genome."""
    levels = np.rint(np.clip(genome, problem.lower, problem.upper)).astype(int)
    return [ACTION_PULSES.index(int(PULSE_UNIT_MS * lv)) for lv in levels]


def schedule_of(pulses: list[tuple[float, int]]):
    """The :class:`~pendulum_twin.sim.schedule.Schedule` of a pulse list."""
    return from_pulses(pulses)

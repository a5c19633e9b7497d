"""The stacked least-squares problem of the fit: residuals and their Jacobian.

:class:`Problem` holds the free physical parameters (shared by all recordings) and the
initial-state unknowns of each recording (see :mod:`pendulum_twin.data.experiment`), both
scaled.  Residuals, per sample:

* angle: the angle the accelerometer shows (atan2 of the calibrated axes) minus the one
  the twin predicts it would show (same atan2 of the simulated, clipped counts, plus the
  recording's zero offset), wrapped, over ``SIGMA_THETA``;
* encoder: measured minus predicted count over ``SIGMA_ENCODER``.

Each recording's residuals are weighted by sqrt(n_mean / n_rec) so a long file does not
outvote a short one.  The Jacobian is by forward differences, one parallel compiled batch
for every recording at once (one run per global and local parameter that moves the
motion; the residuals at the point reused): no Python per-step loop and no loop over the
recordings around the engine.  :func:`score_experiment` gives the per-recording errors the
fit reports and replay scores with; :func:`_side_by_side` runs independent small problems
on the cores side by side.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numba as nb
import numpy as np

from ..data.experiment import Experiment, held_rows, predict
from ..integrate import batch, fixed_step, parallel
from ..physics import sensors
from ..physics.conventions import wrap_angle
from ..physics.layout import N_STATE, P_FC, P_K, PARAM_NAMES, S_X
from ..physics.params import Params
from ..physics.sensors import SA_METRES_PER_COUNT
from ..progress import NO_BAR
from .free import _bounds, _typical, apply_values, field_values, get_value

SIGMA_THETA = 0.02   # rad: sensor noise + vibration + what the model leaves out
SIGMA_ENCODER = 1.0  # counts

#: Local names of the session factors (``fit(drift=True)``) and their prior's sigma: a
#: lab session's drive and friction within about 10 % of the shared values.
DRIFT_NAMES = ("drive_factor", "friction_factor")
DRIFT_SIGMA = 0.1


@dataclass
class RecordingError_:
    name: str
    angle_rms: float          # rad, over the valid samples simulated
    encoder_rms: float        # counts
    travel: list = field(default_factory=list)  # (pulse ms, measured counts, predicted counts)
    local: dict = field(default_factory=dict)
    swing: tuple = (math.nan, math.nan)  # range of the angle reading [rad]: measured, predicted


class Problem:
    """The stacked least-squares problem over several experiments.

    The vector z is scaled: the free globals over their typical sizes, then each
    experiment's locals (initial state, sensor zero, session factors) over theirs.  Every
    evaluation is one compiled batch of every experiment's candidates at once
    (:func:`pendulum_twin.integrate.batch.rollout_rows`: each experiment with its own
    commands, recorded only at its samples), the candidates' packed parameter vectors set
    column by column from the base's: no Params object per candidate, no loop over the
    experiments around the engine.  The residuals are one rig per experiment, the
    Jacobian each experiment's forward-difference rigs (one global or one of its own
    locals perturbed each) with the residuals at z reused when least_squares has just
    evaluated them there (it always has).
    """

    def __init__(self, experiments: list[Experiment], base: Params, free, fit_local: bool = True,
                 sigma_theta: float = SIGMA_THETA, sigma_encoder: float = SIGMA_ENCODER):
        self.exps = experiments
        self.free = tuple(free)
        self.base = base
        self.fit_local = fit_local
        self.sig_th, self.sig_enc = sigma_theta, sigma_encoder
        self.scale_g = np.array([_typical(n) for n in self.free])
        self.local_slices = []
        k = len(self.free)
        self.local_scale = []
        for e in experiments:
            n = len(e.local_names) if fit_local else 0
            self.local_slices.append(slice(k, k + n))
            k += n
            self.local_scale += [0.05 if nm != "theta_dot0" else 0.2 for nm in e.local_names][:n]
        self.n_vars = k
        sizes = [np.count_nonzero(np.isfinite(e.theta_meas)) + len(e.enc_meas) for e in experiments]
        mean = float(np.mean(sizes))
        self.weights = [math.sqrt(mean / s) for s in sizes]
        self.locals = [e.local_init.copy() for e in experiments]
        self.n_eval = 0   # rigs simulated
        self.n_fun = 0    # residual vectors evaluated (least_squares' nfev)
        #: the fit's progress bar, whose postfix shows ``label`` and the evaluations so far
        self.progress = NO_BAR
        self.label = ""
        # the experiments' commands one after the other, and where each one's are
        starts = np.cumsum([0] + [e.n_steps for e in experiments])
        self._u = np.concatenate([e.u for e in experiments]) if experiments else np.zeros(0)
        self._u_span = np.stack([starts[:-1], starts[1:]], axis=1)
        # each free name's column in the packed vectors (p: the engine's, sa: the sensors')
        self._columns = {}
        for name in field_values(self.free, [0.0] * len(self.free), 1.0):
            section, key = name.split(".")
            if name in PARAM_NAMES:
                self._columns[name] = ("p", PARAM_NAMES.index(name))
            elif section == "sensors" and key in sensors.SENSOR_NAMES:
                self._columns[name] = ("sa", sensors.SENSOR_NAMES.index(key))
            # sensors.accel_delay moves the rows read, not a value: see _delay

    @property
    def base(self) -> Params:
        """The values of everything not free (and the free ones' start)."""
        return self._base

    @base.setter
    def base(self, params: Params) -> None:
        # the packed vectors every candidate starts from; the rows the sensor reads
        # depend on its delay (the delay scan sets a new base)
        self._base = params
        self._p0 = params.to_array()
        self._sa0 = sensors.sensor_array(params)
        self._rows = {}
        self._last = None

    # vectors are scaled: z = value / typical
    def x0(self) -> np.ndarray:
        g = np.array([get_value(self.base, n) for n in self.free]) / self.scale_g
        loc = np.concatenate([self.locals[j] / self._lscale(j) for j in range(len(self.exps))]) \
            if self.fit_local else np.zeros(0)
        return np.concatenate([g, loc])

    def _lscale(self, j):
        e = self.exps[j]
        return np.array([0.05 if nm != "theta_dot0" else 0.2 for nm in e.local_names])

    def bounds(self):
        lo = [(_bounds(n, self.base)[0]) / s for n, s in zip(self.free, self.scale_g)]
        hi = [(_bounds(n, self.base)[1]) / s for n, s in zip(self.free, self.scale_g)]
        nloc = self.n_vars - len(self.free)
        return np.array(lo + [-np.inf] * nloc), np.array(hi + [np.inf] * nloc)

    def unpack(self, z):
        g = z[:len(self.free)] * self.scale_g
        locs = [z[sl] * self._lscale(j) if self.fit_local else self.locals[j]
                for j, sl in enumerate(self.local_slices)]
        return g, locs

    def params_of(self, g) -> Params:
        return apply_values(self.base, self.free, g)

    def _residual_rows(self, j, theta_r, enc, zero):
        e = self.exps[j]
        w = self.weights[j]
        ok = np.isfinite(e.theta_meas)
        ra = wrap_angle(theta_r[:, ok] + zero[:, None] - e.theta_meas[ok]) / self.sig_th
        re = (enc - e.enc_meas) / self.sig_enc
        r = np.concatenate([ra, re], axis=1) * w
        return np.where(np.isfinite(r), r, 1e3)

    def params_for(self, j, g, loc) -> Params:
        """Experiment j's parameters: the shared ones, with its session factors if it has
        them (its drive and its cart friction scaled)."""
        p = self.params_of(g)
        e = self.exps[j]
        if DRIFT_NAMES[0] in e.local_names:
            fk = loc[e.local_names.index(DRIFT_NAMES[0])]
            fd = loc[e.local_names.index(DRIFT_NAMES[1])]
            p = p.replace({"motor.k": p.motor.k * fk, "cart.dry": p.cart.dry * fd})
        return p

    def _packed(self, j, G, L):
        """The packed vectors of experiment j's candidates, what :meth:`params_for` gives
        each (the same arithmetic, so the same bits; a cart the recording shows still
        held, :func:`~pendulum_twin.data.experiment.held_rows`, as ``predict`` does):
        globals G (n, n_free), locals L (n, n_locals) -> (p (n, N_PARAMS), sa (n,
        len(SENSOR_NAMES)))."""
        p = np.repeat(self._p0[None], len(G), axis=0)
        sa = np.repeat(self._sa0[None], len(G), axis=0)
        for name, col in field_values(self.free, G.T, self.base.pendulum.mass).items():
            if name in self._columns:
                which, k = self._columns[name]
                (p if which == "p" else sa)[:, k] = col
        e = self.exps[j]
        if DRIFT_NAMES[0] in e.local_names:
            p[:, P_K] *= L[:, e.local_names.index(DRIFT_NAMES[0])]
            p[:, P_FC] *= L[:, e.local_names.index(DRIFT_NAMES[1])]
        return held_rows(e, p), sa

    def _delay(self, g) -> float:
        """The sensor's delay [s] at the globals g: one for a whole batch (the rows read)."""
        if "sensors.accel_delay" in self.free:
            return float(g[self.free.index("sensors.accel_delay")])
        return self.base.sensors.accel_delay

    def _sample_rows(self, delay: float):
        """Per experiment: (the trajectory rows read: the accelerometer's (``delay``
        older than each sample) then the encoder's, the command at each accelerometer row)."""
        rows = self._rows.get(delay)
        if rows is None:
            rows = []
            for e in self.exps:
                ga = sensors.delayed_rows(e.t - e.t[0], delay, e.dt, e.n_steps)
                rows.append((np.concatenate([ga, e.grid]), np.ascontiguousarray(e.u[np.minimum(ga, e.n_steps - 1)])))
            self._rows[delay] = rows
        return rows

    def _run(self, jobs, delay: float, known=None):
        """Residual rows of candidates, every motion among them simulated once, all in one
        compiled batch (per physics step dt).

        jobs: [(experiment j, globals G (n, n_free), locals L (n, n_locals)), ...];
        known: {j: motion} of candidates simulated before.  Candidates of an experiment
        with the same packed parameters and initial state (bit for bit) share one motion:
        a sensor constant or the sensor's zero moved is the same motion read differently,
        so its Jacobian column costs no simulation.
        Returns ([(n, residuals of j)] with j's session-factor priors appended when it has
        them, [the motion of each job's first candidate]); a motion is (key, the states at
        the rows read (2 n_samples, N_STATE), status).
        """
        rows = self._sample_rows(delay)
        # every distinct motion once: motions[m] is (key, states, status), filled in below
        # for those in todo (m, job, candidate); sources[k][i]: candidate i of job k's motion
        cands, sources, motions, todo = [], [], [], []
        for k, (j, G, L) in enumerate(jobs):
            p, sa = self._packed(j, G, L)
            s0z = [self.exps[j].initial_state(loc) for loc in L]
            s0 = np.array([s for s, _ in s0z], dtype=float).reshape(len(L), N_STATE)
            cands.append((p, sa, s0, np.array([zr for _, zr in s0z], dtype=float)))
            seen = {}
            if known and j in known:
                seen[known[j][0]] = len(motions)
                motions.append(known[j])
            src = []
            for i in range(len(L)):
                key = p[i].tobytes() + s0[i].tobytes()
                if key not in seen:
                    seen[key] = len(motions)
                    motions.append(None)
                    todo.append((seen[key], k, i, key))
                src.append(seen[key])
            sources.append(src)
        row_start = np.cumsum([0] + [len(r) for r, _ in rows])
        flat_rows = np.concatenate([r for r, _ in rows])
        for dt in sorted({self.exps[jobs[k][0]].dt for _, k, _, _ in todo}):
            part = [t for t in todo if self.exps[jobs[t[1]][0]].dt == dt]
            rig_exp = np.array([jobs[k][0] for _, k, _, _ in part], dtype=np.int64)
            out_start = np.cumsum([0] + [len(rows[j][0]) for j in rig_exp])
            states = np.empty((int(out_start[-1]), N_STATE))
            status = np.empty(len(part), dtype=np.int64)
            p_all = np.ascontiguousarray([cands[k][0][i] for _, k, i, _ in part], dtype=float)
            s0_all = np.ascontiguousarray([cands[k][2][i] for _, k, i, _ in part], dtype=float)
            batch.rollout_rows(p_all, s0_all, self._u, self._u_span[rig_exp], flat_rows,
                               np.stack([row_start[rig_exp], row_start[rig_exp + 1]], axis=1), out_start[:-1],
                               1, dt, fixed_step.RK4, states, status)
            self.n_eval += len(part)
            for q, (m, _, _, key) in enumerate(part):
                motions[m] = (key, states[out_start[q]:out_start[q + 1]], int(status[q]))
        out = []
        for (j, _, L), (p, sa, _, zero), src in zip(jobs, cands, sources):
            e = self.exps[j]
            n, n_s = len(L), len(e.grid)
            got = [motions[m] for m in src]
            st = np.array([m[1] for m in got]).reshape(n, 2 * n_s, N_STATE)
            at_acc, at_enc = st[:, :n_s], st[:, n_s:]
            # a rig that turned non-finite where it is read has no prediction
            good = ~((np.array([m[2] for m in got]) >= 0) & ~np.all(np.isfinite(at_acc), axis=(1, 2)))
            theta = np.full((n, n_s), np.nan)
            enc = np.full((n, n_s), np.nan)
            if good.any():
                th = np.empty((int(good.sum()), n_s))
                _reading_angles(np.ascontiguousarray(at_acc[good]), rows[j][1], np.ascontiguousarray(p[good]),
                                np.ascontiguousarray(sa[good]), not e.rec.has_z, th)
                theta[good] = th
                enc[good] = -at_enc[good][:, :, S_X] / sa[good][:, SA_METRES_PER_COUNT, None]
            r = self._residual_rows(j, theta, enc, zero)
            drift = [e.local_names.index(nm) for nm in DRIFT_NAMES if nm in e.local_names]
            if drift:
                # a weak prior keeps the factors near 1: the shared values are the centre
                r = np.concatenate([r, (L[:, drift] - 1.0) / DRIFT_SIGMA], axis=1)
            out.append(r)
        return out, [motions[src[0]] if src else None for src in sources]

    def residuals(self, z):
        g, locs = self.unpack(z)
        rows, motions = self._run([(j, g[None], locs[j][None]) for j in range(len(self.exps))], self._delay(g))
        self._last = (np.array(z, dtype=float), rows, dict(enumerate(motions)))
        self.n_fun += 1
        self.progress.set_postfix_str(f"{self.label}: {self.n_fun} evaluations", refresh=True)
        return np.concatenate([r[0] for r in rows])

    def jacobian(self, z, h=1e-3):
        """Forward differences (rows: the residuals, columns: z), one batch for every
        experiment: its rigs with one global or one of its own locals moved by
        ``h max(|z_i|, 1)`` (backwards at an upper bound)."""
        g, locs = self.unpack(z)
        n_g = len(self.free)
        hi = self.bounds()[1]
        # least_squares asks for the Jacobian where it has just evaluated the residuals
        at_z = self._last[1] if self._last is not None and np.array_equal(self._last[0], z) else None
        jobs, steps = [], []
        for j, e in enumerate(self.exps):
            sl = self.local_slices[j]
            n_l = sl.stop - sl.start
            g_list, l_list, st = ([] if at_z is not None else [g]), ([] if at_z is not None else [locs[j]]), []
            for i in range(n_g):
                dz = h * max(abs(z[i]), 1.0)
                if z[i] + dz > hi[i]:
                    dz = -dz
                gg = g.copy()
                gg[i] += dz * self.scale_g[i]
                g_list.append(gg)
                l_list.append(locs[j])
                st.append(dz)
            ls = self._lscale(j)
            for i in range(n_l):
                dz = h * max(abs(z[sl.start + i]), 1.0)
                ll = locs[j].copy()
                ll[i] += dz * ls[i]
                g_list.append(g)
                l_list.append(ll)
                st.append(dz)
            jobs.append((j, np.array(g_list, dtype=float).reshape(len(g_list), n_g),
                         np.array(l_list, dtype=float).reshape(len(g_list), len(locs[j]))))
            steps.append(np.array(st))
        results, _ = self._run(jobs, self._delay(g), known=self._last[2] if at_z is not None else None)
        blocks = []
        for j, r in enumerate(results):
            sl = self.local_slices[j]
            r0, r = (at_z[j][0], r) if at_z is not None else (r[0], r[1:])
            d = (r - r0) / steps[j][:, None]
            block = np.zeros((d.shape[1], self.n_vars))
            block[:, :n_g] = d[:n_g].T
            if sl.stop > sl.start:
                block[:, sl] = d[n_g:].T
            blocks.append(block)
        return np.vstack(blocks)


@nb.njit(cache=True, nogil=True)
def _reading_angles(states, u, p, sa, x_only, out):
    """:func:`pendulum_twin.physics.sensors.angles_along` for n rigs of one experiment:
    states (n, m, N_STATE) at the accelerometer's rows, u (m,) the commands there, p
    (n, N_PARAMS), sa (n, len(SENSOR_NAMES)) -> out (n, m) [rad]."""
    for r in range(states.shape[0]):
        sensors.angles_along(states[r], u, p[r], sa[r], out[r], x_only)


def _evaluate(problem: Problem, z) -> list[RecordingError_]:
    g, locs = problem.unpack(z)
    out = []
    for j, e in enumerate(problem.exps):
        s0, zero = e.initial_state(locs[j])
        th, enc, _ = predict(e, [problem.params_for(j, g, locs[j])], s0[None, :])
        out.append(score_experiment(e, th[0] + zero, enc[0], dict(zip(e.local_names, locs[j]))))
    return out


def score_experiment(e: Experiment, theta_pred, enc_pred, local=None) -> RecordingError_:
    """Angle rms [rad], encoder rms [counts] and the final travel of every pulse."""
    ok = np.isfinite(e.theta_meas) & np.isfinite(theta_pred)
    arms = float(np.sqrt(np.mean(wrap_angle(theta_pred[ok] - e.theta_meas[ok]) ** 2))) if ok.any() else math.nan
    erms = float(np.sqrt(np.mean((enc_pred - e.enc_meas) ** 2)))
    travel = []
    pulses = e.rec.pulses
    for i, pl in enumerate(pulses):
        j0 = pl.index - e.k0
        if j0 < 0 or j0 >= len(e.enc_meas):
            continue
        nxt = pulses[i + 1].index - e.k0 if i + 1 < len(pulses) else len(e.enc_meas) - 1
        j1 = min(nxt, len(e.enc_meas) - 1)
        travel.append((pl.ms, float(e.enc_meas[j1] - e.enc_meas[j0]), float(enc_pred[j1] - enc_pred[j0])))
    swing = (float(np.ptp(e.theta_meas[ok])), float(np.ptp(theta_pred[ok]))) if ok.any() else (math.nan, math.nan)
    return RecordingError_(e.name, arms, erms, travel, local or {}, swing)


def _side_by_side(fn, items) -> list:
    """``[fn(x) for x in items]`` on the cores side by side (threads: the compiled kernels
    release the GIL).  For independent least-squares problems too small to share one
    batch between the cores (a recording's initial state: a few rigs of a few thousand
    steps run in the calling thread alone, :data:`~pendulum_twin.integrate.batch.
    SERIAL_BELOW_STEPS`); each result is the same as in a loop.  A call from inside a
    worker gets its own threads (a long recording's starts beside the other recordings:
    the longest would otherwise hold the others up; a few threads more than cores cost
    nothing while they wait)."""
    items = list(items)
    n = min(parallel.check_num_threads(None), len(items))
    if n <= 1:
        return [fn(x) for x in items]
    with ThreadPoolExecutor(n) as pool:
        return list(pool.map(fn, items))

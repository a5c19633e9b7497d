"""Parameter identification: many recordings at once, simulated readings vs readings.

:func:`fit` adjusts the free physical parameters (shared by all recordings) and the
initial-state unknowns of each recording (see :mod:`.experiment`) with
``scipy.optimize.least_squares`` (trust-region reflective, soft-L1 loss so the odd
vibration sample does not pull).  Residuals, per sample:

* angle: the angle the accelerometer shows (atan2 of the calibrated axes) minus the one
  the twin predicts it would show (same atan2 of the simulated, clipped counts, plus the
  recording's zero offset), wrapped, over ``SIGMA_THETA``;
* encoder: measured minus predicted count over ``SIGMA_ENCODER``.

Each recording's residuals are weighted by sqrt(n_mean / n_rec) so a long file does not
outvote a short one.  The Jacobian is by forward differences, one parallel compiled batch
for every recording at once (:class:`Problem`: one run per global and local parameter
that moves the motion; the residuals at the point reused): no Python per-step loop and no
loop over the recordings around the engine.

What is identifiable (MODEL.md): motion fixes the pendulum's equivalent length
J_p / (m l) and each pivot friction term per m l, not m or l themselves; the cart's
response fixes the drive per effective mass.  :data:`FIXED_NOTE` lists what the fit keeps
fixed and why; the fit reports the rest with 1-sigma uncertainties from the Jacobian
(Newey-West: scaled by the residuals' variance and serial correlation), and the singular values of the scaled Jacobian say
which combinations the data determine.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numba as nb
import numpy as np
from scipy.optimize import least_squares

from ..data.experiment import Experiment, head, predict, prepare_all
from ..data.recording import Recording, load_recording
from ..data.segments import segment
from ..data.segments import summary as segments_summary
from ..errors import ParameterError, RecordingError
from ..integrate import batch, fixed_step, parallel
from ..physics import sensors
from ..physics.conventions import wrap_angle
from ..physics.layout import N_STATE, P_FC, P_K, PARAM_NAMES, S_X
from ..physics.param_files import default_preset, preset
from ..physics.params import Params
from ..physics.sensors import SA_METRES_PER_COUNT
from ..progress import NO_BAR, progress_bar
from ._blas import blas_threads
from .free import (  # noqa: F401
    DEFAULT_FREE,
    DRIVE_FREE,
    EQ_LENGTH,
    PENDULUM_FREE,
    _bounds,
    _typical,
    apply_values,
    check_free,
    field_values,
    get_value,
    needs_pulses,
)
from .guess import candidate_starts, guess_params, kind_of, starting_point

SIGMA_THETA = 0.02   # rad: sensor noise + vibration + what the model leaves out
SIGMA_ENCODER = 1.0  # counts
#: Relative tolerance on the cost and the step of the global fit.  The drive's three
#: parameters lie along a curved valley (k and cart.mass trade off until the stop time
#: tells them apart); at 1e-6 the solver stopped halfway along it.
TOL = 1e-9
FIXED_NOTE = (
    "pendulum.viscous fixed at 0 unless freed (see PENDULUM_FREE); pendulum.mass fixed (motion determines "
    "only m l-ratios: the fit reports J_p/(m l) and friction/(m l), not m); pendulum.length = 3/4 of the "
    "equivalent length (a uniform rod) and pendulum.inertia = m l^2/3 follow it; drive.pulley_radius fixed "
    "at 0.05 m with motor.resistance, motor.inertia, motor.viscous, motor.inductance, drive.bridge_drop "
    "(0) and cart.viscous (the pulses fix the drive per effective mass: stall force, back-EMF damping, dry "
    "friction; with J/r^2 << M only k/r enters, so motor.k carries it, and cart.mass the time constant); "
    "world.g, drive.supply_voltage and the track fixed (known); the sensors as the sources above say"
    "tape, sensors.accel_delay scanned.")


@dataclass
class RecordingError_:
    name: str
    angle_rms: float          # rad, over the valid samples simulated
    encoder_rms: float        # counts
    travel: list = field(default_factory=list)  # (pulse ms, measured counts, predicted counts)
    local: dict = field(default_factory=dict)
    swing: tuple = (math.nan, math.nan)  # range of the angle reading [rad]: measured, predicted


@dataclass
class FitResult:
    """Outcome of :func:`fit`.

    success / message : whether the fit converged to a determined result, and why not:
        least_squares did not converge (the last stage stopped at ``max_nfev``), the
        values are not physical, or the fit is degenerate (:data:`DEGENERATE`: the
        recording's cart moves and the twin's does not, a free parameter the data do not
        determine, an uncertainty of exactly 0).
    params : the fitted parameter set; free : the names fitted; values, sd : their values
    and 1-sigma uncertainties (nan when not determined); cost : least_squares' final cost
    (1/2 sum of the robust loss of the weighted residuals); per_recording :
    :class:`RecordingError_` per recording; identifiable : text on which combinations the
    data determine; fixed : what was kept fixed and why; seconds : wall time;
    sources : which starting values came from where (the user's file, a calibration, a
    guess); starts : the starting points tried and their costs; problems : the reasons
    the result is degenerate (empty when it is not).
    """

    success: bool
    message: str
    params: Params
    free: tuple
    values: np.ndarray
    sd: np.ndarray
    cost: float
    per_recording: list
    identifiable: list
    fixed: str
    seconds: float
    n_evaluations: int = 0
    correlation: np.ndarray | None = None
    sources: list = field(default_factory=list)
    starts: list = field(default_factory=list)
    problems: list = field(default_factory=list)

    def fitted_names(self) -> tuple[str, ...]:
        """The ``section.key`` fields the fit set (the equivalent length sets l and I)."""
        names = [n for n in self.free if n != EQ_LENGTH]
        if EQ_LENGTH in self.free:
            names += ["pendulum.length", "pendulum.inertia"]
        return tuple(names)

    def ratios(self) -> dict:
        """The identifiable pendulum combinations: J_p/(m l) and friction per m l."""
        p = self.params
        ml = p.pendulum.mass * p.pendulum.length
        return {"J_p/(m l) [m]": p.equivalent_length, "c_theta/(m l) [m/s]": p.pendulum.viscous / ml,
                "tau_c/(m l) [m/s^2]": p.pendulum.dry / ml, "c_d/(m l) [m]": p.pendulum.drag / ml,
                "stall force F_s = k (V_s - V_d)/(R r) [N]": p.motor.k * (p.drive.supply_voltage - p.drive.bridge_drop)
                / (p.motor.resistance * p.drive.pulley_radius),
                "back-EMF damping k^2/(R r^2) [N s/m]": p.back_emf_damping, "M_eq [kg]": p.M_eq,
                "small-swing period [s]": p.small_swing_period}

    def summary(self) -> str:
        lines = [f"fit {'converged' if self.success else 'FAILED'}: {self.message} "
                 f"(cost {self.cost:.4g}, {self.n_evaluations} evaluations, {self.seconds:.1f} s)"]
        for n, v, s in zip(self.free, self.values, self.sd):
            lines.append(f"  {n:28s} = {v:.6g} +/- {s:.2g}")
        if self.sources:
            lines.append("  where the values came from:")
            lines += [f"    {t}" for t in self.sources]
        if len(self.starts) > 1:
            lines.append("  starting points tried:")
            lines += [f"    {t}" for t in self.starts]
        lines.append("  identifiable combinations:")
        lines += [f"    {k} = {v:.6g}" for k, v in self.ratios().items()]
        lines += [f"  {t}" for t in self.identifiable]
        lines.append("  per recording:")
        for r in self.per_recording:
            trav = "; ".join(f"{ms:+d} ms: {m:+.0f} vs {q:+.1f} counts" for ms, m, q in r.travel)
            drift = ", ".join(f"{n} {r.local[n]:.3f}" for n in DRIFT_NAMES if n in r.local)
            lines.append(f"    {r.name:44s} angle rms {r.angle_rms:.4f} rad, encoder rms {r.encoder_rms:.2f}"
                         + (f"  [{trav}]" if trav else "") + (f"  (session: {drift})" if drift else ""))
        lines.append(f"  fixed: {self.fixed}")
        return "\n".join(lines)

    def header(self) -> str:
        """Comment header for the parameter file."""
        out = [f"pendulum-twin fit: {'converged' if self.success else 'NOT converged'} ({self.message})",
               f"recordings: {', '.join(r.name for r in self.per_recording)}",
               "free parameters (value +/- 1 sigma from the Jacobian):"]
        out += [f"  {n} = {v:.6g} +/- {s:.2g}" for n, v, s in zip(self.free, self.values, self.sd)]
        if self.sources:
            out.append("where the values came from:")
            out += [f"  {t}" for t in self.sources]
        if len(self.starts) > 1:
            out.append("starting points tried:")
            out += [f"  {t}" for t in self.starts]
        out.append("identifiable combinations:")
        out += [f"  {k} = {v:.6g}" for k, v in self.ratios().items()]
        out += self.identifiable
        out.append("per-recording angle rms [rad] / encoder rms [counts]:")
        out += [f"  {r.name}: {r.angle_rms:.4f} / {r.encoder_rms:.2f}" for r in self.per_recording]
        out += ["fixed: " + self.fixed]
        return "\n".join(out)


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
        each (the same arithmetic, so the same bits): globals G (n, n_free), locals
        L (n, n_locals) -> (p (n, N_PARAMS), sa (n, len(SENSOR_NAMES)))."""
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
        return p, sa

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


#: Sensor latencies tried [s] (the reading is a few ms older than its time stamp: it shows
#: in the first sample after a pulse, which still sees the drive's acceleration).
#: Lags of the uncertainty's serial correlation [samples]: 2 s (two small swings; a rest
#: between pulses).
HAC_LAGS = 80

DELAY_SCAN = (0.0, 0.002, 0.004, 0.006, 0.008, 0.010)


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


#: Judging the global block of the Jacobian (columns: residuals in units of their sigma
#: per change of the parameter by its typical scale).  A singular value of the
#: column-normalised block below WEAK_SV of the largest is a poorly determined
#: combination, below SINGULAR_SV of it (or 0) a combination the data do not determine
#: at all (numerically singular: finite differences resolve ~1e-8 of a column).
WEAK_SV = 1e-3
SINGULAR_SV = 1e-10
#: A combination whose 1-sigma extent (Gauss-Newton, in parameter units) exceeds this
#: fraction of the parameters' own values (at least 1 % of their typical size) is poorly
#: determined ...
WEAK_EXTENT = 0.5
#: ... and one beyond this many times their values is not determined (a fit failure).
UNDETERMINED_EXTENT = 1e6
#: The recording's cart moves (this many encoder counts over its pulses, at least) but
#: the fitted twin's travels less than STUCK_FRACTION of that: a degenerate fit.
MOVING_COUNTS = 5.0
STUCK_FRACTION = 0.05
#: The same for the rod: the reading's range [rad] and the fraction the twin shows.
MOVING_ANGLE = 0.2


def _identifiability(problem: Problem, jac: np.ndarray, values=None, resid=None) -> tuple[list[str], list[str]]:
    """(text lines, problems) on what the data determine.

    The global block of the Jacobian (the recordings' initial states projected out) is
    judged twice: its column-normalised singular values relative to the largest (how
    collinear the parameters' effects are), and each singular direction's 1-sigma extent
    in the parameters' own units (Gauss-Newton with the residuals' rms, independent
    samples: a nominal scale, the reported sd add the serial correlation), relative to the
    parameters' values.  A zero column, a singular value of 0 or below SINGULAR_SV of the
    largest, or an extent beyond UNDETERMINED_EXTENT of the values is a problem (the fit
    fails); a singular value below WEAK_SV of the largest or an extent beyond WEAK_EXTENT
    is reported as poorly determined.
    """
    n_g = len(problem.free)
    if n_g == 0:
        return [], []
    names = problem.free
    # scaled global block after projecting out the local parameters
    Jg = jac[:, :n_g]
    Jl = jac[:, n_g:]
    if Jl.shape[1]:
        q, _ = np.linalg.qr(Jl)
        Jg = Jg - q @ (q.T @ Jg)
    cn = np.linalg.norm(Jg, axis=0)
    problems = []
    dead = [names[i] for i in range(n_g) if not np.isfinite(cn[i]) or cn[i] <= SINGULAR_SV * max(float(np.max(cn)), 1.0)]
    if dead:
        problems.append("the residuals do not change with " + ", ".join(dead)
                        + " (a zero column of the Jacobian: the data do not determine "
                        + ("it" if len(dead) == 1 else "them") + ")")
    cn_safe = np.where(cn > 0, cn, 1.0)
    try:
        _, sv, vt = np.linalg.svd(Jg / cn_safe, full_matrices=False)
    except np.linalg.LinAlgError:
        return ["the Jacobian's singular values could not be computed"], problems + ["singular value decomposition failed"]
    s0 = float(sv[0]) if sv.size else 0.0
    rel = sv / s0 if s0 > 0 else np.zeros_like(sv)
    lines = [f"singular values of the column-normalised Jacobian (global block): {', '.join(f'{v:.3g}' for v in sv)}"
             + (f"; relative to the largest: {', '.join(f'{v:.2g}' for v in rel)}" if s0 > 0 else "")]
    if s0 <= 0:
        problems.append("every singular value of the Jacobian is 0: no free parameter changes the residuals")
        lines.append("NOT determined: no free parameter changes the residuals (every singular value is 0)")
        return lines, problems
    # 1-sigma extent of each singular direction in parameter units
    if values is None:
        values = np.array([get_value(problem.base, n) for n in names])
    values = np.asarray(values, dtype=float)
    typ = problem.scale_g
    # a value's own size is its scale; near 0 (a friction term at its bound, a sensor at
    # the pivot) a hundredth of its typical size
    scale = np.maximum(np.abs(values), 0.01 * typ)
    rms = 1.0
    if resid is not None and len(resid) > jac.shape[1]:
        rms = float(np.sqrt(np.sum(np.square(resid)) / (len(resid) - jac.shape[1])))
    weak, singular = [], []
    for k in range(len(sv)):
        with np.errstate(divide="ignore", invalid="ignore"):
            step = vt[k] / cn_safe * typ * rms / sv[k]  # parameter units
        extent = np.abs(step) / scale
        order = np.argsort(-np.where(np.isfinite(extent), extent, np.inf))[:3]
        comb = ", ".join(f"{names[i]} by {_fmt_extent(step[i], extent[i])}" for i in order)
        worst = float(np.max(extent)) if np.all(np.isfinite(extent)) else math.inf
        if rel[k] <= SINGULAR_SV or worst > UNDETERMINED_EXTENT:
            singular.append(f"NOT determined (singular value {sv[k]:.2g}, {rel[k]:.2g} of the largest): 1 sigma "
                            f"moves {comb}")
        elif rel[k] < WEAK_SV or worst > WEAK_EXTENT:
            weak.append(f"poorly determined combination (singular value {sv[k]:.2g}, {rel[k]:.2g} of the "
                        f"largest): 1 sigma moves {comb}")
        elif k == len(sv) - 1:
            lines.append(f"weakest combination (singular value {sv[k]:.2g}, {rel[k]:.2g} of the largest): 1 sigma "
                         f"moves {comb}")
    lines += singular + weak
    if singular:
        problems.append(f"{len(singular)} combination(s) of the free parameters not determined by the data "
                        "(a singular value of 0 or numerically 0)")
    if not singular and not weak and not dead:
        lines.append(f"every free parameter is determined by the data (no singular value below {WEAK_SV:g} of the "
                     f"largest; 1 sigma along every combination within {100 * WEAK_EXTENT:.0f} % of the values)")
    return lines, problems


def _fmt_extent(step: float, extent: float) -> str:
    if not np.isfinite(step):
        return "any amount"
    return f"{step:+.2g} ({100 * extent:.2g} %)"


def _motion_problems(per: list[RecordingError_]) -> list[str]:
    """The recordings whose cart (or rod) moves while the fitted twin's does not."""
    out = []
    for r in per:
        meas = sum(abs(m) for _, m, _ in r.travel)
        pred = sum(abs(q) for _, _, q in r.travel)
        if meas >= MOVING_COUNTS and not pred >= STUCK_FRACTION * meas:
            out.append(f"{r.name}: the recording's cart moves {meas:.0f} counts over its pulses but the fitted "
                       f"twin's moves {pred:.1f} (its drive does not overcome the cart's friction, or the fit "
                       "stopped where nothing moves)")
        am, ap = r.swing
        if np.isfinite(am) and am >= MOVING_ANGLE and not ap >= STUCK_FRACTION * am:
            out.append(f"{r.name}: the recording's rod moves over {am:.2f} rad but the fitted twin's over "
                       f"{ap:.3f} rad")
    return out


def _sd_problems(free, sd) -> list[str]:
    bad = [n for n, s in zip(free, sd) if not (np.isfinite(s) and s > 0)]
    if not bad:
        return []
    return ["no uncertainty for " + ", ".join(f"{n} (+/- {s:.2g})" for n, s in zip(free, sd) if n in bad)
            + ": an uncertainty of exactly 0 or nan means the data do not determine the value"]


def _series_sizes(problem: Problem) -> list[int]:
    """Lengths of the residual vector's time series, in order (per experiment: the valid
    angles, then the encoder)."""
    out = []
    for e in problem.exps:
        out += [int(np.count_nonzero(np.isfinite(e.theta_meas))), len(e.enc_meas)]
    return out


def _hac_covariance(J: np.ndarray, r: np.ndarray, sizes, lags: int) -> np.ndarray:
    """Covariance (n_vars, n_vars) of the least-squares estimate with serially correlated
    residuals: Newey-West, ``(J'J)^-1 B (J'J)^-1`` with B the scores' ``J_t r_t`` covariance
    summed over lags up to ``lags`` samples (Bartlett weights) within each series of
    ``sizes`` (rows of J (n, n_vars) and r (n,) in order).  With independent residuals it
    is the usual ``(J'J)^-1 r'r / dof``.  Why: the encoder's quantisation error and the
    model's misfit persist for many samples (a cart at rest reads one count for seconds)."""
    A = np.linalg.pinv(J.T @ J)
    G = J * r[:, None]  # per-row scores
    B = G.T @ G
    start = 0
    for n in sizes:
        g = G[start:start + n]
        for lag in range(1, min(lags, n - 1) + 1):
            c = g[lag:].T @ g[:-lag]
            B += (1.0 - lag / (lags + 1.0)) * (c + c.T)
        start += n
    dof = max(len(r) - J.shape[1], 1)
    return A @ B @ A * (len(r) / dof)


def _check_max_nfev(max_nfev) -> int:
    if isinstance(max_nfev, bool) or not isinstance(max_nfev, (int, np.integer)) or max_nfev < 1:
        raise ParameterError(f"max_nfev: must be a whole number of at least 1 (got {max_nfev!r})",
                             argument="max_nfev")
    return int(max_nfev)


def check_drive_data(free, recordings) -> None:
    """Refuse free drive parameters (cart, motor, drive, track, the encoder's scale) when
    no recording has a pulse: the cart then stays braked and nothing determines them."""
    drive = [n for n in free if needs_pulses(n)]
    if drive and not any(r.pulses for r in recordings):
        raise ParameterError(
            f"free: {', '.join(drive)} {'needs' if len(drive) == 1 else 'need'} a recording with a pulse (the drive "
            "moves the cart only in a pulse recording; "
            + ", ".join(r.name for r in recordings) + " " + ("has" if len(recordings) == 1 else "have")
            + " none): add a pulse recording or fit only the pendulum (pendulum.*, sensors.accel_*)",
            argument="free")


@contextlib.contextmanager
def _step(bar, label: str):
    """One step of the bar: ``label`` shown while it runs, counted when it ends."""
    bar.set_postfix_str(label, refresh=True)
    yield
    bar.update(1)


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
    with _step(bar, label):
        sol = least_squares(problem.residuals, z0, jac=problem.jacobian, bounds=(lo, hi),
                            loss="soft_l1", f_scale=3.0, x_scale="jac", max_nfev=max_nfev,
                            xtol=TOL, ftol=TOL)
    problem.progress = NO_BAR  # what is evaluated after (the delay scan) is another step
    g, locs = problem.unpack(sol.x)
    try:
        params = problem.params_of(g)
    except ParameterError:
        params = None
    return sol, problem, params, locs


#: The most evaluations each starting point gets in :func:`_screen_starts`: enough to rank
#: them, and the first stage goes on from the winner.  On shared/data/rig and on the
#: synthetic drives of tests/test_fit_robust.py the same start wins as after 25 (the
#: stages' budget), and the fitted values move by at most 3 % of a sigma; 25 each made the
#: screening a third of the whole fit's work.
SCREEN_NFEV = 8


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


@blas_threads(1)  # BLAS at one thread during the fit, restored after (identify/_blas.py)
def fit(recordings, free=DEFAULT_FREE, base: Params | None = None, progress: bool = True,
        max_nfev: int = 25, experiments: list[Experiment] | None = None,
        stages: tuple = (6.0, None), starts=None, sources=None, scan_delay: bool = True,
        drift: bool = False) -> FitResult:
    """Fit the free parameters to recordings (a list of :class:`Recording` or paths).

    Parameters
    ----------
    recordings : cleaned recordings or paths (ESP32 format).
    free : names to fit (``section.key`` or ``pendulum.equivalent_length``); drive names
        need a recording with a pulse (:func:`check_drive_data`).
    base : starting / fixed values (default: :func:`initial_guess`).
    progress : show a progress bar (:func:`pendulum_twin.progress.progress_bar`: tqdm, the
        optional extra 'progress', on a terminal): one step per least-squares run and
        the uncertainties, the running step and its evaluations in the postfix.
    max_nfev : the most evaluations per stage (at least 1).
    stages : seconds of each recording fitted in each stage (None: all of it).
    starts : [(label, Params), ...]: starting points to try (default: ``base`` alone;
        :func:`~pendulum_twin.identify.guess.candidate_starts` makes them); each is fitted
        through the first stage, the one with the least cost goes on.
    sources : text lines on where the values came from (reported).
    drift : per-recording session factors on the drive (motor.k) and the cart's dry friction,
        fitted beside the shared values (:func:`_add_session_factors`; the rig changes from
        one lab session to the next).
    scan_delay : scan sensors.accel_delay (:data:`DELAY_SCAN`) on pulse recordings unless
        it is free; False keeps ``base``'s value (a parameter file's values not freed are
        kept).

    Returns a :class:`FitResult`; ``success`` is False (with the reason) when the solver
    does not converge, the result is not finite or not physical, or the fit is degenerate
    (the recording moves and the twin does not, a free parameter not determined, an
    uncertainty of exactly 0).
    """
    t_start = time.perf_counter()
    max_nfev = _check_max_nfev(max_nfev)
    recs = [r if isinstance(r, Recording) else load_recording(r) for r in recordings]
    free = check_free(free)
    check_drive_data(free, recs)
    if base is None:
        base = starts[0][1] if starts else initial_guess(recs, free=free)
    starts = list(starts) if starts else [("start", base)]
    # every simulated segment of every recording (releases, pulse clusters), each from its
    # own start; rest and a hand on the rod are not fitted
    exps = experiments or [e for r in recs for e in prepare_all(r, base)]
    if drift:
        _add_session_factors(exps, free)
    init0 = [e.local_init.copy() for e in exps]  # the measured guesses (see prepare)
    passes = list(stages) + [None]
    # one step per least-squares run (each start screened, each round of initial states,
    # each stage) and the uncertainties: a total known before the fit starts
    with progress_bar((len(starts) if len(starts) > 1 else 0) + len(passes) + 3, "fit", progress, "step") as bar:
        sol, problem, tried, chosen = _staged(exps, init0, starts, free, passes, max_nfev, bar)
        with _step(bar, "uncertainties"):
            ok, message, params, g, sd, corr, per, ident, problems = _judge(problem, sol, exps, free, base,
                                                                            max_nfev, scan_delay)
    starts_text = [f"{label}: cost {c:.4g}" + ("  <- kept" if label == chosen else "") for label, c in tried]
    if starts_text:
        starts_text.insert(0, "(the drive alone fitted on the first stage of the pulse recordings; the cheapest "
                              "went on)")
    fixed = FIXED_NOTE if scan_delay else FIXED_NOTE.replace("sensors.accel_delay scanned",
                                                             "sensors.accel_delay as given")
    return FitResult(ok, message, params, free, g, sd, float(sol.cost), per, ident, fixed,
                     time.perf_counter() - t_start, problem.n_eval, corr, list(sources or []), starts_text, problems)


def _staged(exps, init0, starts, free, passes, max_nfev, bar):
    """The stages of :func:`fit` (``passes``: seconds of each recording per stage, the
    last None: all of it, with the initial states estimated afresh before it), after the
    starts are screened; returns (the last stage's solution, its problem with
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
        if n_pass in (0, len(passes) - 1):
            # every recording's initial state from its measured guess, fitted under the
            # values so far (the starting ones; then the fitted ones)
            with _step(bar, "initial states"):
                for e, local in zip(exps, _initial_states(exps, init0, current, max_nfev=15)):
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


def _judge(problem: Problem, sol, exps, free, base: Params, max_nfev: int, scan_delay: bool):
    """What :func:`fit` reports on its last stage: the sensor delay scanned, the
    uncertainties, the per-recording errors, identifiability, and whether the result is
    a success; returns (ok, message, params, values, sd, correlation, per recording,
    identifiability lines, problems)."""
    if scan_delay:
        delay_note = _scan_delay(problem, sol.x, free)
    else:
        delay_note = (f"sensors.accel_delay = {1e3 * problem.base.sensors.accel_delay:.3g} ms kept as given "
                      "(not scanned)")
    g, locs = problem.unpack(sol.x)
    ok = bool(sol.success) and np.all(np.isfinite(sol.x))
    message = sol.message
    try:
        params = problem.params_of(g)
    except ParameterError as exc:
        params, ok, message = base, False, f"fitted values are not physical: {exc}"
    # uncertainties: the Gauss-Newton covariance with the residuals' serial correlation
    # (the residual variance alone assumes every sample independent: the sd came out up
    # to 10 x too small on a simulated recording, the truth 3-5 of them away)
    J = sol.jac
    r = sol.fun
    try:
        cov = _hac_covariance(J, r, _series_sizes(problem), HAC_LAGS)
        sd_z = np.sqrt(np.clip(np.diag(cov), 0, None))
        dg = np.sqrt(np.clip(np.diag(cov)[:len(free)], 1e-300, None))
        corr = cov[:len(free), :len(free)] / np.outer(dg, dg)
    except np.linalg.LinAlgError:
        sd_z = np.full(len(sol.x), np.nan)
        corr = None
    sd = sd_z[:len(free)] * problem.scale_g
    problem.locals = locs
    spread_note = ""
    if ok and np.all(np.isfinite(sd)):
        sd, spread_note = _release_spread(exps, params, free, sd)
    per = _evaluate(problem, sol.x)
    ident, problems = _identifiability(problem, J, g, r)
    ident += [delay_note] if delay_note else []
    ident += [spread_note] if spread_note else []
    problems = _motion_problems(per) + problems + _sd_problems(free, sd)
    if not ok and sol.status == 0:
        message = f"did not converge within {max_nfev} evaluations ({sol.message})"
    if problems:
        message = ("degenerate fit: " if ok else f"{message}; and degenerate: ") + "; ".join(problems)
        ok = False
    return ok, message, params, g, sd, corr, per, ident, problems


#: Local names of the session factors (``fit(drift=True)``) and their prior's sigma: a
#: lab session's drive and friction within about 10 % of the shared values.
DRIFT_NAMES = ("drive_factor", "friction_factor")
DRIFT_SIGMA = 0.1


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


#: Releases at least this long [s] are refitted one by one to measure the uncertainty.
SPREAD_MIN_SECONDS = 8.0
#: ... when there are at least this many of them.
SPREAD_MIN_RELEASES = 3


def _release_spread(exps, params: Params, free, sd: np.ndarray) -> tuple[np.ndarray, str]:
    """The sigmas checked against repeated experiments of the rig (issue "Calibration that
    works on any rig's recordings", item 7): with SPREAD_MIN_RELEASES free swings or more,
    the pendulum's free parameters are refitted on each swing alone (from the joint fit),
    and a sigma smaller than the spread of those fits divided by sqrt(n) (the sigma of their
    mean, which the joint fit is) is inflated to it.  The residual model (HAC over 2 s)
    cannot see what changes from one release to the next (the pivot's friction does).
    Returns (sd, a line for the report; "" when not checked)."""
    names = [n for n in free if not needs_pulses(n)]
    swings = [e for e in exps if e.kind == "swing" and e.t[-1] - e.t[0] >= SPREAD_MIN_SECONDS]
    if len(swings) < SPREAD_MIN_RELEASES or not names:
        return sd, ""

    def refit(e):
        pr = Problem([e], params, names)
        pr.locals = [e.local_init.copy()]
        lo, hi = pr.bounds()
        z0 = np.clip(pr.x0(), lo, hi)
        one = least_squares(pr.residuals, z0, jac=pr.jacobian, bounds=(lo, hi),
                            loss="soft_l1", f_scale=3.0, x_scale="jac", max_nfev=10, xtol=1e-6, ftol=1e-6)
        return pr.unpack(one.x)[0]

    vals = np.array(_side_by_side(refit, swings))
    of_mean = np.std(vals, axis=0, ddof=1) / math.sqrt(len(swings))
    sd = sd.copy()
    parts = []
    for j, n in enumerate(names):
        k = free.index(n)
        factor = of_mean[j] / sd[k] if sd[k] > 0 else math.inf
        parts.append(f"{n} x{max(factor, 1.0):.2g}")
        sd[k] = max(sd[k], of_mean[j])
    return sd, (f"uncertainties checked against {len(swings)} free swings refitted one by one: a sigma below "
                f"the spread of those fits / sqrt({len(swings)}) is raised to it ({', '.join(parts)})")


def initial_guess(recordings, base: Params | None = None, free=DEFAULT_FREE) -> Params:
    """Starting values (:func:`~pendulum_twin.identify.guess.starting_point`): without
    ``base`` the lab1 preset with the built-in guesses, the sensors calibrated where the
    recordings allow, the equivalent length from the small-swing frequency, the free drive
    values from the recordings' pulses; with ``base`` its values wherever ``free`` does
    not name them."""
    return guess_params(recordings, base, free)


def estimate_initial_state(exp: Experiment, params: Params, max_nfev: int = 30,
                           window: float | None = 3.0) -> tuple[np.ndarray, float]:
    """The recording's initial-state unknowns (and sensor zero) for fixed parameters.

    A least-squares fit of only the local parameters (see :mod:`.experiment`), started
    from a few initial rates (the measured one scaled by 0.7, 1 and 1.3) for a release by
    hand, where a wrong start can end in a neighbouring swing; on the first ``window``
    seconds first, then on the whole recording.  Returns (local values, cost).
    """
    starts = [exp.local_init]
    if window is not None and exp.t[-1] - exp.t[0] > 2 * window:
        # first the start alone (a model that drifts in phase later on must not pull the
        # initial state to a neighbouring swing), then the whole recording from there
        local, _ = estimate_initial_state(head(exp, window), params, max_nfev, window=None)
        starts = [local]
    if "theta_dot0" in exp.local_names:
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


def unique_recordings(paths, log=print) -> list:
    """The recordings with each file once: the same file named twice, or through a link or
    another path, would count twice; each repeat is reported through ``log`` (to stderr)."""
    seen, unique = {}, []
    for path in paths:
        key = os.path.realpath(path)
        if key in seen:
            log(f"{path}: the same file as {seen[key]}; read once", file=sys.stderr)
            continue
        seen[key] = path
        unique.append(path)
    return unique


def fit_paths(paths, free=None, base: Params | None = None, strict: bool = False, progress: bool = True,
              max_nfev: int = 25, log=print, base_label: str | None = None, guess: bool = True,
              drift: bool = False) -> FitResult:
    """What ``pendulum-twin fit`` does: load, sort, calibrate, fit.

    Unusable files (dead sensor, unknown format, no rows) are skipped with the reason
    (``strict``: raised); the reader's notes on each file (rows dropped, masked, gaps
    flagged) are logged; hand-rotation files calibrate the accelerometer, a manifest
    beside the files with tape readings the encoder; swings and pulse recordings are
    fitted.  ``free`` None: :data:`DEFAULT_FREE`, or :data:`PENDULUM_FREE` without pulses;
    drive names without a pulse recording are refused.  ``base``: the user's parameters
    (named ``base_label`` in the report): every value not freed is kept as it is (the
    sensor delay is then not scanned either), except the sensor constants the recordings
    calibrate (hand rotations, a manifest's tape readings).
    ``guess`` False: start from ``base`` as it is (no guess, one start).
    """
    max_nfev = _check_max_nfev(max_nfev)
    if free is not None:
        free = check_free(free)
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    paths = unique_recordings(paths, log)
    recs, dyn = [], []
    for path in paths:
        try:
            rec = load_recording(path)
        except RecordingError as exc:
            if strict:
                raise
            log(f"skipped {exc}", file=sys.stderr)
            continue
        for note in rec.report:
            log(f"{rec.name}: {note}")
        kind = kind_of(rec)
        recs.append(rec)
        if kind in ("swing", "pulses"):
            dyn.append(rec)
        elif kind == "x-only":
            dyn.append(rec)
            log(f"{rec.name}: the {rec.format} format has no z axis: the angle from the x axis alone, "
                "compared below 80 degrees")
        elif kind == "rest":
            log(f"skipped {rec.path}: the rod never moves", file=sys.stderr)
    # only recordings with a segment to simulate (a free swing, a pulse cluster) are fitted
    cut_with = base if base is not None else preset(default_preset())
    kept = []
    for rec in dyn:
        segs = segment(rec, cut_with)
        if any(sg.kind in ("swing", "pulses") for sg in segs):
            kept.append(rec)
        else:
            log(f"skipped {rec.path}: nothing to simulate (no free swing, no pulse):\n"
                + segments_summary(rec, segs), file=sys.stderr)
    dyn = kept
    if not dyn:
        raise RecordingError("no usable swing or pulse recording among " + ", ".join(map(str, paths)))
    if free is None:
        free = DEFAULT_FREE if any(r.pulses for r in dyn) else PENDULUM_FREE
    check_drive_data(free, dyn)
    start = starting_point(recs, base, free, label=base_label, guess=guess)
    starts = candidate_starts(start, free, dyn) if guess else [("start", start.params)]
    log(f"fitting {len(free)} parameters to {len(dyn)} recordings: " + ", ".join(r.name for r in dyn))
    return fit(dyn, free=free, base=start.params, progress=progress, max_nfev=max_nfev, starts=starts,
               sources=start.sources, scan_delay=base is None, drift=drift)

"""What the fit reports on its result: the uncertainties and what the data determine.

What is identifiable (MODEL.md): motion fixes the pendulum's equivalent length
J_p / (m l) and each pivot friction term per m l, not m or l themselves; the cart's
response fixes the drive per effective mass.  :func:`_judge` gives the free parameters'
1-sigma uncertainties from the Jacobian (Newey-West, :func:`_hac_covariance`: scaled by the
residuals' variance and serial correlation; checked against the spread of repeated free
swings, :func:`_release_spread`), and :func:`_identifiability` says from the singular
values of the scaled Jacobian which combinations the data determine.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import least_squares

from ..errors import ParameterError
from ..physics.params import Params
from .free import get_value, needs_pulses
from .problem import Problem, RecordingError_, _evaluate, _side_by_side
from .stages import _scan_delay

#: Lags of the uncertainty's serial correlation [samples]: 2 s (two small swings; a rest
#: between pulses).
HAC_LAGS = 80

#: Releases at least this long [s] are refitted one by one to measure the uncertainty.
SPREAD_MIN_SECONDS = 8.0
#: ... when there are at least this many of them.
SPREAD_MIN_RELEASES = 3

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


def _judge(problem: Problem, sol, exps, free, base: Params, max_nfev: int, scan_delay: bool):
    """What :func:`~.fit.fit` reports on its last stage: the sensor delay scanned, the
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
        message = (f"did not converge: the last stage used up its limit of {max_nfev} least-squares evaluations "
                   f"per stage (max_nfev; raise it: `fit --max-nfev {2 * max_nfev}`)")
    if problems:
        message = ("degenerate fit: " if ok else f"{message}; and degenerate: ") + "; ".join(problems)
        ok = False
    return ok, message, params, g, sd, corr, per, ident, problems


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

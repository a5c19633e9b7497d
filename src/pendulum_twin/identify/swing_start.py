"""The pendulum's start from a recording's free swing: the small-swing period
(:func:`small_swing_period`, from the recording alone), the turning points of the free
decay and the sensor's place on the rod (:func:`free_decay`), the pivot's friction per
m l from the decay's shape (:func:`pivot_guess`), the sensor's radius
(:func:`sensor_radius_guess`), and :func:`pendulum_from_decay`, which puts them into a
parameter set for :func:`pendulum_twin.identify.guess.starting_point`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..data.recording import Recording
from ..data.swing import free_swing_start, recording_swing
from ..estimate.calibration import rest_segments
from ..physics.conventions import wrap_angle
from ..physics.params import Params
from ..physics.sensors import COUNT_MAX, COUNT_MIN, STANDARD_G
from .free import _bounds
from .kinds import kind_of
from .sensor_start import offsets_from_rest

#: Pivot friction starting point (Coulomb + air drag, no viscous term: see identify.fit).
PIVOT_GUESS = {"pendulum.viscous": 0.0, "pendulum.dry": 1.5e-3, "pendulum.drag": 5e-5}


def small_swing_period(rec: Recording) -> float | None:
    """The small-swing period [s] of a recording's free swing, or None where it has none
    to measure (fewer than three periods of free swing, no z axis).

    1 / the ``small_swing_frequency`` of :func:`~pendulum_twin.data.swing.recording_swing`
    (the twin's one estimate: the pendulum's model fitted over a stretch after the last
    pulse and the release, the amplitude's lengthening taken out, a wider band where the
    swing stays large) of the angle of the recording's own counts, atan2(ax, az) with no
    calibration: the estimate depends on the recording alone, not on a parameter set.
    """
    fit = recording_swing(rec)
    return None if fit is None else 1.0 / fit.small_swing_frequency


#: Half swings below this amplitude [rad] end the decay the pivot's friction is read from
#: (the sensor's noise and the pivot's stiction take over).
MIN_HALF_SWING = 0.03
#: Half swings beyond this amplitude [rad] place the sensor on the rod: the centripetal
#: part of its reading at the bottom, 2 d (g / L)(1 - cos A), is then 0.03 g or more for
#: d = 3 cm on our rod, ten times the sensor's noise.
RADIUS_HALF_SWING = 0.5
#: A half swing this much (and 5 %) larger [rad] than the smaller of the two before it ends
#: the decay (a hand, a pulse).
REGROWTH = 0.02
#: The pivot's friction names the decay determines (per m l), in the order of their loss
#: columns.
PIVOT_NAMES = ("pendulum.dry", "pendulum.viscous", "pendulum.drag")
#: d / (J_p/(m l)) searched for the sensor's position (the reading's tangential gain 1 - rho
#: stays above 0.05: beyond, the reading would not show the swing).
RHO_RANGE = (-0.45, 0.95)


@dataclass
class FreeDecay:
    """A recording's free swing read from its own counts (:func:`free_decay`).

    t, amp : (K,) times [s] and amplitudes [rad] about the vertical of the turning points
    of its half swings, in order, while the swing decays; rho : the sensor's position on
    the rod over the equivalent length, d / (J_p/(m l)) (nan: no half swing large enough
    to tell).
    """

    name: str
    t: np.ndarray
    amp: np.ndarray
    rho: float


def _calibrated_axes(rec: Recording, p: Params):
    """(X, Z, one_g): the axes in z counts (the offsets out, the x axis's sign and gain
    ratio undone), nan where masked or clipped, and 1 g in those counts from the
    recording's own rest (the rod still, hanging or held: the reading is 1 g), else
    ``p``'s gain.  The x offset is the recording's own where it hangs at rest
    (:func:`offsets_from_rest`: x reads 0 there, within the pivot's stiction); the z
    offset ``p``'s (a rest tells it from the gain only through the gain)."""
    rest = offsets_from_rest([rec], p)
    if rest is not None:
        p = p.replace({"sensors.accel_x_offset": rest[0]["sensors.accel_x_offset"]})
    sp = p.sensors
    ax, az = np.asarray(rec.ax, dtype=float), np.asarray(rec.az, dtype=float)
    clipped = (ax <= COUNT_MIN) | (ax >= COUNT_MAX) | (az <= COUNT_MIN) | (az >= COUNT_MAX)
    X = np.where(clipped, np.nan, sp.accel_x_sign * (ax - sp.accel_x_offset) / sp.accel_x_gain_ratio)
    Z = np.where(clipped, np.nan, az - sp.accel_z_offset)
    mags = [np.hypot(X[i0:i1], Z[i0:i1]) for i0, i1 in rest_segments(rec)]
    mags = np.concatenate(mags) if mags else np.zeros(0)
    mags = mags[np.isfinite(mags)]
    one_g = float(np.median(mags)) if mags.size >= 10 else sp.accel_counts_per_g * p.world.g / STANDARD_G
    return X, Z, one_g


def _turning_points(t, a):
    """(indices, signed refined values) of the extreme of ``a`` (n,) in each half swing (a
    run on one side of 0, by more than MIN_HALF_SWING / 2), through a parabola over the
    three samples around it; the first and last runs only if their extreme is inside."""
    h = 0.5 * MIN_HALF_SWING
    side = np.where(a > h, 1, np.where(a < -h, -1, 0))
    nz = np.flatnonzero(side)
    if nz.size < 3:
        return np.zeros(0, dtype=int)
    side = side[nz]
    cuts = np.flatnonzero(np.diff(side)) + 1
    out = []
    for run in np.split(nz, cuts):
        lo, hi = run[0], run[-1]
        i = lo + int(np.argmax(np.abs(a[lo:hi + 1])))
        if 0 < i < len(a) - 1 and lo < i < hi:
            out.append(i)
    return np.array(out, dtype=int)


#: Samples either side of a turning point the parabola is fitted over (+/-50 ms at 25 ms:
#: a 1 Hz swing's cosine departs from it by 4e-4 of the amplitude there).
PEAK_HALF_WIDTH = 2


def _peak_filters(t, idx):
    """Per turning point, (the sample indices idx - PEAK_HALF_WIDTH .. + PEAK_HALF_WIDTH
    (m, w), their times from it (m, w), the least-squares parabola's coefficient rows
    (m, 3, w)), for :func:`_refined` (the times do not change with the angle)."""
    rows = np.clip(idx[:, None] + np.arange(-PEAK_HALF_WIDTH, PEAK_HALF_WIDTH + 1)[None, :], 0, len(t) - 1)
    s = t[rows] - t[idx][:, None]
    V = np.stack([s * s, s, np.ones_like(s)], axis=2)
    return rows, s, np.linalg.pinv(V)


def _refined(filters, a):
    """(times from each turning point [s], values) of the vertex of the least-squares
    parabola through the samples around each (:func:`_peak_filters`), kept within them;
    the sample itself where the parabola does not bend towards it."""
    rows, s, P = filters
    y = a[rows]
    c2, c1, c0 = np.einsum("mkw,mw->km", P, y)
    centre = a[rows[:, PEAK_HALF_WIDTH]]
    bends = c2 * centre < 0
    sv = np.where(bends, np.clip(-c1 / (2 * np.where(bends, c2, 1.0)), s.min(axis=1), s.max(axis=1)), 0.0)
    return sv, np.where(bends, c0 + c1 * sv + c2 * sv * sv, centre)


def free_decay(rec: Recording, p: Params) -> FreeDecay | None:
    """The turning points of a recording's free swing and the sensor's place on the rod
    (None: no z axis, or fewer than four half swings).

    After the last pulse and the release (:func:`~pendulum_twin.data.swing.free_swing_start`),
    the half swings of the reading's angle, each one's turning point refined by a
    least-squares parabola over five samples (:func:`_refined`); the decay ends at the first half swing below
    :data:`MIN_HALF_SWING` or larger than the two before it (:data:`REGROWTH`).  The vertical is the mean of each three
    turning points (p_k + 2 p_k+1 + p_k+2) / 4 (the pivot's dry friction moves each half
    swing's centre by the same amount either way), their median.

    The sensor at d on a rod of equivalent length L swinging freely reads (MODEL.md,
    energy conserved within a half swing) X = (1 - rho) g sin(theta) and
    Z = g ((1 + 2 rho) cos(theta) - 2 rho cos(A)), rho = d / L, A the half swing's
    amplitude (at its turning points theta_dot = 0: Z = g cos A): the samples lie on the
    ellipse (X / (1 - rho))^2 + ((Z + 2 rho g cos A) / (1 + 2 rho))^2 = g^2, which gives
    rho from the half swings above :data:`RADIUS_HALF_SWING` (a grid over
    :data:`RHO_RANGE`, then refined; cos A interpolated in time between the turning
    points); the amplitudes are those of atan2(X / (1 - rho), Z), the angle itself at the
    turning points.
    """
    from scipy.optimize import minimize_scalar
    if not rec.has_z:
        return None
    X, Z, one_g = _calibrated_axes(rec, p)
    ok = np.isfinite(X) & np.isfinite(Z)
    t, X, Z = rec.t[ok], X[ok], Z[ok]
    if len(t) < 20:
        return None
    keep = t >= free_swing_start(t, np.arctan2(X, Z), rec.pulses)
    t, X, Z = t[keep], X[keep], Z[keep]
    if len(t) < 20:
        return None
    phi = np.arctan2(X, Z)
    c0 = float(np.median(phi))
    idx = _turning_points(t, wrap_angle(phi - c0))
    if idx.size < 4:
        return None

    filters = _peak_filters(t, idx)

    def peaks(rho):
        shift, value = _refined(filters, wrap_angle(np.arctan2(X / (1.0 - rho), Z) - c0))
        return t[idx] + shift, value

    big = np.flatnonzero(np.abs(wrap_angle(phi[idx] - c0)) > RADIUS_HALF_SWING)
    rho = math.nan
    if big.size >= 2:
        # the samples of the large half swings (from the turning point before to the next)
        span = np.zeros(len(t), dtype=bool)
        for k in big:
            span[idx[max(k - 1, 0)]:idx[min(k + 1, len(idx) - 1)] + 1] = True

        def cost(r):
            tp, vp = peaks(r)
            cos_a = np.interp(t[span], tp, np.cos(np.abs(vp)))
            res = np.hypot(X[span] / (1.0 - r), (Z[span] + 2 * r * one_g * cos_a) / (1.0 + 2 * r)) / one_g - 1.0
            return float(np.sum(np.sqrt(1.0 + (res / 0.02) ** 2)))

        grid = np.linspace(*RHO_RANGE, 29)  # 0.05 apart: the cost is smooth in rho
        costs = [cost(r) for r in grid]
        k = int(np.argmin(costs))
        step = grid[1] - grid[0]
        rho = float(minimize_scalar(cost, bounds=(max(grid[k] - step, RHO_RANGE[0]), min(grid[k] + step, RHO_RANGE[1])),
                                    method="bounded", options={"xatol": 1e-4}).x)
    tp, vp = peaks(0.0 if math.isnan(rho) else rho)
    if len(vp) >= 3:
        c = float(np.median((vp[:-2] + 2 * vp[1:-1] + vp[2:]) / 4.0))
    else:
        c = float(np.median(vp))
    amp = np.abs(vp - c)
    end = len(amp)
    for k in range(len(amp)):
        # a half swing larger than the smaller of the two before, beyond the reading's
        # noise: a hand or a pulse, not the decay
        if amp[k] < MIN_HALF_SWING or (k and amp[k] > 1.05 * float(np.min(amp[max(k - 2, 0):k])) + REGROWTH):
            end = k
            break
    if end < 4:
        return None
    return FreeDecay(rec.name, tp[:end], amp[:end], rho)


#: Gauss-Legendre nodes and weights on [0, pi/2] for the viscous loss integral.
_GL_U, _GL_W = np.polynomial.legendre.leggauss(16)
_GL_U, _GL_W = 0.25 * np.pi * (_GL_U + 1.0), 0.25 * np.pi * _GL_W


def _half_swing_losses(amp, g: float, leq: float) -> np.ndarray:
    """(3, n) the energy per m l [m^2/s^2] one half swing of amplitude ``amp`` [rad] (n,)
    loses per unit of each of :data:`PIVOT_NAMES` per m l: the pendulum's swing
    theta_dot^2 = 2 (g / L) (cos theta - cos A) (L = J_p/(m l)), the losses integrated
    over theta from -A to A: dry 2 A; viscous 2 sqrt(2 g / L) int_0^A sqrt(cos theta -
    cos A) d theta (theta = A sin u, Gauss-Legendre); drag 4 (g / L)(sin A - A cos A)."""
    amp = np.minimum(np.asarray(amp, dtype=float), 3.1)
    th = amp[:, None] * np.sin(_GL_U)[None, :]
    visc = amp * np.sum(_GL_W * np.cos(_GL_U) * np.sqrt(np.maximum(np.cos(th) - np.cos(amp)[:, None], 0.0)), axis=1)
    return np.array([2.0 * amp, 2.0 * math.sqrt(2.0 * g / leq) * visc,
                     4.0 * (g / leq) * (np.sin(amp) - amp * np.cos(amp))])


def pivot_guess(decays, p: Params, free) -> tuple[dict, str] | None:
    """({name: value}, source text) of the free pivot friction names from the recordings'
    free decays (:func:`free_decay`) at ``p``'s equivalent length and m l (None: no free
    pivot name, or fewer than three full swings).

    The energy per m l at a turning point is g (1 - cos A); over each full swing (turning
    points k .. k+2) it falls by what its two half swings lose (:func:`_half_swing_losses`
    at each half swing's mean amplitude, the fixed names' part taken out), a sum that is
    linear in the friction terms per m l: non-negative least squares over every swing,
    each weighted by 1 / (sin A + 0.1) (the energy's noise, g sin A times the amplitude's).
    The shape of the decay is what tells the terms apart: dry friction shrinks a swing
    by the same angle every period (a linear envelope), viscous by the same fraction
    (an exponential), air drag by a fraction that grows with the amplitude.
    """
    names = [n for n in PIVOT_NAMES if n in free]
    decays = [d for d in decays if d is not None and len(d.amp) >= 4]
    if not names or not decays:
        return None
    g, leq = p.world.g, p.equivalent_length
    ml = p.pendulum.mass * p.pendulum.length
    fixed = np.array([0.0 if n in names else p.get(n) / ml for n in PIVOT_NAMES])
    cols = [PIVOT_NAMES.index(n) for n in names]
    rows, rhs, weights = [], [], []
    for d in decays:
        A = d.amp
        # each half swing at its mean amplitude (dry friction's loss, A_k + A_k+1, exact)
        per_half = _half_swing_losses(0.5 * (A[:-1] + A[1:]), g, leq)
        swing = per_half[:, :-1] + per_half[:, 1:]
        loss = g * (np.cos(A[2:]) - np.cos(A[:-2])) - fixed @ swing
        rows.append(swing[cols].T)
        rhs.append(loss)
        weights.append(1.0 / (np.abs(np.sin(A[:-2])) + 0.1))
    M, b, w = np.vstack(rows), np.concatenate(rhs), np.concatenate(weights)
    if len(b) < 3:
        return None
    from scipy.optimize import nnls
    per_ml, _ = nnls(M * w[:, None], b * w)
    values = {n: float(v * ml) for n, v in zip(names, per_ml)}
    text = (f"the free decay of {', '.join(d.name for d in decays)} ({len(b)} swings: "
            + ", ".join(f"{n}/(m l) = {v:.3g}" for n, v in zip(names, per_ml)) + ")")
    return values, text


def sensor_radius_guess(decays, p: Params) -> tuple[float, str] | None:
    """(sensors.accel_radius [m], source) from the decays' rho (:func:`free_decay`) at
    ``p``'s equivalent length, their median; None where no swing was large enough."""
    rhos = [(d.name, d.rho) for d in decays if d is not None and np.isfinite(d.rho)]
    if not rhos:
        return None
    rho = float(np.median([r for _, r in rhos]))
    lo, hi = _bounds("sensors.accel_radius", p)
    d = float(np.clip(rho * p.equivalent_length, lo, hi))
    return d, (f"the reading's centripetal part in the large half swings of {', '.join(n for n, _ in rhos)} "
               f"(d / (J_p/(m l)) = {rho:.3f})")


def pendulum_from_decay(recordings, p: Params, free, mark) -> Params:
    """``p`` with the free pivot friction (:func:`pivot_guess`) and the sensor's place on
    the rod (:func:`sensor_radius_guess`) from the recordings' free decays; where no
    swing was large enough to place the sensor, a given place that would shrink the
    reading's swing below half the rod's or invert it (|d / (J_p/(m l))| > 0.5: the
    lab1 preset's 0.3 m on a 0.25 m rod) is replaced by the pivot (0), which the fit
    refines."""
    decays = [free_decay(r, p) for r in recordings if kind_of(r) in ("swing", "pulses")]
    pivot = pivot_guess(decays, p, free)
    if pivot is not None:
        p = p.replace(pivot[0])
        mark(tuple(pivot[0]), pivot[1])
    if "sensors.accel_radius" in free:
        radius = sensor_radius_guess(decays, p)
        if radius is not None:
            p = p.replace({"sensors.accel_radius": radius[0]})
            mark(("sensors.accel_radius",), radius[1])
        elif abs(p.sensors.accel_radius / p.equivalent_length) > 0.5:
            p = p.replace({"sensors.accel_radius": 0.0})
            mark(("sensors.accel_radius",), "the pivot (0; no swing large enough to place the sensor, and the given "
                 "place would shrink or invert the reading's swing)")
    return p

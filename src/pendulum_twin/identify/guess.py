"""Sort recordings by what they show and make a starting point for the fit.

* :func:`kind_of`: 'calibration' (the rod turned slowly by hand: the reading stays at
  1 g while the angle covers more than 120 degrees), 'pulses' (sampling gaps), 'swing'
  (the rod moves, no pulse) or 'rest'.
* :func:`small_swing_period`: the small-swing period of a recording's free swing [s]
  (:func:`pendulum_twin.data.swing.recording_swing`, from the recording alone).
* :func:`free_decay`, :func:`pivot_guess`, :func:`sensor_radius_guess`: the turning points
  of a recording's free swing, the pivot's friction per m l from the decay's shape, the
  sensor's place on the rod from the reading's centripetal part.
* :func:`starting_point`: where the fit starts, and where each value came from: the
  sensors calibrated from the data where the data allow it (hand rotations, a manifest's
  tape readings), the equivalent length from the small-swing period, the pivot's
  friction and the sensor's place from the free decay, the drive from the recording's own
  pulses (:func:`drive_guess`); when the user gave parameters (a file, a preset) every
  value the fit does not free is theirs, untouched; without them the built-in guesses
  below fill in.
* :func:`candidate_starts`: the starting points a drive fit tries (the recording's guess,
  the given values, a drive twice and half as strong).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from ..data.recording import Recording
from ..data.swing import free_swing_start, recording_swing
from ..errors import ParameterError
from ..estimate.calibration import (
    calibrate_accelerometer,
    encoder_scale,
    load_manifest,
    rest_segments,
)
from ..physics.params import Params
from ..physics.conventions import wrap_angle
from ..physics.sensors import COUNT_MAX, COUNT_MIN, STANDARD_G, angle_from_counts
from .free import DEFAULT_FREE, EQ_LENGTH, _bounds, _typical, apply_values, get_value

#: Sensor calibration of the rig in shared/data/rig (calib_hand_rotation_*.csv, manifest
#: tape readings); used only when a fit is given neither parameters nor a calibration
#: recording.
RIG_SENSORS = {"sensors.accel_x_offset": -16.8, "sensors.accel_z_offset": 7.0,
               "sensors.accel_counts_per_g": 1005.8, "sensors.accel_x_gain_ratio": 1015.4 / 1005.8,
               "sensors.accel_x_sign": 1.0, "sensors.encoder_metres_per_count": 1.2584e-3}
#: Starting value of the sensor's position on the rod (at the pivot) when it is free.
SENSOR_GUESS = {"sensors.accel_radius": 0.0}
#: Drive starting point when the recordings give none (no pulse from rest): a geared motor
#: seen through a small effective pulley radius (the lab1 k = 0.0174 N m/A at r = 0.05 m
#: moves the cart a few cm per 200 ms pulse; the rig moves ~18 cm and stops within ~60 ms:
#: k / r must be ~15 times larger, and the effective mass about half the lab1 cart's).
DRIVE_GUESS = {"motor.k": 0.24, "drive.pulley_radius": 0.05, "cart.dry": 3.0, "drive.bridge_drop": 0.0,
               "cart.mass": 0.25}
#: Pivot friction starting point (Coulomb + air drag, no viscous term: see identify.fit).
PIVOT_GUESS = {"pendulum.viscous": 0.0, "pendulum.dry": 1.5e-3, "pendulum.drag": 5e-5}
#: Everything above: what a fit without given parameters starts from.
BUILTIN_GUESSES = {**RIG_SENSORS, **SENSOR_GUESS, **DRIVE_GUESS, **PIVOT_GUESS}

#: Parameters the drive guess can set (they enter the three ratios a pulse fixes).
DRIVE_RATIO_NAMES = ("motor.k", "cart.mass", "cart.dry", "cart.viscous", "motor.resistance", "motor.inertia",
                     "motor.viscous", "drive.supply_voltage", "drive.bridge_drop", "drive.pulley_radius")
#: A pulse is used by the drive guess when the encoder was still over this many sample
#: intervals before it (the cart starts from rest) ...
REST_INTERVALS = 2
#: ... and it moved the cart at least this many counts.
MIN_GUESS_TRAVEL = 3.0
#: ... with the rod this still before it [rad] (90th percentile of the reading's
#: distance from its median over 0.5 s): a rod swinging 0.02 rad pushes the cart with
#: m l theta omega^2, about 1 % of the dry friction of a cart that a pulse moves at all.
ROD_STILL = 0.02
#: Seconds of a pulse's response used by the guess (or up to the next pulse).
RESPONSE_WINDOW = 1.5
#: The guess uses at most this many pulses, the first ones of each recording first.
MAX_GUESS_PULSES = 6
#: Strength factors of the extra starting points of a drive fit.
STRENGTH_FACTORS = (2.0, 0.5)


def _offsets_from_rest(recordings, p: Params):
    """({sensors.accel_x_offset, sensors.accel_z_offset}, source) from the recordings' own
    rest segments (the rod hanging still: its angle is 0 within the pivot's stiction, a
    few hundredths of a radian), the axes' gains kept; None without a rest segment.
    Without a hand-rotation recording, this beats our rig's offsets for another rig."""
    xs, zs, names = [], [], []
    for rec in recordings:
        if not rec.has_z:
            continue
        for i0, i1 in rest_segments(rec):
            x, z = rec.ax[i0:i1], rec.az[i0:i1]
            ok = np.isfinite(x) & np.isfinite(z)
            # hanging, not held at an angle: x within a tenth of the reading of 0
            if np.count_nonzero(ok) >= 10 and np.median(z[ok]) > 0 and \
                    abs(np.median(x[ok])) < 0.1 * np.median(np.hypot(x[ok], z[ok])):
                xs.append(float(np.median(x[ok])))
                zs.append(float(np.median(z[ok])))
                names.append(rec.name)
    if not xs:
        return None
    one_g = p.sensors.accel_counts_per_g * p.world.g / STANDARD_G
    values = {"sensors.accel_x_offset": float(np.median(xs)),
              "sensors.accel_z_offset": float(np.median(zs)) - one_g}
    text = (f"the rest segments of {', '.join(sorted(set(names)))} (the rod hanging still, angle 0 within the "
            "pivot's stiction; no hand-rotation recording to calibrate from)")
    return values, text


def kind_of(rec: Recording, params: Params | None = None) -> str:
    if rec.pulses:
        return "pulses"
    if not rec.has_z:
        return "x-only"
    ok = rec.valid
    x, z = rec.ax[ok], rec.az[ok]
    mag = np.hypot(x, z) / np.median(np.hypot(x, z))
    ang = np.degrees(np.arctan2(x, z))
    spread = float(np.percentile(np.abs(mag - 1.0), 90))
    moving = float(np.ptp(ang)) > 10.0
    # slow hand rotation: the reading stays at 1 g (no centripetal or tangential part)
    # and the rod does not swing back and forth through the bottom
    if moving and spread < 0.08 and not _has_fast_swing(ang, rec.t):
        return "calibration"
    return "swing" if moving else "rest"


def _has_fast_swing(ang_deg: np.ndarray, t: np.ndarray) -> bool:
    # a free swing crosses the bottom many times; a hand rotation a few times at most
    a = ang_deg - np.median(ang_deg[-20:])
    crossings = np.count_nonzero(np.diff(np.sign(a[np.abs(a) > 2])) != 0)
    return crossings > 10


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


# -- the pendulum from the recording's free decay ------------------------------------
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
    (:func:`_offsets_from_rest`: x reads 0 there, within the pivot's stiction); the z
    offset ``p``'s (a rest tells it from the gain only through the gain)."""
    rest = _offsets_from_rest([rec], p)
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


# -- the drive from the recording's pulses -------------------------------------------
@dataclass
class PulseResponse:
    """The encoder's response to one pulse from rest: ``t`` [s] since the drive started
    (the samples after the gap), ``u`` counts moved in the pulse's direction, ``T`` the
    drive's length [s]."""

    name: str
    ms: int
    T: float
    t: np.ndarray
    u: np.ndarray

    def __str__(self) -> str:
        return f"{self.ms:+d} ms in {self.name} ({self.u[-1]:.0f} counts)"


def pulse_responses(recordings, params: Params, max_pulses: int = MAX_GUESS_PULSES) -> list[PulseResponse]:
    """The pulses that start with the cart at rest (the encoder still over
    :data:`REST_INTERVALS` sample intervals) and move it, with the rod still before them
    (its reading within :data:`ROD_STILL` of its median over the last 0.5 s), the first
    of each recording first (then the next of each, ...).  When no pulse finds the rod
    still, those with the cart at rest, the stillest rod first."""
    found = []  # (pulse's order in its recording, recording's order, swing [rad], response)
    for n_rec, rec in enumerate(recordings):
        enc = np.asarray(rec.encoder, dtype=float)
        theta = angle_from_counts(rec.ax, rec.az, params) if rec.has_z else np.full(len(rec), np.nan)
        for i, p in enumerate(rec.pulses):
            g = p.index
            if g < REST_INTERVALS or g + 2 > len(rec) - 1:
                continue
            if np.any(enc[g - REST_INTERVALS:g + 1] != enc[g]):
                continue  # the cart was rolling: the response is not from rest
            stop = rec.pulses[i + 1].index + 1 if i + 1 < len(rec.pulses) else len(rec)
            stop = min(stop, int(np.searchsorted(rec.t, p.end + RESPONSE_WINDOW)))
            k = np.arange(g + 1, stop)
            if k.size < 2:
                continue
            u = -math.copysign(1.0, p.ms) * (enc[k] - enc[g])  # counts grow towards -x (left)
            if u[-1] < MIN_GUESS_TRAVEL:
                continue
            before = theta[(rec.t > rec.t[g] - 0.5) & (np.arange(len(rec)) <= g)]
            before = before[np.isfinite(before)]
            swing = float(np.percentile(np.abs(before - np.median(before)), 90)) if before.size >= 3 else math.inf
            found.append((i, n_rec, swing, PulseResponse(rec.name, p.ms, abs(p.ms) / 1000.0, rec.t[k] - p.start, u)))
    still = [f for f in found if f[2] <= ROD_STILL]
    chosen = sorted(still, key=lambda f: (f[0], f[1])) if still else sorted(found, key=lambda f: f[2])
    return [f[3] for f in chosen[:max_pulses]]


#: The values the cart's response to a pulse depends on (:func:`cart_travel`).
_CART_NAMES = ("motor.k", "motor.resistance", "motor.inertia", "motor.viscous", "drive.supply_voltage",
               "drive.bridge_drop", "drive.pulley_radius", "cart.mass", "cart.dry", "cart.viscous",
               "cart.static_ratio", "pendulum.mass", "pendulum.length", "pendulum.inertia", "world.g")
#: Time step [s] of the grid that brackets the braked cart's stop (then bisected).
_STOP_STEP = 5e-3


def _cart_values(p: Params, names=(), values=()) -> dict:
    v = {n: p.get(n) for n in _CART_NAMES}
    v.update(zip(names, map(float, values)))
    return v


def _drive_forces(v: dict) -> tuple[float, float, float, float]:
    """(stall force F_s [N], damping D [N s/m], dry friction F_c [N], M_eq [kg]) of the
    values ``v`` (:func:`_cart_values`): F_s = (k / r) (V_s - V_d) / R,
    D = (k / r)^2 / R + c_x + B / r^2, M_eq = M + m + J / r^2."""
    r, R, k = v["drive.pulley_radius"], v["motor.resistance"], v["motor.k"]
    F_s = k * (v["drive.supply_voltage"] - v["drive.bridge_drop"]) / (R * r)
    D = k * k / (R * r * r) + v["cart.viscous"] + v["motor.viscous"] / (r * r)
    M = v["cart.mass"] + v["pendulum.mass"] + v["motor.inertia"] / (r * r)
    return F_s, D, v["cart.dry"], M


def cart_travel(v: dict, T: float, t) -> np.ndarray:
    """Travel [m] at times t >= T [s] since the drive started of a cart started at rest
    (the rod hanging still), driven for T [s] at full voltage, then braked (terminals
    shorted) until it stops; ``v``: the values of :data:`_CART_NAMES`.

    The physics (MODEL.md with L = 0, the rod's equation linearised about hanging, the
    pivot's friction left out): the cart sees the stall force F_s = (k / r) (V_s - V_d) / R
    while driven, the damping D = (k / r)^2 / R + c_x + B / r^2 (back-EMF, driven or
    braked alike) and the dry friction F_c against the motion::

        M_eq xdd + m l thdd = F - D xd,     m l xdd + J_p thdd = -m g l theta,

    with F = F_s - F_c driven and F = -F_c braked.  Each phase is linear with a constant
    force: (xd, theta, thd) relax to (F / D, 0, 0) through exp(B t) (B's eigenvalues: the
    cart's time constant, the rod's swing), solved exactly; the braked phase ends where
    xd reaches 0 and the cart stays (its dry friction holds it).  Without the rod this is
    ``M_eq xdd = F_s - D xd - F_c``: the travel of a pulse of length T and the time the
    cart takes to stop fix F_s / M_eq, D / M_eq and F_c / M_eq; the rod's reaction (it lags
    while the cart is driven and pulls it back while it stops) is what the linear rod
    adds.  A stall force below the static friction never breaks away: 0.
    """
    t = np.asarray(t, dtype=float)
    F_s, D, F_c, M = _drive_forces(v)
    if F_s <= F_c * v["cart.static_ratio"] or D <= 0.0:
        return np.zeros_like(t)
    ml = v["pendulum.mass"] * v["pendulum.length"]
    J = v["pendulum.inertia"] + ml * v["pendulum.length"]
    mgl = ml * v["world.g"]
    det = M * J - ml * ml
    p11, p12, p22 = J / det, -ml / det, M / det
    B = np.array([[-p11 * D, -p12 * mgl, 0.0], [0.0, 0.0, 1.0], [-p12 * D, -p22 * mgl, 0.0]])
    lam, V = np.linalg.eig(B)
    Vinv = np.linalg.inv(V)

    def phase(y0, F, s):
        """(x (n,), y (n, 3)) after s (n,) [s] of the phase with force F from y0 = (xd, th, thd)."""
        ys = np.array([F / D, 0.0, 0.0])
        c = Vinv @ (y0 - ys)
        e = np.exp(np.outer(s, lam))
        x = ys[0] * s + ((e - 1.0) / lam) @ (V[0] * c)
        y = ys + (e * c) @ V.T
        return x.real, y.real

    def speed(y0, F, s):
        c0 = V[0] * (Vinv @ (y0 - np.array([F / D, 0.0, 0.0])))
        return F / D + (np.exp(np.multiply.outer(s, lam)) @ c0).real

    xT, yT = phase(np.zeros(3), F_s - F_c, np.array([T]))
    xT, yT = float(xT[0]), yT[0]
    if yT[0] <= 0.0:
        return np.zeros_like(t)
    # the braked phase ends at the first zero of the speed: bracketed on a coarse grid,
    # then bisected
    grid = np.arange(0.0, max(float(np.max(t)) - T, 0.0) + 2 * _STOP_STEP, _STOP_STEP)
    below = np.flatnonzero(speed(yT, -F_c, grid) <= 0.0)
    if below.size:
        lo_s, hi_s = grid[below[0] - 1], grid[below[0]]
        for _ in range(12):
            mid = 0.5 * (lo_s + hi_s)
            if speed(yT, -F_c, mid) > 0.0:
                lo_s = mid
            else:
                hi_s = mid
        s_stop = 0.5 * (lo_s + hi_s)
    else:
        s_stop = math.inf
    xs, _ = phase(yT, -F_c, np.clip(t - T, 0.0, s_stop))
    return xT + xs


def drive_ratios(p: Params) -> tuple[float, float, float]:
    """(F_s / M_eq [m/s^2], D / M_eq [1/s], F_c / M_eq [m/s^2]) of a parameter set (see
    :func:`cart_travel`): what the pulses fix."""
    F_s, D, F_c, M = _drive_forces(_cart_values(p))
    return F_s / M, D / M, F_c / M


def _scaled_bounds(p: Params, names):
    typ = np.array([_typical(n) for n in names])
    lo = np.array([_bounds(n, p)[0] for n in names]) / typ
    hi = np.array([_bounds(n, p)[1] for n in names]) / typ
    pad = 1e-9 * np.where(np.isfinite(hi - lo), np.minimum(hi - lo, 1.0), 1.0)
    return typ, lo + pad, hi - pad


def _solve_ratios(p: Params, names, target) -> np.ndarray:
    """Values of ``names`` (the others as in ``p``) whose :func:`drive_ratios` are closest
    to ``target`` in logarithms (exact when the names can reach them: motor.k, cart.mass
    and cart.dry can)."""
    typ, lo, hi = _scaled_bounds(p, names)
    z0 = np.clip(np.array([get_value(p, n) for n in names]) / typ, lo, hi)
    lt = np.log(np.maximum(np.asarray(target, dtype=float), 1e-300))

    def resid(z):
        F_s, D, F_c, M = _drive_forces(_cart_values(p, names, z * typ))
        return np.log(np.maximum([F_s / M, D / M, F_c / M], 1e-300)) - lt

    sol = least_squares(resid, z0, bounds=(lo, hi), x_scale="jac", max_nfev=200)
    return sol.x * typ


@dataclass
class DriveGuess:
    """The free drive values the recordings' pulses give (:func:`drive_guess`)."""

    params: Params
    names: tuple
    rms: float        # the cart model's misfit [counts]
    responses: list

    def note(self) -> str:
        a, b, c = drive_ratios(self.params)
        M = self.params.M_eq
        vals = ", ".join(f"{n} = {get_value(self.params, n):.4g}" for n in self.names)
        return (f"{vals} from {len(self.responses)} pulse(s) from rest ({'; '.join(map(str, self.responses))}): "
                f"stall force {a * M:.3g} N, damping {b * M:.3g} N s/m (time constant {1e3 / b:.0f} ms), "
                f"dry friction {c * M:.3g} N, M_eq {M:.3g} kg; the cart model's misfit {self.rms:.2g} counts rms")


def drive_guess(recordings, params: Params, free) -> DriveGuess | None:
    """The free drive values from the recordings' pulses from rest (None: no such pulse, or
    no free drive value among :data:`DRIVE_RATIO_NAMES`); every other value is ``params``'.

    The encoder counts after each pulse (:func:`pulse_responses`) are fitted with
    :func:`cart_travel` (least squares in counts, soft-L1) over the free drive names.
    Started from a grid of the three ratios the pulse fixes: time constants M_eq / D from
    5 ms to 3 s, for each the stall force per mass that gives the first pulse's travel at
    its end with the rod left out, and three shares of it for the dry friction, each
    grid point turned into the free values by :func:`_solve_ratios`; the three cheapest
    are refined, the best kept.  Nothing here is tuned to a rig: the physics of the
    driven cart, the recording's counts and the encoder's scale.
    """
    names = tuple(n for n in free if n in DRIVE_RATIO_NAMES)
    if not names:
        return None
    responses = pulse_responses(recordings, params)
    if not responses:
        return None
    mpc = params.sensors.encoder_metres_per_count
    typ, lo, hi = _scaled_bounds(params, names)

    def resid(z):
        v = _cart_values(params, names, z * typ)
        return np.concatenate([cart_travel(v, r.T, r.t) / mpc - r.u for r in responses])

    def cost(z):
        r = resid(z)
        return float(np.sum(2.0 * (np.sqrt(1.0 + (r / 2.0) ** 2) - 1.0)))

    first = responses[0]
    u_end = max(float(first.u[0]), 1.0) * mpc   # travel at the first sample after the gap
    grid = []
    for tau in np.geomspace(0.005, 3.0, 10):
        b = 1.0 / tau
        vinf = u_end / (first.T + tau * math.expm1(-first.T / tau))
        for share in (0.1, 0.4, 0.7):
            a = vinf * b / (1.0 - share)
            z = np.clip(_solve_ratios(params, names, (a, b, share * a)) / typ, lo, hi)
            grid.append((cost(z), z))
    grid.sort(key=lambda g: g[0])
    best = None
    for _, z0 in grid[:3]:
        sol = least_squares(resid, z0, bounds=(lo, hi), loss="soft_l1", f_scale=2.0, x_scale="jac",
                            max_nfev=100)
        if best is None or sol.cost < best.cost:
            best = sol
    values = best.x * typ
    try:
        p = apply_values(params, names, values)
    except ParameterError:
        return None
    rms = float(np.sqrt(np.mean(best.fun ** 2)))
    return DriveGuess(p, names, rms, responses)


# -- the starting point --------------------------------------------------------------
@dataclass
class Start:
    """Where a fit starts.

    params : the starting values (the free ones guessed, the rest kept or filled in);
    reference : the same with the free drive values as given (or built in), before the
    recording's drive guess; sources : text lines, which values came from where;
    drive : the :class:`DriveGuess` or None; user : whether the caller gave parameters.
    """

    params: Params
    reference: Params
    sources: list = field(default_factory=list)
    drive: DriveGuess | None = None
    user: bool = False
    origin: str = ""


def _fitted(free) -> set:
    names = set(free)
    if EQ_LENGTH in names:
        names |= {"pendulum.length", "pendulum.inertia"}
    return names


def starting_point(recordings, base: Params | None = None, free=DEFAULT_FREE, label: str | None = None,
                   guess: bool = True) -> Start:
    """The fit's starting point (see the module docstring).

    base : the user's parameters (a file, a preset): every value ``free`` does not name is
        kept as it is, except the sensor constants the recordings calibrate (hand
        rotations: the accelerometer's offsets and gains; a manifest's tape readings: the
        encoder's scale); the free ones start from the recordings' guesses (the
        equivalent length from the swing's period, the drive from the pulses) or, where
        the recordings give none, from ``base``.  None: the lab1 preset with the built-in
        guesses (:data:`BUILTIN_GUESSES`) everywhere, the recordings' guesses over them.
    free : the names the fit will free; only they get the recordings' guesses.
    label : how to name ``base`` in the sources (e.g. "--params rig.toml").
    guess : False: no guess for the free values either (start from ``base`` as it is).
    """
    free = tuple(free)
    user = base is not None
    fitted = _fitted(free)
    origin = label or ("the given parameters" if user else "the lab1 preset")
    p = base if user else Params()
    sources = []
    set_by = {}  # name -> where it came from (everything else: origin)

    def mark(names, text):
        for n in names:
            set_by[n] = text

    if not user:
        p = p.replace(BUILTIN_GUESSES)
        mark(BUILTIN_GUESSES, "built-in guess (identify.guess: our rig's calibration and drive class)")
    calib = [r for r in recordings if kind_of(r) == "calibration"]
    if calib:
        cal = calibrate_accelerometer(calib)
        p = cal.apply(p)
        mark(("sensors.accel_x_offset", "sensors.accel_z_offset", "sensors.accel_counts_per_g",
              "sensors.accel_x_gain_ratio"), "calibrated from the hand rotations in " + ", ".join(r.name for r in calib))
    elif not user:
        rest = _offsets_from_rest(recordings, p)
        if rest is not None:
            p = p.replace(rest[0])
            mark(tuple(rest[0]), rest[1])
    enc = _encoder_from_manifest(recordings)
    if enc is not None:
        p = p.replace({"sensors.encoder_metres_per_count": enc[0]})
        mark(("sensors.encoder_metres_per_count",), f"the tape readings of {enc[1]} pulse(s) in manifest.csv")
    elif not user:
        mark(("sensors.encoder_metres_per_count",),
             f"WARNING: our rig's {1000 * p.sensors.encoder_metres_per_count:.4f} mm per count (no manifest.csv "
             "with tape readings beside the files; give one, or --set sensors.encoder_metres_per_count=... "
             "for your encoder)")
    if (EQ_LENGTH in free and guess) or not user:
        periods = [(r.name, small_swing_period(r)) for r in recordings if kind_of(r) in ("swing", "pulses")]
        periods = [(n, x) for n, x in periods if x is not None]
        if periods:
            # each already at zero amplitude; the median over the recordings
            T0 = float(np.median([T for _, T in periods]))
            leq = p.world.g * (T0 / (2 * math.pi)) ** 2
            p = apply_values(p, [EQ_LENGTH], [leq])
            mark((EQ_LENGTH, "pendulum.length", "pendulum.inertia"),
                 f"the small-swing period {T0:.4f} s of " + ", ".join(n for n, _ in periods))
    if guess:
        p = _pendulum_from_decay(recordings, p, free, mark)
    reference = p
    dg = drive_guess(recordings, p, free) if guess else None
    if dg is not None:
        p = dg.params
        mark(dg.names, "the recording's pulses: " + dg.note())
    # which values came from where, grouped: the free ones (starting values) first
    groups: dict[tuple[bool, str], list[str]] = {}
    for n, text in set_by.items():
        if n in ("pendulum.length", "pendulum.inertia") and set_by.get(EQ_LENGTH) == text:
            continue
        groups.setdefault((n not in fitted, text), []).append(n)
    for (kept, text), names in sorted(groups.items(), key=lambda g: g[0][0]):
        sources.append(f"{'' if kept else 'start of '}{', '.join(names)}: {text}")
    rest_free = [n for n in free if n not in set_by]
    if rest_free:
        sources.append(f"start of {', '.join(rest_free)}: {origin}")
    sources.append(f"every other value: {origin}" + (" (kept as given)" if user else ""))
    return Start(p, reference, sources, dg, user, origin)


def _pendulum_from_decay(recordings, p: Params, free, mark) -> Params:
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


def guess_params(recordings, base: Params | None = None, free=DEFAULT_FREE) -> Params:
    """A starting point for :func:`~pendulum_twin.identify.fit.fit` (:func:`starting_point`'s
    values)."""
    return starting_point(recordings, base, free).params


def _scaled_drive(p: Params, free, factor: float) -> Params | None:
    """``p`` with a drive ``factor`` times as strong: motor.k scaled if free, else the
    cart's dry friction divided (None: neither is free or the value leaves its range)."""
    try:
        if "motor.k" in free:
            return p.replace({"motor.k": p.motor.k * factor})
        if "cart.dry" in free:
            return p.replace({"cart.dry": p.cart.dry / factor})
    except ParameterError:
        return None
    return None


def candidate_starts(start: Start, free, recordings) -> list[tuple[str, Params]]:
    """The starting points of a fit (label, values): with a free drive value and a pulse
    recording, the recording's drive guess (when there is one), the given drive (or the
    built-in guess without given parameters), and that drive twice and half as strong
    (:data:`STRENGTH_FACTORS`; motor.k scaled, or the cart's dry friction when k is
    fixed); otherwise the one start."""
    drive_free = [n for n in free if n in DRIVE_RATIO_NAMES]
    if not drive_free or not any(r.pulses for r in recordings):
        return [("start", start.params)]
    ref = f"the drive of {start.origin}" if start.user else "the built-in drive guess"
    out = [("the recording's drive guess", start.params)] if start.drive is not None else []
    out.append((ref, start.reference))
    for f in STRENGTH_FACTORS:
        q = _scaled_drive(start.reference, free, f)
        if q is not None:
            out.append((f"{ref}, {f:g}x as strong", q))
    return out


def _encoder_from_manifest(recordings) -> tuple[float, int] | None:
    dirs = {Path(r.path).parent for r in recordings}
    pairs = []
    for d in dirs:
        if not (d / "manifest.csv").exists():
            continue
        rows = {row["file"]: row for row in load_manifest(d)}
        for r in recordings:
            row = rows.get(r.name)
            if Path(r.path).parent == d and row and (row.get("tape_cm") or "").strip() and len(r.pulses) == 1:
                pairs.append((r.name, float(r.encoder[-1] - r.encoder[0]), float(row["tape_cm"]) / 100.0))
    if not pairs:
        return None
    return encoder_scale(pairs).metres_per_count, len(pairs)

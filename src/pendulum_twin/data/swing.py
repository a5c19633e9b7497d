"""The frequency of a swing: the one estimate, for simulated runs and recordings alike.

:func:`swing_frequency` is what every part of the twin measures a swing's period with
(:mod:`pendulum_twin.validation.checks` against theory, the fit's starting point in
:mod:`pendulum_twin.identify.swing_start`, the replay report in
:mod:`pendulum_twin.identify.replay`); its ``measure`` argument names which of three
measurements, because what a series allows depends on where it comes from (see its
docstring).  On a recording the swing is fitted over ONE stretch of the free swing
(:func:`swing_stretch`, :func:`fit_swing`: a damped sinusoid, then the pendulum's model,
:class:`SwingFit`); pass the measurement's stretch to compare a prediction over the same
time.  Depends on the series alone (t, theta), never on a parameter set.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError
from ..physics.conventions import wrap_angle
from .experiment import MOVE_THRESHOLD
from .segments import rolling_median

#: Amplitude band [rad] of the stretch the swing frequency is fitted on: below 0.4 rad the
#: period is within 1 % of the small-swing one (complete elliptic integral), above 0.08 rad
#: the swing stands well clear of the sensor's noise and the pivot's dry-friction stop.
SWING_BAND = (0.08, 0.4)
#: The stretch must hold this many periods (fewer: no frequency is reported).
MIN_PERIODS = 3.0
#: Time [s] left out after the last pulse's end and after a release by hand.
SWING_SETTLE = 1.0
#: Frequencies [Hz] searched for the swing (the start of the fit): a lab pendulum.
SWING_SEARCH = (0.1, 5.0)
#: The bands [rad] a recording's own swing is looked for in, in turn (:func:`recording_swing`):
#: :data:`SWING_BAND` first, then wider ones for a swing that never shrinks into it over
#: :data:`MIN_PERIODS` periods (the first half of a release near upright).  The pendulum's
#: model takes the amplitude's lengthening out (the elliptic integral: T = T0 (1 + A^2/16
#: + ...); docs/calibration.md has what the wider bands give on the shared swings.
RECORDING_BANDS = (SWING_BAND, (0.08, 1.0), (0.08, 2.0), (0.08, 2.8))


@dataclass(frozen=True)
class SwingFit:
    """A swing fitted over the stretch ``t0 .. t1`` [s] of an angle series (see :func:`fit_swing`).

    frequency : f [Hz] of the damped sinusoid ``A exp(-(t - tm)/tau) cos(2 pi f (t - tm) +
        phi) + c`` (``tm`` the stretch's middle): the swing's mean frequency there.
    small_swing_frequency : the pendulum's frequency at zero amplitude [Hz], from the
        pendulum's model of the swing (the period's amplitude dependence, the complete
        elliptic integral, and the phase lag of the pivot's dry friction taken out):
        comparable with ``1 / Params.small_swing_period``.
    amplitude : the damped sinusoid's envelope at t0 and at t1 [rad]; tau [s] (inf: none);
    offset : c [rad]; residual : the residuals' robust scale [rad]; n : samples used.
    """

    frequency: float
    small_swing_frequency: float
    t0: float
    t1: float
    amplitude: tuple
    tau: float
    offset: float
    residual: float
    n: int

    @property
    def stretch(self) -> tuple[float, float]:
        return self.t0, self.t1


def _finite(t, theta) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(t, dtype=float)
    theta = np.asarray(theta, dtype=float)
    if t.shape != theta.shape or t.ndim != 1:
        raise ParameterError(f"swing frequency: t has shape {t.shape} and theta {theta.shape}; expected two "
                             "series of the same length", argument="theta")
    ok = np.isfinite(theta) & np.isfinite(t)
    return t[ok], theta[ok]


def _peak_frequency(t, a, fmin: float, fmax: float) -> float | None:
    """The strongest frequency [Hz] in fmin..fmax of a series sampled about evenly (NaN
    samples and gaps dropped: interpolated onto the median step), or None.

    Hann-windowed FFT zero-padded to 1/16 of the frequency resolution, the peak refined
    by a parabola through the log-magnitudes.  The upper limit stays below 0.45 of the
    sampling rate, where vibration folds to.
    """
    span = t[-1] - t[0]
    if len(t) < 8 or span <= 0:
        return None
    dt = float(np.median(np.diff(t)))
    fmax = min(fmax, 0.45 / dt)
    if fmax <= fmin:
        return None
    grid = t[0] + dt * np.arange(int(span / dt) + 1)
    x = np.interp(grid, t, a)
    x = (x - np.median(x)) * np.hanning(len(x))
    nfft = 1 << math.ceil(math.log2(16 * len(x)))
    mag = np.abs(np.fft.rfft(x, nfft))
    f = np.fft.rfftfreq(nfft, dt)
    band = np.flatnonzero((f >= fmin) & (f <= fmax))
    if band.size < 3 or not np.any(mag[band] > 0):
        return None
    k = int(band[np.argmax(mag[band])])
    if band[0] < k < band[-1]:
        y0, y1, y2 = np.log(mag[k - 1:k + 2] + 1e-300)
        den = y0 - 2 * y1 + y2
        if den < 0:
            return float(f[k] + 0.5 * (f[1] - f[0]) * (y0 - y2) / den)
    return float(f[k])


def free_swing_start(t, theta, pulses=(), start: float | None = None) -> float:
    """The time [s] from which a series (t, theta: (n,), finite) swings freely: after the
    last pulse's end and after the first motion (a release by hand: the angle
    :data:`~pendulum_twin.data.experiment.MOVE_THRESHOLD` from its first samples'), each
    by :data:`SWING_SETTLE`, and after ``start`` if given (-inf: from the start)."""
    t_start = -math.inf if start is None else float(start)
    if pulses:
        t_start = max(t_start, pulses[-1].end + SWING_SETTLE)
    ref = float(np.median(theta[:5]))
    moved = np.flatnonzero(np.abs(wrap_angle(theta - ref)) > MOVE_THRESHOLD)
    if moved.size:  # a release by hand (or the first pulse, already left behind)
        t_start = max(t_start, float(t[moved[0]]) + SWING_SETTLE)
    return t_start


def swing_stretch(t, theta, pulses=(), lo: float = SWING_BAND[0], hi: float = SWING_BAND[1],
                  start: float | None = None) -> tuple[float, float] | None:
    """The stretch (t0, t1) [s] of a free swing whose amplitude is within lo..hi [rad].

    Only after the last pulse's end and after the first motion (a release by hand), each
    by :data:`SWING_SETTLE`, and after ``start`` [s] if given; NaN samples (masked spikes)
    are skipped.  The amplitude is a rolling median of |angle - centre| over one period
    (from the spectrum's peak) times sqrt(2), a sinusoid's |cos| having the median
    1/sqrt(2): unlike a rolling maximum, outliers and vibration hardly move it.  The
    stretch is the longest run of samples with that amplitude in lo..hi; None if it is
    shorter than :data:`MIN_PERIODS` periods.
    """
    t, theta = _finite(t, theta)
    if len(t) < 8:
        return None
    keep = t >= free_swing_start(t, theta, pulses, start)
    t, theta = t[keep], theta[keep]
    if len(t) < 8:
        return None
    centre = float(np.median(theta))
    a = wrap_angle(theta - centre)
    f = _peak_frequency(t, a, *SWING_SEARCH)
    if f is None:
        return None
    dt = float(np.median(np.diff(t)))
    width = max(round(1.0 / (f * dt)), 3)
    env = math.sqrt(2.0) * rolling_median(np.abs(a), width)
    sel = (env >= lo) & (env <= hi)
    # runs of selected samples, broken by a gap longer than a quarter period
    new_run = np.ones(len(t), dtype=bool)
    new_run[1:] = ~sel[:-1] | (np.diff(t) > 0.25 / f)
    idx = np.flatnonzero(sel)
    if idx.size < 2:
        return None
    run_id = np.cumsum(new_run)[idx]
    best = None
    for r in np.unique(run_id):
        k = idx[run_id == r]
        if best is None or t[k[-1]] - t[k[0]] > best[1] - best[0]:
            best = (float(t[k[0]]), float(t[k[-1]]))
    if best[1] - best[0] < MIN_PERIODS / f:
        return None
    return best


def _amplitude_factor(amp) -> np.ndarray:
    """Small-swing period over the period at amplitude ``amp`` [rad]: pi / (2 K(sin^2(amp/2)))."""
    from scipy.special import ellipk
    m = np.sin(np.minimum(np.abs(amp), 3.0) / 2.0) ** 2
    return np.pi / (2.0 * ellipk(m))


def _robust_scale(r: np.ndarray) -> float:
    """1.4826 x the median absolute deviation (the sd of a normal sample), floored."""
    return max(1.4826 * float(np.median(np.abs(r - np.median(r)))), 1e-4)


def _soft_l1_cost(r: np.ndarray, scale: float) -> float:
    return float(np.sum(2.0 * (np.sqrt(1.0 + (r / scale) ** 2) - 1.0)))


def fit_swing(t, theta, stretch: tuple[float, float]) -> SwingFit | None:
    """Fit a swing to ``theta`` [rad] over ``stretch`` = (t0, t1) [s] (see :class:`SwingFit`).

    NaN samples are skipped.  The damped sinusoid starts from the spectrum's peak and a
    linear fit at that frequency, from three frequencies a third of the resolution apart;
    :func:`scipy.optimize.least_squares` with a soft-L1 loss whose scale is the residuals'
    robust spread (set again from the solution's residuals and refitted), so outliers and
    vibration pull little.  The pendulum's model (:func:`_fit_pendulum`) then starts from
    it.  None if the stretch holds fewer than :data:`MIN_PERIODS` periods or 20 samples,
    or the swing is lost in the residuals (the envelope under twice their scale).
    """
    from scipy.optimize import least_squares
    t, theta = _finite(t, theta)
    t0, t1 = float(stretch[0]), float(stretch[1])
    keep = (t >= t0) & (t <= t1)
    t, theta = t[keep], theta[keep]
    if len(t) < 20:
        return None
    centre = float(np.median(theta))
    y = wrap_angle(theta - centre)
    span = t[-1] - t[0]
    f_start = _peak_frequency(t, y, max(SWING_SEARCH[0], 0.5 * MIN_PERIODS / span), SWING_SEARCH[1])
    if f_start is None or span * f_start < 0.9 * MIN_PERIODS:
        return None
    tmid = 0.5 * (t0 + t1)
    tm = t - tmid

    def residuals(q):
        w, k, a, b, c = q
        return np.exp(-k * tm) * (a * np.cos(w * tm) + b * np.sin(w * tm)) + c - y

    def jacobian(q):
        w, k, a, b, _ = q
        e = np.exp(-k * tm)
        cw, sw = np.cos(w * tm), np.sin(w * tm)
        return np.column_stack([e * tm * (b * cw - a * sw), -tm * e * (a * cw + b * sw), e * cw, e * sw,
                                np.ones_like(tm)])

    best = None
    w_res = 2 * np.pi / span  # the frequency resolution [rad/s]
    for dw in (-w_res / 3, 0.0, w_res / 3):
        w0 = 2 * np.pi * f_start + dw
        basis = np.column_stack([np.cos(w0 * tm), np.sin(w0 * tm), np.ones_like(tm)])
        (a0, b0, c0), *_ = np.linalg.lstsq(basis, y, rcond=None)
        q = np.array([w0, 0.0, a0, b0, c0])
        bounds = ([0.5 * w0, -5.0 / span, -np.inf, -np.inf, -np.inf], [2.0 * w0, 5.0 / span, np.inf, np.inf, np.inf])
        scale = _robust_scale(residuals(q))
        for _ in range(2):
            # lsmr: no dense SVD, which a multi-threaded BLAS on a loaded machine slows 100x
            sol = least_squares(residuals, q, jac=jacobian, loss="soft_l1", f_scale=scale, bounds=bounds,
                                x_scale="jac", tr_solver="lsmr")
            q = sol.x
            scale = _robust_scale(sol.fun)
        cost = _soft_l1_cost(sol.fun, scale)
        if best is None or cost < best[0]:
            best = (cost, q, scale)
    _, q, scale = best
    w, k, a, b, c = q
    amp = math.hypot(a, b)
    amp0, amp1 = amp * math.exp(-k * (t0 - tmid)), amp * math.exp(-k * (t1 - tmid))
    if max(amp0, amp1) < 2.0 * scale:
        return None
    return SwingFit(frequency=float(w / (2 * np.pi)), small_swing_frequency=_fit_pendulum(tm, y, q, scale),
                    t0=t0, t1=t1, amplitude=(float(amp0), float(amp1)), tau=float(1.0 / k) if k != 0 else math.inf,
                    offset=float(c + centre), residual=float(scale), n=len(t))


def _fit_pendulum(tm, y, q, scale) -> float:
    """The small-swing frequency [Hz] of a swing ``y`` [rad] at times ``tm`` [s] (0 mid-stretch),
    the damped sinusoid's fit ``q`` = (w, k, a, b, c) refined into a pendulum's swing:

        A(t) cos(P(t)) + D sin(P(t)) + c,   P(t) = w0 int_0^t g(A(s)) ds + phi,
        A(t) = exp(p0 + p1 u + p2 u^2) (u = t / half the stretch),  g(A) = pi / (2 K(sin^2(A/2))).

    The phase runs at the small-swing rate w0 slowed by the amplitude's factor g (K the
    complete elliptic integral); the log-envelope may bend (dry friction shrinks a swing
    linearly, air drag as 1/t); D is the pivot's dry friction: each half swing is a
    sinusoid about an offset theta_c = tau_c/(m g l) in the direction of motion and its
    amplitude falls by 2 theta_c, which adds 3 theta_c/pi sin P, a lag that grows as the
    swing shrinks and would read as a lower frequency.  D is bounded by 0 and what the
    whole fall of the amplitude (4 theta_c a period if friction alone) allows.  Same soft-L1
    loss and scale as the damped sinusoid.
    """
    from scipy.optimize import least_squares
    w, k, a, b, c = q
    half = max(float(tm[-1] - tm[0]) / 2, 1e-9)
    u = tm / half
    dt = np.diff(tm)
    mid = int(np.argmin(np.abs(tm)))

    def residuals(p):
        w0, phi, p0, p1, p2, d, cc = p
        amp = np.exp(p0 + p1 * u + p2 * u * u)
        g = _amplitude_factor(amp)
        G = np.concatenate([[0.0], np.cumsum(0.5 * (g[1:] + g[:-1]) * dt)])
        ph = w0 * (G - G[mid]) + phi
        return amp * np.cos(ph) + d * np.sin(ph) + cc - y

    amp_mid = max(math.hypot(a, b), 1e-6)
    g_mid = float(_amplitude_factor(amp_mid))
    # the amplitude's fall over a period, all of it dry friction at most
    fall = 2.0 * amp_mid * max(math.sinh(k * half), 0.0) * 2 * np.pi / (w * 2 * half)
    d_max = 3.0 / np.pi * fall / 4.0 + 1e-9
    # a cos(wt) + b sin(wt) = R cos(wt - atan2(b, a))
    start = np.array([w / g_mid, -math.atan2(b, a), math.log(amp_mid), -k * half, 0.0, 0.5 * d_max, c])
    lower = [0.5 * start[0], -np.inf, -np.inf, -np.inf, -np.inf, 0.0, -np.inf]
    upper = [2.0 * start[0], np.inf, np.inf, np.inf, np.inf, d_max, np.inf]
    sol = least_squares(residuals, start, loss="soft_l1", f_scale=scale, x_scale="jac", tr_solver="lsmr",
                        bounds=(lower, upper))
    return float(sol.x[0] / (2 * np.pi))


def swing_fit(t, theta, pulses=(), lo: float = SWING_BAND[0], hi: float = SWING_BAND[1],
              stretch: tuple[float, float] | None = None, start: float | None = None) -> SwingFit | None:
    """:func:`fit_swing` over ``stretch``, or over this series' own :func:`swing_stretch`."""
    if stretch is None:
        stretch = swing_stretch(t, theta, pulses, lo, hi, start=start)
        if stretch is None:
            return None
    return fit_swing(t, theta, stretch)


def raw_angle(rec) -> np.ndarray:
    """atan2(ax, az) [rad] of a recording's own counts, (n,), nan where masked: no
    calibration, so what is measured on it depends on the recording alone.  An offset of
    a few counts in a thousand, the x axis's gain ratio or sign move it by a constant or
    scale its swing by a percent or so: a frequency does not see them."""
    return np.arctan2(np.asarray(rec.ax, dtype=float), np.asarray(rec.az, dtype=float))


def recording_swing(rec) -> SwingFit | None:
    """The free swing of a :class:`~pendulum_twin.data.recording.Recording`, from the
    recording alone: :func:`swing_fit` of :func:`raw_angle` after its last pulse and its
    first motion, in the first of :data:`RECORDING_BANDS` that holds a stretch; None
    without a z axis (the x axis alone needs the calibrated 1 g to be an angle) or
    without :data:`MIN_PERIODS` periods of free swing in any band.  Its
    ``small_swing_frequency`` is what the fit's start and replay's "measured" frequency
    read: the same number whatever parameter set is given."""
    if not rec.has_z:
        return None
    theta = raw_angle(rec)
    for lo, hi in RECORDING_BANDS:
        fit = swing_fit(rec.t, theta, rec.pulses, lo, hi)
        if fit is not None:
            return fit
    return None


#: What :func:`swing_frequency` can measure (its ``measure`` argument).
MEASURES = ("crossings", "small-swing", "mean")


def upward_crossings(t, y) -> np.ndarray:
    """Times [s] where y crosses 0 upwards, linearly interpolated between the samples
    (t, y: (n,) arrays; NaN samples are the caller's to drop)."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    k = np.flatnonzero((y[:-1] < 0.0) & (y[1:] >= 0.0))
    return t[k] - y[k] * (t[k + 1] - t[k]) / (y[k + 1] - y[k])


def swing_frequency(t, theta, measure: str, pulses=(), lo: float = SWING_BAND[0], hi: float = SWING_BAND[1],
                    stretch: tuple[float, float] | None = None, start: float | None = None) -> float | None:
    """The frequency [Hz] of a swing ``theta`` [rad] at times ``t`` [s] (both (n,); NaN
    samples skipped), or None where the series holds no swing to measure.

    ``measure`` is explicit because a noiseless simulated run and a recording are
    genuinely different measurements:

    * ``"crossings"``: a simulated, noiseless run swinging about theta = 0 (the checks
      against theory): 1 / the mean time between the upward zero crossings of theta
      (:func:`upward_crossings`), the frequency AT the swing's own amplitude.  Exact (to
      the interpolation) for a periodic swing of any amplitude, where a fit would assume a
      waveform (a 2.5 rad swing is far from a sinusoid).  None with fewer than two
      crossings.  On a recording the crossings are spoilt: noise and vibration cross 0
      several times a swing, the rest angle is not 0, the swing decays.  Hence:
    * ``"small-swing"``: a recording (noise, outliers, vibration, masked samples, pulses,
      a decaying swing): the pendulum's frequency at zero amplitude,
      :attr:`SwingFit.small_swing_frequency` (the amplitude's elliptic dependence and the
      pivot's dry-friction lag taken out, so comparable with
      ``1 / Params.small_swing_period`` whatever the amplitude), fitted over ``stretch``
      (t0, t1) [s] or the series' own :func:`swing_stretch` (after the last of ``pulses``
      and after ``start`` [s], amplitude within lo..hi [rad], at least
      :data:`MIN_PERIODS` periods).  None if no stretch qualifies, rather than a number
      vibration made up.
    * ``"mean"``: the same stretch and fit, the damped sinusoid's own frequency
      (:attr:`SwingFit.frequency`: the swing's mean frequency at the stretch's amplitude).

    For ``"crossings"`` a ``stretch`` limits the samples used; pulses, lo, hi and start are
    the recording's and not used.
    """
    if measure not in MEASURES:
        raise ParameterError(f"measure {measure!r}: expected one of {', '.join(map(repr, MEASURES))}",
                             argument="measure")
    if measure == "crossings":
        t, theta = _finite(t, theta)
        if stretch is not None:
            keep = (t >= stretch[0]) & (t <= stretch[1])
            t, theta = t[keep], theta[keep]
        c = upward_crossings(t, theta)
        if len(c) < 2:
            return None
        return 1.0 / float(np.mean(np.diff(c)))
    fit = swing_fit(t, theta, pulses, lo, hi, stretch=stretch, start=start)
    if fit is None:
        return None
    return fit.small_swing_frequency if measure == "small-swing" else fit.frequency

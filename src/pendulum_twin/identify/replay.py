"""Replay a recording with the twin: every physical parameter from the file, only the
initial state and the sensor's zero offset estimated from the recording.

:func:`replay` simulates the recording from its recovered pulses (full drive, then brake,
as the firmware) and returns, per sample, the angle the accelerometer shows and the angle
the twin predicts it would show, the measured and predicted encoder counts and the
predicted cart position.  The simulation starts at the experiment's first sample ``k0``
(0.3 s before the first pulse, or once a rod released by hand has fallen 0.3 rad); the rows
before it are predicted at rest: the state at ``k0`` (before a pulse) or the rod held at
the angle the recording shows (before a release); it runs to the recording's last sample.
The angle rms counts the simulated rows only; :meth:`ReplayResult.angle_rms_outside_braking`
is the same without the ~0.1 s of hard braking after each pulse (a diagnostic).
:meth:`ReplayResult.swing_fits` fits the measured and the predicted swing over one stretch
of the free swing chosen from the measurement (:func:`swing_stretch`, :func:`fit_swing`).
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..data.experiment import MOVE_THRESHOLD, Experiment, head, predict, prepare_all
from ..data.recording import Recording, load_recording
from ..data.segments import rolling_median, segment
from ..errors import ParameterError
from ..physics.conventions import wrap_angle
from ..physics.params import Params
from .fit import fit
from .problem import score_experiment
from .stages import estimate_initial_state

#: The hard stop after a pulse [s] (the cart stops within ~60 ms; its ringing follows).
BRAKING_TRANSIENT = 0.12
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


@dataclass
class ReplayResult:
    exp: Experiment
    local: dict
    time_us: np.ndarray
    theta_meas: np.ndarray
    theta_pred: np.ndarray
    encoder_meas: np.ndarray
    encoder_pred: np.ndarray
    x_pred: np.ndarray
    angle_rms: float
    travel: list  # (signed ms, measured counts, predicted counts) per pulse
    experiments: list = field(default_factory=list)  # every simulated segment, in time order
    segments: list = field(default_factory=list)     # data.segments.Segment of the whole file
    locals: list = field(default_factory=list)       # each experiment's initial state
    params: Params | None = None                     # the parameters replayed (adapted ones with --adapt)
    scored_from: float = -math.inf                   # rows before this time [s] are not scored (--adapt)

    @property
    def simulated(self) -> int:
        """Rows simulated (the rest are empty in pred.csv)."""
        return int(np.count_nonzero(np.isfinite(self.theta_pred)))

    @property
    def travel_rms(self) -> float:
        """Relative rms of the pulses' final travel errors (nan without pulses)."""
        e = [x for x in self.travel_errors() if np.isfinite(x)]
        return float(np.sqrt(np.mean(np.square(e)))) if e else math.nan

    @property
    def score(self) -> float:
        """One number for a recording: the angle rms over the simulated rows [rad] and,
        for pulses, the travel's relative rms weighted so that 10 % of travel counts as
        0.05 rad: a twin whose cart does not move (100 % travel error) never scores well."""
        if not np.isfinite(self.travel_rms):
            return self.angle_rms
        return float(math.hypot(self.angle_rms, 0.5 * self.travel_rms))

    @property
    def name(self) -> str:
        return self.exp.name

    def angle_rms_outside_braking(self, after: float = BRAKING_TRANSIENT) -> float:
        """Angle rms [rad] without the samples within ``after`` [s] of each pulse's end: the
        hard stop of the braked cart, where the rig's reading rings (belt and rod
        compliance, the sensor's sampling of a 2 g step) and a rigid twin cannot follow
        sample by sample.  A diagnostic beside :attr:`angle_rms`, which keeps them."""
        t = self.exp.rec.t
        keep = np.isfinite(self.theta_pred) & np.isfinite(self.theta_meas)
        for p in self.exp.rec.pulses:
            keep &= ~((t > p.end) & (t < p.end + after))
        d = wrap_angle(self.theta_pred[keep] - self.theta_meas[keep])
        return float(np.sqrt(np.mean(d * d))) if d.size else math.nan

    def travel_errors(self) -> list[float]:
        """Relative final-travel error of each pulse (predicted / measured - 1)."""
        return [(q - m) / m if m else math.nan for _, m, q in self.travel]

    def swing_fits(self, lo: float = SWING_BAND[0], hi: float = SWING_BAND[1]) -> tuple[SwingFit, SwingFit] | None:
        """(measured, predicted) :class:`SwingFit` over ONE stretch, or None.

        The stretch is chosen once, from the measured angle (:func:`swing_stretch`: after
        the last pulse and the release by hand, amplitude within lo..hi [rad], at least
        :data:`MIN_PERIODS` periods), and both readings are fitted over it.
        """
        t = self.exp.rec.t
        start = None
        if "theta_dot0" in self.exp.local_names:  # released by hand: the twin starts at k0
            start = float(t[self.exp.k0]) + SWING_SETTLE
        stretch = swing_stretch(t, self.theta_meas, self.exp.rec.pulses, lo, hi, start=start)
        if stretch is None:
            return None
        meas = fit_swing(t, self.theta_meas, stretch)
        pred = fit_swing(t, self.theta_pred, stretch)
        if meas is None or pred is None:
            return None
        return meas, pred

    def frequencies(self) -> tuple[float, float] | None:
        """(measured, predicted) small-swing frequency [Hz] over the same stretch, or None.

        :attr:`SwingFit.small_swing_frequency` of :meth:`swing_fits`: the pendulum model's
        rate at zero amplitude, so that a twin whose swing decays faster or slower than the
        rig's is not credited with the period's amplitude dependence or dry friction's lag.
        """
        fits = self.swing_fits()
        if fits is None:
            return None
        return fits[0].small_swing_frequency, fits[1].small_swing_frequency

    #: The columns of :meth:`to_csv` and :meth:`to_dataframe`, and their units.
    UNITS = {"time_us": "us", "theta_meas": "rad", "theta_pred": "rad", "encoder_meas": "counts",
             "encoder_pred": "counts", "x_pred": "m"}

    def to_dataframe(self):
        """The measured and predicted series as a ``pandas.DataFrame`` (the columns of
        :meth:`to_csv`, nan where nothing was simulated; ``df.attrs``: the units, the
        recording's name and the angle rms [rad])."""
        from ..outputs import dataframe
        return dataframe({c: getattr(self, c) for c in self.UNITS}, self.UNITS, recording=self.exp.rec.name,
                         angle_rms=self.angle_rms)

    def to_csv(self, path: str | Path) -> None:
        """The measured and predicted series, a row per sample, after the ``#`` metadata
        lines of every CSV the twin writes (:func:`pendulum_twin.outputs.run_metadata`)."""
        from ..outputs import metadata_text, run_metadata
        units = self.UNITS
        with open(path, "w", newline="") as fh:
            if self.params is not None:
                fh.write(metadata_text(run_metadata(self.params, units,
                                                    inputs=f"replay of the recording {self.exp.rec.name}")))
            w = csv.writer(fh)
            w.writerow(list(units))
            for row in zip(self.time_us, self.theta_meas, self.theta_pred, self.encoder_meas,
                           self.encoder_pred, self.x_pred):
                w.writerow([int(row[0])] + [_fmt(v) for v in row[1:]])

    def summary(self) -> str:
        rec = self.exp.rec
        n = len(rec)
        lines = [f"{rec.name}: angle rms {self.angle_rms:.4f} rad over {np.count_nonzero(np.isfinite(self.theta_pred) & np.isfinite(self.theta_meas))} samples; "
                 f"{self.simulated} of {n} rows simulated ({100.0 * self.simulated / max(n, 1):.0f} %), "
                 f"{n - self.simulated} left empty (rest, handled)"]
        for seg in self.segments:
            lines.append("  segment " + seg.describe(rec))
        for exp, local in zip(self.experiments, self.locals):
            lines.append(f"  simulated {exp.name}: initial state " + ", ".join(f"{k} = {v:.4g}" for k, v in local.items()))
        if rec.lost_gaps:
            lines.append(f"  {len(rec.lost_gaps)} sampling gap(s) that are not pulses: simulated with the driver idle")
        if np.isfinite(self.scored_from):
            lines.append(f"  adapted on the rows before {self.scored_from:.2f} s (scored after it): "
                         + ", ".join(f"{n} = {self.params.get(n):.5g}" for n in ADAPT_FREE))
        if np.isfinite(self.travel_rms):
            lines.append(f"  score {self.score:.4f} (angle rms with the travel's {100 * self.travel_rms:.1f} % rms)")
        if self.exp.rec.pulses:
            lines.append(f"  angle rms outside the {BRAKING_TRANSIENT:.2f} s of braking after each pulse: "
                         f"{self.angle_rms_outside_braking():.4f} rad")
        for (ms, m, q), err in zip(self.travel, self.travel_errors()):
            lines.append(f"  pulse {ms:+d} ms: final travel measured {m:+.0f} counts, predicted {q:+.1f} "
                         f"({100 * err:+.1f} %)")
        return "\n".join(lines)


def _fmt(v: float) -> str:
    return "" if not np.isfinite(v) else f"{v:.6g}"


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
    t_start = -math.inf if start is None else float(start)
    if pulses:
        t_start = max(t_start, pulses[-1].end + SWING_SETTLE)
    ref = float(np.median(theta[:5]))
    moved = np.flatnonzero(np.abs(wrap_angle(theta - ref)) > MOVE_THRESHOLD)
    if moved.size:  # a release by hand (or the first pulse, already left behind)
        t_start = max(t_start, t[moved[0]] + SWING_SETTLE)
    keep = t >= t_start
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


def swing_frequency(t, theta, pulses=(), lo: float = SWING_BAND[0], hi: float = SWING_BAND[1],
                    stretch: tuple[float, float] | None = None) -> float | None:
    """Frequency [Hz] of a series' swings while their amplitude is between lo and hi [rad].

    t [s], theta [rad] (n,), NaN samples skipped; pulses: the recording's (the stretch
    starts after the last).  The damped sinusoid of :func:`fit_swing` over the stretch of
    :func:`swing_stretch`, or over ``stretch`` if given (pass the measurement's to compare
    a prediction over the same time).  None if no stretch of :data:`MIN_PERIODS` periods
    qualifies, rather than a number vibration made up.  (The pendulum's frequency at zero
    amplitude: :attr:`SwingFit.small_swing_frequency` of :func:`swing_fit`.)
    """
    fit = swing_fit(t, theta, pulses, lo, hi, stretch=stretch)
    return None if fit is None else fit.frequency


#: What ``replay --adapt`` refits on the first pulses: the drive's strength and the cart's
#: dry friction, the two that drift from one lab session to the next.
ADAPT_FREE = ("motor.k", "cart.dry")
#: The response to the last adapted pulse is followed this long [s] (or to the next pulse).
ADAPT_SETTLE = 1.5


def adapt_window(rec: Recording, adapt) -> float:
    """The end [s] of ``adapt``: N pulses (an int: through the N-th pulse's response, to the
    next pulse or ADAPT_SETTLE after it) or ``"Ns"`` seconds from the start."""
    if isinstance(adapt, str) and adapt.endswith("s"):
        try:
            seconds = float(adapt[:-1])
        except ValueError:
            seconds = math.nan
        if not (math.isfinite(seconds) and seconds > 0):
            raise ParameterError(f"adapt {adapt!r}: expected a number of pulses or of seconds ('5s')", argument="adapt")
        return float(rec.t[0]) + seconds
    try:
        n = int(adapt)
    except (TypeError, ValueError):
        n = 0
    if n < 1:
        raise ParameterError(f"adapt {adapt!r}: expected a number of pulses (>= 1) or of seconds ('5s')",
                             argument="adapt")
    if len(rec.pulses) <= n:
        raise ParameterError(f"adapt {n}: {rec.name} has {len(rec.pulses)} pulse(s); adapting on {n} leaves none "
                             "to predict", argument="adapt")
    last = rec.pulses[n - 1]
    return min(rec.pulses[n].start, last.end + ADAPT_SETTLE)


def adapted(params: Params, rec: Recording, until: float) -> Params:
    """``params`` with :data:`ADAPT_FREE` refitted on the recording up to ``until`` [s]."""
    heads = []
    for exp in prepare_all(rec, params):
        if exp.rec.t[exp.k0] < until:
            heads.append(head(exp, until - float(exp.rec.t[exp.k0])))
    if not any(e.kind == "pulses" for e in heads):
        raise ParameterError(f"adapt: no pulse of {rec.name} before {until:.2f} s to adapt the drive on",
                             argument="adapt")
    res = fit([rec], free=ADAPT_FREE, base=params, progress=False, experiments=heads, stages=(None,),
              max_nfev=80, scan_delay=False)
    if not res.success:
        raise ParameterError(f"adapt: the refit on {rec.name} up to {until:.2f} s failed: {res.message}",
                             argument="adapt")
    return res.params


def replay(params: Params, recording: Recording | str | Path, adapt=None) -> ReplayResult:
    """Replay one recording: every simulated segment (free swings, pulse clusters;
    :func:`pendulum_twin.data.experiment.prepare_all`) from its own estimated initial
    state; the rows outside them (rest, a hand on the rod) stay empty (nan).

    ``adapt``: refit :data:`ADAPT_FREE` on the first N pulses (an int) or seconds
    (``"5s"``) and predict the rest with them, scored on the rest only (what a team does
    at the start of a lab session: the rig changes from one session to the next).
    """
    if isinstance(params, str):  # a preset's name, as simulate takes it
        from ..physics.params import preset
        params = preset(params)
    if not isinstance(params, Params):
        raise ParameterError(f"params: {type(params).__name__} {params!r:.60}: expected a Params or a preset name "
                             "such as 'rig'", argument="params")
    if not isinstance(recording, (Recording, str, os.PathLike)):
        raise ParameterError(f"recording: {type(recording).__name__}: expected a Recording or a file path",
                             argument="recording")
    rec = recording if isinstance(recording, Recording) else load_recording(recording)
    scored_from = -math.inf
    if adapt is not None:
        scored_from = adapt_window(rec, adapt)
        params = adapted(params, rec, scored_from)
    exps = prepare_all(rec, params)
    n = len(rec)
    theta_pred = np.full(n, np.nan)
    enc_pred = np.full(n, np.nan)
    x_pred = np.full(n, np.nan)
    theta_meas = rec.reading_angle(params)
    scores, locals_ = [], []
    for exp in exps:
        local, _ = estimate_initial_state(exp, params)
        s0, zero = exp.initial_state(local)
        th, enc, states = predict(exp, [params], s0[None, :])
        sl = slice(exp.k0, exp.k1)
        theta_pred[sl] = wrap_angle(th[0] + zero)
        enc_pred[sl] = enc[0]
        x_pred[sl] = states[0, :, 0]
        score = score_experiment(exp, th[0] + zero, enc[0], dict(zip(exp.local_names, local)))
        scored = exp.rec.t[exp.k0:exp.k1] >= scored_from
        ok = np.isfinite(exp.theta_meas) & np.isfinite(th[0]) & scored
        if np.isfinite(scored_from):  # --adapt: only what comes after the adapted rows counts
            d = wrap_angle(th[0][ok] + zero - exp.theta_meas[ok])
            score.angle_rms = float(np.sqrt(np.mean(d * d))) if d.size else math.nan
            inside = [pl for pl in rec.pulses if 0 <= pl.index - exp.k0 < len(exp.enc_meas)]
            score.travel = [tr for pl, tr in zip(inside, score.travel) if pl.start >= scored_from]
        scores.append((score, int(np.count_nonzero(ok))))
        locals_.append(score.local)
    counted = sum(c for _, c in scores)
    rms = math.sqrt(sum(sc.angle_rms ** 2 * c for sc, c in scores if c) / counted) if counted else math.nan
    travel = [t for sc, _ in scores for t in sc.travel]
    return ReplayResult(exps[0], locals_[0], rec.time_us, theta_meas, theta_pred, rec.encoder.astype(float),
                        enc_pred, x_pred, rms, travel, experiments=exps,
                        segments=segment(rec, params), locals=locals_, params=params, scored_from=scored_from)


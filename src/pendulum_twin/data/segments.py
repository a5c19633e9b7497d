"""A recording cut into experiments: rest, handled, free swing, pulses, any number per file.

Teams record what they do at the rig: the rod lifted slowly by hand and held, released,
left to swing down and rest, lifted again; key presses with the cart's response.  Only
some of that is the twin's to predict.  :func:`segment` cuts a recording into
:class:`Segment` s, each of one kind:

``rest``
    the rod still near hanging and the cart still;
``handled``
    a hand on the rod: a hold (the rod still away from hanging, which gravity does not
    allow beyond the pivot's stiction) or a motion that is not a free pendulum's (a slow
    lift, a push);
``swing``
    a free swing: from a release out of a hold (the rod at rest at the hold's angle; the
    instant of the release from the first samples of the fall, :func:`release`) or
    from the first ballistic sample after a hand's push, through its decay and the rest
    that follows, until the next hand or pulse;
``pulses``
    key presses and the cart's response: from 0.3 s before a cluster of pulses until the
    rig is still again (at most ``settle_after`` s after the last pulse).

Only ``swing`` and ``pulses`` segments are simulated (:func:`pendulum_twin.data.
experiment.prepare_all`).  The decisions use the rod's reading angle (the calibrated
accelerometer) after a 5-sample median filter, so a single bad sample cannot start or
end a segment, and its rate from a Savitzky-Golay filter (scipy.signal).

A motion is a free pendulum's while its energy only falls, and slowly (:func:`ballistic`),
with w0 the small-swing frequency the recording's own swings show (:func:`swing_w2`; the
parameters' where it has too few), so a rig unlike the parameters is cut as well.
The rod is still where the smoothed rate stays low; each still run then reaches as far
as the (median-filtered) reading stays within :data:`STILL_BAND` of its level, so a hold
of :data:`MIN_STILL` is found even at the start of a file (the rate filter's window does
not shorten it).  The hanging angle is the level of the still runs near it (within 0.35
rad of the calibrated zero), or, in a file that never rests there (a hold, a release, a
swing cut short), the centre of its swing when that is near it.

Pulses that did not move the cart (``rec.blocked_pulses``, :func:`~.pulses.recover_pulses`)
are not pulses here: the segment they fall in is what the rod did, and its description
names them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..device.clock import SAMPLE_PERIOD
from ..physics.params import Params
from .recording import Recording

#: The rod counts as still below this rate [rad/s] (smoothed) ...
STILL_RATE = 0.15
#: ... for at least this long [s] ...
MIN_STILL = 0.3
#: ... each still run reaching as far as the median-filtered reading stays this close
#: [rad] to the run's level (the rate filter's 9-sample window blurs a release's corner).
STILL_BAND = 0.01
#: A still rod this far [rad] from the rest angle is held by a hand (beyond stiction).
HOLD_ANGLE = 0.1
#: The ballistic test (:func:`ballistic`): a free swing gains no more than this fraction
#: of its energy per second (noise) ...
ENERGY_GAIN = 0.15
#: ... and loses no more than this fraction per second (friction and drag; the rig's
#: 180-degree release loses about 15 %/s at first) ...
ENERGY_LOSS = 0.6
#: ... of its energy plus that of a swing of this amplitude [rad] (the noise floor), ...
ENERGY_FLOOR_ANGLE = 0.05
#: ... and a hand takes it away faster than this many w0^2 [1/s^2] per radian of the
#: rod's path (the pivot's dry friction takes tau_c / J = w0^2 tau_c / (m g l) per radian,
#: 0.009 w0^2 with the rig preset's pendulum.dry; a catch takes a swing's w0^2 A^2 / 2
#: within a path of about A).
ENERGY_LOSS_PER_RADIAN = 0.08
#: The segmenter's own swing frequency (:func:`swing_w2`): half-swings of this amplitude
#: range [rad], ...
SWING_MIN_AMPLITUDE = 0.05
SWING_MAX_AMPLITUDE = 2.0
#: ... at least this many of them.
SWING_MIN_HALVES = 6
#: A hand contact shorter than this [s] is not taken for one (noise).
MIN_HANDLED = 0.3
#: A swing that ends in a hand's contact ends this much earlier [s] (see :func:`segment`).
HAND_MARGIN = 0.3
#: A free swing shorter than this [s] is not simulated (a twitch, a knock).
MIN_SWING = 1.0
#: Before a cluster of pulses, the segment starts this early [s] (the rig's state then).
BEFORE_PULSES = 0.3
#: Pulses closer than this [s] after the previous one's end belong to one cluster.
CLUSTER_GAP = 2.0
#: Releases from a hold this close to upright [rad] are not timed from the fall (the fall
#: time from near upright hangs on micro-radians; the experiment starts later instead).
NEAR_UPRIGHT = 2.6
#: The release instant is searched this many samples either side of the hold's end.
RELEASE_SEARCH = 6
#: ... fitted to the samples of the fall up to this far [rad] from the hold ...
RELEASE_FIT_ANGLE = 0.3
#: ... with the pendulum's w0^2 scaled by one of these factors (rigs unlike the preset), ...
RELEASE_W2_SCALES = tuple(float(v) for v in np.geomspace(0.25, 4.0, 41))
#: ... and the accelerometer at most this far [m] from the pivot.
RELEASE_RADIUS = 0.5


@dataclass(frozen=True)
class Segment:
    """Samples ``[i0, i1)`` of a recording, of one ``kind`` (rest, handled, swing, pulses).

    start : for a swing, ``"hold"`` (released at rest from a hold: sample ``i0`` is the last
        held one) or ``"moving"`` (the first ballistic sample: angle and rate estimated
        there); ``""`` otherwise.
    release : for a swing from a hold, the instant of the release [s] on ``rec.t``
        (``t[i0] <= release < t[i0 + 1]``; nan near upright, where it is not timed);
    held : the hold's reading [rad]; fall_w2 [1/s^2]: the w0^2 that the first samples of
        the fall show (:func:`release`); nan otherwise.
    """

    kind: str
    i0: int
    i1: int
    start: str = ""
    release: float = math.nan
    held: float = math.nan
    fall_w2: float = math.nan

    def times(self, rec: Recording) -> tuple[float, float]:
        """(first, last) sample time [s]."""
        return float(rec.t[self.i0]), float(rec.t[self.i1 - 1])

    def blocked(self, rec: Recording) -> list:
        """The pulses that did not move the cart (``rec.blocked_pulses``) in the segment."""
        a, b = self.times(rec)
        return [p for p in rec.blocked_pulses if a <= p.start <= b]

    def describe(self, rec: Recording) -> str:
        a, b = self.times(rec)
        how = f", from a {self.start}" if self.start else ""
        if math.isfinite(self.release):
            how += f" released at {self.release:.3f} s from {self.held:+.3f} rad"
        blocked = self.blocked(rec)
        if blocked:
            how += (f"; {len(blocked)} pulse(s) that did not move the cart, not simulated: "
                    + ", ".join(f"{abs(p.ms)} ms at {p.start:.2f} s" for p in blocked))
        return f"{self.kind:8s} {a:7.2f}-{b:7.2f} s ({self.i1 - self.i0} samples{how})"


@dataclass
class Signals:
    """The smoothed reading angle r [rad], its rate and acceleration at the samples; ``raw``
    the reading unwrapped, masked samples bridged, before the median filter; ``w2`` the
    small-swing w0^2 [1/s^2] the recording's own swings show (:func:`swing_w2`), or the
    parameters' where it has too few."""

    r: np.ndarray
    rate: np.ndarray
    accel: np.ndarray
    still: np.ndarray
    rest_angle: float
    raw: np.ndarray | None = None
    w2: float = math.nan


#: Rows of a window matrix :func:`rolling_median` sorts at once (bounds its memory).
_MEDIAN_BLOCK = 1 << 16


def rolling_median(x, width: int) -> np.ndarray:
    """The running median of a series ``x`` (n,) over ``width`` samples, the ends padded
    with the first and last value: ``scipy.ndimage.median_filter(x, size=width,
    mode="nearest")`` (window i - width//2 .. i + (width-1)//2, the upper of the two middle
    values for an even width), bit for bit.

    Written here because scipy 1.15.0-1.15.2's 1-D median_filter (its new fast path)
    returns wrong values at random and can corrupt memory (scipy issues 22333, 22250), and
    scipy>=1.15 is this package's floor: a swing's stretch moved between two calls on the
    same series.
    """
    x = np.asarray(x, dtype=float)
    width = int(width)
    if width <= 1 or x.size == 0:
        return x.copy()
    left = width // 2
    padded = np.concatenate([np.full(left, x[0]), x, np.full(width - 1 - left, x[-1])])
    windows = np.lib.stride_tricks.sliding_window_view(padded, width)
    out = np.empty(x.size)
    for a in range(0, x.size, _MEDIAN_BLOCK):
        out[a:a + _MEDIAN_BLOCK] = np.partition(windows[a:a + _MEDIAN_BLOCK], left, axis=1)[:, left]
    return out


def savgol_derivatives(y, window: int, order: int, delta: float) -> tuple[np.ndarray, np.ndarray]:
    """The first and second derivatives of ``y`` (n,) sampled every ``delta`` [s] by a
    Savitzky-Golay filter: each sample's least-squares polynomial of ``order`` over the
    ``window`` (odd) samples around it, the first and last ``window // 2`` samples from the
    polynomial of the first and last whole window: ``scipy.signal.savgol_filter(y, window,
    order, deriv=1 and 2, delta=delta, mode="interp")`` to rounding (tests/test_segments.py).

    Written with numpy because importing scipy.signal takes 0.7 s (it loads scipy.stats),
    a third of a one-release fit's start-up.  Needs n >= window.
    """
    y = np.asarray(y, dtype=float)
    half = window // 2
    k = np.arange(-half, half + 1, dtype=float)
    coef = np.linalg.pinv(np.vander(k, order + 1, increasing=True))  # (order+1, window): y -> a_j
    # d-th derivative of sum_j a_j k^j, over the offsets `at`, as a (len(at), window) filter
    def derivative_rows(at, d):
        powers = np.array([[math.perm(j, d) * a ** (j - d) if j >= d else 0.0 for j in range(order + 1)]
                           for a in at])
        return powers @ coef / delta ** d
    out = []
    for d in (1, 2):
        centre = derivative_rows([0.0], d)[0]
        yd = np.empty_like(y)
        yd[half:len(y) - half] = np.correlate(y, centre, mode="valid")
        yd[:half] = derivative_rows(k[:half], d) @ y[:window]
        yd[len(y) - half:] = derivative_rows(k[half + 1:], d) @ y[len(y) - window:]
        out.append(yd)
    return out[0], out[1]


def signals(rec: Recording, params: Params) -> Signals:
    """The reading angle and its derivatives on the samples, robust to single bad samples.

    Masked samples are bridged by interpolation; the derivatives are taken on a uniform
    25 ms grid (the sampling gaps of pulses are bridged too: their samples are in pulse
    segments, judged by the pulses, not by these derivatives).
    """
    t = rec.t
    r = rec.reading_angle(params)
    ok = np.isfinite(r)
    if not ok.any():
        z = np.zeros(len(t))
        return Signals(z, z, z, np.ones(len(t), bool), 0.0, z, _w2(params))
    raw = np.unwrap(np.interp(t, t[ok], r[ok]))
    r = rolling_median(raw, 5)
    grid = np.arange(t[0], t[-1] + 0.5 * SAMPLE_PERIOD, SAMPLE_PERIOD)
    rg = np.interp(grid, t, r)
    win = 9 if len(grid) >= 9 else (len(grid) // 2) * 2 - 1
    if win >= 5:
        rate_g, acc_g = savgol_derivatives(rg, win, 3, SAMPLE_PERIOD)
    else:
        rate_g = np.gradient(rg, SAMPLE_PERIOD) if len(grid) > 1 else np.zeros(len(grid))
        acc_g = np.zeros(len(grid))
    rate = np.interp(t, grid, rate_g)
    accel = np.interp(t, grid, acc_g)
    enc_still = np.ones(len(t), dtype=bool)
    if len(t) > 1:
        de = np.abs(np.diff(rec.encoder))
        enc_still[1:] &= de <= 1
        enc_still[:-1] &= de <= 1
    still = _runs_at_least(_widened((np.abs(rate) < STILL_RATE) & enc_still, r, enc_still), t, MIN_STILL)
    near = still & (np.abs(r) < 0.35)
    centre = math.nan if near.any() else _swing_centre(r, t, params)
    if near.any():
        rest = float(np.median(r[near]))
    elif abs(centre) < 0.35:  # (nan fails) a swing about hanging, as the calibration has it
        rest = centre
    else:
        rest = float(np.median(r[still])) if still.any() else 0.0
    return Signals(r, rate, accel, still, rest, raw, swing_w2(r - rest, t, params))


def _w2(params: Params) -> float:
    """The small-swing w0^2 [1/s^2] of ``params``, m g l / J_p."""
    return params.pendulum.mass * params.world.g * params.pendulum.length / params.J_p


def swing_w2(x: np.ndarray, t: np.ndarray, params: Params) -> float:
    """The small-swing w0^2 [1/s^2] a recording's swings show, for the segmenter's tests
    (the window of :func:`ballistic`, the energy): x (n,) the reading from hanging [rad]
    at the sample times t [s].  Each half-swing between two crossings of hanging (that
    reaches :data:`SWING_MIN_AMPLITUDE` to :data:`SWING_MAX_AMPLITUDE` and holds no
    sampling gap) is a half-period, shortened to the small swing's by the pendulum's
    amplitude factor 2 K(sin^2(A/2)) / pi (its series to A^6, within 0.1 % below 2 rad);
    the median of at least :data:`SWING_MIN_HALVES` of them, else ``params``' value.  A
    rough estimate by design, of what the rig does rather than what the parameters say;
    the fit's frequency is :func:`pendulum_twin.data.swing.swing_frequency`'s."""
    out = _w2(params)
    big = np.flatnonzero(np.abs(x) > SWING_MIN_AMPLITUDE)
    if big.size < 2:
        return out
    side = x[big] > 0
    turns = np.flatnonzero(side[1:] != side[:-1]) + 1
    changes = np.flatnonzero((x[1:] > 0) != (x[:-1] > 0))  # x changes sign from i to i + 1
    if turns.size < 2:
        return out
    # the last sign change before each turn's first sample beyond the amplitude
    i = changes[np.searchsorted(changes, big[turns]) - 1]
    cross = t[i] - x[i] * (t[i + 1] - t[i]) / (x[i + 1] - x[i])
    amp = np.maximum.reduceat(np.abs(x), i)[:-1]  # the largest |x| from one crossing to the next
    gaps = np.concatenate([[0], np.cumsum(np.diff(t) > 1.6 * SAMPLE_PERIOD)])
    ok = (amp >= SWING_MIN_AMPLITUDE) & (amp <= SWING_MAX_AMPLITUDE) & (gaps[i[1:]] == gaps[i[:-1]])
    corr = 1 + amp ** 2 / 16 + 11 * amp ** 4 / 3072 + 173 * amp ** 6 / 737280
    halves = (np.diff(cross) / corr)[ok]
    if halves.size < SWING_MIN_HALVES:
        return out
    return float((math.pi / np.median(halves)) ** 2)


def _widened(still: np.ndarray, r: np.ndarray, enc_still: np.ndarray) -> np.ndarray:
    """The runs of ``still`` (n,) bool, each grown either way while the reading ``r`` stays
    within STILL_BAND of the run's median and the encoder is still."""
    out = still.copy()
    n = len(r)
    for a, b in _runs(still):
        level = float(np.median(r[a:b]))
        while a > 0 and enc_still[a - 1] and abs(r[a - 1] - level) < STILL_BAND:
            a -= 1
        while b < n and enc_still[b] and abs(r[b] - level) < STILL_BAND:
            b += 1
        out[a:b] = True
    return out


def _swing_centre(r: np.ndarray, t: np.ndarray, params: Params) -> float:
    """The angle [rad] a recording swings about (the hanging angle), nan without a swing:
    the median over the swinging windows (one small-swing period of ``params`` each: a
    similar rig; a quarter period apart) of the reading's mean (a free pendulum's swing is
    symmetric about hanging, so the mean over a period is the hanging angle; the error of
    a period 10 % off alternates in sign from one window to the next)."""
    k = max(int(round(2.0 * math.pi / math.sqrt(_w2(params)) / SAMPLE_PERIOD)), 4)
    if len(r) < 2 * k:
        return math.nan
    step = max(k // 4, 1)  # windows a quarter period apart (views: no copy of a long file)
    starts = np.arange(0, len(r) - k + 1, step)
    swinging = np.ptp(np.lib.stride_tricks.sliding_window_view(r, k)[::step], axis=1) > 4 * HOLD_ANGLE
    if np.count_nonzero(swinging) < 4:
        return math.nan
    sums = np.concatenate([[0.0], np.cumsum(r)])
    means = (sums[starts + k] - sums[starts]) / k
    return float(np.median(means[swinging]))


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[(i0, i1)] of the runs of True."""
    if not mask.any():
        return []
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _runs_at_least(mask: np.ndarray, t: np.ndarray, seconds: float) -> np.ndarray:
    """``mask`` with only its runs that last ``seconds`` [s] (a run of n samples lasts n
    sample periods: a 0.3 s hold holds 12 samples, 0.275 s from the first to the last)."""
    out = np.zeros_like(mask)
    for a, b in _runs(mask):
        if t[b - 1] - t[a] + SAMPLE_PERIOD >= seconds - 1e-9:
            out[a:b] = True
    return out


def ballistic(sig: Signals, params: Params) -> np.ndarray:
    """(n,) bool: whether the rod moves as a free pendulum around each sample.

    The test is on the swing's energy per unit inertia, ``E = r'^2 / 2 + w0^2 (1 - cos r)``
    (r from the rest angle, w0^2 the recording's own, ``sig.w2``): a free swing only loses
    it, slowly (friction); a hand adds it (a lift, a push) or takes it away fast (a catch:
    faster than :data:`ENERGY_LOSS` of it per second and than
    :data:`ENERGY_LOSS_PER_RADIAN` w0^2 per radian of the rod's path, which a pivot's dry
    friction does not, however it stops a small swing).  E is compared one small-swing
    period apart, which cancels its oscillation at twice the swing frequency where w0 is
    a little off, and only the rate enters (the filter's rate is blind to vibration at the
    sampling's Nyquist frequency; its acceleration is not).  The window's verdict goes to
    its middle sample.  ``params``: w0 where the recording has no swing of its own."""
    w2 = sig.w2 if math.isfinite(sig.w2) else _w2(params)
    energy = 0.5 * sig.rate ** 2 + w2 * (1.0 - np.cos(sig.r - sig.rest_angle))
    period = 2.0 * np.pi / np.sqrt(w2)
    k = max(int(round(period / SAMPLE_PERIOD)), 2)
    n = len(energy)
    free = np.ones(n, dtype=bool)
    if n <= k:
        return free
    floor = w2 * (1.0 - np.cos(ENERGY_FLOOR_ANGLE))
    change = energy[k:] - energy[:-k]
    rate = change / period
    scale = np.maximum(energy[k:], energy[:-k]) + floor
    path = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(sig.r)))])
    path = path[k:] - path[:-k]
    fast_loss = (rate < -ENERGY_LOSS * scale) & (-change > ENERGY_LOSS_PER_RADIAN * w2 * path)
    hand = (rate > ENERGY_GAIN * scale) | fast_loss
    free[k // 2:k // 2 + len(hand)] = ~hand
    return free


def segment(rec: Recording, params: Params, settle_after: float = 5.0) -> list[Segment]:
    """Cut ``rec`` into segments covering every sample once, in time order (see the
    module docstring); ``params`` gives the sensor calibration and the pendulum's w0."""
    n = len(rec)
    if n == 0:
        return []
    t = rec.t
    sig = signals(rec, params)
    kind = np.full(n, "", dtype=object)
    # pulses: clusters from BEFORE_PULSES before the first to the rig still again
    clusters: list[list] = []
    for p in rec.pulses:
        if clusters and p.start - clusters[-1][-1].end < CLUSTER_GAP:
            clusters[-1].append(p)
        else:
            clusters.append([p])
    for cl in clusters:
        a = int(np.searchsorted(t, cl[0].start - BEFORE_PULSES))
        after = int(np.searchsorted(t, cl[-1].end + BEFORE_PULSES))
        cap = int(np.searchsorted(t, cl[-1].end + settle_after))
        still_after = np.flatnonzero(sig.still[after:cap])
        b = after + int(still_after[0]) if still_after.size else cap
        kind[a:max(b, after)] = "pulses"
    # still runs outside the pulses: rest or hold
    for a, b in _runs(sig.still & (kind == "")):
        held = np.abs(np.median(sig.r[a:b]) - sig.rest_angle) > HOLD_ANGLE
        kind[a:b] = "handled" if held else "rest"
    # motion outside the pulses: free where ballistic, from a hold's release or after
    # the last hand contact
    free = ballistic(sig, params)
    segments: list[Segment] = []
    for a, b in _runs(kind == ""):
        prev = kind[a - 1] if a > 0 else ""
        held_before = prev == "handled"
        contact = ~free[a:b]
        contact = _runs_at_least(contact, t[a:b], MIN_HANDLED)
        hand = np.flatnonzero(contact)
        if held_before and (not hand.size or hand[0] > 0.5 / SAMPLE_PERIOD):
            # released from a hold: free until a hand takes it again (if it does)
            end = a + int(hand[0]) if hand.size else b
            kind[a:end] = "swing"
            kind[end:b] = "handled"
        elif hand.size:
            last = a + int(hand[-1]) + 1
            kind[a:last] = "handled"
            kind[last:b] = "swing"
        else:
            kind[a:b] = "swing"
    # the energy test sees a hand a fraction of a second late (its window is a period
    # long): a swing that ends in a hand gives its last HAND_MARGIN to it
    for a, b in _runs_of_kinds(kind):
        if kind[a] == "swing" and b < n and kind[b] == "handled":
            cut = int(np.searchsorted(t, t[b - 1] - HAND_MARGIN))
            kind[max(cut, a):b] = "handled"
    # a "swing" too short to tell anything (a twitch at rest, a knock) is not simulated
    for a, b in _runs_of_kinds(kind):
        if kind[a] == "swing" and t[b - 1] - t[a] < MIN_SWING:
            quiet = (a == 0 or kind[a - 1] == "rest") and (b == n or kind[b] == "rest")
            kind[a:b] = "rest" if quiet else "handled"
    # a released rod that swings down to rest is still free: its swing goes on through the
    # rest that follows, until a hand or a pulse (the twin predicts the stop too)
    for a, b in _runs_of_kinds(kind):
        if kind[a] == "rest" and a > 0 and kind[a - 1] == "swing":
            kind[a:b] = "swing"
    # assemble runs of one kind; a swing starting right after a hold starts from it, at
    # the last sample before the release
    for a, b in _runs_of_kinds(kind):
        k = kind[a]
        start = ""
        timing = {}
        if k == "swing":
            start = "hold" if a > 0 and kind[a - 1] == "handled" and sig.still[a - 1] else "moving"
            if start == "hold":
                a -= 1  # the last still sample: the rod at rest at the hold's angle
                first = segments[-1].i0 if segments else 0
                timing = release(rec, sig, params, first, a, b)
                if timing:
                    a = int(np.clip(np.searchsorted(t, timing["release"], side="right") - 1, first + 1, b - 2))
                if segments and segments[-1].i1 != a:  # the hold ends where the swing starts
                    last = segments.pop()
                    segments.append(Segment(last.kind, last.i0, a, last.start))
        segments.append(Segment(k, a, b, start, **timing))
    return segments


def fall(theta_h: float, w2: float, tau) -> tuple[np.ndarray, np.ndarray]:
    """(theta, theta_dot) [rad, rad/s] of a pendulum ``theta'' = -w2 sin(theta)`` (theta
    from hanging, w2 [1/s^2]) released at rest from ``theta_h`` [rad], at the times ``tau``
    (any shape) [s] after the release (theta_h, 0 before it).  RK4 at 1 ms and linear
    interpolation between its steps (errors below 1e-5 rad)."""
    tau = np.asarray(tau, dtype=float)
    h = 1e-3
    n = int(math.ceil(max(float(np.max(tau, initial=0.0)), 0.0) / h)) + 2
    th = np.empty(n)
    om = np.empty(n)
    x, v = float(theta_h), 0.0
    for i in range(n):
        th[i], om[i] = x, v
        k1x, k1v = v, -w2 * math.sin(x)
        k2x, k2v = v + 0.5 * h * k1v, -w2 * math.sin(x + 0.5 * h * k1x)
        k3x, k3v = v + 0.5 * h * k2v, -w2 * math.sin(x + 0.5 * h * k2x)
        k4x, k4v = v + h * k3v, -w2 * math.sin(x + h * k3x)
        x += h / 6.0 * (k1x + 2 * k2x + 2 * k3x + k4x)
        v += h / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
    grid = np.arange(n) * h
    c = np.clip(tau, 0.0, None)
    return np.interp(c, grid, th), np.interp(c, grid, om)


def release(rec: Recording, sig: Signals, params: Params, first: int, last: int, end: int) -> dict:
    """The instant a hold was let go, from the first samples of the fall.

    ``first`` .. ``last``: the hold's samples (``last`` its last still one, a sample or two
    off the release); ``end``: the end of the swing that follows.
    The hold's level L is the median reading over it; each sample j from before the hold's
    end to the first one :data:`RELEASE_FIT_ANGLE` from L is predicted as L before the
    release and, after it, L plus the fall from rest (:func:`fall` with ``params``' w0^2
    scaled by each of :data:`RELEASE_W2_SCALES`, ``accel_delay`` later) as a sensor a
    distance d from the pivot reads it (to first order in d: the rod's angular
    acceleration makes the reading jump at the release, the centripetal acceleration
    bends it after), d fitted by least squares, so neither the sensor's model nor its
    radius enters.  The release instant on a 1 ms grid within
    :data:`RELEASE_SEARCH` samples of ``last`` and the scale with the least squared error
    of the raw readings win.  The shape of the fall, not a threshold, dates the release, so
    the hand's tremor and the sensor's noise move it by a fraction of a sample period.

    Returns ``{"release": t [s], "held": L [rad], "fall_w2": [1/s^2]}``, or ``{}`` when the
    hold is near upright (beyond :data:`NEAR_UPRIGHT` from hanging: its fall time hangs on
    micro-radians) or too short to tell.
    """
    t, raw = rec.t, sig.raw if sig.raw is not None else sig.r
    hold = last
    while hold > first and sig.still[hold - 1]:  # the hold, not a lift before it
        hold -= 1
    first = hold
    core = slice(first, max(last - 1, first + 1))
    level = float(np.median(sig.r[core]))
    theta_h = level - sig.rest_angle
    if abs(math.remainder(theta_h, 2 * math.pi)) > NEAR_UPRIGHT or last - first < 3 or end - last < 4:
        return {}
    lo = max(first, last - RELEASE_SEARCH)
    hi = min(last + RELEASE_SEARCH, end - 2)
    away = np.flatnonzero(np.abs(raw[last:end] - level) > RELEASE_FIT_ANGLE)
    j1 = min(last + (int(away[0]) if away.size else end - last), hi + 8, end)
    j = np.arange(max(first, lo - 4), j1)
    if len(j) < 6:
        return {}
    w2 = sig.w2 if math.isfinite(sig.w2) else _w2(params)
    delay = params.sensors.accel_delay
    g = params.world.g
    meas = raw[j] - level

    def cost_of(cand, scales):
        """(S, m) squared error of the readings for release instants cand (m,) [s] and
        w0^2 scales (S,)."""
        tau = t[j][None, :] - delay - cand[:, None]                         # (m, k)
        # the fall at w2 * s is the fall at w2 run sqrt(s) times faster
        root = np.sqrt(scales)[:, None, None]
        th, om = fall(theta_h, w2, np.clip(tau, 0.0, None)[None] * root)  # (S, m, k)
        om = om * root
        acc = -w2 * scales[:, None, None] * np.sin(th)
        after = (tau > 0)[None]
        # the reading of a sensor d from the pivot along the rod: atan2(g sin + d theta'',
        # g cos + d theta'^2) (x axis alone: asin((g sin + d theta'') / g)), to first order
        # in d the angle plus d times this; d fitted (least squares), so the sensor's model
        # and its radius do not enter: the jump at the release, the centripetal part after
        if rec.has_z:
            shape = (acc * np.cos(th) - om * om * np.sin(th)) / g
        else:
            c = np.cos(th)
            shape = np.where(np.abs(c) > 0.2, acc / (g * np.where(np.abs(c) > 0.2, c, 1.0)), 0.0)
        shape = np.where(after, shape, 0.0)
        resid = meas[None, None, :] - np.where(after, th - theta_h, 0.0)
        d = np.sum(resid * shape, axis=2) / np.maximum(np.sum(shape * shape, axis=2), 1e-12)
        d = np.clip(d, -RELEASE_RADIUS, RELEASE_RADIUS)
        return np.sum((resid - d[..., None] * shape) ** 2, axis=2)

    # coarse (4 ms, every other scale), then 1 ms and every scale around the best
    scales = np.asarray(RELEASE_W2_SCALES)
    cand = np.arange(t[lo], t[hi] + 0.5e-3, 4e-3)
    cost = cost_of(cand, scales[::2])
    si, mi = np.unravel_index(int(np.argmin(cost)), cost.shape)
    cand = np.arange(cand[mi] - 4e-3, cand[mi] + 4.5e-3, 1e-3)
    near = scales[max(2 * si - 2, 0):2 * si + 3]
    cost = cost_of(cand, near)
    si, mi = np.unravel_index(int(np.argmin(cost)), cost.shape)
    scales = near
    return {"release": float(cand[mi]), "held": level, "fall_w2": float(w2 * scales[si])}


def _runs_of_kinds(kind: np.ndarray) -> list[tuple[int, int]]:
    """[(i0, i1)] of the maximal runs of equal kind."""
    edges = np.flatnonzero(kind[1:] != kind[:-1]) + 1
    starts = np.concatenate([[0], edges])
    ends = np.concatenate([edges, [len(kind)]])
    return list(zip(starts.tolist(), ends.tolist()))


def summary(rec: Recording, segments: list[Segment]) -> str:
    """One line per segment, and how much of the file is simulated."""
    sim = sum(s.i1 - s.i0 for s in segments if s.kind in ("swing", "pulses"))
    lines = [f"{rec.name}: {len(segments)} segment(s), {sim} of {len(rec)} samples simulated "
             f"({100.0 * sim / max(len(rec), 1):.0f} %)"]
    lines += ["  " + s.describe(rec) for s in segments]
    return "\n".join(lines)


__all__ = ["Segment", "segment", "signals", "ballistic", "summary", "release", "fall", "swing_w2",
           "rolling_median", "savgol_derivatives"]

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
    a free swing: from a release out of a hold (the rod at rest at the hold's angle) or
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
with w0 the small-swing frequency of the parameters (a rig similar to the recorded one).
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
#: ... for at least this long [s].
MIN_STILL = 0.3
#: A still rod this far [rad] from the rest angle is held by a hand (beyond stiction).
HOLD_ANGLE = 0.1
#: The ballistic test (:func:`ballistic`): a free swing gains no more than this fraction
#: of its energy per second (noise) ...
ENERGY_GAIN = 0.15
#: ... and loses no more than this fraction per second (friction and drag; the rig's
#: 180-degree release loses about 15 %/s at first) ...
ENERGY_LOSS = 0.6
#: ... of its energy plus that of a swing of this amplitude [rad] (the noise floor).
ENERGY_FLOOR_ANGLE = 0.05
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


@dataclass(frozen=True)
class Segment:
    """Samples ``[i0, i1)`` of a recording, of one ``kind`` (rest, handled, swing, pulses).

    start : for a swing, ``"hold"`` (released at rest from a hold: the initial angle is the
        hold's, the rate 0) or ``"moving"`` (the first ballistic sample: angle and rate
        estimated there); ``""`` otherwise.
    """

    kind: str
    i0: int
    i1: int
    start: str = ""

    def times(self, rec: Recording) -> tuple[float, float]:
        """(first, last) sample time [s]."""
        return float(rec.t[self.i0]), float(rec.t[self.i1 - 1])

    def describe(self, rec: Recording) -> str:
        a, b = self.times(rec)
        how = f", from a {self.start}" if self.start else ""
        return f"{self.kind:8s} {a:7.2f}-{b:7.2f} s ({self.i1 - self.i0} samples{how})"


@dataclass
class Signals:
    """The smoothed reading angle r [rad], its rate and acceleration at the samples."""

    r: np.ndarray
    rate: np.ndarray
    accel: np.ndarray
    still: np.ndarray
    rest_angle: float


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
        return Signals(z, z, z, np.ones(len(t), bool), 0.0)
    r = np.unwrap(np.interp(t, t[ok], r[ok]))
    r = rolling_median(r, 5)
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
    still = _runs_at_least((np.abs(rate) < STILL_RATE) & enc_still, t, MIN_STILL)
    near = still & (np.abs(r) < 0.35)
    rest = float(np.median(r[near])) if near.any() else (float(np.median(r[still])) if still.any() else 0.0)
    return Signals(r, rate, accel, still, rest)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[(i0, i1)] of the runs of True."""
    if not mask.any():
        return []
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _runs_at_least(mask: np.ndarray, t: np.ndarray, seconds: float) -> np.ndarray:
    out = np.zeros_like(mask)
    for a, b in _runs(mask):
        if t[b - 1] - t[a] >= seconds:
            out[a:b] = True
    return out


def ballistic(sig: Signals, params: Params) -> np.ndarray:
    """(n,) bool: whether the rod moves as a free pendulum around each sample.

    The test is on the swing's energy per unit inertia, ``E = r'^2 / 2 + w0^2 (1 - cos r)``
    (r from the rest angle): a free swing only loses it, slowly (friction); a hand adds it
    (a lift, a push) or takes it away fast (a catch).  E is compared one small-swing
    period apart, which cancels its oscillation at twice the swing frequency when w0 is a
    similar rig's rather than this one's, and only the rate enters (the filter's rate is
    blind to vibration at the sampling's Nyquist frequency; its acceleration is not).
    The window's verdict goes to its middle sample."""
    w2 = params.pendulum.mass * params.world.g * params.pendulum.length / params.J_p
    energy = 0.5 * sig.rate ** 2 + w2 * (1.0 - np.cos(sig.r - sig.rest_angle))
    period = 2.0 * np.pi / np.sqrt(w2)
    k = max(int(round(period / SAMPLE_PERIOD)), 2)
    n = len(energy)
    free = np.ones(n, dtype=bool)
    if n <= k:
        return free
    floor = w2 * (1.0 - np.cos(ENERGY_FLOOR_ANGLE))
    rate = (energy[k:] - energy[:-k]) / period
    scale = np.maximum(energy[k:], energy[:-k]) + floor
    hand = (rate > ENERGY_GAIN * scale) | (rate < -ENERGY_LOSS * scale)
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
    # assemble runs of one kind; a swing starting right after a hold starts from it
    for a, b in _runs_of_kinds(kind):
        k = kind[a]
        start = ""
        if k == "swing":
            start = "hold" if a > 0 and kind[a - 1] == "handled" and sig.still[a - 1] else "moving"
            if start == "hold":
                a -= 1  # the last held sample: the rod at rest at the hold's angle
                if segments and segments[-1].i1 > a:
                    last = segments.pop()
                    if last.i1 - 1 > last.i0:
                        segments.append(Segment(last.kind, last.i0, a, last.start))
        segments.append(Segment(k, a, b, start))
    return segments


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


__all__ = ["Segment", "segment", "signals", "ballistic", "summary", "rolling_median", "savgol_derivatives"]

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
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.ndimage import maximum_filter1d

from ..data.experiment import Experiment, predict, prepare
from ..data.recording import Recording, load_recording
from ..physics.conventions import wrap_angle
from ..physics.params import Params
from ..physics.sensors import angle_from_counts
from .fit import estimate_initial_state, score_experiment

#: The hard stop after a pulse [s] (the cart stops within ~60 ms; its ringing follows).
BRAKING_TRANSIENT = 0.12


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

    def frequencies(self) -> tuple[float, float] | None:
        """(measured, predicted) small-swing frequency [Hz] over the same stretch, or None.

        Both by :func:`swing_frequency` on the angle readings (amplitude 0.08-0.4 rad,
        after the last pulse).
        """
        ok = np.isfinite(self.theta_pred)
        t = self.exp.rec.t[ok]
        meas = swing_frequency(t, self.theta_meas[ok], self.exp.rec.pulses)
        pred = swing_frequency(t, self.theta_pred[ok], self.exp.rec.pulses)
        if meas is None or pred is None:
            return None
        return meas, pred

    def to_csv(self, path: str | Path) -> None:
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["time_us", "theta_meas", "theta_pred", "encoder_meas", "encoder_pred", "x_pred"])
            for row in zip(self.time_us, self.theta_meas, self.theta_pred, self.encoder_meas,
                           self.encoder_pred, self.x_pred):
                w.writerow([int(row[0])] + [_fmt(v) for v in row[1:]])

    def summary(self) -> str:
        lines = [f"{self.name}: angle rms {self.angle_rms:.4f} rad over {np.count_nonzero(np.isfinite(self.theta_pred) & np.isfinite(self.theta_meas))} samples "
                 f"(initial state: " + ", ".join(f"{k} = {v:.4g}" for k, v in self.local.items()) + ")"]
        if self.exp.rec.pulses:
            lines.append(f"  angle rms outside the {BRAKING_TRANSIENT:.2f} s of braking after each pulse: "
                         f"{self.angle_rms_outside_braking():.4f} rad")
        for (ms, m, q), err in zip(self.travel, self.travel_errors()):
            lines.append(f"  pulse {ms:+d} ms: final travel measured {m:+.0f} counts, predicted {q:+.1f} "
                         f"({100 * err:+.1f} %)")
        return "\n".join(lines)


def _fmt(v: float) -> str:
    return "" if not np.isfinite(v) else f"{v:.6g}"


def swing_frequency(t, theta, pulses=(), lo: float = 0.08, hi: float = 0.4) -> float | None:
    """Frequency [Hz] of a series' swings while their amplitude is between lo and hi [rad].

    The stretch after the last pulse where the swing envelope (the largest |angle - rest|
    within +/- 0.75 s) lies in [lo, hi] is fitted with a sinusoid whose amplitude changes
    linearly, ``c + (a0 + a1 t) sin(w t) + (b0 + b1 t) cos(w t)`` (soft-L1 loss against the
    vibration spikes); a single zero crossing sampled every 25 ms is good to only ~2 %,
    the fit over several periods to ~0.1 %.  None if the stretch is shorter than 3 periods.
    """
    from scipy.optimize import least_squares as lsq
    t = np.asarray(t, dtype=float)
    theta = np.asarray(theta, dtype=float)
    ok = np.isfinite(theta)
    t, theta = t[ok], theta[ok]
    if pulses:
        keep = t > pulses[-1].end + 1.0
        t, theta = t[keep], theta[keep]
    if len(t) < 80:
        return None
    rest = float(np.median(theta[-40:]))
    a = wrap_angle(theta - rest)
    half = 30
    env = maximum_filter1d(np.abs(a), size=2 * half, mode="nearest")  # rolling max of |a|
    sel = np.flatnonzero((env >= lo) & (env <= hi))
    if sel.size < 2:
        return None
    # the longest contiguous run of selected samples
    breaks = np.flatnonzero(np.diff(sel) > 1)
    runs = np.split(sel, breaks + 1)
    run = max(runs, key=len)
    ts, aa = t[run], a[run]
    if ts[-1] - ts[0] < 3.0 * 0.8:
        return None
    s = np.sign(aa)
    k = np.flatnonzero((s[:-1] < 0) & (s[1:] > 0))
    if len(k) < 3:
        return None
    w0 = 2 * np.pi * (len(k) - 1) / (ts[k[-1]] - ts[k[0]])
    tm = ts - ts.mean()

    def model_res(q):
        w, c, a0, a1, b0, b1 = q
        return c + (a0 + a1 * tm) * np.sin(w * tm) + (b0 + b1 * tm) * np.cos(w * tm) - aa

    amp = float(np.max(np.abs(aa)))
    best = None
    for wstart in (w0 * 0.99, w0, w0 * 1.01):
        sol = lsq(model_res, [wstart, 0.0, amp, 0.0, 0.0, 0.0], loss="soft_l1", f_scale=0.03)
        if best is None or sol.cost < best.cost:
            best = sol
    return float(best.x[0] / (2 * np.pi))


def replay(params: Params, recording: Recording | str | Path) -> ReplayResult:
    """Replay one recording (see the module docstring)."""
    rec = recording if isinstance(recording, Recording) else load_recording(recording)
    # the whole recording, to its last sample (the fit stops 5 s after the last pulse)
    exp = prepare(rec, params, max_after_last_pulse=math.inf)
    local, _ = estimate_initial_state(exp, params)
    s0, zero = exp.initial_state(local)
    th, enc, states = predict(exp, [params], s0[None, :])
    n = len(rec)
    theta_pred = np.full(n, np.nan)
    enc_pred = np.full(n, np.nan)
    x_pred = np.full(n, np.nan)
    sl = slice(exp.k0, exp.k1)
    theta_pred[sl] = wrap_angle(th[0] + zero)
    enc_pred[sl] = enc[0]
    x_pred[sl] = states[0, :, 0]
    theta_meas = angle_from_counts(rec.ax, rec.az, params)
    if exp.k0 > 0:
        # before k0 the rod is at rest (before the first pulse) or held by hand (before a
        # release): the twin holds it where the recording says it is held
        if "theta_dot0" in exp.local_names:
            held = theta_meas[:exp.k0]
            theta_pred[:exp.k0] = np.nanmedian(held) if np.isfinite(held).any() else theta_pred[exp.k0]
        else:
            theta_pred[:exp.k0] = theta_pred[exp.k0]
        enc_pred[:exp.k0] = exp.enc0
        x_pred[:exp.k0] = exp.x0
    score = score_experiment(exp, th[0] + zero, enc[0], dict(zip(exp.local_names, local)))
    return ReplayResult(exp, score.local, rec.time_us, theta_meas, theta_pred, rec.encoder.astype(float),
                        enc_pred, x_pred, score.angle_rms, score.travel)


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
of the free swing, the recording's own (:func:`pendulum_twin.data.swing.recording_swing`:
from its counts alone, so the measured frequency does not depend on the parameters).
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..data.experiment import Experiment, compared_angle, head, predict, prepare_all
from ..data.recording import Recording, load_recording
from ..data.segments import segment
from ..data.swing import SwingFit, fit_swing, recording_swing
from ..errors import ParameterError
from ..physics.conventions import wrap_angle
from ..physics.layout import S_X
from ..physics.params import Params
from .fit import fit
from .problem import score_experiment
from .stages import estimate_initial_state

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

    def swing_fits(self) -> tuple[SwingFit, SwingFit] | None:
        """(measured, predicted) :class:`SwingFit` over ONE stretch, or None.

        The measured swing is the recording's own
        (:func:`~pendulum_twin.data.swing.recording_swing`: its raw angle, after the last
        pulse and the release, in the first amplitude band that holds
        :data:`~pendulum_twin.data.swing.MIN_PERIODS` periods), so the measured frequency
        is the same whatever parameter set is replayed; the predicted reading is fitted
        over the same stretch.
        """
        meas = recording_swing(self.exp.rec)
        if meas is None:
            return None
        pred = fit_swing(self.exp.rec.t, self.theta_pred, meas.stretch)
        if pred is None:
            return None
        return meas, pred

    def frequencies(self) -> tuple[float, float] | None:
        """(measured, predicted) small-swing frequency [Hz] over the same stretch, or None:
        the :attr:`SwingFit.small_swing_frequency` of :meth:`swing_fits` (the pendulum
        model's rate at zero amplitude, so that a twin whose swing decays faster or slower
        than the rig's is not credited with the period's amplitude dependence or dry
        friction's lag)."""
        fits = self.swing_fits()
        return None if fits is None else (fits[0].small_swing_frequency, fits[1].small_swing_frequency)

    def swing_stretch(self) -> tuple[float, float] | None:
        """The stretch (t0, t1) [s] of the free swing both readings are fitted over
        (:meth:`swing_fits`), or None."""
        meas = recording_swing(self.exp.rec)
        return None if meas is None else meas.stretch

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
        lines of every CSV the twin writes (:func:`pendulum_twin.sim.trajectory.run_metadata`)."""
        from ..outputs import metadata_text
        from ..sim.trajectory import run_metadata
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
        from ..physics.param_files import preset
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
    theta_meas = compared_angle(rec, params)  # the score's angle: pred.csv's rms is the printed one
    scores, locals_ = [], []
    for exp in exps:
        local, _ = estimate_initial_state(exp, params)
        s0, zero = exp.initial_state(local)
        th, enc, states = predict(exp, [params], s0[None, :])
        sl = slice(exp.k0, exp.k1)
        theta_pred[sl] = wrap_angle(th[0] + zero)
        enc_pred[sl] = enc[0]
        x_pred[sl] = states[0, :, S_X]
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


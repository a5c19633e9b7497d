"""Measure the targets of issue "Calibration that works on any rig's recordings" on rigs
that are not ours: synthetic recordings of perturbed rigs, made through the measurement
model (noise, quantisation, a 25 ms sample clock), recorded as teams record them.

    python benchmarks/calibration_targets.py [--seed N]

Scenarios (the twin never sees the truth; "a similar rig" is the shipped ``rig`` preset
while the recordings come from a rig whose parameters are drawn around it):

1. a free-swing file of four hand releases (slow lifts, holds, releases, decay, rest),
   replayed whole with the preset: angle rms over the simulated rows <= 0.05 rad, >= 60 %
   of the rows simulated; fitted (pendulum) on its first half by rows, its second half
   replayed: <= 0.04 rad;
2. pulses of a rig whose drive is 2.4x weaker: the drive fitted on the first pulses,
   each later pulse's final travel within 15 %;
3. a course-format free swing (PC time in ms, x counts only): fitted on one half, the
   other half <= 0.08 rad and its small-swing frequency within 0.5 %;
4. the spread of the pendulum's dry friction over the four releases fitted one by one
   against the sigma each fit reports: ratio <= 1.5 (the sigma is not too optimistic).

Prints one table: scenario, measure, value, limit, met.  Exit status 0 (it measures).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from pendulum_twin import preset  # noqa: E402
from pendulum_twin.data.experiment import prepare_all  # noqa: E402
from pendulum_twin.data.recording import read_text_recording  # noqa: E402
from pendulum_twin.data.synthetic import (course_recording, handled_recording,  # noqa: E402
                                          synthetic_recording)
from pendulum_twin.identify import fit as F  # noqa: E402
from pendulum_twin.identify.free import EQ_LENGTH, PENDULUM_FREE  # noqa: E402
from pendulum_twin.identify.replay import replay  # noqa: E402


def other_rig(base, rng, spread=0.05):
    """A rig of the course: the pendulum, its friction and the drive drawn around ours."""
    names = ("pendulum.length", "pendulum.dry", "pendulum.drag", "cart.dry", "motor.k")
    return base.replace({n: base.get(n) * float(rng.uniform(1 - spread, 1 + spread)) for n in names})


def halves(text: str):
    lines = text.splitlines()
    head, body = lines[0], lines[1:]
    k = len(body) // 2
    return "\n".join([head] + body[:k]) + "\n", "\n".join([head] + body[k:]) + "\n"


def fit_pendulum(recs, base, free=PENDULUM_FREE):
    res = F.fit(recs, free=free, base=base, progress=False, scan_delay=False)
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    ours = preset("rig")
    rows = []
    t0 = time.perf_counter()

    # 1. four hand releases on another rig
    truth = other_rig(ours, rng)
    plan = [("rest", 3.0)]
    for angle in (1.2, -0.9, 0.7, -1.4):
        plan += [("lift", float(rng.uniform(1.2, 2.0)), angle), ("hold", float(rng.uniform(0.8, 1.5))),
                 ("swing", 30.0), ("rest", 5.0)]
    text, _ = handled_recording(truth, plan, rng=rng)
    rec = read_text_recording(text, "four_releases.csv")
    whole = replay(ours, rec)
    frac = whole.simulated / len(rec)
    rows += [("1 four releases, preset", "angle rms over simulated rows [rad]", whole.angle_rms, 0.05),
             ("", "rows simulated", frac, 0.60)]
    first, second = halves(text)
    fitted = fit_pendulum([read_text_recording(first, "first_half.csv")], ours)
    held = replay(fitted.params, read_text_recording(second, "second_half.csv"))
    rows.append(("1 fitted on the first half", "second half angle rms [rad]", held.angle_rms, 0.04))

    # 4. sigma against the spread of the releases fitted one by one
    singles = []
    for exp in [e for e in prepare_all(rec, ours) if e.kind == "swing"]:
        r1 = F.fit([rec], free=("pendulum.dry",), base=fitted.params, progress=False, experiments=[exp],
                   scan_delay=False)
        singles.append((r1.params.pendulum.dry, float(r1.sd[0])))
    vals = np.array([v for v, _ in singles])
    spread = float(np.std(vals, ddof=1)) if len(vals) > 1 else math.nan
    sig = float(np.median([s for _, s in singles]))
    rows.append(("4 dry friction, 4 releases", "spread / each single fit's sigma",
                 spread / sig if sig else math.nan, 1.5))
    joint = F.fit([rec], free=("pendulum.dry",), base=fitted.params, progress=False, scan_delay=False)
    rows.append(("", "spread/sqrt(4) / the joint fit's sigma (checked)",
                 spread / math.sqrt(len(vals)) / float(joint.sd[0]), 1.5))

    # 2. another drive, 2.4x weaker
    # its stall force (k / r) V_s / R is 2.4x below ours, its cart's dry friction below that
    weak = other_rig(ours, rng).replace({"motor.k": ours.motor.k / 2.4, "cart.dry": ours.cart.dry / 4.0})
    # presses at random instants (the firmware serves a key when it arrives)
    pulses = [(t + float(rng.uniform(0, 0.025)), ms) for t, ms in
              ((1.0, -200), (3.5, 150), (6.0, -150), (8.5, 100), (11.0, -200), (13.5, 200))]
    text, _ = synthetic_recording(weak, 16.0, pulses=pulses, rng=rng)
    rec = read_text_recording(text, "weak_drive.csv")
    plain = replay(ours, rec)
    rows.append(("2 drive 2.4x weaker, preset", "largest later travel error (diagnostic)",
                 max(abs(e) for e in plain.travel_errors()[2:]), math.nan))
    adapted = replay(ours, rec, adapt=2)
    rows.append(("2 adapted on 2 pulses", "largest later travel error",
                 max(abs(e) for e in adapted.travel_errors()), 0.15))

    # 3. a course-format free swing, x axis only
    truth = other_rig(ours, rng)
    text, _ = course_recording(truth, 24.0, x0=[0, 0, 1.2, 0], rng=rng)
    first, second = halves(text)
    fitted = fit_pendulum([read_text_recording(first, "course_a.csv")],
                          ours, free=(EQ_LENGTH, "pendulum.dry", "pendulum.drag"))
    held = replay(fitted.params, read_text_recording(second, "course_b.csv"))
    rows.append(("3 course format, other half", "angle rms [rad]", held.angle_rms, 0.08))
    fits = held.swing_fits()
    if fits:
        meas, pred = fits
        rows.append(("", "small-swing frequency error", abs(pred.small_swing_frequency
                                                           / meas.small_swing_frequency - 1), 0.005))
    truth_f = 1.0 / truth.small_swing_period
    rows.append(("", "fitted small-swing frequency vs the truth",
                 abs(1.0 / fitted.params.small_swing_period / truth_f - 1), 0.005))

    print(f"{'scenario':32s} {'measure':48s} {'value':>10s} {'limit':>8s}  met")
    for name, what, value, limit in rows:
        met = "-" if math.isnan(limit) else ("yes" if value >= limit else "NO") if what == "rows simulated" else (
            "yes" if value <= limit else "NO")
        print(f"{name:32s} {what:48s} {value:10.4f} {limit:8.3f}  {met}")
    print(f"({time.perf_counter() - t0:.0f} s, seed {args.seed})")
    return 0


if __name__ == "__main__":
    sys.exit(main())

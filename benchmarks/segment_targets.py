"""Segmentation and the course format (issue "Calibration that starts anywhere", items 2, 4).

    PYTHONPATH=src python benchmarks/segment_targets.py [DATA_DIR]

Prints, with nothing fitted (the twin's parameters as given: ``rig``, or the true ones of
a synthetic recording):

1. holds: synthetic releases (``handled_recording``) held 0.3-1.0 s at the file's first
   sample or after a lift, at -0.8 ... 2.0 rad, from pendulums 0.5, 1 and 2 times the
   preset's length, segmented with the ``rig`` preset: how many holds are found, the
   release instant's error [ms], and the angle rms of the twin (true parameters) from
   the estimated start over the swing;
2. a real file with a hold at its start that never rests at hanging: the first 10 s of
   DATA_DIR/swing_90deg_b.csv (held 0.65 s, cut before the rod rests), its segments, the
   rows simulated and the replay's angle rms with ``rig``; beside the same rows of the
   whole file's replay;
3. blocked pulses: a synthetic cart at its end stop pressed into it twice, then away:
   the pulses found, blocked and the travel the twin (without the stop) predicts over
   the blocked ones;
4. the course format: a log of six presses without an action column (pulses found, rows
   simulated), and a swing beyond 80 degrees (the printed rms against pred.csv's).

Exit status 0 whatever the outcome (it measures, it does not gate).
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from pendulum_twin import preset  # noqa: E402
from pendulum_twin.data.experiment import predict, prepare_all  # noqa: E402
from pendulum_twin.data.recording import load_recording, read_text_recording  # noqa: E402
from pendulum_twin.data.segments import segment, summary  # noqa: E402
from pendulum_twin.data.synthetic import course_recording, handled_recording, synthetic_recording  # noqa: E402
from pendulum_twin.identify.replay import replay  # noqa: E402


def holds(rig) -> None:
    found = total = 0
    errors, rms = [], []
    for factor in (0.5, 1.0, 2.0):
        true = rig.replace({"pendulum.length": rig.pendulum.length * factor,
                            "pendulum.inertia": rig.pendulum.inertia * factor ** 2})
        for where in ("start", "mid"):
            for hold in (0.3, 0.6, 1.0):
                for angle in (-0.8, 0.4, 1.2, 2.0):
                    for seed in (1, 2):
                        lead = ([("hold", hold, angle)] if where == "start" else
                                [("rest", 2.0), ("lift", 1.0, angle), ("hold", hold)])
                        text, truth = handled_recording(true, lead + [("swing", 8.0)],
                                                        rng=np.random.default_rng(seed))
                        rec = read_text_recording(text)
                        total += 1
                        sw = [s for s in segment(rec, rig) if s.kind == "swing"]
                        if not sw or sw[0].start != "hold" or not np.isfinite(sw[0].release):
                            continue
                        found += 1
                        errors.append(1000.0 * (sw[0].release - truth["releases"][0][0]))
                        exp = prepare_all(rec, true)[0]
                        s0, zero = exp.initial_state(exp.local_init)
                        th, _, _ = predict(exp, [true], s0[None])
                        rms.append(float(np.sqrt(np.nanmean((th[0] - zero - exp.theta_meas) ** 2))))
    e = np.abs(errors)
    print(f"1. holds found {found} of {total}; release error rms {np.sqrt(np.mean(e ** 2)):.1f} ms, "
          f"max {e.max():.1f} ms; twin from the estimated start: angle rms median {np.median(rms):.4f}, "
          f"max {np.max(rms):.4f} rad")


def real_hold(rig, data: Path) -> None:
    whole = data / "swing_90deg_b.csv"
    lines = whole.read_text().splitlines(keepends=True)
    with tempfile.TemporaryDirectory() as d:
        cut = Path(d) / "swing_90deg_b_first10s.csv"
        cut.write_text("".join(lines[:401]))
        rec = load_recording(cut)
        res = replay(rig, rec)
    print("2. " + summary(rec, res.segments).replace("\n", "\n   "))
    both = np.count_nonzero(np.isfinite(res.theta_pred) & np.isfinite(res.theta_meas))
    print(f"   replay with rig: angle rms {res.angle_rms:.4f} rad over {both} samples; {res.simulated} of "
          f"{len(rec)} rows simulated")
    full = replay(rig, whole)
    t = full.exp.rec.t
    keep = np.isfinite(full.theta_pred) & np.isfinite(full.theta_meas) & (t < rec.t[-1] + 1e-6)
    d = np.angle(np.exp(1j * (full.theta_pred[keep] - full.theta_meas[keep])))
    print(f"   the whole file's replay over the same {rec.t[-1]:.2f} s: angle rms {np.sqrt(np.mean(d ** 2)):.4f} rad "
          f"over {np.count_nonzero(keep)} samples")


def blocked(rig) -> None:
    presses = [(1.013, 100), (2.507, 200), (4.011, -150), (6.009, 50), (7.517, -100)]
    text, truth = synthetic_recording(rig, 10.0, pulses=presses, x0=[rig.track.half_length, 0, 0, 0],
                                      rng=np.random.default_rng(3))
    rec = read_text_recording(text)
    res = replay(rig.replace({"track.half_length": 5.0}), rec)
    moved = []
    for p in rec.blocked_pulses:
        inside = np.isfinite(res.encoder_pred) & (rec.t > p.start - 0.3) & (rec.t < p.end + 1.0)
        moved.append(float(np.ptp(res.encoder_pred[inside])) if inside.any() else 0.0)
    print(f"3. end stop: {len(truth['pulses'])} presses, {len(rec.pulses)} pulses simulated "
          f"{[p.ms for p in rec.pulses]}, {len(rec.blocked_pulses)} that did not move the cart "
          f"(at {', '.join(f'{p.start:.2f}' for p in rec.blocked_pulses)} s), predicted travel over them "
          f"{', '.join(f'{m:.1f}' for m in moved)} counts")


def course(rig) -> None:
    import re
    import subprocess

    presses = [(1.0, -100), (3.0, 100), (5.0, -150), (7.0, 150), (9.0, -50), (11.0, 50)]
    for seed in (1, 2, 3):
        text, truth = course_recording(rig, 13.0, rng=np.random.default_rng(seed), pulses=presses, action=False)
        rec = read_text_recording(text)
        sim = sum(e.k1 - e.k0 for e in prepare_all(rec, rig))
        right = sum(p.ms == ms for p, (_, ms) in zip(rec.pulses, truth["pulses"]))
        print(f"4. course log without an action column (seed {seed}): encoder {rec.encoder.min():+.0f} "
              f"... {rec.encoder.max():+.0f} counts, pulses {len(rec.pulses)} ({right} of "
              f"{len(truth['pulses'])} right), {100.0 * sim / len(rec):.0f} % of the rows simulated")
    import pandas as pd
    text, _ = course_recording(rig, 10.0, x0=[0, 0, 1.9, 0], rng=np.random.default_rng(1))
    with tempfile.TemporaryDirectory() as d:
        f, pred = Path(d) / "course.csv", Path(d) / "pred.csv"
        f.write_text(text)
        out = subprocess.run([sys.executable, "-m", "pendulum_twin", "replay", "--preset", "rig", str(f),
                              "--out", str(pred)], capture_output=True, text=True).stdout
        m = re.search(r"angle rms ([0-9.]+) rad over (\d+) samples", out)
        dd = pd.read_csv(pred, comment="#")
    both = dd.theta_pred.notna() & dd.theta_meas.notna()
    err = np.angle(np.exp(1j * (dd.theta_pred[both] - dd.theta_meas[both])))
    print(f"   course swing from 1.9 rad: printed angle rms {m.group(1)} rad over {m.group(2)} samples; "
          f"pred.csv's columns {np.sqrt(np.mean(err ** 2)):.4f} rad over {int(both.sum())}")


def main() -> int:
    data = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT.parent.parent / "shared" / "data" / "rig"
    if not data.is_dir():
        data = ROOT / "tests" / "fixtures" / "rig"
    rig = preset("rig")
    holds(rig)
    real_hold(rig, data)
    blocked(rig)
    course(rig)
    return 0


if __name__ == "__main__":
    sys.exit(main())

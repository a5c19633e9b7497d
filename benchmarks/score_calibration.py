"""Score the calibration against the targets of issue 5, held out wherever the target says so.

    PYTHONPATH=src python benchmarks/score_calibration.py [DATA_DIR] [--quick]

Targets (each fit uses only the recordings it may see; replay estimates only the initial
state and the sensor zero of the replayed recording):

1. free swing: fit the pendulum on one swing recording, replay the other (both ways):
   angle rms <= 0.04 rad; small-swing frequency within 0.3 % of the measured one;
2. cart: leave one pulse file out, fit the drive on the other single-pulse files (the
   pendulum fixed from the swing fit), replay the left-out one; the final travel of each
   pulse: RMS of the relative errors <= 8 % (also shown: rms error / rms travel);
3. the six-press file, fitted without it (swings + single pulses, everything free):
   angle rms <= 0.05 rad;
4. the fit on all of DATA_DIR through the command line (`pendulum-twin fit DATA_DIR/*.csv`),
   wall time < 30 s.

Prints one table: target, measure, measured value, limit, met (yes / NO; "-" for the
diagnostic rows, which are not targets).  Exit status 0 whatever the outcome (it
measures, it does not gate).  Timings are wall times on whatever else the machine runs.
"""

from __future__ import annotations

import glob
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from pendulum_twin.data.recording import load_recording  # noqa: E402
from pendulum_twin.errors import RecordingError  # noqa: E402
from pendulum_twin.identify import fit as F  # noqa: E402
from pendulum_twin.identify.free import DRIVE_FREE, PENDULUM_FREE  # noqa: E402
from pendulum_twin.identify.guess import guess_params, kind_of  # noqa: E402
from pendulum_twin.identify.replay import BRAKING_TRANSIENT, replay  # noqa: E402


def load_all(data: Path):
    recs = {}
    for f in sorted(glob.glob(str(data / "*.csv"))):
        try:
            r = load_recording(f)
        except RecordingError:
            continue
        recs[r.name] = r
    return recs


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    quick = "--quick" in argv
    argv = [a for a in argv if a != "--quick"]
    data = Path(argv[0]) if argv else ROOT.parent.parent / "shared" / "data" / "rig"
    if not data.exists():
        data = Path("/work/shared/data/rig")
    recs = load_all(data)
    kinds = {n: kind_of(r) for n, r in recs.items()}
    calib = [r for n, r in recs.items() if kinds[n] == "calibration"]
    swings = [r for n, r in recs.items() if kinds[n] == "swing"]
    singles = [r for n, r in recs.items() if kinds[n] == "pulses" and len(r.pulses) == 1]
    multi = [r for n, r in recs.items() if kinds[n] == "pulses" and len(r.pulses) > 1]
    rows = []

    def base_for(fitted):
        return guess_params(calib + fitted)

    # 1. swings, leave the other out ---------------------------------------------------
    swing_fits = {}
    for a in swings:
        for b in swings:
            if a is b:
                continue
            t0 = time.perf_counter()
            res = F.fit([a], free=PENDULUM_FREE, base=base_for([a]), progress=False)
            swing_fits[a.name] = res
            rr = replay(res.params, b)
            fr = rr.frequencies()
            ferr = (fr[1] / fr[0] - 1) if fr else math.nan
            rows.append((f"swing: fit {a.name}, replay {b.name}", "angle rms [rad]", rr.angle_rms, 0.04,
                         rr.angle_rms <= 0.04))
            rows.append(("", f"small-swing frequency error (meas {fr[0]:.4f} Hz)" if fr else "frequency",
                         100 * ferr, 0.3, abs(ferr) <= 0.003))
            print(f"[swing] fit {a.name} ({time.perf_counter() - t0:.1f} s) -> {b.name}: "
                  f"rms {rr.angle_rms:.4f}, freq {fr}", flush=True)
    # the pendulum from a fit on all swings, for the drive-only fits
    pend = F.fit(swings, free=PENDULUM_FREE, base=base_for(swings), progress=False).params if swings else None

    # 2. single pulses, leave one out ---------------------------------------------------
    rel, abs_err, travels = [], [], []
    if len(singles) >= 2 and pend is not None:
        for k, left in enumerate(singles):
            if quick and k % 2:
                continue
            train = [r for r in singles if r is not left]
            base = guess_params(calib + train, pend)
            res = F.fit(train, free=DRIVE_FREE, base=base, progress=False)
            rr = replay(res.params, left)
            for ms, m, q in rr.travel:
                rel.append((q - m) / m if m else math.nan)
                abs_err.append(q - m)
                travels.append(m)
            print(f"[pulse] leave out {left.name}: travel {rr.travel} (fit {res.seconds:.1f} s)", flush=True)
        rel_a = np.array(rel)
        rms_rel = float(np.sqrt(np.nanmean(rel_a ** 2)))
        rows.append(("cart: single pulses, leave one out", "rms of relative final-travel errors [%]",
                     100 * rms_rel, 8.0, rms_rel <= 0.08))
        ratio = float(np.sqrt(np.mean(np.square(abs_err))) / np.sqrt(np.mean(np.square(travels))))
        rows.append(("", "diagnostic: rms travel error / rms travel [%]", 100 * ratio, 8.0, None))
        without = [x for x, m in zip(rel, travels) if abs(m) > 5]
        r2 = float(np.sqrt(np.mean(np.square(without))))
        rows.append(("", "diagnostic: rms relative error, pulses > 5 counts [%]", 100 * r2, 8.0, None))

    # 3. the six-press file, fitted without it ------------------------------------------
    for m6 in multi:
        train = swings + singles
        res = F.fit(train, base=base_for(train), progress=False)
        rr = replay(res.params, m6)
        rows.append((f"pulses + pendulum: {m6.name} (fitted without it)", "angle rms [rad]", rr.angle_rms, 0.05,
                     rr.angle_rms <= 0.05))
        rows.append(("", f"diagnostic: angle rms outside the {BRAKING_TRANSIENT:.2f} s of braking per pulse",
                     rr.angle_rms_outside_braking(), 0.05, None))
        terr = rr.travel_errors()
        rows.append(("", "its final-travel errors [%]: " + " ".join(f"{100 * e:+.0f}" for e in terr),
                     100 * float(np.sqrt(np.mean(np.square(terr)))), 8.0, None))
        print(f"[six-press] {rr.summary()}", flush=True)

    # 4. the full fit through the command line ------------------------------------------
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "rig.toml"
        cmd = [sys.executable, "-m", "pendulum_twin", "fit", *sorted(glob.glob(str(data / "*.csv"))),
               "--out", str(out), "--no-progress"]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT,
                              env={**__import__("os").environ, "PYTHONPATH": str(ROOT / "src")})
        wall = time.perf_counter() - t0
        ok = proc.returncode == 0 and out.exists()
        rows.append(("full fit on all of " + data.name + " (CLI, wall time)", "seconds", wall, 30.0,
                     ok and wall < 30.0))
        if not ok:
            print(proc.stdout[-2000:], proc.stderr[-2000:])

    # table ---------------------------------------------------------------------------
    print()
    print(f"{'target':62s} {'measure':52s} {'value':>9s} {'limit':>7s}  met")
    for what, measure, value, limit, met in rows:
        flag = "-" if met is None else ("yes" if met else "NO")
        print(f"{what:62s} {measure:52s} {value:9.4f} {limit:7.3g}  {flag}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

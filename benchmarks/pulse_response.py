"""The pulse response held out (issue 24, item 3): which model candidates explain the
shared rig's pulses on recordings the fit did not see.

    PYTHONPATH=src python benchmarks/pulse_response.py [--data DIR] [--candidates a,b,...] [--folds N]

The pendulum is fitted once on the free swings (``PENDULUM_FREE``, the rod alone: the
pulses are not seen).  Then, for each candidate, a leave-one-file-out cross-validation
over the pulse recordings: the drive (``DRIVE_FREE`` and the candidate's names) fitted on
every pulse file but one (``identify.fit.fit``, the rod fixed from the swings), the
left-out file replayed (``identify.replay.replay``: only its initial state and sensor
zero estimated).  Nothing is fitted on a file that is scored.  The candidates
(:data:`CANDIDATES`, :data:`DEAD`, ``deadfit``, ``asymfit``):

* ``coulomb``: the default model (Coulomb friction, the reduced motor: L = 0);
* ``static``: the cart's static friction above the kinetic (``cart.static_ratio`` free);
* ``bridge_drop``, ``viscous``: the bridge's voltage drop, the cart's viscous term free;
* ``inductance``: the motor's electrical onset (``motor.inductance`` free, from 50 mH);
* ``bridge_resistance``: the bridge's series resistance while it drives (the brake's loop
  through its low sides without it: a braking stronger than the drive's back-EMF
  damping), ``drive.bridge_resistance`` free from 2 ohm;
* ``mass0.3``, ``mass0.5``: a heavier rod (its pull on the cart), the rod refitted;
* ``dead6``, ``dead10``: a dead time before the torque (each pulse's drive starts 6 or
  10 ms late, its end kept); ``deadfit``: the dead time chosen per fold by the training
  files' cost (0-16 ms);
* ``asymfit``: a direction-dependent drive, the gain ratio between the directions chosen
  per fold by the training files' cost (0.85-1.15).

Belt compliance is not among them: it needs the motor as a body of its own (two more
states in the compiled core), which the twin does not have.  Per candidate it prints

* every held-out pulse's final-travel error (predicted / measured - 1);
* the rms of those errors over all held-out pulses, and over the pulses that moved the
  cart more than 5 counts (``pulse_R50_0.6cm.csv`` moves 2: its relative error is huge
  whatever the model);
* the 50 ms presses' errors;
* the multi-press file held out: its angle rms, the same outside the braking after each
  pulse (``BRAKING_TRANSIENT``), its travel rms;
* another drive from its first pulses: the multi-press file replayed with ``adapt=2``
  (``ADAPT_FREE`` refitted on its first two pulses, the rest predicted): travel rms of the
  later pulses.

The issue's targets: held-out travel <= 8 % rms, the 50 ms press within 10 %, multi-press
angle <= 0.06 rad, another drive's later pulses within 15 %.  Prints the load average at
the start and the end (the machine is shared).  Exit 0: it measures, it does not gate.
"""

from __future__ import annotations

import argparse
import glob
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from pendulum_twin.data.recording import load_recording  # noqa: E402
from pendulum_twin.identify import fit as F  # noqa: E402
from pendulum_twin.identify.free import DRIVE_FREE, PENDULUM_FREE  # noqa: E402
from pendulum_twin.identify.guess import guess_params  # noqa: E402
from pendulum_twin.identify.kinds import kind_of  # noqa: E402
from pendulum_twin.identify.replay import replay  # noqa: E402
from pendulum_twin.physics.conventions import wrap_angle  # noqa: E402

#: candidate -> (extra free names, base values the drive fit starts from, values the rod's
#: fit on the swings starts from)
CANDIDATES = {
    "coulomb": ((), {}, {}),
    "static": (("cart.static_ratio",), {"cart.static_ratio": 1.2}, {}),
    "bridge_drop": (("drive.bridge_drop",), {"drive.bridge_drop": 1.0}, {}),
    "viscous": (("cart.viscous",), {}, {}),
    "inductance": (("motor.inductance",), {"motor.inductance": 0.05}, {}),
    "bridge_resistance": (("drive.bridge_resistance",), {"drive.bridge_resistance": 2.0}, {}),
    "mass0.3": ((), {}, {"pendulum.mass": 0.3}),
    "mass0.5": ((), {}, {"pendulum.mass": 0.5}),
}
#: candidates with a dead time before the torque [ms]: each recovered pulse's drive starts
#: this much later (its end kept), a study of "a delay before torque" on the recordings
#: (no term of the model: the engine is given the shortened pulses)
DEAD = {"dead6": 6, "dead10": 10}
#: "deadfit": the dead time fitted on each fold's training files (the grid value whose
#: fit has the lowest cost on them), then the left-out file scored with it
DEAD_GRID = (0, 4, 8, 12, 16)
#: "asymfit": a direction-dependent drive, the pulses towards -x driven at ``g`` times the
#: full voltage and those towards +x at 1 / g (the common strength is motor.k's), ``g``
#: the grid value whose fit has the lowest cost on each fold's training files; the twin
#: has one drive, so the study hands the engine the scaled pulses (PWM duty ``g`` of the
#: supply, ``data.experiment``'s commands) rather than a term of the model
ASYM_GRID = (0.85, 0.92, 1.0, 1.08, 1.15)
#: the (towards -x, towards +x) gains the experiments are built with (set per fit)
GAIN = [1.0, 1.0]


def default_data() -> Path:
    for d in (ROOT.parent.parent / "shared" / "data" / "rig", Path("/work/shared/data/rig")):
        if d.is_dir():
            return d
    return Path("shared/data/rig")


def rms(xs) -> float:
    xs = [x for x in xs if np.isfinite(x)]
    return float(np.sqrt(np.mean(np.square(xs)))) if xs else math.nan


def with_dead_time(rec, ms: int):
    """``rec`` with each pulse's drive ``ms`` shorter at its start (a copy)."""
    import copy
    import dataclasses
    out = copy.copy(rec)
    out.pulses = [dataclasses.replace(p, start=p.start + ms / 1000.0, ms=int(math.copysign(abs(p.ms) - ms, p.ms)))
                  for p in rec.pulses]
    return out


def _install_gain():
    """data.experiment builds its commands through a schedule whose full pulses (+/-inf)
    are replaced by GAIN's duty (a voltage command of g times the supply)."""
    from pendulum_twin.data import experiment, pulses

    def scaled(rec, idle="brake"):
        sched = pulses.pulse_schedule(rec, idle)
        if GAIN != [1.0, 1.0]:
            vs = 12.0  # drive.supply_voltage, fixed in every fit here
            sched.values = [(-GAIN[0] * vs if v == -math.inf else GAIN[1] * vs if v == math.inf else v)
                            for v in sched.values]
        return sched
    experiment.pulse_schedule = scaled


def _gains(g: float) -> list:
    """(towards -x, towards +x) duties for a ratio g, the stronger side at full voltage."""
    return [1.0, 1.0 / g] if g >= 1.0 else [g, 1.0]


def run_candidate(name, extra, start, pend, calib, pulse_recs, folds=None):
    free = DRIVE_FREE + tuple(extra)
    held = []   # (file, signed ms, measured counts, relative error)
    multi = {}
    t0 = time.perf_counter()
    left_out = pulse_recs if folds is None else pulse_recs[:folds]
    chosen = []
    for j, left in enumerate(left_out):
        train = [r for r in pulse_recs if r is not left]
        grid = [(ms, 1.0) for ms in DEAD_GRID] if name == "deadfit" else \
            [(0, g) for g in ASYM_GRID] if name == "asymfit" else [(DEAD.get(name, 0), 1.0)]
        best = None
        for ms, g in grid:
            GAIN[:] = _gains(g)
            tr = [with_dead_time(r, ms) for r in train] if ms else train
            base = guess_params(calib + tr, pend.replace(start) if start else pend, free)
            res = F.fit(tr, free=free, base=base, progress=False)
            if best is None or res.cost < best[2].cost:
                best = (ms, g, res)
        dead, g, res = best
        GAIN[:] = _gains(g)
        chosen.append((dead, g))
        left = with_dead_time(left, dead) if dead else left
        rr = replay(res.params, left)
        for (ms, m, q), e in zip(rr.travel, rr.travel_errors()):
            held.append((left.name, int(math.copysign(abs(ms) + dead, ms)), m, e))
        values = ", ".join(f"{n.split('.')[-1]} {res.params.get(n):.4g}" for n in free)
        values += f", dead time {dead} ms" if name == "deadfit" else f", gain ratio -x/+x {g:g}" if name == "asymfit" else ""
        print(f"  [{name}] without {left.name}: {values}; held-out travel "
              + " ".join(f"{100 * e:+.0f}%" for e in rr.travel_errors()), flush=True)
        if len(left.pulses) > 1:
            ad = replay(res.params, left, adapt=2)
            multi[left.name] = (rr.angle_rms, rr.angle_rms_outside_braking(), rr.travel_rms, ad.travel_rms,
                                ad.travel_errors())
            d = wrap_angle(rr.theta_pred - rr.theta_meas)
            per = [rms([d[p.index + j] for p in left.pulses if p.index + j < len(d)]) for j in range(1, 7)]
            print(f"    [{name}] {left.name}: angle error rms at the n-th sample after each pulse's gap, n = 1..6: "
                  + " ".join(f"{x:.2f}" for x in per) + " rad", flush=True)
        GAIN[:] = [1.0, 1.0]
    errs = [e for _, _, _, e in held]
    moved = [e for _, _, m, e in held if abs(m) > 5]
    fifty = [(f, e) for f, ms, _, e in held if abs(ms) == 50]
    print(f"{name}: {len(held)} held-out pulses, travel rms {100 * rms(errs):.1f} % (moving > 5 counts: "
          f"{100 * rms(moved):.1f} %); 50 ms: " + ", ".join(f"{f} {100 * e:+.0f} %" for f, e in fifty)
          + f" ({time.perf_counter() - t0:.0f} s)")
    for f, (a, ab, tr, ad, ade) in multi.items():
        print(f"    {f} held out: angle {a:.4f} rad ({ab:.4f} outside the braking), travel rms {100 * tr:.1f} %; "
              f"adapt 2: later pulses rms {100 * ad:.1f} % (" + " ".join(f"{100 * e:+.0f}" for e in ade) + ")",
              flush=True)
    return dict(rms=rms(errs), moved=rms(moved), fifty=fifty, multi=multi)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=default_data())
    ap.add_argument("--candidates", default=",".join([*CANDIDATES, *DEAD, "deadfit", "asymfit"]))
    ap.add_argument("--folds", type=int, default=None, help="only the first N files left out (a quick look)")
    args = ap.parse_args(argv)
    print(f"load average at start: {os.getloadavg()[0]:.2f}", flush=True)
    _install_gain()
    recs = []
    for f in sorted(glob.glob(str(args.data / "*.csv"))):
        try:
            recs.append(load_recording(f))
        except Exception:  # noqa: BLE001 - unusable files (dead sensor, course format) are not scored here
            continue
    kinds = {r.name: kind_of(r) for r in recs}
    calib = [r for r in recs if kinds[r.name] == "calibration"]
    swings = [r for r in recs if kinds[r.name] == "swing"]
    pulse_recs = [r for r in recs if kinds[r.name] == "pulses"]
    pends = {}
    out = {}
    for name in args.candidates.split(","):
        extra, start, rod = CANDIDATES.get(name, ((), {}, {}))
        key = tuple(sorted(rod.items()))
        if key not in pends:
            base = guess_params(calib + swings, guess_params(calib + swings).replace(rod), PENDULUM_FREE)
            pends[key] = F.fit(swings, free=PENDULUM_FREE, base=base, progress=False).params
            print(f"pendulum {dict(rod) or ''} from {', '.join(r.name for r in swings)}; {len(pulse_recs)} pulse "
                  "files", flush=True)
        out[name] = run_candidate(name, extra, start, pends[key], calib, pulse_recs, args.folds)
    print()
    print(f"{'candidate':14s} {'travel rms':>10s} {'> 5 counts':>10s}  50 ms presses          multi-press: angle, "
          "outside braking, adapt-2 travel")
    for name, r in out.items():
        fifty = " ".join(f"{100 * e:+.0f}" for _, e in r["fifty"])
        m = "; ".join(f"{a:.3f} {ab:.3f} {100 * ad:.1f} %" for a, ab, _, ad, _ in r["multi"].values())
        print(f"{name:14s} {100 * r['rms']:9.1f}% {100 * r['moved']:9.1f}%  {fifty:22s} {m}")
    print(f"load average at end: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

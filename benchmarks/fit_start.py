"""A fit that starts anywhere (issue 24, items 1 and 6): the numbers of docs/calibration.md.

    PYTHONPATH=src python benchmarks/fit_start.py [--data DIR] [--parts halves,cross,synthetic,stopping]

Every fit is ``identify.fit.fit_paths`` (what ``pendulum-twin fit FILE`` does) from three
starting points: no parameters (``plain``: the lab1 preset with the built-in guesses),
``--preset rig`` and ``--preset lab1`` (every value not freed kept as given: the lab1
cart has no dry friction, its sensors no calibration).  Each replay is
``identify.replay.replay`` (only the initial state and the sensor's zero estimated).

* ``halves``: each shared free swing (swing_*deg_b.csv) cut in two by its rows; each half
  fitted, the other half replayed: angle rms [rad], small-swing frequency error [%];
* ``cross``: each shared swing fitted whole, the other replayed;
* ``synthetic``: rigs far from ours (the rig preset with the rod 0.5-2x as long, its pivot's
  dry friction 0-3x), released from 2.5 rad, 30 s: each fitted value against the truth in
  units of its sigma; the fitted half (the first 15 s) predicting the second;
* ``stopping``: the single-swing fits with the stopping rules of issue 24 (PENDULUM_TOL,
  FRESH_GAIN in identify/stages.py) against the old ones (1e-9, the last stage always):
  rigs simulated and the values' change in sigmas.

Prints the load average at the start and the end (the machine is shared).  Exit 0.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from pendulum_twin.data.synthetic import synthetic_recording  # noqa: E402
from pendulum_twin.identify import fit as F  # noqa: E402
from pendulum_twin.identify import stages as S  # noqa: E402
from pendulum_twin.identify.free import get_value  # noqa: E402
from pendulum_twin.identify.replay import replay  # noqa: E402
from pendulum_twin.physics.param_files import preset  # noqa: E402

BASES = {"plain": (None, None), "rig": (preset("rig"), "--preset rig"), "lab1": (preset("lab1"), "--preset lab1")}
QUIET = dict(progress=False, log=lambda *a, **k: None)


def default_data() -> Path:
    for d in (ROOT.parent.parent / "shared" / "data" / "rig", Path("/work/shared/data/rig")):
        if d.is_dir():
            return d
    return Path("shared/data/rig")


def halves(path: Path, out: Path) -> tuple[Path, Path]:
    """The file's first and second half of rows (the header on both)."""
    lines = path.read_text().splitlines(keepends=True)
    head, rows = lines[0], lines[1:]
    k = len(rows) // 2
    a, b = out / f"{path.stem}_first.csv", out / f"{path.stem}_second.csv"
    a.write_text(head + "".join(rows[:k]))
    b.write_text(head + "".join(rows[k:]))
    return a, b


def fit_one(path: Path, base_name: str, free=None):
    base, label = BASES[base_name]
    t0 = time.perf_counter()
    res = F.fit_paths([path], free=free, base=base, base_label=label, **QUIET)
    return res, time.perf_counter() - t0


def scored(res, path: Path) -> str:
    rr = replay(res.params, path)
    fr = rr.frequencies()
    ferr = f"{100 * (fr[1] / fr[0] - 1):+.2f} %" if fr else "n/a"
    return f"replay {path.name}: angle rms {rr.angle_rms:.4f} rad, frequency {ferr}"


def fitted(res, seconds: float) -> str:
    rms = ", ".join(f"{r.angle_rms:.4f}" for r in res.per_recording)
    return (f"{'converged' if res.success else 'FAILED (' + res.message + ')'}; fit rms {rms} rad; "
            f"{res.n_evaluations} rigs, {seconds:.2f} s; J_p/(m l) {res.params.equivalent_length:.4f} m")


def part_halves(data: Path, tmp: Path) -> None:
    print("\n== halves: fit one half of a shared swing, replay the other ==")
    for name in ("swing_180deg_b.csv", "swing_90deg_b.csv"):
        first, second = halves(data / name, tmp)
        for train, held in ((first, second), (second, first)):
            for b in BASES:
                res, sec = fit_one(train, b)
                print(f"{train.name:26s} {b:5s} {fitted(res, sec)}\n{'':32s}{scored(res, held)}", flush=True)


def part_cross(data: Path) -> None:
    print("\n== cross: fit one shared swing, replay the other ==")
    names = ("swing_180deg_b.csv", "swing_90deg_b.csv")
    for a in names:
        for b in BASES:
            res, sec = fit_one(data / a, b)
            others = "; ".join(scored(res, data / o) for o in names if o != a)
            print(f"{a:26s} {b:5s} {fitted(res, sec)}\n{'':32s}{others}", flush=True)


def synthetic_rig(length: float, dry: float):
    rig = preset("rig")
    return rig.replace({"pendulum.length": rig.pendulum.length * length,
                        "pendulum.inertia": rig.pendulum.inertia * length ** 2,
                        "pendulum.dry": rig.pendulum.dry * dry})


def part_synthetic(tmp: Path) -> None:
    print("\n== synthetic: rigs far from ours, fitted values against the truth [sigmas] ==")
    for length in (0.5, 1.0, 2.0):
        for dry in (0.0, 1.0, 3.0):
            truth = synthetic_rig(length, dry)
            text, _ = synthetic_recording(truth, 30.0, x0=[0.0, 0.0, 2.5, 0.0], rng=np.random.default_rng(1))
            path = tmp / f"rig_l{length:g}_dry{dry:g}.csv"
            path.write_text(text)
            first, second = halves(path, tmp)
            for b in BASES:
                try:
                    res, sec = fit_one(path, b)
                except Exception as exc:  # a file with no free swing to fit (it stops at once)
                    print(f"{path.name:24s} {b:5s} not fitted: {str(exc).splitlines()[0]}")
                    break
                dev = ", ".join(f"{n.split('.')[1]} {(v - get_value(truth, n)) / s:+.1f}"
                                for n, v, s in zip(res.free, res.values, res.sd) if s > 0)
                half, _ = fit_one(first, b)
                print(f"{path.name:24s} {b:5s} {fitted(res, sec)}\n{'':30s}vs truth [sd]: {dev}\n"
                      f"{'':30s}first half fitted, {scored(half, second)}", flush=True)


def part_stopping(data: Path, tmp: Path) -> None:
    print("\n== stopping: issue 24's rules against the old ones, single-swing fits ==")
    paths = [p for name in ("swing_180deg_b.csv", "swing_90deg_b.csv")
             for p in (data / name, *halves(data / name, tmp))]
    for length, dry in ((0.5, 0.0), (1.0, 1.0), (2.0, 0.0), (2.0, 3.0)):
        text, _ = synthetic_recording(synthetic_rig(length, dry), 30.0, x0=[0.0, 0.0, 2.5, 0.0],
                                      rng=np.random.default_rng(1))
        paths.append(tmp / f"rig_l{length:g}_dry{dry:g}.csv")
        paths[-1].write_text(text)
    new = (S.PENDULUM_TOL, S.FRESH_GAIN)
    worst = 0.0
    for path in paths:
        out = {}
        for rule, (tol, gain) in (("old", (S.TOL, -math.inf)), ("new", new)):
            S.PENDULUM_TOL, S.FRESH_GAIN = tol, gain
            out[rule], _ = fit_one(path, "plain")
        S.PENDULUM_TOL, S.FRESH_GAIN = new
        o, n = out["old"], out["new"]
        moved = (n.values - o.values) / o.sd
        worst = max(worst, float(np.max(np.abs(moved))))
        print(f"{path.name:32s} rigs {o.n_evaluations:4d} -> {n.n_evaluations:4d} "
              f"(x{o.n_evaluations / n.n_evaluations:.2f}); values moved by "
              + ", ".join(f"{x:+.3f}" for x in moved) + " sigma", flush=True)
    print(f"largest move: {worst:.3f} sigma")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=default_data())
    ap.add_argument("--parts", default="halves,cross,synthetic,stopping")
    args = ap.parse_args(argv)
    print("load average at the start: " + " ".join(f"{x:.2f}" for x in os.getloadavg()))
    F.fit_paths([args.data / "swing_90deg_b.csv"], **QUIET)  # numba's cache, before anything is timed
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        parts = args.parts.split(",")
        if "halves" in parts:
            part_halves(args.data, tmp)
        if "cross" in parts:
            part_cross(args.data)
        if "synthetic" in parts:
            part_synthetic(tmp)
        if "stopping" in parts:
            part_stopping(args.data, tmp)
    print("load average at the end: " + " ".join(f"{x:.2f}" for x in os.getloadavg()))
    return 0


if __name__ == "__main__":
    sys.exit(main())

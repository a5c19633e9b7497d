"""The closed loop's targets (issue 13) on virtual rigs whose true parameters differ from the twin's.

The study is :class:`pendulum_twin.rig.robustness.ClosedLoopTask` (its docstring says what
is drawn and what counts as success), run through the sweep machinery: in this process
(``--workers 0``), on a local Dask cluster (``--workers N``) or on a running one
(``--scheduler tcp://HOST:8786``); the table is the same either way.

    python benchmarks/closed_loop_targets.py --rigs 100                       # the targets' table
    python benchmarks/closed_loop_targets.py --rigs 100 --conditions          # issue 23's conditions
    python benchmarks/closed_loop_targets.py --rigs 100 --conditions --identify   # ... after an identification
    python benchmarks/closed_loop_targets.py --rigs 0 --plots docs/figures --plot-rigs 10   # the two sweeps

Prints one line per configuration: success rate, median time to upright, pulses, the
largest cart excursion, and the wall time per run.
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np

from pendulum_twin.physics.param_files import preset
from pendulum_twin.rig.robustness import ClosedLoopTask, robustness


#: Issue 23's conditions: each on virtual rigs with a pivot disturbance of twice the
#: pivot's dry friction (the rod cannot rest upright on it), 1 % I2C glitches and 1 %
#: garbled lines; (name, firmware, spread, largest latency [s], ClosedLoopTask options).
CONDITIONS = (
    ("10 % spread", "letters", 0.10, 0.06, {}),
    ("10 % spread", "millis", 0.10, 0.06, {}),
    ("drive 0.7-1.3x", "letters", 0.05, 0.06, {"drive": (0.7, 1.3)}),
    ("latency 0-100 ms", "letters", 0.05, 0.10, {}),
    ("accel noise 20, 5 % glitches", "letters", 0.05, 0.06, {"accel_noise": 20.0, "glitch_rate": 0.05}),
)


def configuration(client, twin, firmware, spread, latency_max, rigs, seed0=0, name="", **options):
    t0 = time.perf_counter()
    task = ClosedLoopTask(twin, firmware, spread, latency_max, seed=seed0, **options)
    r = robustness(task, rigs, client)
    wall = (time.perf_counter() - t0) / rigs
    ups = r["time_to_upright"][np.isfinite(r["time_to_upright"])]
    return {"name": name, "firmware": firmware, "spread": spread, "latency": latency_max, "rigs": rigs,
            "success": float(np.mean(r["success"])), "median_up": float(np.median(ups)) if ups.size else math.nan,
            "pulses": float(np.mean(r["pulses"])), "max_x": float(np.max(r["max_abs_x"])),
            "hits": int(np.sum(r["hit_stop"])), "wall_per_run": wall}


def show(c):
    print(f"{c['name']:30s} {c['firmware']:8s} spread {c['spread'] * 100:4.1f} %  latency 0-{c['latency'] * 1000:3.0f} ms  "
          f"rigs {c['rigs']:3d}: success {c['success'] * 100:5.1f} %  median upright {c['median_up']:.2f} s  "
          f"pulses {c['pulses']:6.1f}  max |x| {c['max_x'] * 100:.1f} cm  stop hits {c['hits']}  "
          f"({c['wall_per_run']:.1f} s a run)", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rigs", type=int, default=100)
    ap.add_argument("--firmware", default="millis,letters")
    ap.add_argument("--conditions", action="store_true",
                    help="issue 23's conditions (CONDITIONS) instead of the 5 %% spread of each firmware")
    ap.add_argument("--disturbance", type=float, default=None, metavar="NM",
                    help="pivot disturbance [N m rms] (default: twice the pivot's dry friction with "
                         "--conditions, else none)")
    ap.add_argument("--identify", action="store_true",
                    help="the controller starts with its identification (live --identify: a rig with no "
                         "parameter file of its own)")
    ap.add_argument("--plots", metavar="DIR", help="also sweep spread and latency, plots into DIR")
    ap.add_argument("--plot-rigs", type=int, default=12)
    ap.add_argument("--workers", type=int, default=0, help="a local Dask cluster of N workers (0: this process)")
    ap.add_argument("--scheduler", default=None, help="a running Dask scheduler, tcp://HOST:8786")
    args = ap.parse_args()
    twin = preset("rig")
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    from pendulum_twin.sweep.execute import cluster
    with cluster(args.scheduler, args.workers) as client:
        dist = args.disturbance if args.disturbance is not None else \
            (2 * twin.pendulum.dry if args.conditions else 0.0)
        if args.conditions:
            print(f"pivot disturbance {dist:.4f} N m rms (the pivot's dry friction: {twin.pendulum.dry:.4f} N m)")
            for name, fw, spread, lat, options in CONDITIONS if args.rigs > 0 else ():
                show(configuration(client, twin, fw, spread, lat, args.rigs, name=name, disturbance=dist,
                                   identify=args.identify, **options))
        else:
            for fw in args.firmware.split(",") if args.rigs > 0 else ():
                show(configuration(client, twin, fw, 0.05, 0.06, args.rigs, disturbance=dist, identify=args.identify))
        if args.plots:
            plots(client, twin, args, dist)


def plots(client, twin, args, disturbance=0.0):
    """Success against the spread, the latency and the drive (10 rigs a point by default,
    the same draws at every point), one line a firmware."""
    from matplotlib.figure import Figure
    sweeps = (
        ("spread", (0.01, 0.03, 0.05, 0.1), "parameter spread [%] (uniform +/-)", "control_spread.png",
         lambda v: dict(spread=v), lambda v: 100 * v),
        ("latency", (0.0, 0.03, 0.06, 0.1, 0.15), "largest link latency [ms] (drawn in 0..L)", "control_latency.png",
         lambda v: dict(latency_max=v), lambda v: 1000 * v),
        ("drive", (0.5, 0.7, 1.0, 1.3, 2.0), "the rig's drive (full-pulse voltage) / the twin's",
         "control_drive.png", lambda v: dict(drive=(v, v)), lambda v: v),
    )
    for what, values, xlabel, fname, option, xval in sweeps:
        fig = Figure(figsize=(6, 3.6), layout="constrained")
        ax = fig.add_subplot()
        for fw in args.firmware.split(","):
            ys = []
            for v in values:
                kw = dict(spread=0.05, latency_max=0.06, disturbance=disturbance) | option(v)
                spread, lat = kw.pop("spread"), kw.pop("latency_max")
                c = configuration(client, twin, fw, spread, lat, args.plot_rigs, seed0=1000, name=f"{what} {v:g}", **kw)
                show(c)
                ys.append(100 * c["success"])
            ax.plot([xval(v) for v in values], ys, "o-", label=fw)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(f"success [%] of {args.plot_rigs} rigs")
        ax.set_ylim(-5, 105)
        ax.set_title(f"pulse swing-up + balance against the {what}"
                     + (f"\n(pivot disturbance {disturbance * 1000:.1f} mN m rms)" if disturbance else ""),
                     fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend()
        fig.savefig(os.path.join(args.plots, fname), dpi=110)
        print("wrote", os.path.join(args.plots, fname))


if __name__ == "__main__":
    main()

"""The closed loop's targets (issue 13) on virtual rigs whose true parameters differ from the twin's.

Each run: a virtual rig (:class:`~pendulum_twin.rig.virtual.RigModel`) whose pendulum
length (and inertia with it), pivot friction (dry and drag), cart friction (dry and
viscous), motor constant and supply are each drawn uniformly within +/- SPREAD of the
twin's ``rig`` preset, with I2C glitches and garbled lines at the given rates, behind its
firmware (:class:`~pendulum_twin.rig.firmware.Firmware`, the same loop the pty serves)
with a link latency drawn in [0, LATENCY]; the controller (``PulseSwingUp``, mode
swingup-balance) plans on the twin's parameters with the middle of the latency range.
From rest: success = a stretch upright (within 0.3 rad of pi) that begins by 10 s and
lasts 30 s, the cart never at a stop.  (The time to upright reported is that stretch's
start: a rod that flies past the top on its first arrival and is caught on the next
counts from the catch.)

    python benchmarks/closed_loop_targets.py --rigs 100            # the targets' table
    python benchmarks/closed_loop_targets.py --rigs 12 --plots docs/figures   # + the two sweeps

Prints one line per configuration: success rate, median time to upright, pulses, the
largest cart excursion, and the wall time per run.
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np

from pendulum_twin.control.base import Actuation
from pendulum_twin.control.pulse_mpc import PulseSwingUp
from pendulum_twin.physics.params import preset
from pendulum_twin.rig.closed_loop import UPRIGHT, run_in_process
from pendulum_twin.rig.virtual import RigModel

VARIED = ("pendulum.length", "pendulum.dry", "pendulum.drag", "cart.dry", "cart.viscous", "motor.k",
          "drive.supply_voltage")
UP_BY, HOLD = 10.0, 30.0


def true_rig(base, spread: float, rng: np.random.Generator):
    """The base parameters with each of VARIED scaled by U(1 - spread, 1 + spread)."""
    f = {name: 1.0 + spread * rng.uniform(-1, 1) for name in VARIED}
    values = {name: base.get(name) * f[name] for name in VARIED}
    values["pendulum.inertia"] = base.pendulum.inertia * f["pendulum.length"] ** 2
    return base.replace(values)


def one_run(twin, firmware: str, spread: float, latency_max: float, seed: int, glitch=0.01, noise=0.01):
    rng = np.random.default_rng(seed)
    rig = true_rig(twin, spread, rng)
    latency = rng.uniform(0.0, latency_max)
    controller = PulseSwingUp(twin, Actuation(firmware, latency=0.5 * latency_max))
    model = RigModel(rig, firmware=firmware, glitch_rate=glitch, noise_rate=noise, seed=seed)
    state = {"from": None, "held": None}  # start of the stretch upright now; of a 30 s hold

    def until(t, s):
        up = abs((s[2] - math.pi + math.pi) % (2 * math.pi) - math.pi) < UPRIGHT
        if not up:
            state["from"] = None
        elif state["from"] is None:
            state["from"] = t
        if state["from"] is not None and state["from"] <= UP_BY and t - state["from"] >= HOLD:
            state["held"] = state["from"]
            return True  # upright by 10 s and held 30 s: done
        return t > UP_BY and (state["from"] is None or state["from"] > UP_BY)  # too late now

    r = run_in_process(controller, model, twin, UP_BY + HOLD + 0.5, latency=latency, until=until)
    s = r.summary()
    hit = s["max_abs_x"] >= twin.track.half_length - 1e-3
    ok = state["held"] is not None and not hit
    return ok, state["held"] if ok else s["time_to_upright"], s["pulses_sent"], s["max_abs_x"], hit


def configuration(twin, firmware, spread, latency_max, rigs, seed0=0):
    t0 = time.perf_counter()
    rows = [one_run(twin, firmware, spread, latency_max, seed0 + k) for k in range(rigs)]
    wall = (time.perf_counter() - t0) / rigs
    ok = np.array([r[0] for r in rows])
    ups = [r[1] for r in rows if r[1] is not None]
    return {"firmware": firmware, "spread": spread, "latency": latency_max, "rigs": rigs,
            "success": float(ok.mean()), "median_up": float(np.median(ups)) if ups else math.nan,
            "pulses": float(np.mean([r[2] for r in rows])), "max_x": float(max(r[3] for r in rows)),
            "hits": int(sum(r[4] for r in rows)), "wall_per_run": wall}


def show(c):
    print(f"{c['firmware']:8s} spread {c['spread'] * 100:4.1f} %  latency 0-{c['latency'] * 1000:3.0f} ms  "
          f"rigs {c['rigs']:3d}: success {c['success'] * 100:5.1f} %  median upright {c['median_up']:.2f} s  "
          f"pulses {c['pulses']:6.1f}  max |x| {c['max_x'] * 100:.1f} cm  stop hits {c['hits']}  "
          f"({c['wall_per_run']:.1f} s a run)", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rigs", type=int, default=100)
    ap.add_argument("--firmware", default="millis,letters")
    ap.add_argument("--plots", metavar="DIR", help="also sweep spread and latency, plots into DIR")
    ap.add_argument("--plot-rigs", type=int, default=12)
    args = ap.parse_args()
    twin = preset("rig")
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    for fw in args.firmware.split(",") if args.rigs > 0 else ():
        show(configuration(twin, fw, 0.05, 0.06, args.rigs))
    if not args.plots:
        return
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    spreads, latencies = (0.01, 0.03, 0.05, 0.1), (0.0, 0.03, 0.06, 0.1, 0.15)
    for what, values, xlabel, fname in (
            ("spread", spreads, "parameter spread [%] (uniform +/-)", "control_spread.png"),
            ("latency", latencies, "largest link latency [ms] (drawn in 0..L)", "control_latency.png")):
        fig, ax = plt.subplots(figsize=(6, 3.6))
        for fw in args.firmware.split(","):
            ys = []
            for v in values:
                c = configuration(twin, fw, v if what == "spread" else 0.05, v if what == "latency" else 0.06,
                                  args.plot_rigs, seed0=1000)
                show(c)
                ys.append(100 * c["success"])
            ax.plot([100 * v if what == "spread" else 1000 * v for v in values], ys, "o-", label=fw)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(f"success [%] of {args.plot_rigs} rigs")
        ax.set_ylim(-5, 105)
        ax.set_title(f"pulse swing-up + balance against the {what}")
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(os.path.join(args.plots, fname), dpi=110)
        print("wrote", os.path.join(args.plots, fname))


if __name__ == "__main__":
    main()

"""Two design choices of the pulse controller (control/pulse_mpc.py, control/estimator.py),
each measured against its alternative in one run.

1. ``balance_min_ms``: on the twin's idealised firmware (any length, no latency,
   ``control.base.run``) from rest on the nominal ``rig``, the fraction of 3-10 s spent
   within 0.3 rad of upright with the balance allowed pulses of 10-200 ms against 40-200 ms.
2. ``quiet_weight``: the accelerometer read at the sample that ends a pulse at full weight
   (1) against a tenth (10, the default), on RIGS virtual rigs drawn as
   ``rig/robustness.py`` draws them (+/-5 %, 1 % glitches and garbled lines, 0-60 ms
   latency; letters firmware): how many hold 8 s or more of 12 s.

    python benchmarks/pulse_controller_choices.py [--rigs 8]
"""

from __future__ import annotations

import argparse
import os

import numpy as np

from pendulum_twin.control.base import Actuation, run
from pendulum_twin.control.pulse_mpc import PulseSwingUp
from pendulum_twin.device.rig import RigModel
from pendulum_twin.physics.param_files import preset
from pendulum_twin.rig.closed_loop import run_in_process
from pendulum_twin.rig.robustness import true_rig


def up_fraction(twin, lengths, balance_min_ms):
    c = PulseSwingUp(twin, Actuation("twin", lengths), balance_min_ms=balance_min_ms)
    tr = run(c, twin, duration=10.0)
    dev = np.abs(np.remainder(tr.states[:, 2], 2 * np.pi) - np.pi)
    return float(np.mean(dev[tr.t > 3.0] < 0.3))


def holds(twin, quiet_weight, rigs):
    out = []
    for seed in range(rigs):
        rng = np.random.default_rng(seed)
        rig = true_rig(twin, 0.05, rng)
        latency = rng.uniform(0.0, 0.06)
        c = PulseSwingUp(twin, Actuation("letters", latency=0.03))
        c.tracker.quiet_weight = quiet_weight
        model = RigModel(rig, firmware="letters", glitch_rate=0.01, noise_rate=0.01, seed=seed)
        out.append(run_in_process(c, model, twin, 12.0, latency=latency).summary()["hold"])
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rigs", type=int, default=8)
    args = ap.parse_args()
    twin = preset("rig")
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    ladder = (10, 15, 20, 25, 30, 40, 50, 60, 80, 100, 130, 160, 200)
    for label, minimum in (("10-200 ms", 0), ("40-200 ms", 40)):
        print(f"balance with pulses of {label}: upright {100 * up_fraction(twin, ladder, minimum):.0f} % of 3-10 s")
    for w in (1.0, 10.0):
        h = holds(twin, w, args.rigs)
        print(f"quiet_weight {w:g}: {sum(x >= 8.0 for x in h)} of {args.rigs} rigs hold >= 8 s "
              f"(holds {', '.join(f'{x:.1f}' for x in h)} s)")


if __name__ == "__main__":
    main()

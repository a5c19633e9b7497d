"""Where the closed loop's failures come from: the same rigs run three ways.

Issue 23's 10 % spread condition (the pivot disturbance, 1 % glitches and garbled lines,
success from the true state: upright by 10 s, held 30 s, never at a stop), each rig run

* ``twin``: the controller as shipped, planning and tracking on the twin;
* ``rig model``: the same, but on the rig's own parameters (a perfect calibration);
* ``true state``: on the twin, its tracker's estimate replaced at every sample by the rig's
  true state (an oracle no rig has: what the controller alone can do).

The gap between the first two is the twin's error; between the last two, the estimate's.

    python benchmarks/closed_loop_ceiling.py --rigs 40 --firmware letters
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from pendulum_twin.control.base import Actuation
from pendulum_twin.control.pulse_mpc import PulseSwingUp
from pendulum_twin.device.rig import RigModel
from pendulum_twin.physics.param_files import preset
from pendulum_twin.rig.closed_loop import run_in_process
from pendulum_twin.rig.robustness import ClosedLoopTask, HoldJudge, true_rig
from pendulum_twin.sim.metrics import hit_stop


def run(task: ClosedLoopTask, k: int, how: str) -> bool:
    """Rig ``k`` of ``task`` (its draws) with the controller ``how`` sees it."""
    rng = np.random.default_rng(task.seed + k)
    rig = true_rig(task.twin, task.spread, rng)
    latency = rng.uniform(0.0, task.latency_max)
    c = PulseSwingUp(rig if how == "rig model" else task.twin, Actuation(task.firmware, latency=0.5 * task.latency_max))
    model = RigModel(rig, firmware=task.firmware, glitch_rate=task.glitch_rate, noise_rate=task.noise_rate,
                     seed=task.seed + k, disturbance=task.disturbance)
    if how == "true state":
        c.tracker.state = lambda: model.s.copy()  # the oracle: the rig's true state for the estimate
    until = HoldJudge(task.up_by, task.hold)
    r = run_in_process(c, model, task.twin, task.up_by + task.hold + 0.5, latency=latency, until=until)
    hit = hit_stop(r.summary()["max_abs_x"], task.twin.track.half_length, sampled=True)
    return until.held is not None and not hit


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rigs", type=int, default=40)
    ap.add_argument("--firmware", default="letters")
    ap.add_argument("--spread", type=float, default=0.10)
    args = ap.parse_args()
    twin = preset("rig")
    task = ClosedLoopTask(twin, args.firmware, args.spread, 0.06, disturbance=2 * twin.pendulum.dry)
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; {args.firmware}, "
          f"{args.spread * 100:.0f} % spread, {args.rigs} rigs")
    for how in ("twin", "rig model", "true state"):
        t0 = time.perf_counter()
        ok = [run(task, k, how) for k in range(args.rigs)]
        print(f"{how:10s}: {sum(ok)} of {len(ok)} held ({100 * np.mean(ok):.0f} %)  "
              f"({(time.perf_counter() - t0) / len(ok):.1f} s a run)", flush=True)


if __name__ == "__main__":
    main()

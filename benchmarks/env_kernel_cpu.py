"""The environments' kernels and the single-rig rollout in CPU time, for old/new comparisons.

Main-thread CPU seconds (``time.thread_time``) with numba on one thread, best of N, so that
other load on a shared machine counts less than in wall time.  To compare two trees, run
each tree's package alternately, e.g.::

    git worktree add /tmp/before 46d87b6
    for i in 1 2 3; do
        PYTHONPATH=/tmp/before/src python benchmarks/env_kernel_cpu.py
        PYTHONPATH=src python benchmarks/env_kernel_cpu.py
    done

and give ``uptime``'s load beside each run.  Prints one ``name<TAB>milliseconds`` line per
figure: the vector environments (1024 environments, 20 steps) and the single ones
(5000 unwrapped steps), each with the "state" and the "sensors" observation.
"""

from __future__ import annotations

import time

import gymnasium as gym
import numba
import numpy as np

import pendulum_twin  # noqa: F401  (registers the environments)
from pendulum_twin import preset
from pendulum_twin.integrate import batch, fixed_step


def best(fn, n: int) -> float:
    """The least CPU time [s] of n calls of fn."""
    times = []
    for _ in range(n):
        t0 = time.thread_time()
        fn()
        times.append(time.thread_time() - t0)
    return min(times)


def main() -> None:
    numba.set_num_threads(1)
    out = {}
    p = preset("lab1").to_array()
    s0, u, o = np.array([0.0, 0.0, 0.1, 0.0, 0.0]), np.full(30000, 6.0), np.empty((30001, 5))
    batch.rollout_one(p, s0, u, 1, 1e-3, fixed_step.RK4, o)
    out["rollout_one 30000 steps [ms cpu]"] = best(lambda: batch.rollout_one(p, s0, u, 1, 1e-3, fixed_step.RK4, o), 20)
    for env_id in ("pendulum_twin/RigPulses-v0", "pendulum_twin/Voltage-v0"):
        name = env_id.split("/")[1]
        for obs in ("state", "sensors"):
            env = gym.make_vec(env_id, num_envs=1024, vectorization_mode="vector_entry_point", obs_mode=obs)
            env.unwrapped.num_threads = 1
            env.action_space.seed(0)
            acts = [env.action_space.sample() for _ in range(20)]
            env.reset(seed=0)
            env.step(acts[0])

            def vector_steps():
                for a in acts:
                    env.step(a)

            out[f"vec {name} {obs} 1024x20 [ms cpu]"] = best(vector_steps, 7)
            one = gym.make(env_id, obs_mode=obs).unwrapped
            one.action_space.seed(0)
            acts1 = [one.action_space.sample() for _ in range(5000)]
            one.reset(seed=0)

            def single_steps():
                for a in acts1:
                    _, _, te, tr, _ = one.step(a)
                    if te or tr:
                        one.reset()

            single_steps()
            out[f"single {name} {obs} unwrapped 5000 steps [ms cpu]"] = best(single_steps, 5)
    for k, v in out.items():
        print(f"{k}\t{1e3 * v:.3f}")


if __name__ == "__main__":
    main()

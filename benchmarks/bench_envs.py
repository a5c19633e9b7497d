"""Steps per second of the twin's environments next to Gymnasium's CartPole, in one run.

Single environments (one Python ``step`` call per step): CartPole-v1, RigPulses-v0 and
Voltage-v0, each as ``gymnasium.make`` returns it (PassiveEnvChecker + OrderEnforcing),
with ``disable_env_checker=True`` (OrderEnforcing only) and unwrapped.  Vector
environments at ``--num-envs`` (default 4096): Gymnasium's CartPoleVectorEnv and the
twin's compiled vector environments, all through ``gymnasium.make_vec``.

Actions are drawn before timing (uniform over the action space, the same stream for
every repetition) so only ``step`` (and ``reset`` at episode ends) is timed.  Each
measurement is repeated ``--repeat`` times, interleaved across environments so a load
spike on the shared machine hits all of them; the table shows the median and the best.

Run:  PYTHONPATH=src python benchmarks/bench_envs.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import gymnasium as gym
import numba
import numpy as np

import pendulum_twin.envs  # noqa: F401  (registers the environments)

SINGLE = ("CartPole-v1", "pendulum_twin/RigPulses-v0", "pendulum_twin/Voltage-v0")
WRAPPINGS = ("make()", "make(disable_env_checker=True)", "make().unwrapped")


def _make_single(env_id: str, wrapping: str):
    if wrapping == "make()":
        return gym.make(env_id)
    if wrapping == "make(disable_env_checker=True)":
        return gym.make(env_id, disable_env_checker=True)
    return gym.make(env_id).unwrapped


def time_single(env, actions) -> float:
    """Steps per second over the given actions."""
    env.reset(seed=0)
    t0 = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    elapsed = time.perf_counter() - t0
    return len(actions) / elapsed


def time_vector(env, actions) -> float:
    """Environment steps per second (num_envs x steps / wall time)."""
    env.reset(seed=0)
    env.step(actions[0])  # compile / warm caches outside the timing
    t0 = time.perf_counter()
    for a in actions:
        env.step(a)
    elapsed = time.perf_counter() - t0
    return env.num_envs * len(actions) / elapsed


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100_000, help="single-env steps per measurement")
    ap.add_argument("--num-envs", type=int, default=4096)
    ap.add_argument("--vec-steps", type=int, default=200, help="vector steps per measurement")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="10x fewer steps, 2 repeats (a smoke run)")
    args = ap.parse_args(argv)
    if args.quick:
        args.steps, args.vec_steps, args.repeat = args.steps // 10, max(args.vec_steps // 10, 5), 2

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"gymnasium {gym.__version__}, numba {numba.__version__} ({numba.get_num_threads()} threads), "
          f"{os.cpu_count()} CPUs, load average {load:.2f}")

    # --- single environments --------------------------------------------------------
    results: dict[tuple[str, str], list[float]] = {}
    actions = {}
    for env_id in SINGLE:
        env = gym.make(env_id)
        env.action_space.seed(0)
        actions[env_id] = [env.action_space.sample() for _ in range(args.steps)]
        time_single(env, actions[env_id][:1000])  # warm up (numba cache load, pygame-free)
        env.close()
    for _ in range(args.repeat):
        for env_id in SINGLE:
            for wrapping in WRAPPINGS:
                env = _make_single(env_id, wrapping)
                sps = time_single(env, actions[env_id])
                results.setdefault((env_id, wrapping), []).append(sps)
                env.close()
    print(f"\nSingle environment, {args.steps} random-action steps x {args.repeat} (steps/s, median / best)")
    print(f"{'environment':30s} " + " ".join(f"{w:>32s}" for w in WRAPPINGS))
    for env_id in SINGLE:
        cells = []
        for w in WRAPPINGS:
            r = results[(env_id, w)]
            cells.append(f"{statistics.median(r):>14,.0f} / {max(r):>14,.0f}")
        print(f"{env_id:30s} " + " ".join(f"{c:>32s}" for c in cells))
    for env_id in SINGLE[1:]:
        ratios = [statistics.median(results[(env_id, w)]) / statistics.median(results[("CartPole-v1", w)])
                  for w in WRAPPINGS]
        print(f"  {env_id} / CartPole-v1 (medians): " + ", ".join(f"{w}: {r:.2f}x" for w, r in zip(WRAPPINGS, ratios)))
    from pendulum_twin.sim.schedule import ACTION_PULSES
    mean_ms = np.mean([abs(ms) for ms in ACTION_PULSES]) + 25
    print(f"  (a random RigPulses step simulates {mean_ms:.0f} ms on average, 25-225 ms, in RK4 steps of "
          f"5 ms; a Voltage step 10 ms in 5 RK4 steps of 2 ms; a CartPole step one Euler step of 20 ms)")

    # --- vector environments --------------------------------------------------------
    n = args.num_envs
    vector_cases = [("CartPole-v1", {}), ("pendulum_twin/RigPulses-v0", {}),
                    ("pendulum_twin/Voltage-v0", {}), ("pendulum_twin/Voltage-v0", {"dt": 5e-3})]
    vres: dict[int, list[float]] = {}
    envs, vactions = [], []
    for env_id, kw in vector_cases:
        env = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kw)
        env.action_space.seed(0)
        envs.append(env)
        vactions.append([env.action_space.sample() for _ in range(args.vec_steps)])
    for _ in range(args.repeat):
        for k, env in enumerate(envs):
            vres.setdefault(k, []).append(time_vector(env, vactions[k]))
    print(f"\nVector environment, {n} envs x {args.vec_steps} steps x {args.repeat} (env-steps/s, median / best)")
    base = statistics.median(vres[0])
    for k, (env_id, kw) in enumerate(vector_cases):
        med = statistics.median(vres[k])
        label = env_id + (f" {kw}" if kw else "") + f" [{type(envs[k].unwrapped).__name__}]"
        print(f"{label:68s} {med:>14,.0f} / {max(vres[k]):>14,.0f}   {med / base:6.3f}x CartPoleVectorEnv"
              + ("" if k == 0 else f"   target 1e6: {'met' if med >= 1e6 else 'NOT met'}"))
    for env in envs:
        env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Steps per second of the twin's environments next to Gymnasium's CartPole, in one run.

Single environments (one Python ``step`` call per step): CartPole-v1, RigPulses-v0 and
Voltage-v0, each as ``gymnasium.make`` returns it (TimeLimit + OrderEnforcing +
PassiveEnvChecker, the twins' TimeLimit from their specs' step limits since issue 15, as
CartPole-v1's), with ``disable_env_checker=True`` (no PassiveEnvChecker) and unwrapped.  Vector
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

import pendulum_twin  # noqa: F401  (registers the environments)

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


def time_vector(env, actions) -> tuple[float, float]:
    """Environment steps per wall second and per CPU second (all threads of the process).

    On a shared machine the wall rate is what a user gets; the CPU rate is the cost of the
    code itself (an idle machine's wall rate is about threads x the CPU rate).
    """
    env.reset(seed=0)
    env.step(actions[0])  # compile / warm caches outside the timing
    t0, c0 = time.perf_counter(), time.process_time()
    for a in actions:
        env.step(a)
    elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
    n = env.num_envs * len(actions)
    return n / elapsed, n / max(cpu, 1e-9)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100_000, help="single-env steps per measurement")
    ap.add_argument("--num-envs", type=int, default=4096)
    ap.add_argument("--vec-steps", type=int, default=200, help="vector steps per measurement")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="10x fewer steps, 2 repeats (a smoke run)")
    ap.add_argument("--threads", type=int, default=None,
                    help="num_threads of the twin's vector envs besides 1 (default: every core)")
    ap.add_argument("--no-accuracy", action="store_true", help="skip the integration accuracy table")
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
    from pendulum_twin.device.commands import ACTION_PULSES
    mean_ms = np.mean([abs(ms) for ms in ACTION_PULSES]) + 25
    print(f"  (a random RigPulses step simulates {mean_ms:.0f} ms on average, 25-225 ms, in RK4 steps of "
          f"5 ms; a Voltage step 10 ms in 5 RK4 steps of 2 ms; a CartPole step one Euler step of 20 ms)")

    # --- vector environments --------------------------------------------------------
    n = args.num_envs
    vector_cases = [("CartPole-v1", {}), ("pendulum_twin/RigPulses-v0", {}),
                    ("pendulum_twin/RigPulses-v0", {"dt": 12.5e-3}),
                    ("pendulum_twin/Voltage-v0", {}), ("pendulum_twin/Voltage-v0", {"dt": 5e-3})]
    envs, vactions = [], []
    for env_id, kw in vector_cases:
        env = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kw)
        env.action_space.seed(0)
        envs.append(env)
        vactions.append([env.action_space.sample() for _ in range(args.vec_steps)])
    from pendulum_twin.integrate import parallel

    default_threads = parallel.cores() if args.threads is None else args.threads
    for threads in sorted({1, default_threads}):
        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
        for env in envs:  # the twin's vector environments: their num_threads option
            if hasattr(env.unwrapped, "num_threads"):
                env.unwrapped.num_threads = threads
        vres: dict[int, list[float]] = {}
        vcpu: dict[int, list[float]] = {}
        for _ in range(args.repeat):
            for k, env in enumerate(envs):
                wall, cpu = time_vector(env, vactions[k])
                vres.setdefault(k, []).append(wall)
                vcpu.setdefault(k, []).append(cpu)
        print(f"\nVector environment, {n} envs x {args.vec_steps} steps x {args.repeat}, num_threads {threads} "
              f"(env-steps per wall second, median / best; per CPU second, median)")
        base = statistics.median(vres[0])
        for k, (env_id, kw) in enumerate(vector_cases):
            med = statistics.median(vres[k])
            label = env_id + (f" {kw}" if kw else "") + f" [{type(envs[k].unwrapped).__name__}]"
            print(f"{label:68s} {med:>12,.0f} / {max(vres[k]):>12,.0f}  cpu {statistics.median(vcpu[k]):>12,.0f}"
                  f"  {med / base:6.3f}x CartPoleVectorEnv"
                  + ("" if k == 0 else f"   target 1e6 (wall): {'met' if med >= 1e6 else 'NOT met'}"))
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    for env in envs:
        env.close()
    if not args.no_accuracy:
        accuracy()
    return 0


def accuracy() -> None:
    """Error of the environments' RK4 steps against the same run at dt = 0.1 ms.

    RigPulses: 60 random Lab actions from theta = 0.3 (the cart hits the end stops);
    Voltage: 500 random 10 ms commands in [-12, 12] V.  Max |error| over the run.
    """
    from pendulum_twin.envs.config import resolve_params
    from pendulum_twin.sim import rollout, schedule

    p = resolve_params(None)
    rng = np.random.default_rng(1)
    t, pulses = 0.0, []
    for a in rng.integers(0, 9, 60):
        ms = schedule.ACTION_PULSES[a]
        pulses.append((t, ms))
        t += abs(ms) / 1000 + 0.025
    sched = schedule.from_pulses(pulses)
    x0 = [0, 0, 0.3, 0, 0]
    ref = rollout.simulate(p, x0, sched, t, dt=1e-4)
    print("\nAccuracy against dt = 0.1 ms (max |error| of x [m], theta [rad], theta_dot [rad/s])")
    for dt in (1e-3, 2.5e-3, 5e-3, 12.5e-3, 25e-3):
        tr = rollout.simulate(p, x0, sched, t, dt=dt)
        e = np.abs(tr.states[:, :4] - ref.states[:: round(dt / 1e-4), :4]).max(axis=0)
        print(f"  RigPulses, {len(pulses)} random actions ({t:.1f} s, end-stop hits: "
              f"{int(np.any(np.abs(ref.x) >= p.track.half_length))}), dt = {dt * 1e3:4.1f} ms: "
              f"x {e[0]:.1e}  theta {e[2]:.1e}  theta_dot {e[3]:.1e}")
    v = rng.uniform(-12, 12, 500)
    ref = rollout.simulate(p, x0, np.repeat(v, 100), 5.0, dt=1e-4)
    for dt in (1e-3, 2e-3, 5e-3, 10e-3):
        sub = round(0.01 / dt)
        tr = rollout.simulate(p, x0, np.repeat(v, sub), 5.0, dt=dt)
        e = np.abs(tr.states[:, :4] - ref.states[:: round(dt / 1e-4), :4]).max(axis=0)
        print(f"  Voltage, 500 random commands (5 s), dt = {dt * 1e3:4.1f} ms: "
              f"x {e[0]:.1e}  theta {e[2]:.1e}  theta_dot {e[3]:.1e}")


if __name__ == "__main__":
    raise SystemExit(main())

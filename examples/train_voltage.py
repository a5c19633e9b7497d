"""Train a swing-up-and-balance policy on Voltage-v0 with the cross-entropy method.

Self-contained (numpy and the twin only): the policy is a small structured controller
with 10 parameters, searched by the cross-entropy method (CEM) on the compiled vector
environment, every candidate scored on the same few domain-randomised rigs per
generation (common random numbers), then evaluated on fresh randomised rigs.

Policy, from the observation ``[x, x_dot, cos theta, sin theta, theta_dot]``:

* away from upright (|phi| >= switch, phi the angle from upright): energy pumping,
  ``u = V * clip(k_e (e_ref - e), -1, 1) * sign(-(theta_dot cos theta + a x_dot)) - k_x x - k_v x_dot``
  with e the rod's energy above hanging at rest in units of m g l (2 = upright at rest,
  from the nominal preset's J_p / (m g l)); the cart-velocity term ``a x_dot`` shifts the
  switching phase (pure ``theta_dot cos theta`` pumping stalls below the top on this rig:
  the rod's reaction throws the light cart around);
* near upright: linear state feedback ``u = -(K1 x + K2 x_dot + K3 phi + K4 theta_dot)``.

Run (a few minutes on this 2-core machine; 30 s episodes: the lab1 motor needs about
13 s of pumping to bring the rod up)::

    PYTHONPATH=src python examples/train_voltage.py --out voltage_policy.json
    PYTHONPATH=src python examples/train_voltage.py --load voltage_policy.json --eval 512

Success (reported): the rod within 0.2 rad of upright during the whole last 3 s of the
episode, on rigs whose parameters are randomised at reset (``randomize``, default the
environment's 0.03: +/-3 % on length, motor constant and supply, +/-6 % on friction).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numba
import numpy as np

import pendulum_twin.envs as envs
from pendulum_twin.envs.config import resolve_params

NAMES = ("k_e", "e_ref", "a", "k_x", "k_v", "K1", "K2", "K3", "K4", "switch")
#: Scale of each parameter: CEM searches z with parameter = scale * z.
SCALE = np.array([10.0, 2.0, 2.0, 10.0, 10.0, 30.0, 30.0, 300.0, 60.0, 0.4])
#: Initial mean of z (std 1 around it): pump towards the upright energy; of the balance
#: gains only the signs of the obvious ones (move under a falling rod: K3, K4 > 0); the
#: cart terms K1, K2 start at 0.  CEM finds the magnitudes (an LQR of the linearised twin
#: gives K = [-32, -49, 461, 94] for comparison; the search does not use it).
Z0 = np.array([1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0])


def policy(theta: np.ndarray, obs: np.ndarray, w0: float, v_max: float) -> np.ndarray:
    """Commands [V], shape (N, 1), for parameters theta (N, 10) and observations obs (N, 5)."""
    x, xd, c, s, thd = (obs[:, k].astype(np.float64) for k in range(5))
    k_e, e_ref, a, k_x, k_v, k1, k2, k3, k4, switch = theta.T
    e = 0.5 * thd * thd / w0 + (1.0 - c)
    pump = v_max * np.clip(k_e * (e_ref - e), -1.0, 1.0) * np.sign(-(thd * c + a * xd)) - k_x * x - k_v * xd
    phi = np.arctan2(-s, -c)  # angle from upright, wrapped to (-pi, pi]
    hold = -(k1 * x + k2 * xd + k3 * phi + k4 * thd)
    u = np.where(np.abs(phi) < np.abs(switch), hold, pump)
    return np.clip(u, -v_max, v_max)[:, None]


def rollout(env, theta: np.ndarray, seeds: list[int], w0: float, v_max: float, hold_time: float = 3.0):
    """Run one episode of every environment; return (returns (N,), success (N,))."""
    obs, _ = env.reset(seed=seeds)
    n_steps = int(round(env.config.max_time / 0.01))
    hold_from = n_steps - int(round(hold_time / 0.01))
    ret = np.zeros(env.num_envs)
    upright = np.ones(env.num_envs, dtype=bool)
    for k in range(n_steps):
        obs, r, term, trunc, _ = env.step(policy(theta, obs, w0, v_max))
        ret += r
        if k >= hold_from:
            upright &= np.abs(np.arctan2(-obs[:, 3], -obs[:, 2])) < 0.2
    assert trunc.all(), "episodes are truncated by time at the last step"
    return ret, upright


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--generations", type=int, default=25)
    ap.add_argument("--population", type=int, default=48)
    ap.add_argument("--rigs", type=int, default=6, help="randomised rigs per candidate and generation")
    ap.add_argument("--elite", type=float, default=0.2, help="elite fraction")
    ap.add_argument("--episode", type=float, default=30.0, help="episode length [s]")
    ap.add_argument("--randomize", type=float, default=0.03, help="domain randomisation fraction")
    ap.add_argument("--eval", type=int, default=256, help="randomised rigs of the final evaluation")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--params", default=None, help="preset or parameter file (default: the env's)")
    ap.add_argument("--out", default=None, help="write the policy (JSON)")
    ap.add_argument("--threads", type=int, default=1,
                    help="numba threads (default 1: a few hundred rigs per step are too few to "
                         "pay for thread hand-offs on a shared 2-core machine)")
    ap.add_argument("--load", default=None, help="skip training: evaluate this policy file")
    args = ap.parse_args(argv)
    numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))  # type: ignore[attr-defined]  # set at import

    nominal = resolve_params(args.params)
    w0 = nominal.pendulum.mass * nominal.world.g * nominal.pendulum.length / nominal.J_p  # (rad/s)^2
    v_max = nominal.drive.supply_voltage
    rng = np.random.default_rng(args.seed)
    # the policy's commands are volts (the environment's default action is the duty cycle)
    kw = dict(task="swingup", params=args.params, max_time=args.episode, randomize=args.randomize,
              normalized_action=False)
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    if args.load:
        best = np.array(json.load(open(args.load))["theta"])
    else:
        pop, rigs = args.population, args.rigs
        env = envs.VoltageVectorEnv(pop * rigs, **kw)
        mean, std = Z0.copy(), np.ones_like(Z0)
        n_elite = max(2, int(round(args.elite * pop)))
        best, best_score = SCALE * mean, -np.inf
        for gen in range(args.generations):
            z = mean + std * rng.standard_normal((pop, len(Z0)))
            z[0] = mean  # keep the current mean in the population
            theta = np.repeat(SCALE * z, rigs, axis=0)
            # every candidate meets the same rigs this generation (common random numbers)
            base = int(rng.integers(1 << 30))
            seeds = [base + j for _ in range(pop) for j in range(rigs)]
            ret, ok = rollout(env, theta, seeds, w0, v_max)
            score = ret.reshape(pop, rigs).mean(axis=1)
            elite = np.argsort(score)[-n_elite:]
            mean = z[elite].mean(axis=0)
            std = np.maximum(z[elite].std(axis=0), 0.05)
            if score[elite[-1]] > best_score:
                best_score, best = score[elite[-1]], SCALE * z[elite[-1]]
            print(f"gen {gen:3d}  best return {score.max():8.1f}  mean {score.mean():8.1f}  "
                  f"success {ok.reshape(pop, rigs)[elite[-1]].mean():4.2f}  ({time.perf_counter() - t0:5.1f} s)",
                  flush=True)
        # the last mean or the best single candidate seen: pick on held-out rigs
        final = SCALE * mean
        if _score_of(final, kw, w0, v_max, args) >= _score_of(best, kw, w0, v_max, args):
            best = final
        env.close()
    train_time = time.perf_counter() - t0
    # --- evaluation on fresh randomised rigs ---------------------------------------------
    eval_env = envs.VoltageVectorEnv(args.eval, **kw)
    seeds = [10_000_000 + args.seed * 100_000 + j for j in range(args.eval)]
    ret, ok = rollout(eval_env, np.repeat(best[None], args.eval, axis=0), seeds, w0, v_max)
    eval_env.close()
    print("policy: " + ", ".join(f"{n}={v:.4g}" for n, v in zip(NAMES, best)))
    print(f"training {train_time:.0f} s (load average {load0:.2f} at the start, {os.getloadavg()[0]:.2f} at the "
          f"end); evaluation on {args.eval} randomised rigs "
          f"(randomize={args.randomize}): success rate {ok.mean():.3f}, mean return {ret.mean():.1f}")
    if args.out:
        with open(args.out, "w") as fh:
            json.dump({"names": NAMES, "theta": best.tolist(), "success_rate": float(ok.mean()),
                       "eval_rigs": args.eval, "randomize": args.randomize}, fh, indent=1)
    return 0


def _score_of(theta, kw, w0, v_max, args) -> float:
    """Mean return of one parameter vector on a fixed set of held-out rigs."""
    env = envs.VoltageVectorEnv(args.rigs * 4, **kw)
    ret, _ = rollout(env, np.repeat(theta[None], env.num_envs, axis=0), list(range(5000, 5000 + env.num_envs)),
                     w0, v_max)
    env.close()
    return float(ret.mean())


if __name__ == "__main__":
    raise SystemExit(main())

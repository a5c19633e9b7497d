"""Train a balance policy on Voltage-v0 with Stable-Baselines3's PPO.

The compiled vector environment steps all rigs in one call; :func:`pendulum_twin.envs.sb3.to_sb3`
makes it an SB3 ``VecEnv`` (SAME_STEP autoreset, ``info["terminal_observation"]``), and
``VecMonitor`` adds the episode statistics SB3 logs.  Needs the ``sb3`` extra (torch)::

    pip install -e '.[sb3]'
    python examples/train_sb3.py --timesteps 200000 --out ppo_balance.zip
    python examples/train_sb3.py --load ppo_balance.zip --eval 64

The ``balance`` task starts near upright; ``--task swingup`` is much harder for PPO in
this budget (see examples/train_voltage.py for a structured policy that does it).
"""

from __future__ import annotations

import argparse

import gymnasium
import numpy as np

import pendulum_twin.envs  # noqa: F401  (registers the environments)
from pendulum_twin.envs.sb3 import to_sb3


def make_env(num_envs: int, task: str, seed: int):
    venv = gymnasium.make_vec("pendulum_twin/Voltage-v0", num_envs=num_envs, task=task,
                              normalized_action=True)
    env = to_sb3(venv)
    env.seed(seed)
    return env


def evaluate(model, num_envs: int, task: str, seed: int) -> tuple[float, float]:
    """Mean and standard deviation of the return of one episode on each of num_envs fresh rigs."""
    env = make_env(num_envs, task, seed)
    obs = env.reset()
    returns, done_once = np.zeros(num_envs), np.zeros(num_envs, dtype=bool)
    while not done_once.all():
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, done, _ = env.step(action)
        returns += np.where(done_once, 0.0, reward)
        done_once |= done
    env.close()
    return float(returns.mean()), float(returns.std())


def main() -> None:
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="balance")
    ap.add_argument("--num-envs", type=int, default=16)
    ap.add_argument("--timesteps", type=int, default=200_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="ppo_balance.zip")
    ap.add_argument("--load", default=None, help="evaluate a saved model instead of training")
    ap.add_argument("--eval", type=int, default=64, metavar="N", help="rigs to evaluate on (default 64)")
    args = ap.parse_args()

    if args.load:
        model = PPO.load(args.load, device="cpu")
    else:
        env = VecMonitor(make_env(args.num_envs, args.task, args.seed))
        model = PPO("MlpPolicy", env, n_steps=256, batch_size=1024, gae_lambda=0.95, gamma=0.99,
                    seed=args.seed, device="cpu", verbose=1)
        model.learn(total_timesteps=args.timesteps)
        model.save(args.out)
        print(f"wrote {args.out}")
    mean, std = evaluate(model, args.eval, args.task, args.seed + 10_000)
    print(f"return over {args.eval} fresh rigs: {mean:.2f} +/- {std:.2f}")


if __name__ == "__main__":
    main()

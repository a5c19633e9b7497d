"""Train a policy on Voltage-v0 with Stable-Baselines3's PPO and measure it.

The compiled vector environment steps all rigs in one call; :func:`pendulum_twin.envs.sb3.to_sb3`
makes it an SB3 ``VecEnv`` (SAME_STEP autoreset, ``info["terminal_observation"]``), and
``VecMonitor`` adds the episode statistics SB3 logs.  Needs the ``sb3`` extra (torch; on
a machine without a GPU take the CPU build of torch, a few hundred MB rather than GBs)::

    pip install -e '.[sb3]'
    python examples/train_sb3.py                        # balance
    python examples/train_sb3.py --task swingup
    python examples/train_sb3.py --load ppo_balance.zip --eval 100

What it reports: the training wall time (the numba compilation of the kernels, once per
source version, is timed apart) with the load average (the machine may be shared), and
the fraction of ``--eval`` episodes on fresh domain-randomised rigs (seeds never used in
training) that were *held*: the rod within 0.2 rad of upright for the last ``--hold``
seconds of the episode (default: balance the whole 10 s episode, which is also "not
terminated"; swingup the last 3 s of 30, the criterion of examples/train_voltage.py).

Hyperparameters (PPO, defaults of SB3 otherwise: an MLP of 64 x 64 tanh units for policy
and value, clip 0.2, no entropy bonus), tuned by hand on this 2-core machine (held
fractions of 100 episodes, docs/envs.md has the table):

* 32 rigs x 128 steps = 4096 steps per rollout, minibatches of 1024, 10 epochs;
* learning rate 1e-3, constant (SB3's default 3e-4 held 17-26 % of the balance episodes
  after 300k steps in 4 runs: log_std_init 0 or -1, gamma 0.99 or 0.995, seeds 0-1; a
  linear decay from 1e-3 to 0 did not help: 4 of 6 seeds at 100 %, without validation);
* ``log_std_init=-0.5``: an initial action noise of 0.61 of the duty range rather than 1
  (with 1 half of the samples are clipped to full voltage);
* gamma 0.99 for balance (a 1 s horizon at 10 ms steps; 0.995 and 0.998 were no better),
  0.995 for swingup (0.99 held 87 % after 2M steps, 0.995 100 %); GAE 0.95;
* model selection: every 50k steps (swingup 250k) the held fraction on 32 validation rigs
  (seeds apart from the evaluation's); the best weights are kept and training stops once
  all 32 are held, else at 1M steps (swingup 2M; ``--timesteps``).  PPO's last iterate is
  not always its best: without this, balance seed 4 held 41 % after 300k steps and 0 %
  after 1M (its cart drifting into an end stop after about 3 s: the reward, 1 per period
  upright, does not ask for a centred cart, and a 1 s horizon does not see the stop coming);
  with it, it stops at 352k steps and holds 100 %;
* ``torch.set_num_threads(1)`` (``--threads``): with 2 threads the same balance training
  took 141 s instead of 16 s here (the small networks gain nothing, the threads fight the
  environment and the other users for 2 cores).

The training time reported includes the validations.
"""

from __future__ import annotations

import argparse
import os
import time

import gymnasium
import numpy as np

import pendulum_twin  # noqa: F401  (registers the environments)
from pendulum_twin.envs import VoltageVectorEnv
from pendulum_twin.envs.sb3 import to_sb3

ENV_ID = "pendulum_twin/Voltage-v0"
#: the rod counts as up within this angle of upright [rad] (balance's theta_limit)
UPRIGHT = 0.2
#: default --hold [s] of each task
HOLD = {"balance": 10.0, "swingup": 3.0}
#: default --timesteps and --gamma of each task
TIMESTEPS = {"balance": 1_000_000, "swingup": 2_000_000}
GAMMA = {"balance": 0.99, "swingup": 0.995}
VALIDATE_EVERY = {"balance": 50_000, "swingup": 250_000}


def make_env(num_envs: int, task: str, seed: int):
    """num_envs rigs of Voltage-v0 (duty-cycle actions) as an SB3 VecEnv, seeded."""
    env = to_sb3(gymnasium.make_vec(ENV_ID, num_envs=num_envs, task=task, num_threads=1))
    env.seed(seed)
    return env


def held_fraction(model, num_envs: int, task: str, seed: int, hold: float) -> float:
    """Fraction of num_envs episodes (one per fresh rig, seeds seed..seed+num_envs-1) with
    the rod within UPRIGHT of upright for their last ``hold`` s, not terminated."""
    env = gymnasium.make_vec(ENV_ID, num_envs=num_envs, task=task, num_threads=1)
    assert isinstance(env.unwrapped, VoltageVectorEnv)  # and for type checkers: it has a config
    steps = round(env.unwrapped.config.max_time / 0.01)  # Voltage: one step per 10 ms
    hold_from = steps - round(hold / 0.01)
    obs, _ = env.reset(seed=seed)
    held = np.ones(num_envs, dtype=bool)
    for k in range(steps):
        action, _ = model.predict(obs, deterministic=True)
        obs, _, term, trunc, _ = env.step(action)
        held &= ~term
        if k >= hold_from:
            held &= np.abs(np.arctan2(-obs[:, 3], -obs[:, 2])) < UPRIGHT
    assert trunc[held].all()  # a held episode ends by time on the last step
    env.close()
    return float(held.mean())


#: seeds of the validation rigs (model selection) and of the final evaluation: apart
#: from each other and from training's (0 .. num_envs - 1 and their later episodes)
VALIDATION_SEED, EVALUATION_SEED = 20_000_000, 10_000_000


def keep_best_callback(task: str, hold: float, every: int, rigs: int, seed: int):
    """An SB3 callback: every ``every`` steps the held fraction on ``rigs`` validation rigs;
    the policy's weights at the best one are put back at the end, and training stops
    once every validation rig is held (PPO's last iterate is not always its best: a
    balance run can learn to hold the rod and later drift the cart into a stop)."""
    import copy

    from stable_baselines3.common.callbacks import BaseCallback

    class KeepBest(BaseCallback):
        def _on_training_start(self):
            self.best, self.best_weights, self.next_at, self.done = -1.0, None, every, False
            self.history: list[tuple[int, float]] = []

        def _on_rollout_end(self):
            if self.num_timesteps < self.next_at:
                return
            self.next_at += every
            frac = held_fraction(self.model, rigs, task, VALIDATION_SEED + seed * 100_000, hold)
            self.history.append((self.num_timesteps, frac))
            if frac > self.best:
                self.best, self.best_weights = frac, copy.deepcopy(self.model.policy.state_dict())
            self.done = frac == 1.0

        def _on_step(self):
            return not self.done

        def _on_training_end(self):
            if self.best_weights is not None:
                self.model.policy.load_state_dict(self.best_weights)

    return KeepBest()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="balance", choices=sorted(HOLD))
    ap.add_argument("--num-envs", type=int, default=32)
    ap.add_argument("--timesteps", type=int, default=None, help="at most (default 1M balance, 2M swingup)")
    ap.add_argument("--learning-rate", type=float, default=1e-3)
    ap.add_argument("--gamma", type=float, default=None, help="default 0.99 (balance), 0.995 (swingup)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    ap.add_argument("--out", default=None, help="save the model (default ppo_<task>.zip)")
    ap.add_argument("--load", default=None, help="evaluate a saved model instead of training")
    ap.add_argument("--eval", type=int, default=100, metavar="N", help="evaluation episodes (default 100)")
    ap.add_argument("--hold", type=float, default=None, help="held for the last HOLD s (default per task)")
    ap.add_argument("--validate-every", type=int, default=None, metavar="STEPS",
                    help="validate every STEPS steps, keep the best, stop at 100 %% (default 50k balance, "
                         "250k swingup; 0: no validation, the last iterate)")
    ap.add_argument("--validation-rigs", type=int, default=32)
    args = ap.parse_args(argv)

    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    torch.set_num_threads(args.threads)
    hold = HOLD[args.task] if args.hold is None else args.hold
    if args.load:
        model = PPO.load(args.load, device="cpu")
    else:
        env = VecMonitor(make_env(args.num_envs, args.task, args.seed))
        t0 = time.perf_counter()
        env.reset()
        env.step(np.zeros((args.num_envs, 1), dtype=np.float32))  # compile / load the kernels
        env.reset()
        compile_s = time.perf_counter() - t0
        model = PPO("MlpPolicy", env, n_steps=128, batch_size=1024, n_epochs=10, learning_rate=args.learning_rate,
                    gamma=GAMMA[args.task] if args.gamma is None else args.gamma, gae_lambda=0.95,
                    policy_kwargs={"log_std_init": -0.5}, seed=args.seed, device="cpu", verbose=0)
        every = VALIDATE_EVERY[args.task] if args.validate_every is None else args.validate_every
        callback = keep_best_callback(args.task, hold, every, args.validation_rigs, args.seed) if every else None
        load0 = os.getloadavg()[0]
        t0 = time.perf_counter()
        model.learn(total_timesteps=TIMESTEPS[args.task] if args.timesteps is None else args.timesteps,
                    callback=callback)
        train_s = time.perf_counter() - t0  # validation included
        if callback is not None:
            print("validation (steps, held): " + ", ".join(f"{n // 1000}k {f:.0%}" for n, f in callback.history))
        load1 = os.getloadavg()
        out = args.out or f"ppo_{args.task}.zip"
        model.save(out)
        print(f"trained {model.num_timesteps} steps in {train_s:.1f} s wall ({model.num_timesteps / train_s:,.0f} "
              f"steps/s; numba kernels {compile_s:.1f} s before), load average {load0:.2f} at the start, "
              f"{load1[0]:.2f} / {load1[1]:.2f} / {load1[2]:.2f} (1 / 5 / 15 min) at the end; wrote {out}")
    t0 = time.perf_counter()
    frac = held_fraction(model, args.eval, args.task, EVALUATION_SEED + args.seed * 100_000, hold)
    print(f"{args.task}: {frac:.0%} of {args.eval} episodes on fresh randomised rigs held within {UPRIGHT} rad "
          f"of upright for the last {hold:g} s (evaluation {time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Stable-Baselines3 on the environments: SB3's checker, and the vector adapter against
the single environment (needs the ``sb3`` extra; skipped without it)."""

from __future__ import annotations

import os
import warnings

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")
pytest.importorskip("stable_baselines3")

from stable_baselines3.common.env_checker import check_env as sb3_check_env  # noqa: E402

import pendulum_twin.envs as envs  # noqa: E402
from pendulum_twin.envs.sb3 import SameStepVecEnv, to_sb3  # noqa: E402
from pendulum_twin.errors import ParameterError  # noqa: E402

RIG, VOLT = envs.ENV_IDS


@pytest.mark.parametrize("env_id,kwargs", [(RIG, {}), (RIG, {"obs_mode": "sensors"}), (VOLT, {}),
                                           (VOLT, {"obs_mode": "sensors", "task": "balance"})])
def test_sb3_check_env_passes_without_warnings(env_id, kwargs):
    """SB3's checker, as SB3 users call it: on the env gymnasium.make returns."""
    env = gym.make(env_id, **kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(env, warn=True)
    env.close()


def test_sb3_check_env_warns_about_volts():
    """The check above can fail: the Box in volts is what SB3 warns about."""
    with pytest.warns(UserWarning, match="symmetric and normalized"):
        sb3_check_env(gym.make(VOLT, normalized_action=False), warn=True)


@pytest.mark.parametrize("env_id,kwargs", [(VOLT, {"task": "balance", "max_time": 0.3, "theta_limit": 0.1}),
                                           (RIG, {"obs_mode": "sensors", "max_time": 0.5})])
def test_the_adapter_is_the_single_env_run_n_times(env_id, kwargs):
    """to_sb3(make_vec(...)) seeded with s: environment i sees, action for action, the
    single environment of seed s + i with a plain reset() after each episode (SAME_STEP:
    the episode's last observation in info["terminal_observation"])."""
    n, steps, seed = 3, 80, 11
    sb3_env = to_sb3(gym.make_vec(env_id, num_envs=n, **kwargs))
    sb3_env.seed(seed)
    sb3_env.action_space.seed(2)
    actions = [np.array([sb3_env.action_space.sample() for _ in range(n)]) for _ in range(steps)]
    first = sb3_env.reset()
    singles = [gym.make(env_id, **kwargs) for _ in range(n)]
    for i, env in enumerate(singles):
        assert np.array_equal(env.reset(seed=seed + i)[0], first[i])
    ended = 0
    for a in actions:
        obs, rewards, dones, infos = sb3_env.step(a)
        for i, env in enumerate(singles):
            o, r, term, trunc, _ = env.step(a[i])
            assert rewards[i] == np.float32(r) and dones[i] == (term or trunc)
            if term or trunc:
                ended += 1
                assert np.array_equal(infos[i]["terminal_observation"], o)
                assert infos[i]["TimeLimit.truncated"] == (trunc and not term)
                o, _ = env.reset()
            assert np.array_equal(obs[i], o)
    assert ended >= n  # episodes ended on the way


def test_the_adapter_refuses_a_single_environment_by_name():
    single = gym.make(VOLT)
    with pytest.raises(ParameterError, match=r"needs a vector environment.*single environment.*make_vec"):
        to_sb3(single)
    with pytest.raises(ParameterError, match="single environment"):
        SameStepVecEnv(single.unwrapped)
    sync = gym.make_vec(VOLT, num_envs=2, vectorization_mode="sync",
                        vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP})
    with pytest.raises(ParameterError, match="NEXT_STEP"):
        to_sb3(sync)

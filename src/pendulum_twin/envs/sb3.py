"""Stable-Baselines3 on the compiled vector environments (``pip install -e '.[sb3]'``).

:func:`to_sb3` makes a :mod:`pendulum_twin.envs.vector` environment (N rigs stepped in
one compiled call) an SB3 ``VecEnv``, so that ``PPO("MlpPolicy", to_sb3(venv))`` trains
on it without SB3's per-environment Python loop::

    import gymnasium, pendulum_twin
    from pendulum_twin.envs.sb3 import to_sb3
    venv = gymnasium.make_vec("pendulum_twin/Voltage-v0", num_envs=16, task="balance")
    model = PPO("MlpPolicy", VecMonitor(to_sb3(venv)))

The vector environments reset in Gymnasium's ``NEXT_STEP`` mode (the step after an
episode ends resets it).  SB3 expects ``SAME_STEP``: the step that ends an episode
returns the next episode's first observation, the last one in
``info["terminal_observation"]``, and ``info["TimeLimit.truncated"]`` when the episode
was cut by time rather than ended (for bootstrapping).  :class:`SameStepVecEnv` does
that with a masked reset of the finished environments right after the step (one more
compiled call, only on steps where an episode ended); episode seeding is the vector
environment's (sub-environment i of ``seed=s`` is the single environment of seed s + i).

:class:`SameStepVecEnv` needs no SB3 (it is the protocol, testable without torch);
:func:`to_sb3` returns it as a subclass of SB3's ``VecEnv``.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from ..errors import ParameterError, require


class SameStepVecEnv:
    """SB3's vectorized-environment protocol over a NEXT_STEP Gymnasium ``VectorEnv``.

    ``reset() -> obs``; ``step_async(actions)`` then ``step_wait() -> (obs, rewards,
    dones, infos)`` with rewards float32 (N,), dones bool (N,) (terminated or truncated)
    and one info dict per environment; ``seed(s)`` seeds the next reset.
    """

    def __init__(self, venv):
        _check_vector_env(venv)
        self.venv = venv
        self.num_envs = int(venv.num_envs)
        self.observation_space = venv.single_observation_space
        self.action_space = venv.single_action_space
        self.render_mode = getattr(venv, "render_mode", None)
        self._next_seed: int | None = None
        self._actions = None
        self.reset_infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]

    # --- the protocol --------------------------------------------------------------------
    def seed(self, seed: int | None = None) -> list[int | None]:
        """Seed the next :meth:`reset` (environment i gets seed + i); returns the seeds."""
        self._next_seed = None if seed is None else int(seed)
        return [None if seed is None else int(seed) + i for i in range(self.num_envs)]

    def reset(self) -> np.ndarray:
        seed = self._next_seed
        if seed is None:  # SB3 >= 2 keeps the seeds VecEnv.seed() set in _seeds
            seeds = getattr(self, "_seeds", None)
            if seeds and seeds[0] is not None:
                seed = int(seeds[0])
        obs, info = self.venv.reset(seed=seed)
        self._next_seed = None
        if hasattr(self, "_seeds"):
            self._seeds = [None] * self.num_envs
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return obs

    def step_async(self, actions) -> None:
        self._actions = actions

    def step_wait(self):
        if self._actions is None:
            raise ParameterError("step_wait() before step_async(actions): expected the actions first",
                                 argument="actions")
        actions, self._actions = self._actions, None
        obs, rewards, terminated, truncated, _ = self.venv.step(actions)
        terminated, truncated = np.asarray(terminated, dtype=bool), np.asarray(truncated, dtype=bool)
        dones = terminated | truncated
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if dones.any():
            last = np.array(obs, copy=True)
            obs, _ = self.venv.reset(options={"reset_mask": dones})
            for i in np.flatnonzero(dones):
                infos[i]["terminal_observation"] = last[i]
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        return obs, np.asarray(rewards, dtype=np.float32), dones, infos

    def step(self, actions):
        self.step_async(actions)
        return self.step_wait()

    def close(self) -> None:
        self.venv.close()

    # --- attributes: one vector environment stands for all N -----------------------------
    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, (int, np.integer)):
            return [int(indices)]
        return [int(i) for i in indices]

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        """The vector environment's attribute, once per index (the rigs share it)."""
        value = getattr(self.venv, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        """The vector environment's method, called once; its result given for each index."""
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        frames = self.venv.render() if self.render_mode == "rgb_array" else None
        return list(frames) if frames is not None else [None] * self.num_envs


def _check_vector_env(venv) -> None:
    """ParameterError unless venv is a Gymnasium VectorEnv that autoresets NEXT_STEP."""
    spec = getattr(venv, "spec", None)
    make_vec = f"gymnasium.make_vec({getattr(spec, 'id', None) or 'pendulum_twin/Voltage-v0'!r}, num_envs=8)"
    if not hasattr(venv, "num_envs") and hasattr(venv, "step") and hasattr(venv, "action_space"):
        raise ParameterError(f"to_sb3 needs a vector environment; {venv} is a single environment. Make the "
                             f"vector one with {make_vec} (one compiled call steps all N rigs), or give the "
                             "single one to SB3's DummyVecEnv", argument="venv")
    for name in ("num_envs", "single_observation_space", "single_action_space", "reset", "step"):
        if not hasattr(venv, name):
            raise ParameterError(f"venv = {venv!r}: expected a Gymnasium VectorEnv (no {name!r}), e.g. "
                                 f"{make_vec}", argument="venv")
    mode = getattr(venv, "metadata", {}).get("autoreset_mode")
    if mode is not None and getattr(mode, "value", mode) != "NextStep":  # an AutoresetMode or its value
        raise ParameterError(f"venv autoresets in mode {mode}; the SB3 adapter needs NEXT_STEP (Gymnasium's "
                             "default, that of pendulum_twin's vector environments)", argument="venv")


def to_sb3(venv):
    """``venv`` (a :mod:`pendulum_twin.envs.vector` environment, or any NEXT_STEP
    Gymnasium VectorEnv) as a Stable-Baselines3 ``VecEnv`` (SAME_STEP autoreset,
    ``info["terminal_observation"]``).  Needs the ``sb3`` extra."""
    vec_env = require("stable_baselines3.common.vec_env", "sb3")

    class TwinVecEnv(SameStepVecEnv, vec_env.VecEnv):
        """A pendulum-twin vector environment as an SB3 VecEnv (:mod:`pendulum_twin.envs.sb3`)."""

        def __init__(self, venv):
            SameStepVecEnv.__init__(self, venv)
            vec_env.VecEnv.__init__(self, self.num_envs, self.observation_space, self.action_space)
            self.venv = venv

        def seed(self, seed: int | None = None):
            SameStepVecEnv.seed(self, seed)
            return vec_env.VecEnv.seed(self, seed)

    return TwinVecEnv(venv)

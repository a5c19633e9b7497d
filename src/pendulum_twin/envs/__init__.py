"""Gymnasium environments of the rig (the ``rl`` extra).

Registered ids:

* ``pendulum_twin/RigPulses-v0``: the Lab's 9 pulse actions at the firmware's timing
  (:class:`~pendulum_twin.envs.rig.RigPulsesEnv`),
* ``pendulum_twin/Voltage-v0``: a continuous motor voltage every 10 ms, the action the
  duty cycle in [-1, 1] (:class:`~pendulum_twin.envs.rig.VoltageEnv`),
* ``pendulum_twin/LiveRig-v0``: a rig over its serial link (``port=`` or
  ``virtual=True``), the spaces of RigPulses-v0 in sensors mode
  (:class:`~pendulum_twin.envs.live.LiveRigEnv`; needs the ``rig`` extra),

the first two with a compiled vector environment as their ``vector_entry_point``
(:mod:`pendulum_twin.envs.vector`) and the step limits and reward thresholds of
:mod:`pendulum_twin.envs.specs`.  ``import pendulum_twin`` registers them once gymnasium
is imported (Gymnasium 1.x no longer loads plugins from package entry points); importing
this package does too.  Nothing here imports numpy or numba: the entry points are
strings and the classes are imported on first use.  See docs/envs.md.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .._lazy import lazy_attributes
from ..errors import require
from .specs import max_episode_steps, reward_threshold

gym = require("gymnasium", "rl")  # a MissingExtraError naming the extra, not a bare ImportError

ENV_IDS = ("pendulum_twin/RigPulses-v0", "pendulum_twin/Voltage-v0")
#: The environment on a rig over its link (not a twin: it has no vector form).
LIVE_ENV_ID = "pendulum_twin/LiveRig-v0"
#: id -> (kind, entry point, vector entry point)
_TWINS = {
    "pendulum_twin/RigPulses-v0": ("rig", "pendulum_twin.envs.rig:RigPulsesEnv",
                                   "pendulum_twin.envs.vector:RigPulsesVectorEnv"),
    "pendulum_twin/Voltage-v0": ("voltage", "pendulum_twin.envs.rig:VoltageEnv",
                                 "pendulum_twin.envs.vector:VoltageVectorEnv"),
}


def register_envs() -> None:
    """Register the environments with Gymnasium (idempotent; imports no environment)."""
    for env_id, (kind, entry, vector_entry) in _TWINS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry, vector_entry_point=vector_entry,
                         max_episode_steps=max_episode_steps(kind), reward_threshold=reward_threshold(kind),
                         nondeterministic=False)
    if LIVE_ENV_ID not in gym.registry:
        # a real rig: truncated by rig time inside the env; not deterministic
        gym.register(id=LIVE_ENV_ID, entry_point="pendulum_twin.envs.live:LiveRigEnv",
                     max_episode_steps=None, nondeterministic=True, disable_env_checker=True)


register_envs()

#: public name -> the module that defines it (imported on first use, PEP 562)
_LAZY = {"RigPulsesEnv": ".rig", "VoltageEnv": ".rig",
         "RigPulsesVectorEnv": ".vector", "VoltageVectorEnv": ".vector"}

if TYPE_CHECKING:  # what type checkers see of the lazy names
    from .rig import RigPulsesEnv, VoltageEnv
    from .vector import RigPulsesVectorEnv, VoltageVectorEnv

__all__ = ["ENV_IDS", "LIVE_ENV_ID", "RigPulsesEnv", "VoltageEnv", "RigPulsesVectorEnv", "VoltageVectorEnv",
           "register_envs"]


__getattr__, __dir__ = lazy_attributes(__name__, _LAZY, globals())

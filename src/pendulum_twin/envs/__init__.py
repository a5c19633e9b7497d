"""Gymnasium environments of the rig (the ``rl`` extra).

Importing this package registers

* ``pendulum_twin/RigPulses-v0``: the Lab's 9 pulse actions at the firmware's timing
  (:class:`~pendulum_twin.envs.rig.RigPulsesEnv`),
* ``pendulum_twin/Voltage-v0``: a continuous motor voltage every 10 ms
  (:class:`~pendulum_twin.envs.rig.VoltageEnv`),
* ``pendulum_twin/LiveRig-v0``: a rig over its serial link (``port=`` or
  ``virtual=True``), the spaces of RigPulses-v0 in sensors mode
  (:class:`~pendulum_twin.envs.live.LiveRigEnv`; needs the ``rig`` extra),

the first two with a compiled vector environment as their ``vector_entry_point``
(:mod:`pendulum_twin.envs.vector`).  Gymnasium 1.x no longer loads environment plugins
from package entry points, so either ``import pendulum_twin.envs`` first or name the
module in the id: ``gymnasium.make("pendulum_twin.envs:pendulum_twin/Voltage-v0")``.
See docs/envs.md.
"""

from __future__ import annotations

from ..errors import require

gym = require("gymnasium", "rl")

from .rig import RigPulsesEnv, VoltageEnv  # noqa: E402
from .vector import RigPulsesVectorEnv, VoltageVectorEnv  # noqa: E402

ENV_IDS = ("pendulum_twin/RigPulses-v0", "pendulum_twin/Voltage-v0")
#: The environment on a rig over its link (not a twin: it has no vector form).
LIVE_ENV_ID = "pendulum_twin/LiveRig-v0"

_SPECS = {
    "pendulum_twin/RigPulses-v0": ("pendulum_twin.envs.rig:RigPulsesEnv",
                                   "pendulum_twin.envs.vector:RigPulsesVectorEnv"),
    "pendulum_twin/Voltage-v0": ("pendulum_twin.envs.rig:VoltageEnv",
                                 "pendulum_twin.envs.vector:VoltageVectorEnv"),
}


def register_envs() -> None:
    """Register the environments with Gymnasium (idempotent)."""
    for env_id, (entry, vector_entry) in _SPECS.items():
        if env_id not in gym.registry:
            # episodes are truncated by simulated time inside the env (RigPulses steps
            # have different lengths), so no TimeLimit wrapper: max_episode_steps=None
            gym.register(id=env_id, entry_point=entry, vector_entry_point=vector_entry,
                         max_episode_steps=None, nondeterministic=False)
    if "pendulum_twin/LiveRig-v0" not in gym.registry:
        # a real rig: truncated by rig time inside the env; not deterministic
        gym.register(id="pendulum_twin/LiveRig-v0", entry_point="pendulum_twin.envs.live:LiveRigEnv",
                     max_episode_steps=None, nondeterministic=True, disable_env_checker=True)


register_envs()

__all__ = ["ENV_IDS", "LIVE_ENV_ID", "RigPulsesEnv", "VoltageEnv", "RigPulsesVectorEnv", "VoltageVectorEnv",
           "register_envs"]

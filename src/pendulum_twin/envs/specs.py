"""What the environments' Gymnasium specs say: their timing, step limits and reward thresholds.

No numpy, no numba, no import of the package here: ``import pendulum_twin`` registers the
ids (:func:`pendulum_twin.envs.register_envs`) from these numbers as soon as gymnasium
is imported, and must stay cheap.

Step limits (``EnvSpec.max_episode_steps``).  An episode is truncated inside the
environment by simulated time (``max_time``); the spec's step limit is the most steps an
episode of the default length (:data:`SPEC_MAX_TIME`, 30 s: swingup's, the longest
default) can take, one per base period:

* Voltage-v0: a step is one 10 ms command period, so 3000 steps is exactly 30 s.
* RigPulses-v0: a step lasts one to nine 25 ms periods (a pulse of 0-200 ms, then one
  sample period), so a 30 s episode has between 134 and 1200 steps; 1200 is its bound.

So the ``TimeLimit`` that ``gymnasium.make`` adds never ends an episode before the
environment's own truncation for any ``max_time`` up to 30 s (every task's default):
for Voltage-v0 both fire on the same step, for RigPulses-v0 the step limit is reached only
if every step was action 0.  A longer ``max_time`` needs a matching step limit
(``make(..., max_episode_steps=n)``, or ``-1`` for none), as for any Gymnasium id; the
vector environments take the same ``max_episode_steps`` (``make_vec`` passes the spec's)
and truncate on it in their compiled kernel, so single and vector episodes stay equal.

Reward thresholds (``EnvSpec.reward_threshold``), from the rewards of
:mod:`pendulum_twin.envs.tasks` (a rate per base period, at most 1, summed over the
episode): see :func:`reward_threshold`.  The spec's is the default task's (swingup).
"""

from __future__ import annotations

import math

from ..device.clock import SAMPLE_PERIOD  # RigPulses' base period: its reward rate is summed per sample

#: Voltage-v0's command period [s], its base period.
COMMAND_PERIOD = 0.010
#: The base period [s] of each kind of environment.
BASE_PERIOD = {"rig": SAMPLE_PERIOD, "voltage": COMMAND_PERIOD}
#: Default episode length [s] of each task (the lab1 motor pumps the rod up in about 13 s).
DEFAULT_MAX_TIME = {"swingup": 30.0, "balance": 10.0, "damp": 10.0}
DEFAULT_TASK = "swingup"
#: The episode length [s] the specs' step limits are for: the longest default.
SPEC_MAX_TIME = max(DEFAULT_MAX_TIME.values())
#: The swingup reward rate a rod held within 0.2 rad of upright, near the centre, earns
#: at least (:func:`reward_threshold`).
HELD_RATE = 0.9


def max_episode_steps(kind: str, max_time: float = SPEC_MAX_TIME) -> int:
    """The most steps an episode of ``max_time`` [s] can take: one per base period
    (exact for Voltage-v0, an upper bound for RigPulses-v0's longer pulse steps)."""
    return math.ceil(max_time / BASE_PERIOD[kind] - 1e-9)


def reward_threshold(kind: str, task: str = DEFAULT_TASK, max_time: float | None = None) -> float | None:
    """A return a solved policy reaches, from the task's reward (n = max_time / base period
    reward evaluations per episode, each at most 1):

    * balance (1 per base period until the rod falls): n, the whole episode held (1000 for
      Voltage-v0's 10 s, 400 for RigPulses-v0);
    * swingup (``(1 - cos theta) / 2 - w_x (x / x_max)^2 - w_u (v / V_s)^2``): the rod held
      for the second half of the episode at a rate of at least :data:`HELD_RATE` (within
      0.2 rad of upright the height term is above 0.99; 0.9 leaves the cart and voltage
      terms 0.09 at the default weights), the first half counted as 0 (the pumping earns
      more than that): ``0.9 n / 2``, 1350 for Voltage-v0's 30 s, 540 for RigPulses-v0.
      Necessary, not sufficient: a rod kept spinning fast averages a height of about 1/2
      and can approach it without ever being held, so the examples judge success by the
      held time, not by the return;
    * damp (minus the height, 0 at rest): a released swing costs at least its first
      second, so no fixed threshold: None.
    """
    n = (DEFAULT_MAX_TIME[task] if max_time is None else max_time) / BASE_PERIOD[kind]
    if task == "balance":
        return float(round(n))
    if task == "swingup":
        return HELD_RATE * n / 2
    return None

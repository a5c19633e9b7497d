"""The environments' tasks, each in one place: its start, its reward and its end.

A task is a code (:data:`TASKS`) that the compiled kernels pass to the three functions
below, so adding one touches this file only (and a line in the docs):

* :func:`start` moves the uniform initial draw (``init_spread`` around 0) to the task's
  starting state;
* :func:`reward_terms` is the reward per base period at one instant (25 ms for
  RigPulses, 10 ms for Voltage) as its named terms (:data:`REWARD_TERMS`), each summed
  over the step (``info["reward_terms"]``), their sum the reward;
* :func:`terminated` says whether the episode has failed.

Tasks:

``swingup``
    start hanging near rest; reward ``(1 - cos theta) / 2 - w_x (x / x_max)^2 - w_u (v / V_s)^2``
    (1 upright, 0 hanging), terms ``height``, ``cart``, ``voltage``; never terminates
    (truncated at ``max_time``, 30 s).
``balance``
    start within ``init_spread`` of upright; reward 1 per base period while
    ``|theta - pi| <= theta_limit`` (the term ``alive``); terminates when the rod leaves
    that band (10 s).
``damp``
    (the worked example of docs/architecture.md) start from a released swing of
    ``DAMP_ANGLE`` rad (plus the spread) and bring the rod to rest hanging, as a crane's
    anti-sway control: reward ``-(1 - cos theta) / 2 - w_x (x / x_max)^2 - w_u (v / V_s)^2``;
    terms as swingup's; never terminates (10 s).

The default episode lengths live in :mod:`pendulum_twin.envs.specs` (numba-free:
the Gymnasium specs are made from them).
"""

from __future__ import annotations

import math

import numba as nb

from ..physics.layout import P_XMAX, S_TH
from ..sim.metrics import from_upright_c

_jit = nb.njit(cache=True, error_model="numpy")

TASK_SWINGUP, TASK_BALANCE, TASK_DAMP = 0, 1, 2
#: task name -> the code the kernels take
TASKS = {"swingup": TASK_SWINGUP, "balance": TASK_BALANCE, "damp": TASK_DAMP}
#: Reward terms the kernels keep per step (a task with fewer names leaves the rest 0).
N_TERMS = 3
#: task name -> the names of its reward terms, in the order :func:`reward_terms` returns them
REWARD_TERMS = {"swingup": ("height", "cart", "voltage"), "balance": ("alive",),
                "damp": ("height", "cart", "voltage")}
assert set(REWARD_TERMS) == set(TASKS) and max(map(len, REWARD_TERMS.values())) <= N_TERMS
#: the damp task's release angle [rad]
DAMP_ANGLE = 0.5


@_jit
def start(task, s):
    """Move the initial state s (N_STATE,), drawn around 0, to the task's start (in place)."""
    if task == TASK_BALANCE:
        s[S_TH] += math.pi
    elif task == TASK_DAMP:
        s[S_TH] += DAMP_ANGLE


@_jit
def uses_command_cost(task):
    """Whether the reward charges the voltage (w_u)."""
    return task != TASK_BALANCE


@_jit
def reward_terms(task, x, th, command_cost, p, w_x):
    """The reward per base period at one instant, as its N_TERMS terms (named by
    :data:`REWARD_TERMS`; the reward rate is their sum, left to right): cart position x
    [m], angle th [rad], the voltage term ``w_u (v / V_s)^2`` already computed, p the
    packed parameters."""
    if task == TASK_BALANCE:
        return 1.0, 0.0, 0.0
    xn = x / p[P_XMAX]
    height = 0.5 * (1.0 - math.cos(th))  # 0 hanging, 1 upright
    # as terms of a sum: (h + (-c)) + (-v) is (h - c) - v bit for bit
    if task == TASK_DAMP:
        return -height, -(w_x * xn * xn), -command_cost
    return height, -(w_x * xn * xn), -command_cost


@_jit
def terminated(task, s, theta_limit):
    """Whether the episode ends in failure at state s."""
    if task == TASK_BALANCE:
        return from_upright_c(s[S_TH]) > theta_limit  # the task's own limit, not an upright notion
    return False

"""Compiled step / reset kernels of the environments (no gymnasium here, numba only).

One call of :func:`rig_step` / :func:`voltage_step` does a whole environment step: the
RK4 sub-steps through :func:`pendulum_twin.integrate.fixed_step.step`, the reward, the
termination test and the observation.  The vector kernel :func:`vector_step` runs the
same per-environment functions for all environments in one parallel compiled loop, with Gymnasium's NEXT_STEP autoreset folded in.

Randomness (domain randomisation, initial states, sensor noise) is counter based: every
draw is a hash of (episode key, episode index, stream, draw index), so an environment's
episode depends only on its key and on how many episodes it has run, never on the order
in which environments are stepped or on the thread that steps them.  This is what makes
environment ``i`` of a vector environment seeded with ``s`` identical to a single
environment seeded with ``s + i`` (Gymnasium's convention for sub-environment seeds).

Per-environment storage (all float64 unless noted):

* ``p`` (N_PARAMS,): the episode's (randomised) parameters, the engine's layout.
* ``s`` (N_STATE,): the engine state ``x, x_dot, theta, theta_dot, current``.
* ``tt`` (N_TT,): ``[t, last command, steps]``.
* ``rk`` (3,) uint64: ``[key, episode, noise draws used]``.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from ..integrate import fixed_step
from ..physics import dynamics
from ..physics.conventions import wrap_scalar
from ..physics.layout import P_G, P_VS, PARAM_NAMES
from ..physics.sensors import accelerometer_reading, encoder_reading
from ..sim.schedule import ACTION_PULSES
from . import tasks

_jit = nb.njit(cache=True, error_model="numpy")

# --- configuration vector (one per environment kind, shared by all its environments) ---
CFG_NAMES = ("dt", "base_period", "task", "obs_mode", "angle_mode", "max_time", "theta_limit",
             "w_x", "w_u", "randomize", "init_spread", "idle", "sensor_noise", "x_dot_max",
             "theta_dot_max", "base_substeps", "u_max", "u_scale")
# each index looked up by name (as physics/layout.py does): no second list to keep in order
C_DT = CFG_NAMES.index("dt")
C_TBASE = CFG_NAMES.index("base_period")
C_TASK = CFG_NAMES.index("task")
C_OBS = CFG_NAMES.index("obs_mode")
C_ANGLE = CFG_NAMES.index("angle_mode")
C_MAXTIME = CFG_NAMES.index("max_time")
C_THLIM = CFG_NAMES.index("theta_limit")
C_WX = CFG_NAMES.index("w_x")
C_WU = CFG_NAMES.index("w_u")
C_RAND = CFG_NAMES.index("randomize")
C_INIT = CFG_NAMES.index("init_spread")
C_IDLE = CFG_NAMES.index("idle")
C_NOISE = CFG_NAMES.index("sensor_noise")
C_XDMAX = CFG_NAMES.index("x_dot_max")
C_THDMAX = CFG_NAMES.index("theta_dot_max")
C_BASE_SUB = CFG_NAMES.index("base_substeps")
C_UMAX = CFG_NAMES.index("u_max")
C_USCALE = CFG_NAMES.index("u_scale")
N_CFG = len(CFG_NAMES)

OBS_STATE, OBS_SENSORS = 0, 1
ANGLE_COS_SIN, ANGLE_WRAPPED = 0, 1

TT_T, TT_U, TT_STEPS = 0, 1, 2
N_TT = 3
RK_KEY, RK_EPISODE, RK_DRAWS = 0, 1, 2

# status codes returned by the step kernels
OK, NONFINITE, BAD_ACTION = 0, 1, 2

#: Parameters randomised at reset and the relative spread of each, in units of the
#: environment's ``randomize`` fraction: factor = 1 + randomize * spread * U(-1, 1).
RANDOMIZED: dict[str, float] = {
    "pendulum.length": 1.0,
    "cart.viscous": 2.0, "cart.dry": 2.0,
    "pendulum.viscous": 2.0, "pendulum.dry": 2.0, "pendulum.drag": 2.0,
    "motor.k": 1.0, "drive.supply_voltage": 1.0,
}
_RAND_IDX = np.array([PARAM_NAMES.index(n) for n in RANDOMIZED], dtype=np.int64)
_RAND_SPREAD = np.array(list(RANDOMIZED.values()), dtype=np.float64)
_PULSE_MS = np.array(ACTION_PULSES, dtype=np.int64)
assert all(ms % 25 == 0 for ms in ACTION_PULSES)  # rig_step counts pulses in 25 ms units

# random streams (distinct hash domains)
_STREAM_PARAMS, _STREAM_INIT, _STREAM_NOISE = 1, 2, 3


# --- counter-based random numbers (splitmix64) -------------------------------------------
@_jit
def splitmix64(x):
    """The splitmix64 finaliser: a bijective 64-bit hash (uint64 -> uint64)."""
    z = np.uint64(x) + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@_jit
def key_of_seed(seed):
    """The episode key of an integer seed (what ``reset(seed=seed)`` uses)."""
    return splitmix64(np.uint64(seed))


@_jit
def _uniform(key, episode, stream, index):
    """U[0, 1) draw number ``index`` of ``stream`` in episode ``episode`` of ``key``."""
    h = splitmix64(key ^ splitmix64(episode * np.uint64(0xD1B54A32D192ED03) + np.uint64(stream)))
    h = splitmix64(h + np.uint64(index))
    return float(h >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@_jit
def _normal(key, episode, stream, index):
    """Standard normal (Box-Muller on draws 2 index and 2 index + 1)."""
    u1 = 1.0 - _uniform(key, episode, stream, np.uint64(2) * index)
    u2 = _uniform(key, episode, stream, np.uint64(2) * index + np.uint64(1))
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


# --- pieces of a step --------------------------------------------------------------------


@_jit
def _command_cost(u, p, cfg):
    """The voltage term w_u (v / V_s)^2 of the reward rate (0 when coasting)."""
    if not tasks.uses_command_cost(int(cfg[C_TASK])) or cfg[C_WU] == 0.0 or math.isnan(u):
        return 0.0
    v = dynamics.terminal_voltage(u, p) / p[P_VS]
    return cfg[C_WU] * v * v


@_jit
def _advance(p, s, u, n_base, cfg):
    """n_base base periods of RK4 steps of cfg[C_DT] with command u, in place.

    Returns the reward: the rate of :func:`_reward_rate` at the end of every base period
    (25 ms for RigPulses, 10 ms for Voltage), summed.
    """
    dt = cfg[C_DT]
    per_base = int(cfg[C_BASE_SUB])
    cost = _command_cost(u, p, cfg)
    task = int(cfg[C_TASK])
    x, xd, th, thd, i = s[0], s[1], s[2], s[3], s[4]
    acc = 0.0
    for _ in range(n_base):
        for _ in range(per_base):
            x, xd, th, thd, i = fixed_step.step(x, xd, th, thd, i, u, p, dt, fixed_step.RK4)
        acc += tasks.reward_rate(task, x, th, cost, p, cfg[C_WX])
    s[0], s[1], s[2], s[3], s[4] = x, xd, th, thd, i
    return acc


@_jit
def _clip(v, lim):
    return min(max(v, -lim), lim)


@_jit
def _observe(p, s, sa, cfg, rk, u, obs):
    """Write the observation of state s (command u in effect) into obs (float32)."""
    x, xd, th, thd, i = s[0], s[1], s[2], s[3], s[4]
    if cfg[C_OBS] == OBS_SENSORS:
        cur = dynamics.motor_current(xd, i, u, p)
        sx, sth = dynamics.friction_modes(x, xd, th, thd, cur, p)
        xdd, thdd = dynamics.accelerations(xd, th, thd, cur, p, sx, sth)
        nx, nz = 0.0, 0.0
        if cfg[C_NOISE] != 0.0:
            k = rk[RK_DRAWS]
            nx = _normal(rk[RK_KEY], rk[RK_EPISODE], _STREAM_NOISE, k)
            nz = _normal(rk[RK_KEY], rk[RK_EPISODE], _STREAM_NOISE, k + np.uint64(1))
            rk[RK_DRAWS] = k + np.uint64(2)
        ax, az = accelerometer_reading(th, thd, thdd, xdd, p[P_G], sa, nx, nz, True)
        obs[0] = ax
        obs[1] = az
        obs[2] = encoder_reading(x, sa)
        return
    obs[0] = x
    obs[1] = _clip(xd, cfg[C_XDMAX])
    if cfg[C_ANGLE] == ANGLE_COS_SIN:
        obs[2] = math.cos(th)
        obs[3] = math.sin(th)
        obs[4] = _clip(thd, cfg[C_THDMAX])
    else:
        obs[2] = wrap_scalar(th)  # float32 rounding may give float32(pi), the Box's (closed) bound
        obs[3] = _clip(thd, cfg[C_THDMAX])


@_jit
def _finish(p, s, sa, cfg, rk, tt, u_obs, duration, obs):
    """After the sub-steps: time, observation, termination, truncation, status."""
    tt[TT_T] += duration
    tt[TT_STEPS] += 1.0
    if not (math.isfinite(s[0]) and math.isfinite(s[1]) and math.isfinite(s[2])
            and math.isfinite(s[3]) and math.isfinite(s[4])):
        return True, False, NONFINITE
    _observe(p, s, sa, cfg, rk, u_obs, obs)
    terminated = tasks.terminated(int(cfg[C_TASK]), s, cfg[C_THLIM])
    truncated = (not terminated) and tt[TT_T] >= cfg[C_MAXTIME] - 1e-9
    return terminated, truncated, OK


@_jit
def reset_one(pnom, p, s, sa, cfg, rk, tt, obs):
    """Start episode rk[RK_EPISODE] of key rk[RK_KEY]: parameters, initial state, obs."""
    key, ep = rk[RK_KEY], rk[RK_EPISODE]
    p[:] = pnom
    amp = cfg[C_RAND]
    if amp != 0.0:
        for j in range(_RAND_IDX.shape[0]):
            u = _uniform(key, ep, _STREAM_PARAMS, np.uint64(j))
            p[_RAND_IDX[j]] = pnom[_RAND_IDX[j]] * (1.0 + amp * _RAND_SPREAD[j] * (2.0 * u - 1.0))
    w = cfg[C_INIT]
    for j in range(4):
        s[j] = w * (2.0 * _uniform(key, ep, _STREAM_INIT, np.uint64(j)) - 1.0)
    s[4] = 0.0
    tasks.start(int(cfg[C_TASK]), s)
    rk[RK_DRAWS] = 0
    tt[TT_T] = 0.0
    tt[TT_U] = cfg[C_IDLE]
    tt[TT_STEPS] = 0.0
    _observe(p, s, sa, cfg, rk, tt[TT_U], obs)


@_jit
def rig_step(p, s, sa, cfg, rk, tt, action, obs):
    """One RigPulses step: the pulse of Lab action ``action`` then one sample period.

    Returns (reward, terminated, truncated, status).
    """
    ms = _PULSE_MS[action]
    idle = cfg[C_IDLE]
    reward = 0.0
    n_pulse = abs(ms) // 25  # in 25 ms base periods (the pulses are multiples of 25 ms)
    if ms != 0:
        reward += _advance(p, s, math.copysign(math.inf, ms), n_pulse, cfg)
    reward += _advance(p, s, idle, 1, cfg)
    tt[TT_U] = idle
    duration = (n_pulse + 1) * cfg[C_BASE_SUB] * cfg[C_DT]
    terminated, truncated, status = _finish(p, s, sa, cfg, rk, tt, idle, duration, obs)
    return reward, terminated, truncated, status


@_jit
def voltage_step(p, s, sa, cfg, rk, tt, u, obs):
    """One Voltage step: action u for one command period.

    The command is ``u * u_scale`` [V] (u_scale 1 for an action in volts, the supply for a
    duty cycle) clipped to +/- u_max; the engine clips it again to the episode's supply.
    A nan action is refused (status BAD_ACTION: nan would mean "coast" to the engine).
    Returns (reward, terminated, truncated, status).
    """
    if math.isnan(u):
        return 0.0, False, False, BAD_ACTION
    u = _clip(u * cfg[C_USCALE], cfg[C_UMAX])
    reward = _advance(p, s, u, 1, cfg)
    tt[TT_U] = u
    terminated, truncated, status = _finish(p, s, sa, cfg, rk, tt, u, cfg[C_BASE_SUB] * cfg[C_DT], obs)
    return reward, terminated, truncated, status


# --- vector kernels: all environments in one parallel compiled call ----------------------
@nb.njit(cache=True, parallel=True, error_model="numpy")
def vector_step(rig, pnom, P, S, sa, cfg, RK, TT, autoreset, actions, obs, rew, term, trunc, status):
    """Step N environments (NEXT_STEP autoreset): RigPulses if ``rig`` (actions (N,) the
    Lab's indices), else Voltage (actions (N,) [V]).

    An environment whose previous step ended (``autoreset[n]``) is reset instead of
    stepped: its observation is the new episode's first, reward 0, not terminated, not
    truncated.  ``autoreset`` is then set to whether this step ended the episode.
    """
    for n in nb.prange(P.shape[0]):
        if autoreset[n]:
            RK[n, RK_EPISODE] += np.uint64(1)
            reset_one(pnom, P[n], S[n], sa, cfg, RK[n], TT[n], obs[n])
            rew[n], term[n], trunc[n], status[n] = 0.0, False, False, OK
        else:
            if rig:
                r, te, tr, st = rig_step(P[n], S[n], sa, cfg, RK[n], TT[n], int(actions[n]), obs[n])
            else:
                r, te, tr, st = voltage_step(P[n], S[n], sa, cfg, RK[n], TT[n], float(actions[n]), obs[n])
            rew[n], term[n], trunc[n], status[n] = r, te, tr, st
        autoreset[n] = term[n] or trunc[n]


@nb.njit(cache=True, parallel=True, error_model="numpy")
def vector_reset(pnom, P, S, sa, cfg, RK, TT, mask, obs):
    """Reset the environments with ``mask[n]`` (their RK rows already set)."""
    for n in nb.prange(P.shape[0]):
        if mask[n]:
            reset_one(pnom, P[n], S[n], sa, cfg, RK[n], TT[n], obs[n])

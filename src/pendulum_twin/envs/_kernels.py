"""Compiled step / reset kernels of the environments (no gymnasium here, numba only).

One call of :func:`rig_step` / :func:`voltage_step` does a whole environment step: the
RK4 sub-steps through :func:`pendulum_twin.integrate.fixed_step.step`, the reward, the
termination test and the observation.  The vector kernel :func:`vector_step` runs the
same per-environment functions for all environments in one compiled loop (on the threads
of :mod:`pendulum_twin.integrate.parallel`), with Gymnasium's NEXT_STEP autoreset folded in.

Randomness (domain randomisation, initial states, sensor noise) is counter based: every
draw is a hash of (episode key, episode index, stream, draw index), so an environment's
episode depends only on its key and on how many episodes it has run, never on the order
in which environments are stepped or on the thread that steps them.  This is what makes
environment ``i`` of a vector environment seeded with ``s`` identical to a single
environment seeded with ``s + i`` (Gymnasium's convention for sub-environment seeds).

Per-environment storage (all float64 unless noted):

* ``p`` (N_PARAMS,): the episode's (randomised) parameters, the engine's layout.
* ``s`` (N_STATE,): the engine state ``x, x_dot, theta, theta_dot, current``.
* ``tt`` (N_TT,): ``[t, last command, steps, reward terms of the last step, shown state]``
  (the terms: :data:`~pendulum_twin.envs.tasks.N_TERMS` slots, named by
  :data:`~pendulum_twin.envs.tasks.REWARD_TERMS`, each summed over the step's base periods;
  0 after a reset; the shown state: the 5 state variables ``sensors.accel_delay`` before
  the step's end, which the "sensors" observation's accelerometer reads, as the device).
* ``rk`` (3,) uint64: ``[key, episode, noise draws used]``.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from ..device.clock import SAMPLE_PERIOD_MS
from ..device.commands import ACTION_PULSES, pulse_value
from ..integrate import fixed_step, parallel, simd
from ..physics import dynamics
from ..physics.conventions import wrap_scalar
from ..physics.equations import constants
from ..physics.layout import N_STATE, P_VS, PARAM_NAMES, S_I, S_TH, S_THD, S_X, S_XD
from ..physics.sensors import counts_of_state, encoder_reading
from . import tasks

_jit = nb.njit(cache=True, error_model="numpy")
#: the device's one conversion of a signed pulse length to the engine's command (+/-inf),
#: compiled from the same function
_pulse_value = _jit(pulse_value)

# --- configuration vector (one per environment kind, shared by all its environments) ---
CFG_NAMES = ("dt", "base_period", "task", "obs_mode", "angle_mode", "max_time", "theta_limit",
             "w_x", "w_u", "randomize", "init_spread", "idle", "sensor_noise", "x_dot_max",
             "theta_dot_max", "base_substeps", "u_max", "u_scale", "max_steps", "delay_substeps")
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
C_MAXSTEPS = CFG_NAMES.index("max_steps")
C_DELAY_SUB = CFG_NAMES.index("delay_substeps")
N_CFG = len(CFG_NAMES)

OBS_STATE, OBS_SENSORS = 0, 1
ANGLE_COS_SIN, ANGLE_WRAPPED = 0, 1

TT_T, TT_U, TT_STEPS, TT_TERMS = 0, 1, 2, 3
#: the state the accelerometer shows at the step's end (``accel_delay`` before it), 5 slots
TT_SHOWN = TT_TERMS + tasks.N_TERMS
N_TT = TT_SHOWN + N_STATE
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
assert all(ms % SAMPLE_PERIOD_MS == 0 for ms in ACTION_PULSES)  # rig_step counts pulses in sample periods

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
def _rate(task, x, th, cost, p, cfg, tt):
    """The reward rate at one instant (:func:`~pendulum_twin.envs.tasks.reward_terms`
    summed), its terms added to the step's in ``tt`` (tasks.N_TERMS == 3 of them)."""
    a, b, c = tasks.reward_terms(task, x, th, cost, p, cfg[C_WX])
    tt[TT_TERMS] += a
    tt[TT_TERMS + 1] += b
    tt[TT_TERMS + 2] += c
    return a + b + c


@_jit
def _clear_terms(tt):
    for k in range(tasks.N_TERMS):
        tt[TT_TERMS + k] = 0.0


@_jit
def _advance(p, s, u, n_base, cfg, tt):
    """n_base base periods of RK4 steps of cfg[C_DT] with command u, in place.

    Returns the reward: the rate of :func:`_rate` at the end of every base period
    (the sample period for RigPulses, 10 ms for Voltage), summed (its terms summed into ``tt``).
    """
    dt = cfg[C_DT]
    per_base = int(cfg[C_BASE_SUB])
    cost = _command_cost(u, p, cfg)
    task = int(cfg[C_TASK])
    x, xd, th, thd, i = s[S_X], s[S_XD], s[S_TH], s[S_THD], s[S_I]
    c = constants(p)
    # only a "sensors" observation reads the state accel_delay before the step's end
    showing = cfg[C_OBS] == OBS_SENSORS
    acc = 0.0
    for b in range(n_base):
        if showing and b == n_base - 1:
            # the last base period in pieces (the same sub-steps), keeping that state
            k_a, w = _shown_substep(cfg)
            x, xd, th, thd, i = _substeps(x, xd, th, thd, i, u, c, dt, k_a)
            _show(tt, x, xd, th, thd, i)
            if w > 0.0:
                x, xd, th, thd, i = _substeps(x, xd, th, thd, i, u, c, dt, 1)
                _blend(tt, w, x, xd, th, thd, i)
                k_a += 1
            x, xd, th, thd, i = _substeps(x, xd, th, thd, i, u, c, dt, per_base - k_a)
        else:
            x, xd, th, thd, i = _substeps(x, xd, th, thd, i, u, c, dt, per_base)
        acc += _rate(task, x, th, cost, p, cfg, tt)
    s[S_X], s[S_XD], s[S_TH], s[S_THD], s[S_I] = x, xd, th, thd, i
    return acc


@_jit
def _substeps(x, xd, th, thd, i, u, c, dt, n):
    """n RK4 sub-steps of dt [s] under command u (c the derived constants)."""
    for _ in range(n):
        x, xd, th, thd, i = fixed_step.step_c(x, xd, th, thd, i, u, c, dt, fixed_step.RK4)
    return x, xd, th, thd, i


@_jit
def _shown_substep(cfg):
    """(k_a, w): the accelerometer shows, at a step's end, the state ``accel_delay``
    before it: between the sub-step boundaries k_a and k_a + 1 of the last base period,
    the fraction w of the way to k_a + 1 (w = 0: exactly boundary k_a; k_a = the base
    period's sub-steps: the end itself)."""
    per_base = int(cfg[C_BASE_SUB])
    d = cfg[C_DELAY_SUB]
    up = math.ceil(d)
    return per_base - int(up), up - d


@_jit
def _show(tt, x, xd, th, thd, i):
    """Keep the state the accelerometer will show at the step's end (tt[TT_SHOWN:])."""
    tt[TT_SHOWN + S_X], tt[TT_SHOWN + S_XD], tt[TT_SHOWN + S_TH] = x, xd, th
    tt[TT_SHOWN + S_THD], tt[TT_SHOWN + S_I] = thd, i


@_jit
def _blend(tt, w, x, xd, th, thd, i):
    """Move the kept state the fraction w of the way to the next boundary's (linear in time)."""
    for q, v in enumerate((x, xd, th, thd, i)):
        tt[TT_SHOWN + q] += w * (v - tt[TT_SHOWN + q])


@_jit
def _show_lanes(m, W, TT, lane, only_idle, left, w, scratch):
    """:func:`_show` (w < 0) or :func:`_blend` (w >= 0) for the lanes of a SIMD block (those
    whose ``left`` is 0 when ``only_idle``: the lanes in their last base period)."""
    for j in range(m):
        if only_idle and left[j] != 0:
            continue
        simd.get_lane(W, j, scratch)
        tt = TT[lane[j]]
        if w < 0.0:
            _show(tt, scratch[S_X], scratch[S_XD], scratch[S_TH], scratch[S_THD], scratch[S_I])
        else:
            _blend(tt, w, scratch[S_X], scratch[S_XD], scratch[S_TH], scratch[S_THD], scratch[S_I])


@_jit
def _steps_showing(m, W, TT, lane, only_idle, left, cfg, scratch):
    """One base period of sub-steps on the block, keeping on the way the state each lane's
    accelerometer shows at its end (:func:`_shown_substep`): bit-identical physics to one
    call of simd.steps, which is a plain loop of sub-steps."""
    per_base = int(cfg[C_BASE_SUB])
    dt = cfg[C_DT]
    if cfg[C_OBS] != OBS_SENSORS:  # only a "sensors" observation reads that state
        simd.steps(m, W, dt, fixed_step.RK4, per_base)
        return
    if only_idle:  # none of the lanes is in its last base period: nothing to keep
        idle = False
        for j in range(m):
            idle = idle or left[j] == 0
        if not idle:
            simd.steps(m, W, dt, fixed_step.RK4, per_base)
            return
    k_a, w = _shown_substep(cfg)
    simd.steps(m, W, dt, fixed_step.RK4, k_a)
    _show_lanes(m, W, TT, lane, only_idle, left, -1.0, scratch)
    if w > 0.0:
        simd.steps(m, W, dt, fixed_step.RK4, 1)
        _show_lanes(m, W, TT, lane, only_idle, left, w, scratch)
        k_a += 1
    simd.steps(m, W, dt, fixed_step.RK4, per_base - k_a)


@_jit
def _clip(v, lim):
    return min(max(v, -lim), lim)


@_jit
def _observe(p, s, sa, cfg, rk, tt, u, obs):
    """Write the observation of state s (command u in effect) into obs (float32); the
    "sensors" accelerometer reads the state kept in tt[TT_SHOWN:] (``accel_delay`` before)."""
    x, xd, th, thd = s[S_X], s[S_XD], s[S_TH], s[S_THD]
    if cfg[C_OBS] == OBS_SENSORS:
        nx, nz = 0.0, 0.0
        if cfg[C_NOISE] != 0.0:
            k = rk[RK_DRAWS]
            nx = _normal(rk[RK_KEY], rk[RK_EPISODE], _STREAM_NOISE, k)
            nz = _normal(rk[RK_KEY], rk[RK_EPISODE], _STREAM_NOISE, k + np.uint64(1))
            rk[RK_DRAWS] = k + np.uint64(2)
        ax, az = counts_of_state(tt[TT_SHOWN + S_X], tt[TT_SHOWN + S_XD], tt[TT_SHOWN + S_TH], tt[TT_SHOWN + S_THD],
                                 tt[TT_SHOWN + S_I], u, p, sa, nx, nz, True)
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
    if not (math.isfinite(s[S_X]) and math.isfinite(s[S_XD]) and math.isfinite(s[S_TH])
            and math.isfinite(s[S_THD]) and math.isfinite(s[S_I])):
        return True, False, NONFINITE
    _observe(p, s, sa, cfg, rk, tt, u_obs, obs)
    terminated = tasks.terminated(int(cfg[C_TASK]), s, cfg[C_THLIM])
    # by simulated time; and by step count if the env has a step limit (max_episode_steps)
    truncated = (not terminated) and (tt[TT_T] >= cfg[C_MAXTIME] - 1e-9 or tt[TT_STEPS] >= cfg[C_MAXSTEPS])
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
    s[S_I] = 0.0
    tasks.start(int(cfg[C_TASK]), s)
    rk[RK_DRAWS] = 0
    tt[TT_T] = 0.0
    tt[TT_U] = cfg[C_IDLE]
    tt[TT_STEPS] = 0.0
    _clear_terms(tt)
    _show(tt, s[S_X], s[S_XD], s[S_TH], s[S_THD], s[S_I])  # no history at a start: the state itself
    _observe(p, s, sa, cfg, rk, tt, tt[TT_U], obs)


@_jit
def rig_step(p, s, sa, cfg, rk, tt, action, obs):
    """One RigPulses step: the pulse of Lab action ``action`` then one sample period.

    Returns (reward, terminated, truncated, status).
    """
    ms = _PULSE_MS[action]
    idle = cfg[C_IDLE]
    reward = 0.0
    n_pulse = abs(ms) // SAMPLE_PERIOD_MS  # in base periods (the pulses are multiples of the sample period)
    _clear_terms(tt)
    if ms != 0:
        reward += _advance(p, s, _pulse_value(ms), n_pulse, cfg, tt)
    reward += _advance(p, s, idle, 1, cfg, tt)
    return _rig_end(p, s, sa, cfg, rk, tt, n_pulse, reward, obs)


@_jit
def _rig_end(p, s, sa, cfg, rk, tt, n_pulse, reward, obs):
    """The end of a RigPulses step (after n_pulse + 1 base periods)."""
    idle = cfg[C_IDLE]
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
    u = _voltage_command(u, cfg)
    _clear_terms(tt)
    reward = _advance(p, s, u, 1, cfg, tt)
    return _voltage_end(p, s, sa, cfg, rk, tt, u, reward, obs)


@_jit
def _voltage_command(u, cfg):
    """The command [V] of a (finite) Voltage action."""
    return _clip(u * cfg[C_USCALE], cfg[C_UMAX])


@_jit
def _voltage_end(p, s, sa, cfg, rk, tt, u, reward, obs):
    """The end of a Voltage step (after its base period)."""
    tt[TT_U] = u
    terminated, truncated, status = _finish(p, s, sa, cfg, rk, tt, u, cfg[C_BASE_SUB] * cfg[C_DT], obs)
    return reward, terminated, truncated, status


# --- vector kernels: all environments in one compiled call, on integrate.parallel's threads
@_jit
def _autoreset(n, pnom, P, S, sa, cfg, RK, TT, autoreset, obs, rew, term, trunc, status):
    """Environment n's NEXT_STEP autoreset: its next episode (reset_one), reward 0, not
    terminated nor truncated, status OK."""
    RK[n, RK_EPISODE] += np.uint64(1)
    reset_one(pnom, P[n], S[n], sa, cfg, RK[n], TT[n], obs[n])
    rew[n], term[n], trunc[n], status[n] = 0.0, False, False, OK
    autoreset[n] = False


@_jit
def _voltage_lanes(lo, hi, pnom, P, S, sa, cfg, RK, TT, autoreset, actions, obs, rew, term, trunc, status,
                   W, lane):
    """Voltage steps of environments lo..hi (at most simd.LANES): the RK4 sub-steps of the
    stepping ones together on the SIMD lanes of :mod:`pendulum_twin.integrate.simd`,
    everything else (resets, reward, observation) as :func:`voltage_step` does it."""
    m = 0
    for n in range(lo, hi):
        if autoreset[n]:
            _autoreset(n, pnom, P, S, sa, cfg, RK, TT, autoreset, obs, rew, term, trunc, status)
        elif math.isnan(actions[n]):
            rew[n], term[n], trunc[n], status[n] = 0.0, False, False, BAD_ACTION
            autoreset[n] = False
        else:
            simd.put_lane(W, m, P[n], S[n], _voltage_command(float(actions[n]), cfg))
            lane[m] = n
            m += 1
    # the base period's sub-steps, the state the accelerometer shows kept on the way
    _steps_showing(m, W, TT, lane, False, lane, cfg, np.empty(5))
    task = int(cfg[C_TASK])
    for j in range(m):
        n = lane[j]
        simd.get_lane(W, j, S[n])
        u = W[simd.R_U * simd.L + j]
        x, th = simd.lane_x_th(W, j)
        _clear_terms(TT[n])
        acc = 0.0
        acc += _rate(task, x, th, _command_cost(u, P[n], cfg), P[n], cfg, TT[n])
        r, te, tr, st = _voltage_end(P[n], S[n], sa, cfg, RK[n], TT[n], u, acc, obs[n])
        rew[n], term[n], trunc[n], status[n] = r, te, tr, st
        autoreset[n] = te or tr


@_jit
def _rig_lanes(lo, hi, pnom, P, S, sa, cfg, RK, TT, autoreset, actions, obs, rew, term, trunc, status,
               W, lane, left, accp, costp, costi):
    """RigPulses steps of environments lo..hi on the SIMD lanes: every lane runs its
    pulse's base periods then one idle one; a lane that is done leaves the block (the last
    lane moves into its place), so the block shrinks as the short steps end.  Rewards
    are summed in the order of :func:`rig_step` (pulse periods, then the idle one)."""
    m = 0
    idle = cfg[C_IDLE]
    for n in range(lo, hi):
        if autoreset[n]:
            _autoreset(n, pnom, P, S, sa, cfg, RK, TT, autoreset, obs, rew, term, trunc, status)
        else:
            ms = _PULSE_MS[int(actions[n])]
            n_pulse = abs(ms) // SAMPLE_PERIOD_MS
            u = _pulse_value(ms) if ms != 0 else idle
            simd.put_lane(W, m, P[n], S[n], u)
            lane[m] = n
            left[m] = n_pulse
            accp[m] = 0.0
            costp[m] = _command_cost(u, P[n], cfg)
            costi[m] = _command_cost(idle, P[n], cfg)
            _clear_terms(TT[n])
            m += 1
    task = int(cfg[C_TASK])
    scratch = np.empty(5)
    while m > 0:
        # a base period; the lanes in their last (idle) one keep the state the
        # accelerometer shows at the step's end on the way
        _steps_showing(m, W, TT, lane, True, left, cfg, scratch)
        j = 0
        while j < m:
            n = lane[j]
            x, th = simd.lane_x_th(W, j)
            if left[j] > 0:  # a pulse period ended
                accp[j] += _rate(task, x, th, costp[j], P[n], cfg, TT[n])
                left[j] -= 1
                if left[j] == 0:
                    simd.set_command(W, j, idle)
                j += 1
                continue
            acci = 0.0
            acci += _rate(task, x, th, costi[j], P[n], cfg, TT[n])
            reward = 0.0
            ms = _PULSE_MS[int(actions[n])]
            if ms != 0:
                reward += accp[j]
            reward += acci
            simd.get_lane(W, j, S[n])
            r, te, tr, st = _rig_end(P[n], S[n], sa, cfg, RK[n], TT[n], abs(ms) // SAMPLE_PERIOD_MS, reward, obs[n])
            rew[n], term[n], trunc[n], status[n] = r, te, tr, st
            autoreset[n] = te or tr
            m -= 1
            if j < m:  # the last lane takes this place (and is looked at next)
                simd.move_lane(W, m, j)
                lane[j], left[j], accp[j], costp[j], costi[j] = lane[m], left[m], accp[m], costp[m], costi[m]


@nb.njit(cache=True, nogil=True, error_model="numpy")
def _vector_step_blocks(counter, block, rig, pnom, P, S, sa, cfg, RK, TT, autoreset, actions, obs, rew,
                        term, trunc, status):
    n_env = P.shape[0]
    W = np.empty(simd.N_ROWS * simd.LANES)
    lane = np.empty(simd.LANES, dtype=np.int64)
    left = np.empty(simd.LANES, dtype=np.int64)
    accp = np.empty(simd.LANES)
    costp = np.empty(simd.LANES)
    costi = np.empty(simd.LANES)
    while True:
        lo = parallel.claim(counter, block)
        if lo >= n_env:
            break
        top = min(lo + block, n_env)
        for b in range(lo, top, simd.LANES):
            hi = min(b + simd.LANES, top)
            if rig:
                _rig_lanes(b, hi, pnom, P, S, sa, cfg, RK, TT, autoreset, actions, obs, rew, term, trunc,
                           status, W, lane, left, accp, costp, costi)
            else:
                _voltage_lanes(b, hi, pnom, P, S, sa, cfg, RK, TT, autoreset, actions, obs, rew, term, trunc,
                               status, W, lane)
        parallel.finished(counter, top - lo)


@nb.njit(cache=True, nogil=True, error_model="numpy")
def _vector_reset_blocks(counter, block, pnom, P, S, sa, cfg, RK, TT, mask, obs):
    n_env = P.shape[0]
    while True:
        lo = parallel.claim(counter, block)
        if lo >= n_env:
            break
        hi = min(lo + block, n_env)
        for n in range(lo, hi):
            if mask[n]:
                reset_one(pnom, P[n], S[n], sa, cfg, RK[n], TT[n], obs[n])
        parallel.finished(counter, hi - lo)


#: RK4 steps of a whole vector step below which it runs in the calling thread alone
#: (measured: benchmarks/bench_threads.py).
SERIAL_BELOW_STEPS = 20_000
#: Environments per claimed block (a SIMD block of integrate.simd).
BLOCK = 64


def substeps_per_step(rig, cfg):
    """RK4 steps of one environment step (a RigPulses step: its mean over the actions)."""
    base = int(cfg[C_BASE_SUB])
    if rig:
        return base * (1.0 + float(np.mean(np.abs(_PULSE_MS))) / SAMPLE_PERIOD_MS)
    return float(base)


def vector_step(rig, pnom, P, S, sa, cfg, RK, TT, autoreset, actions, obs, rew, term, trunc, status,
                num_threads=None):
    """Step N environments (NEXT_STEP autoreset): RigPulses if ``rig`` (actions (N,) the
    Lab's indices), else Voltage (actions (N,), duty cycles or volts: cfg[C_USCALE]).

    An environment whose previous step ended (``autoreset[n]``) is reset instead of
    stepped: its observation is the new episode's first, reward 0, not terminated, not
    truncated.  ``autoreset`` is then set to whether this step ended the episode.
    num_threads: as :func:`pendulum_twin.integrate.parallel.run` (results do not depend on it).
    """
    parallel.run(_vector_step_blocks, P.shape[0], BLOCK, substeps_per_step(rig, cfg), SERIAL_BELOW_STEPS,
                 num_threads, bool(rig), pnom, P, S, sa, cfg, RK, TT, autoreset, actions, obs, rew, term,
                 trunc, status)


def vector_reset(pnom, P, S, sa, cfg, RK, TT, mask, obs, num_threads=None):
    """Reset the environments with ``mask[n]`` (their RK rows already set)."""
    parallel.run(_vector_reset_blocks, P.shape[0], 256, 1.0, SERIAL_BELOW_STEPS, num_threads,
                 pnom, P, S, sa, cfg, RK, TT, mask, obs)

"""Runs: one rig over time (:func:`simulate`) or many at once (:func:`simulate_batch`).

Both call the compiled core (:mod:`pendulum_twin.integrate.batch`); a single long
trajectory is one compiled loop, a batch is one parallel compiled call.
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np

from ..errors import ControllerError, ParameterError, ScheduleError, SimulationError
from ..integrate import batch
from ..integrate.fixed_step import METHODS
from ..physics.layout import N_STATE, STATE_NAMES
from ..physics.params import Params, stack
from .schedule import Schedule, idle_command
from .trajectory import Trajectory

#: A state-feedback law: (t [s], state (N_STATE,)) -> motor command [V] (+/-inf a full
#: pulse; nan is an error, not a silent coast).  Controllers that see what the
#: rig gives instead follow :class:`pendulum_twin.control.base.Controller`.
FeedbackLaw = Callable[[float, np.ndarray], float]


def parse_state(text: str | None) -> np.ndarray:
    """``"theta=3.0,theta_dot=0.1"`` -> state vector (unnamed variables are 0)."""
    state = np.zeros(N_STATE)
    if not text:
        return state
    for n, tok in enumerate(text.split(","), 1):
        name, eq, value = tok.strip().partition("=")
        if name.strip() not in STATE_NAMES or not eq:
            raise ScheduleError(f"x0: token {n} '{tok}': expected NAME=VALUE with NAME one of "
                                f"{', '.join(STATE_NAMES)}", argument="x0")
        try:
            v = float(value)
        except ValueError:
            v = math.nan
        if not math.isfinite(v):
            raise ScheduleError(f"x0: token {n} '{tok}': '{value}' is not a finite number", argument="x0")
        state[STATE_NAMES.index(name.strip())] = v
    return state


def as_state(x0: Sequence[float] | np.ndarray | None, leading: tuple[int, ...] = ()) -> np.ndarray:
    """A full state array (..., N_STATE); 4 entries (no current) are padded with 0."""
    s = np.zeros(leading + (N_STATE,)) if x0 is None else np.array(x0, dtype=np.float64)
    if s.shape[-1] == 4:
        s = np.concatenate([s, np.zeros(s.shape[:-1] + (1,))], axis=-1)
    if s.shape[-1] != N_STATE:
        raise ScheduleError(f"initial state has {s.shape[-1]} entries; expected {N_STATE} "
                            f"({', '.join(STATE_NAMES)}) or 4")
    if not np.all(np.isfinite(s)):
        raise ScheduleError(f"initial state {s} is not finite")
    return np.ascontiguousarray(s)


def _method_code(method: str) -> int:
    try:
        return METHODS[method]
    except KeyError:
        raise ParameterError(f"method '{method}' is not one of {', '.join(METHODS)}, reference",
                             argument="method") from None


def _check_dt(dt: float, duration: float) -> int:
    if not (math.isfinite(dt) and dt > 0):
        raise ParameterError(f"dt = {dt} s: must be a positive number", argument="dt")
    if not (math.isfinite(duration) and duration >= 0):
        raise ParameterError(f"duration = {duration} s: must be a non-negative number", argument="duration")
    return int(round(duration / dt))


def _raise_nonfinite(t: np.ndarray, states: np.ndarray, k: int) -> None:
    state = ", ".join(f"{n}={v:.6g}" for n, v in zip(STATE_NAMES, states[k]))
    raise SimulationError(f"the run turned non-finite after t = {t[k]:.6g} s (last finite state: {state}); "
                          "a smaller dt or physical parameters usually cure it")


def simulate(params: Params, x0=None, inputs: Schedule | np.ndarray | FeedbackLaw | None = None,
             duration: float = 10.0, dt: float = 1e-3, method: str = "rk4",
             control_dt: float | None = None, idle: str = "brake") -> Trajectory:
    """Simulate one rig.

    Parameters
    ----------
    params : the parameter set.
    x0 : initial state (N_STATE,) or (4,) ``x, x_dot, theta, theta_dot[, current]``; default rest.
    inputs : a :class:`Schedule` (keys, actions, voltages); an array of commands [V], one
        per physics step; a controller ``f(t, state) -> command`` called every
        ``control_dt``; or None (idle driver throughout).
    duration, dt : length of the run and physics step [s].
    method : ``"rk4"``, ``"euler"`` (semi-implicit, the Lab-1 scheme) or ``"reference"``
        (scipy's adaptive solve_ivp with event handling, for validation).
    control_dt : command period of a controller [s] (a multiple of dt); default dt.
    idle : driver state when no input asks for anything: ``"brake"`` or ``"coast"``.

    Returns
    -------
    Trajectory with ``round(duration / dt) + 1`` rows at ``t = k dt``.
    """
    n = _check_dt(dt, duration)
    s0 = as_state(x0)
    p = params.to_array()
    t = np.arange(n + 1) * dt
    if callable(inputs) and not isinstance(inputs, (Schedule, np.ndarray)):
        return _simulate_controller(params, s0, inputs, n, dt, method, control_dt or dt, t)
    if inputs is None:
        u = np.full(n, idle_command(idle))
    elif isinstance(inputs, Schedule):
        u = inputs.commands(n, dt)
    else:
        u = np.ascontiguousarray(inputs, dtype=np.float64)
        if u.shape != (n,):
            raise ScheduleError(f"command array has shape {u.shape}; expected ({n},), one per step")
    if method == "reference":
        from ..integrate.reference import solve_reference
        states = solve_reference(params, s0, u, dt)
    else:
        states = np.empty((n + 1, N_STATE))
        bad = batch.rollout_one(p, s0, u, 1, dt, _method_code(method), states)
        if bad >= 0:
            _raise_nonfinite(t, states, bad)
    commands = np.append(u, u[-1] if n else idle_command(idle))
    return Trajectory(t, states, commands, params)


def _simulate_controller(params, s0, controller, n, dt, method, control_dt, t) -> Trajectory:
    sub = int(round(control_dt / dt))
    if sub < 1 or abs(sub * dt - control_dt) > 1e-9 * control_dt:
        raise ScheduleError(f"control_dt = {control_dt} s must be a positive multiple of dt = {dt} s")
    code = _method_code(method)
    p = params.to_array()
    states = np.empty((n + 1, N_STATE))
    states[0] = s0
    u = np.empty(n)
    k = 0
    while k < n:
        m = min(sub, n - k)
        uk = float(controller(t[k], states[k].copy()))
        if math.isnan(uk):
            raise ControllerError(f"the controller returned nan at t = {t[k]:.6g} s; expected a voltage "
                                  "(+/-inf a full pulse, 0 brakes; coasting is a schedule's idle='coast')")
        u[k:k + m] = uk
        bad = batch.rollout_one(p, states[k], u[k:k + m], 1, dt, code, states[k:k + m + 1])
        if bad >= 0:
            _raise_nonfinite(t, states, k + bad)
        k += m
    return Trajectory(t, states, np.append(u, u[-1] if n else 0.0), params)


def simulate_batch(params, x0, commands: np.ndarray, dt: float = 1e-3, substeps: int = 1,
                   method: str = "rk4", record: bool = True):
    """Simulate N rigs at once in one parallel compiled call.

    Parameters
    ----------
    params : a Params, a list of N Params, or an (N, N_PARAMS) array (see ``params.stack``).
    x0 : (N_STATE,) for all rigs, or (N, N_STATE).
    commands : (n_cmd,) for all rigs, or (N, n_cmd): one command [V] per command period.
    dt : physics step [s]; substeps : physics steps per command period.
    record : if True return the states at every command boundary, (N, n_cmd + 1, N_STATE);
        else only the final states (N, N_STATE).

    Raises SimulationError naming the rig, the time and the state if one turns non-finite.
    """
    p = stack(params)
    u = np.asarray(commands, dtype=np.float64)
    n_rigs = max(p.shape[0], u.shape[0] if u.ndim == 2 else 1, np.ndim(x0) == 2 and len(x0) or 1)
    p = np.ascontiguousarray(np.broadcast_to(p, (n_rigs, p.shape[1])))
    u = np.ascontiguousarray(np.broadcast_to(u, (n_rigs, u.shape[-1])))
    s = np.ascontiguousarray(np.broadcast_to(as_state(x0), (n_rigs, N_STATE)))
    code = _method_code(method)
    if not record:
        s = s.copy()
        batch.advance_batch(p, s, u, int(substeps), dt, code)
        bad = np.flatnonzero(~np.all(np.isfinite(s), axis=1))
        if bad.size:
            raise SimulationError(f"rig {bad[0]} of the batch turned non-finite (final state {s[bad[0]]})")
        return s
    out = np.empty((n_rigs, u.shape[1] + 1, N_STATE))
    status = np.empty(n_rigs, dtype=np.int64)
    batch.rollout_batch(p, s, u, int(substeps), dt, code, out, status)
    bad = np.flatnonzero(status >= 0)
    if bad.size:
        r = bad[0]
        t = np.arange(u.shape[1] + 1) * dt * substeps
        try:
            _raise_nonfinite(t, out[r], int(status[r]))
        except SimulationError as exc:
            raise SimulationError(f"rig {r} of the batch: {exc}") from None
    return out

"""Runs: one rig over time (:func:`simulate`) or many at once (:func:`simulate_batch`).

Both call the compiled core (:mod:`pendulum_twin.integrate.batch`); a single long
trajectory is one compiled loop, a batch is one parallel compiled call.
"""

from __future__ import annotations

import logging
import math
from typing import Callable, Mapping, Sequence

import numpy as np

from ..checks import positive
from ..device.commands import idle_command
from ..errors import ControllerError, ParameterError, ScheduleError, SimulationError
from ..integrate import batch
from ..integrate.fixed_step import METHODS
from ..physics.layout import N_STATE, S_X, STATE_NAMES
from ..physics.param_files import preset
from ..physics.params import Params, stack
from .schedule import Schedule, from_pulses
from .trajectory import Trajectory

#: A state-feedback law: (t [s], state (N_STATE,)) -> motor command [V] (+/-inf a full
#: pulse; nan is an error, not a silent coast).  Controllers that see what the
#: rig gives instead follow :class:`pendulum_twin.control.base.Controller`.
FeedbackLaw = Callable[[float, np.ndarray], float]


log = logging.getLogger(__name__)


def parse_state(text: str | None, params: Params | None = None) -> np.ndarray:
    """``"theta=3.0,theta_dot=0.1"`` -> state vector (unnamed variables are 0).

    With ``params`` the state is also checked against the track (:func:`check_state`)."""
    state = np.zeros(N_STATE)
    if not text:
        return state
    if not isinstance(text, str):
        raise ScheduleError(f"x0: {text!r}: expected a text NAME=VALUE,... with NAME one of "
                            f"{', '.join(STATE_NAMES)}", argument="x0")
    seen: set[str] = set()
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
        if name.strip() in seen:
            raise ScheduleError(f"x0: token {n} '{tok}': {name.strip()} is given twice", argument="x0")
        seen.add(name.strip())
        state[STATE_NAMES.index(name.strip())] = v
    if params is not None:
        check_state(state, params)
        if "current" in seen:
            check_named_current(state[STATE_NAMES.index("current")], params)
    return state


def check_named_current(current: float, params: Params, argument: str = "x0") -> None:
    """A current given by name in an initial state: with ``motor.inductance`` = 0 (the
    reduced model) it is not a state, the engine computes it from the voltage and the
    speed, so a value given would be dropped silently: refused instead."""
    if params.motor.inductance == 0.0 and current != 0.0:
        raise ScheduleError(f"{argument}: current = {current:g} A is given, but with motor.inductance = 0 (the "
                            "reduced model) the current is not a state: it follows from the voltage and the "
                            "speed, and a value given would be dropped; expected no current (or set "
                            "motor.inductance > 0)", argument=argument)


def check_state(state: np.ndarray, params: Params, argument: str = "x0") -> None:
    """Raise ScheduleError if the cart of ``state`` (..., N_STATE) is beyond the end stops
    (|x| > track.half_length): the engine would teleport it onto the stop."""
    x = np.asarray(state, dtype=float)[..., S_X]
    xmax = params.track.half_length
    bad = np.flatnonzero(np.abs(np.atleast_1d(x)) > xmax)
    if bad.size:
        xb = float(np.atleast_1d(x)[bad[0]])
        where = "" if np.ndim(x) == 0 else f" (rig {bad[0]})"
        raise ScheduleError(f"{argument}: x = {xb:g} m{where} is beyond the end stops; expected "
                            f"|x| <= track.half_length = {xmax:g} m", argument=argument)


def state_from(x0, argument: str = "x0") -> np.ndarray | None:
    """What the API accepts as a state: None, a sequence or array, a mapping by name
    (``{"theta": 3.0}``, the rest 0) or a text ``"theta=3.0,theta_dot=0.1"``."""
    if x0 is None or isinstance(x0, np.ndarray):
        return x0
    if isinstance(x0, str):
        return parse_state(x0)
    if isinstance(x0, Mapping):
        state = np.zeros(N_STATE)
        for name, value in x0.items():
            if name not in STATE_NAMES:
                raise ScheduleError(f"{argument}: unknown state variable {name!r}; expected one of "
                                    f"{', '.join(STATE_NAMES)}", argument=argument)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
                    or not math.isfinite(value):
                raise ScheduleError(f"{argument}: {name} = {value!r}: expected a finite number", argument=argument)
            state[STATE_NAMES.index(name)] = float(value)
        return state
    return x0


def params_from(params, argument: str = "params") -> Params:
    """A Params, or a preset's name (``"lab1"``, ``"rig"``); anything else is a ParameterError."""
    if isinstance(params, Params):
        return params
    if isinstance(params, str):
        return preset(params)
    raise ParameterError(f"{argument}: {type(params).__name__} {params!r:.60}: expected a Params "
                         "(pendulum_twin.preset(...), load_params(...)) or a preset name such as 'rig'",
                         argument=argument)


def as_state(x0: Sequence[float] | np.ndarray | None, leading: tuple[int, ...] = ()) -> np.ndarray:
    """A full state array (..., N_STATE); 4 entries (no current) are padded with 0."""
    x0 = state_from(x0)
    try:
        s = np.zeros(leading + (N_STATE,)) if x0 is None else np.array(x0, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ScheduleError(f"x0: {x0!r:.80}: expected numbers {', '.join(STATE_NAMES)} ({exc})",
                            argument="x0") from None
    if s.ndim == 0:
        raise ScheduleError(f"x0: {x0!r}: expected {N_STATE} numbers ({', '.join(STATE_NAMES)}) or 4",
                            argument="x0")
    if s.shape[-1] == 4:
        s = np.concatenate([s, np.zeros(s.shape[:-1] + (1,))], axis=-1)
    if s.shape[-1] != N_STATE:
        raise ScheduleError(f"x0: initial state has {s.shape[-1]} entries; expected {N_STATE} "
                            f"({', '.join(STATE_NAMES)}) or 4", argument="x0")
    if not np.all(np.isfinite(s)):
        raise ScheduleError(f"x0: initial state {s} is not finite", argument="x0")
    return np.ascontiguousarray(s)


def _method_code(method: str) -> int:
    try:
        return METHODS[method]
    except KeyError:
        raise ParameterError(f"method '{method}' is not one of {', '.join(METHODS)}, reference",
                             argument="method") from None


def _number(value, argument: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ParameterError(f"{argument} = {value!r}: expected a number of seconds", argument=argument)
    return float(value)


#: Bytes of memory per row of a run (states, times, commands, the derived signals and
#: the CSV table built from them), for :func:`check_run_size`.
BYTES_PER_ROW = 8 * (N_STATE + 3 + 6 + 13)


def memory_limit() -> int:
    """Half the machine's physical memory [bytes]: the most one run may plan to use."""
    import os
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") // 2
    except (ValueError, OSError, AttributeError):  # pragma: no cover - not POSIX
        return 8 << 30


def check_run_size(rows: float, max_rows: float | None = None, flags: str = "duration or dt") -> None:
    """Raise ParameterError naming the size before a run of ``rows`` rows is allocated:
    more than ``max_rows`` (None: no such limit) or more memory than :func:`memory_limit`."""
    need = rows * BYTES_PER_ROW
    if max_rows is not None and rows > max_rows:
        raise ParameterError(f"duration: the run would be {rows:,.0f} rows (about {_size(need)} in memory); "
                             f"the limit is {int(max_rows):,} rows: change {flags} (or max_rows)",
                             argument="duration")
    if need > memory_limit():
        raise ParameterError(f"duration: the run would be {rows:,.0f} rows, about {_size(need)} in memory, "
                             f"over half this machine's memory ({_size(memory_limit())}): change {flags}",
                             argument="duration")


def _size(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if n < 1000 or unit == "TB":
            return f"{n:.3g} {unit}"
        n /= 1000
    return f"{n:.3g} PB"  # pragma: no cover


def _check_dt(dt: float, duration: float) -> int:
    dt, duration = _number(dt, "dt"), _number(duration, "duration")
    positive("dt", dt, unit="s", argument="dt")
    positive("duration", duration, unit="s", allow_zero=True, argument="duration")
    if 0 < duration < dt:  # round(duration / dt) = 0 steps: the run would not be the one asked
        raise ParameterError(f"duration = {duration:g} s is shorter than one step (dt = {dt:g} s); expected a "
                             "duration of at least dt (or 0 for the initial state alone)", argument="duration")
    rows = duration / dt + 1
    check_run_size(rows)
    return int(round(duration / dt))


def check_batch_args(dt: float, substeps) -> int:
    """simulate_batch's dt and substeps checked as :func:`simulate` checks dt: dt a positive
    finite number [s], substeps an integer >= 1.  Returns substeps as an int."""
    dt = _number(dt, "dt")
    if not (math.isfinite(dt) and dt > 0):
        raise ParameterError(f"dt = {dt} s: must be a positive number", argument="dt")
    if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
        if isinstance(substeps, (float, np.floating)) and float(substeps).is_integer() and substeps >= 1:
            return int(substeps)
        raise ParameterError(f"substeps = {substeps!r}: must be an integer >= 1 (physics steps per command)",
                             argument="substeps")
    return int(substeps)


def _batch_arrays(params, x0, commands, record: bool = True):
    """simulate_batch's params, x0 and commands checked and broadcast to N rigs: each a
    single one or N of them, the commands numbers with at least one per rig, the result
    within memory; every fault a PendulumTwinError naming the argument and the shapes."""
    if isinstance(params, (str, Params)):
        params = params_from(params)
    elif isinstance(params, (list, tuple)):
        if not params:
            raise ParameterError("params: an empty list; expected a Params, a preset name or a list of them "
                                 "(one per rig)", argument="params")
        params = [params_from(q) for q in params]
    elif not isinstance(params, np.ndarray):
        params_from(params)  # the error naming what it is
    p = stack(params)
    try:
        u = np.asarray(commands, dtype=np.float64)
    except (TypeError, ValueError):
        raise ScheduleError(f"commands: {type(commands).__name__} {commands!r:.60}: expected numbers, (n_cmd,) "
                            "or (N, n_cmd) volts", argument="commands") from None
    if u.ndim not in (1, 2) or u.shape[-1] == 0:
        raise ScheduleError(f"commands: shape {u.shape}; expected (n_cmd,) for every rig or (N, n_cmd), "
                            "n_cmd >= 1", argument="commands")
    s0 = as_state(x0)
    if s0.ndim > 2:
        raise ScheduleError(f"x0: shape {s0.shape}; expected ({N_STATE},) or (N, {N_STATE})", argument="x0")
    sizes = {"params": p.shape[0], "commands": u.shape[0] if u.ndim == 2 else 1,
             "x0": s0.shape[0] if s0.ndim == 2 else 1}
    n_rigs = max(sizes.values())
    odd = {k: v for k, v in sizes.items() if v not in (1, n_rigs)}
    if odd or 0 in sizes.values():
        shown = ", ".join(f"{k} {v}" for k, v in sizes.items())
        first = next(iter(odd), "params")
        raise ScheduleError(f"{first}: the batch's sizes disagree ({shown} rigs); expected each 1 or the same N",
                            argument=first)
    need = n_rigs * ((u.shape[-1] + 1) if record else 1) * N_STATE * 8
    if need > memory_limit():
        raise ScheduleError(f"commands: the batch's states would take {_size(need)}, over half this machine's "
                            f"memory ({_size(memory_limit())}); expected fewer rigs or commands, or record=False",
                            argument="commands")
    p = np.ascontiguousarray(np.broadcast_to(p, (n_rigs, p.shape[1])))
    u = np.ascontiguousarray(np.broadcast_to(u, (n_rigs, u.shape[-1])))
    s = np.ascontiguousarray(np.broadcast_to(s0, (n_rigs, N_STATE)))
    return p, s, u, n_rigs


def _raise_nonfinite(t: np.ndarray, states: np.ndarray, k: int) -> None:
    state = ", ".join(f"{n}={v:.6g}" for n, v in zip(STATE_NAMES, states[k]))
    raise SimulationError(f"the run turned non-finite after t = {t[k]:.6g} s (last finite state: {state}); "
                          "a smaller dt or physical parameters usually cure it")


def simulate(params: Params | str, x0=None, inputs: Schedule | np.ndarray | FeedbackLaw | None = None,
             duration: float = 10.0, dt: float = 1e-3, method: str = "rk4",
             control_dt: float | None = None, idle: str | None = None) -> Trajectory:
    """Simulate one rig.

    Parameters
    ----------
    params : the parameter set, or a preset's name (``"rig"``, ``"lab1"``).
    x0 : initial state (N_STATE,) or (4,) ``x, x_dot, theta, theta_dot[, current]``, a
        mapping by name (``{"theta": 3.0}``) or a text ``"theta=3.0"`` (the rest 0);
        default rest.  The cart must be within the end stops (|x| <= track.half_length).
    inputs : a :class:`Schedule` (keys, actions, voltages); an array of commands [V], one
        per physics step; a controller ``f(t, state) -> command`` called every
        ``control_dt``; or None (idle driver throughout).
    duration, dt : length of the run and physics step [s].
    method : ``"rk4"``, ``"euler"`` (semi-implicit, the Lab-1 scheme) or ``"reference"``
        (scipy's adaptive solve_ivp with event handling, for validation).
    control_dt : command period of a controller [s] (a multiple of dt); default dt.
    idle : driver state when no input asks for anything: ``"brake"`` or ``"coast"``;
        default the Schedule's own (brake without one).  Given with a key/action
        Schedule, its pulses are re-queued with this idle between them.

    Returns
    -------
    Trajectory
        ``round(duration / dt) + 1`` rows at ``t = k dt``.

    Raises
    ------
    ParameterError, ScheduleError
        (PendulumTwinError) naming the argument.
    """
    params = params_from(params)
    n = _check_dt(dt, duration)
    named = x0.get("current") if isinstance(x0, Mapping) else \
        parse_state(x0)[STATE_NAMES.index("current")] if isinstance(x0, str) and "current" in x0 else None
    if named is not None:
        check_named_current(float(named) if isinstance(named, (int, float, np.number)) else 0.0, params)
    s0 = as_state(x0)
    if s0.ndim != 1:
        raise ScheduleError(f"x0: initial state has shape {s0.shape}; expected ({N_STATE},) or (4,) for one rig "
                            "(simulate_batch runs many)", argument="x0")
    check_state(s0, params)
    if isinstance(inputs, Schedule) and idle is not None and idle != inputs.idle:
        idle_command(idle)
        pulse_only = len(inputs.times) == 2 * len(inputs.pulses)
        inputs = from_pulses(inputs.pulses, idle) if inputs.pulses and pulse_only else \
            Schedule(list(inputs.times), list(inputs.values), idle, list(inputs.pulses))
    if idle is None:
        idle = inputs.idle if isinstance(inputs, Schedule) else "brake"
    if isinstance(inputs, Schedule):
        from .schedule import check_against
        for note in check_against(inputs, params.drive.supply_voltage, n * dt):
            log.warning(note)
    elif inputs is not None and not callable(inputs):
        _check_command_array(inputs, params, n)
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


def _check_command_array(inputs, params: Params, n: int) -> None:
    """An array of commands: numbers, one per step (+/-inf: a full pulse; nan: coast; a
    value beyond the supply is a full pulse, as the bridge clips it: the engine's documented
    reading of an array, unlike a --voltage schedule's, which is refused)."""
    try:
        u = np.asarray(inputs, dtype=np.float64)
    except (TypeError, ValueError):
        raise ScheduleError(f"inputs: {type(inputs).__name__} {inputs!r:.60}: expected a Schedule, an array of "
                            "commands [V] (one per step), a controller f(t, state) or None",
                            argument="inputs") from None
    if u.shape != (n,):
        raise ScheduleError(f"inputs: command array has shape {u.shape}; expected ({n},), one per step",
                            argument="inputs")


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
                   method: str = "rk4", record: bool = True, num_threads: int | None = None):
    """Simulate N rigs at once in one compiled call (on up to ``num_threads`` threads).

    Parameters
    ----------
    params : a Params, a list of N Params, or an (N, N_PARAMS) array (see ``params.stack``).
    x0 : (N_STATE,) for all rigs, or (N, N_STATE).
    commands : (n_cmd,) for all rigs, or (N, n_cmd): one command [V] per command period.
    dt : physics step [s]; substeps : physics steps per command period.
    record : if True return the states at every command boundary, (N, n_cmd + 1, N_STATE);
        else only the final states (N, N_STATE).
    num_threads : 1..cores, or None for the default of :mod:`pendulum_twin.integrate.parallel`
        (every core; a batch too small to gain runs on the calling thread).  The result
        does not depend on it; outside 1..cores is a ParameterError naming the range.

    Raises
    ------
    SimulationError
        Naming the rig, the time and the state if one turns non-finite.
    """
    substeps = check_batch_args(dt, substeps)
    p, s, u, n_rigs = _batch_arrays(params, x0, commands, record)
    code = _method_code(method)
    if not record:
        s = s.copy()
        batch.advance_batch(p, s, u, int(substeps), dt, code, num_threads)
        bad = np.flatnonzero(~np.all(np.isfinite(s), axis=1))
        if bad.size:
            raise SimulationError(f"rig {bad[0]} of the batch turned non-finite (final state {s[bad[0]]})")
        return s
    out = np.empty((n_rigs, u.shape[1] + 1, N_STATE))
    status = np.empty(n_rigs, dtype=np.int64)
    batch.rollout_batch(p, s, u, int(substeps), dt, code, out, status, num_threads)
    bad = np.flatnonzero(status >= 0)
    if bad.size:
        r = bad[0]
        t = np.arange(u.shape[1] + 1) * dt * substeps
        try:
            _raise_nonfinite(t, out[r], int(status[r]))
        except SimulationError as exc:
            raise SimulationError(f"rig {r} of the batch: {exc}") from None
    return out

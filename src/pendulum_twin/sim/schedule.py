"""Inputs of a run: the rig's key pulses, the Lab's action indices, voltage schedules.

All of them become a :class:`Schedule`, a piecewise-constant motor command ``u(t)`` [V]
(the engine's command values, :mod:`pendulum_twin.device.commands`: ``+/-inf`` full
pulse, ``0`` brake, ``nan`` coast), sampled once per physics step by :meth:`Schedule.commands`.

Signs: "left" is towards -x (the rig's keys a s d f, encoder counts growing), "right"
towards +x (; l k j).  A pulse drives at full supply for its length, then the driver
goes back to idle (brake by default, as the firmware).  A press that arrives while a
pulse is still driving waits until it ends, as the blocking firmware does.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..device.commands import ACTION_PULSES, IDLE, KEY_PULSES, idle_command, pulse_value
from ..errors import ScheduleError
from ..inputs import MAX_SMALL_BYTES, read_text
from ..physics.layout import N_STATE, STATE_NAMES


@dataclass
class Schedule:
    """Piecewise-constant command: ``u = values[j]`` from ``times[j]`` on, ``idle`` before.

    ``pulses`` keeps the (start [s], signed length [ms]) of every pulse, as started.
    """

    times: list[float] = field(default_factory=list)
    values: list[float] = field(default_factory=list)
    idle: str = "brake"
    pulses: list[tuple[float, int]] = field(default_factory=list)

    def value_at(self, t: float) -> float:
        j = int(np.searchsorted(np.asarray(self.times), t, side="right")) - 1
        return idle_command(self.idle) if j < 0 else self.values[j]

    def commands(self, n_steps: int, dt: float, t0: float = 0.0) -> np.ndarray:
        """The command of each physics step, shape (n_steps,).

        Step k covers [t0 + k dt, t0 + (k + 1) dt) and takes the value at its midpoint, so
        a breakpoint on the grid starts exactly at its step whatever the rounding.
        """
        mid = t0 + (np.arange(n_steps) + 0.5) * dt
        u = np.full(n_steps, idle_command(self.idle))
        if self.times:
            j = np.searchsorted(np.asarray(self.times, dtype=float), mid, side="right") - 1
            vals = np.asarray(self.values, dtype=float)
            u = np.where(j >= 0, vals[np.maximum(j, 0)], u)
        return u

    @property
    def end(self) -> float:
        return self.times[-1] if self.times else 0.0


def from_pulses(pulses: list[tuple[float, int]], idle: str = "brake") -> Schedule:
    """Schedule of (press time [s], signed length [ms]) pulses; overlapping presses queue."""
    idle_u = idle_command(idle)
    sched = Schedule(idle=idle)
    busy_until = -math.inf
    for t, ms in sorted(pulses, key=lambda p: p[0]):
        if ms == 0:
            continue
        start = max(t, busy_until)
        end = start + abs(ms) / 1000.0
        sched.times += [start, end]
        sched.values += [pulse_value(ms), idle_u]
        sched.pulses.append((start, ms))
        busy_until = end
    return sched


def check_against(sched: "Schedule", supply_voltage: float, duration: float | None = None,
                  argument: str = "inputs") -> list[str]:
    """A schedule checked against the rig and the run, so that nothing is changed silently.

    A finite voltage beyond the supply (``|V| > drive.supply_voltage``; the bridge cannot
    give it, the engine would clip it) is a ScheduleError naming it.  Returns warnings
    (text) for what the run will not simulate: presses or breakpoints at or after
    ``duration``.
    """
    for t, v in zip(sched.times, sched.values):
        if math.isfinite(v) and abs(v) > supply_voltage:
            raise _bad(argument, f"{v:g} V from t = {t:g} s is beyond the supply: the H-bridge gives at most "
                                 f"+/-{supply_voltage:g} V (drive.supply_voltage); expected |V| <= "
                                 f"{supply_voltage:g} (a full pulse is a key)")
    notes = []
    if duration is not None:
        late = [t for t, _ in sched.pulses if t >= duration] if sched.pulses else \
            [t for t in sched.times if t >= duration]
        if late:
            what = "press(es)" if sched.pulses else "breakpoint(s)"
            notes.append(f"{'--' + argument if argument != 'inputs' else 'the schedule'}: {len(late)} {what} at or after the run's end (t = {duration:g} s), "
                         f"the first at {min(late):g} s: not simulated (a longer duration runs them)")
    return notes


def _bad(argument: str, message: str) -> ScheduleError:
    """A ScheduleError about ``argument`` (the library's name; the CLI shows its flag)."""
    return ScheduleError(f"{argument}: {message}", argument=argument)


def _tokens(text: str, option: str):
    tokens = [tok.strip() for tok in text.split(",")]
    for n, tok in enumerate(tokens, 1):
        if not tok:
            raise _bad(option, f"'{text}': token {n} is empty")
        yield n, tok


def _time(tstr: str, option: str, n: int, tok: str) -> float:
    try:
        t = float(tstr)
    except ValueError:
        raise _bad(option, f"token {n} '{tok}': time '{tstr}' is not a number") from None
    if not math.isfinite(t) or t < 0:
        raise _bad(option, f"token {n} '{tok}': time {t} must be finite and >= 0 s")
    return t


def _text(text, option: str, example: str) -> str:
    """``text`` if it is a str, else a ScheduleError naming the option (None, bytes, a number)."""
    if not isinstance(text, str):
        raise _bad(option, f"{text!r:.60} ({type(text).__name__}): expected a text such as {example!r}")
    return text


def parse_keys(text: str, idle: str = "brake") -> Schedule:
    """``"0.5:a,1.2:l"`` (press times [s] and the rig's keys) -> Schedule.  An empty
    text is refused as ``",,,"`` is (token 1 is empty): no presses is ``Schedule()``."""
    text = _text(text, "keys", "0.5:a,1.2:l")
    pulses = []
    for n, tok in _tokens(text, "keys"):
        tstr, sep, key = tok.rpartition(":")
        if not sep:
            raise _bad("keys", f"token {n} '{tok}': expected TIME:KEY, e.g. 0.5:a")
        if key not in KEY_PULSES:
            raise _bad("keys", f"token {n} '{tok}': unknown key '{key}'; "
                                f"the rig's keys are {' '.join(KEY_PULSES)}")
        pulses.append((_time(tstr, "keys", n, tok), KEY_PULSES[key]))
    return from_pulses(pulses, idle)


def parse_actions(text: str, period: float, idle: str = "brake") -> Schedule:
    """``"0,3,0,7"``: one Lab action index (0-8) at the start of every ``period`` [s]."""
    text = _text(text, "actions", "0,3,0,7")
    if isinstance(period, bool) or not isinstance(period, (int, float, np.integer, np.floating)) \
            or not (math.isfinite(period) and period > 0):
        raise _bad("action_period", f"{period!r}: must be a positive number of seconds")
    pulses = []
    for n, tok in _tokens(text, "actions"):
        try:
            a = int(tok)
        except ValueError:
            a = -1
        if not 0 <= a < len(ACTION_PULSES):
            raise _bad("actions", f"token {n} '{tok}': expected an action index 0-8 "
                                "(0 none, 1-4 left 50/100/150/200 ms, 5-8 right 50/100/150/200 ms)")
        pulses.append(((n - 1) * period, ACTION_PULSES[a]))
    return from_pulses(pulses, idle)


def actions_to_schedule(actions, period: float, idle: str = "brake") -> Schedule:
    """Array form of :func:`parse_actions`."""
    return parse_actions(",".join(str(int(a)) for a in actions), period, idle)


def parse_voltage(text: str, idle: str = "brake") -> Schedule:
    """``"0:6,0.5:0"``: volts from each time [s] on (``brake``/``coast`` allowed as values)."""
    text = _text(text, "voltage", "0:6,0.5:0")
    sched = Schedule(idle=idle)
    last = -math.inf
    for n, tok in _tokens(text, "voltage"):
        tstr, sep, vstr = tok.partition(":")
        if not sep:
            raise _bad("voltage", f"token {n} '{tok}': expected TIME:VOLTS, e.g. 0:6")
        t = _time(tstr, "voltage", n, tok)
        if t <= last:
            raise _bad("voltage", f"token {n} '{tok}': times must increase (previous {last} s)")
        if vstr.strip() in IDLE:
            v = IDLE[vstr.strip()]
        else:
            try:
                v = float(vstr)
            except ValueError:
                raise _bad("voltage", f"token {n} '{tok}': '{vstr}' is not a voltage "
                                    "(a number of volts, 'brake' or 'coast')") from None
            if not math.isfinite(v):
                raise _bad("voltage", f"token {n} '{tok}': voltage must be finite")
        sched.times.append(t)
        sched.values.append(v)
        last = t
    return sched


def load_sequence(path: str | Path, idle: str = "brake", *, with_x0: bool = False):
    """A key sequence file ``{"keys": [[time_s, key], ...], "x0": {...}}`` (``control swingup --out``).

    ``x0`` (optional) is the initial state the sequence was found from, by state name
    (``{"x": 0.0, "theta": 0.0, ...}``, unnamed variables 0).  Returns the
    :class:`Schedule`; with ``with_x0=True`` the pair ``(schedule, x0)``, ``x0`` a state
    vector ``(N_STATE,)`` or None when the file has none.
    """
    path = Path(path)
    # a regular UTF-8 file of at most 1 MiB (not a folder, a device, a pipe, UTF-16 or binary)
    body = read_text(path, "a key sequence file SEQ.json", max_bytes=MAX_SMALL_BYTES, error=ScheduleError)
    try:
        data = json.loads(body)
        keys = data["keys"]
        text = ",".join(f"{float(t)}:{k}" for t, k in keys)
    except (ValueError, KeyError, TypeError, OverflowError, RecursionError) as exc:
        raise ScheduleError(f"{path}: expected {{\"keys\": [[time_s, key], ...]}} "
                            f"({type(exc).__name__}: {exc})") from None
    sched = parse_keys(text, idle) if text else Schedule(idle=idle)
    if not with_x0:
        return sched
    raw = data.get("x0")
    if raw is None:
        return sched, None
    if not isinstance(raw, dict):
        raise ScheduleError(f"{path}: x0 = {raw!r}: expected an object by state name, e.g. "
                            f'{{"x": 0.0, "theta": 0.0}} (names: {", ".join(STATE_NAMES)})')
    x0 = np.zeros(N_STATE)
    for name, value in raw.items():
        if name not in STATE_NAMES:
            raise ScheduleError(f"{path}: x0.{name}: unknown state variable; expected one of {', '.join(STATE_NAMES)}")
        if not _finite_number(value):
            raise ScheduleError(f"{path}: x0.{name} = {value!r:.40}: expected a finite number")
        x0[STATE_NAMES.index(name)] = float(value)
    return sched, x0


def _finite_number(value) -> bool:
    """A JSON number (not a bool) that is finite as a float (a 400-digit integer is not)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        return math.isfinite(float(value))
    except OverflowError:
        return False

"""What the rig can be told to do: keys, the Lab's actions, and typed motor commands.

At the Python level a command is a :class:`Pulse` (full supply for a whole number of
milliseconds, then the idle state), a :class:`Voltage` (a PWM voltage held until the
next sample), :data:`BRAKE` or :data:`COAST` (the two idle states of the H-bridge).
The compiled engine takes one float per physics step instead (MODEL.md, "Motor"):
``+/-inf`` a full-supply pulse towards +/-x, ``0`` brake, ``nan`` coast, any other
number volts.  :func:`kernel_value` is the one place a typed command becomes that float,
and :func:`pulse_value` the one place a signed pulse length does.

Signs: "left" is towards -x (the rig's keys ``a s d f``, encoder counts growing),
"right" towards +x (``; l k j``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ControllerError, ScheduleError

#: The rig's keys -> signed pulse length [ms] (negative: left, towards -x).
KEY_PULSES: dict[str, int] = {"a": -200, "s": -150, "d": -100, "f": -50,
                              ";": 200, "l": 150, "k": 100, "j": 50}
#: The pulse lengths [ms] the keys give (each towards either side).
KEY_LENGTHS: tuple[int, ...] = (50, 100, 150, 200)
#: The Lab's action indices -> signed pulse length [ms] (0: no action).
ACTION_PULSES: tuple[int, ...] = (0, -50, -100, -150, -200, 50, 100, 150, 200)
#: Lab-1 ``action_map`` (direction, duration ms) for each action index.
ACTION_MAP = [("left", 0), ("left", 50), ("left", 100), ("left", 150), ("left", 200),
              ("right", 50), ("right", 100), ("right", 150), ("right", 200)]
#: The H-bridge's idle states -> the engine's command value (0 brake, nan coast).
IDLE = {"brake": 0.0, "coast": math.nan}


def idle_command(idle: str) -> float:
    """The engine's command value of an idle state ("brake" 0.0, "coast" nan)."""
    try:
        return IDLE[idle]
    except KeyError:
        raise ScheduleError(f"idle mode '{idle}' is not one of {', '.join(IDLE)}") from None


def key_for_pulse(ms: int) -> str:
    """The key of a signed pulse length (inverse of KEY_PULSES)."""
    for k, v in KEY_PULSES.items():
        if v == ms:
            return k
    raise ScheduleError(f"no key sends a pulse of {ms} ms; keys send {sorted(KEY_PULSES.values())}")


def pulse_value(ms):
    """The engine's command value while a signed pulse of ``ms`` drives: +/-inf (an array
    of lengths gives an array; the environments' kernels compile this same function)."""
    return np.copysign(np.inf, ms)


def duty_value(permille: int, supply: float) -> float:
    """The engine's command value of the H-bridge driving at a signed duty [permille]
    (the ``ours`` firmware's PWM): full duty is a full-supply pulse (+/-inf, as
    :func:`pulse_value`), any other the mean voltage ``permille / 1000 * supply`` [V]."""
    if abs(permille) >= 1000:
        return float(pulse_value(permille))
    return permille * 1e-3 * float(supply)


@dataclass(frozen=True)
class Pulse:
    """Drive at the full supply for ``abs(ms)`` milliseconds, towards +x if ms > 0, then
    idle (brake).  The course firmwares take no sample while they drive."""

    ms: int

    def __post_init__(self):
        if isinstance(self.ms, bool) or not isinstance(self.ms, (int, np.integer)):
            raise ControllerError(f"Pulse(ms={self.ms!r}): expected a whole number of milliseconds")

    @property
    def seconds(self) -> float:
        """The pulse's length [s]."""
        return abs(int(self.ms)) * 1e-3


@dataclass(frozen=True)
class Voltage:
    """Hold ``volts`` [V] (clipped to the supply; 0 is braking) until the next sample."""

    volts: float

    def __post_init__(self):
        if not (isinstance(self.volts, (int, float, np.floating)) and math.isfinite(self.volts)):
            raise ControllerError(f"Voltage(volts={self.volts!r}): expected a finite number of volts "
                                  "(coasting is not a command: use COAST, or return None to leave the driver idle)")


@dataclass(frozen=True)
class Idle:
    """One of the H-bridge's idle states: ``"brake"`` (terminals shorted) or ``"coast"``
    (terminals open).  Use the constants :data:`BRAKE` and :data:`COAST`."""

    mode: str

    def __post_init__(self):
        idle_command(self.mode)


BRAKE = Idle("brake")
COAST = Idle("coast")

#: A motor command at the Python level (None: leave the driver in its idle state).
Command = Pulse | Voltage | Idle | None


def kernel_value(command: Command, idle: str = "brake") -> float:
    """The engine's command float for a typed command (None: the ``idle`` state)."""
    if command is None:
        return idle_command(idle)
    if isinstance(command, Pulse):
        return pulse_value(command.ms)
    if isinstance(command, Voltage):
        return float(command.volts)
    if isinstance(command, Idle):
        return idle_command(command.mode)
    raise ControllerError(f"{command!r}: expected a Pulse, a Voltage, BRAKE, COAST or None")


def from_kernel(u: float) -> Command:
    """The typed command of an engine command float (+/-inf a pulse of unknown length is
    not representable: it raises)."""
    if math.isnan(u):
        return COAST
    if math.isinf(u):
        raise ScheduleError(f"command {u}: a full-supply drive has no length on its own; it is a Pulse(ms)")
    return BRAKE if u == 0.0 else Voltage(float(u))


@dataclass(frozen=True)
class Observation:
    """One sample as the rig gives it.

    t : board time of the sample [s] from the run's start.
    encoder : encoder count (grows towards -x).
    accel_x, accel_z : accelerometer counts (tangential, along the rod), 12-bit.
    last_command : the command sent at the previous sample (None before the first).
    state : the true state (N_STATE,) in the twin; None on the real rig.
    """

    t: float
    encoder: float
    accel_x: float
    accel_z: float
    last_command: Command = None
    state: np.ndarray | None = None

"""The Controller protocol: what a controller sees at each sample, and what it may send.

A controller drives the rig the way the rig lets itself be driven: at each sample of
the ESP32 (every 25 ms, none during a pulse) it is given an :class:`Observation` (the
encoder and accelerometer counts with their time, the command in effect) and answers a
command (:mod:`pendulum_twin.device.commands`): a :class:`Pulse` (a sign and a length, as
the firmware takes them), a :class:`Voltage` (a PWM voltage held until the next sample,
for a twin or a rig with a PWM firmware), ``BRAKE`` or ``COAST`` (an idle state of the
bridge until the next sample) or ``None`` (nothing: the driver stays in the run's idle).  The same object runs in the
twin (:func:`run`) and, through the serial link, on the rig, so both are driven by
identical code.  ``reset()`` starts a new run.

A controller that wants the true state (a design study in the twin) reads
``obs.state``, which is None on the real rig; :class:`StateFeedback` wraps the older
``f(t, state) -> volts`` controllers that way.

Errors: a controller that raises, or returns anything but one of these,
stops the run with a :class:`~pendulum_twin.errors.ControllerError` naming the sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Protocol, runtime_checkable

import numpy as np

from ..checks import positive
from ..device.clock import SAMPLE_PERIOD
from ..device.commands import (
    KEY_LENGTHS,
    Command,
    Observation,
    Pulse,
    Voltage,
    idle_command,
    kernel_value,
)
from ..device.plant import Plant
from ..errors import ControllerError, ParameterError, SimulationError
from ..physics.layout import N_STATE
from ..physics.params import Params
from ..sim.rollout import as_state
from ..sim.trajectory import Trajectory
from .loop import ClosedLoop, check_controller, controller_name

__all__ = ["ACTUATIONS", "MILLIS_MAX_MS", "Actuation", "Controller", "StateFeedback",
           "TwinDevice", "run"]

#: The longest pulse a controller may ask of the ``millis`` firmware [ms]: the cart
#: crosses half the track in about 250 ms at full supply.
MILLIS_MAX_MS = 200
#: The firmwares a pulse controller can drive; "twin": :func:`run`'s idealised firmware
#: (any length, driven at the sample that asks for it).
ACTUATIONS = ("letters", "millis", "twin")


@dataclass(frozen=True)
class Actuation:
    """What the firmware makes of a pulse command: the lengths it can drive, and when.

    firmware : "letters" (the eight keys: 50-200 ms), "millis" (any whole ms, sent as
        text, read one byte per 25 ms loop) or "twin" (:func:`run`: any length at once).
    lengths : the pulse lengths [ms] a controller may choose (default: all it can give,
        for millis a ladder from 5 to 200 ms).
    latency : the link's delay from a command's write to its arrival at the board [s].

    A length the firmware cannot give is a ControllerError naming the lengths it can.
    """

    firmware: str = "letters"
    lengths: tuple[int, ...] = ()
    latency: float = 0.0

    def __post_init__(self):
        if self.firmware not in ACTUATIONS:
            raise ParameterError(f"firmware {self.firmware!r}: expected one of {', '.join(ACTUATIONS)}",
                                 argument="firmware")
        if not (math.isfinite(self.latency) and 0 <= self.latency <= 1.0):
            raise ParameterError(f"latency = {self.latency!r} s: expected a number in [0, 1]", argument="latency")
        if not self.lengths:
            default = KEY_LENGTHS if self.firmware == "letters" else \
                (5, 10, 15, 20, 25, 30, 40, 50, 60, 80, 100, 130, 160, 200)
            object.__setattr__(self, "lengths", default)
        for ms in self.lengths:
            if not self.can_give(ms):
                can = (", ".join(map(str, KEY_LENGTHS)) if self.firmware == "letters"
                       else f"1 to {MILLIS_MAX_MS}")
                raise ControllerError(f"a {ms} ms pulse: the {self.firmware} firmware gives pulses of {can} ms")
        object.__setattr__(self, "lengths", tuple(sorted(int(ms) for ms in self.lengths)))

    def can_give(self, ms: int) -> bool:
        """Whether the firmware drives a pulse of ``|ms|`` milliseconds."""
        ms = abs(int(ms))
        if self.firmware == "letters":
            return ms in KEY_LENGTHS
        return 1 <= ms <= (MILLIS_MAX_MS if self.firmware == "millis" else 1000)

    def start_delay(self, ms: int) -> float:
        """Expected time [s] from the sample a command answers to its pulse's start.

        letters: the board drives a key as it arrives (the latency); millis: the first
        25 ms loop after the arrival reads the first of the command's characters, one a
        loop, and the loop after the last drives; twin: 0.
        """
        if self.firmware == "twin":
            return 0.0
        if self.firmware == "letters":
            return self.latency
        loops = max(1, math.ceil(self.latency / SAMPLE_PERIOD - 1e-9))
        return SAMPLE_PERIOD * loops + self.reading_delay(ms)

    def reading_delay(self, ms: int) -> float:
        """The part of :meth:`start_delay` [s] that is the firmware's reading of the
        command (millis: a 25 ms loop per character), not the link's."""
        return SAMPLE_PERIOD * len(str(int(ms))) if self.firmware == "millis" else 0.0




@runtime_checkable
class Controller(Protocol):
    """Anything with ``reset()`` and ``__call__(obs: Observation) -> Command``."""

    def reset(self) -> None: ...

    def __call__(self, obs: Observation) -> Command: ...


class StateFeedback:
    """A ``f(t [s], state (N_STATE,)) -> volts`` controller as a :class:`Controller`
    (reads the true state, so it runs in the twin only)."""

    def __init__(self, law: Callable[[float, np.ndarray], float], name: str | None = None):
        self.law = law
        self.name = name or type(law).__name__

    def reset(self) -> None:
        reset = getattr(self.law, "reset", None)
        if callable(reset):
            reset()

    def __call__(self, obs: Observation) -> Command:
        if obs.state is None:
            raise ControllerError(f"{self.name} needs the true state, which the real rig does not give")
        return Voltage(float(self.law(obs.t, obs.state)))


def run(controller: Controller, params: Params, x0=None, duration: float = 10.0, dt: float = 1e-3,
        sample_period: float = SAMPLE_PERIOD, idle: str = "brake", noise_seed: int | None = None,
        max_pulse_ms: int = 1000) -> Trajectory:
    """Drive the twin with a controller as the firmware would: sample, decide, act.

    At each sample the controller gets the encoder and accelerometer counts of the
    measurement model (:mod:`pendulum_twin.physics.sensors`; noise when ``noise_seed`` is
    given; the accelerometer shows the state ``sensors.accel_delay`` before) and the true
    state.  A :class:`Pulse` drives for its length from the sample
    that asked for it, and the next sample is taken as it ends (both firmwares block
    while they drive and sample at once after; pulses are whole multiples of ``dt``,
    1 ms): the idealised firmware ``Actuation("twin")`` of a controller, no latency and
    any length; :func:`pendulum_twin.rig.closed_loop.run_in_process` runs the real
    firmwares.  A :class:`Voltage` is held for one sample period; None leaves the driver
    ``idle`` for one sample period.  The loop is :class:`~pendulum_twin.control.loop.ClosedLoop`
    (the per-sample checks) on a :class:`TwinDevice`.

    Parameters: params, x0 (N_STATE,) or (4,), duration [s], dt physics step [s],
    sample_period [s], idle "brake" or "coast", noise_seed, max_pulse_ms (longer pulses
    are refused: a ControllerError).
    Returns a :class:`~pendulum_twin.sim.trajectory.Trajectory` on the grid ``k dt``.
    """
    positive("dt", dt, unit="s")
    per_sample = int(round(sample_period / dt))
    if per_sample < 1 or abs(per_sample * dt - sample_period) > 1e-9:
        raise ParameterError(f"sample_period = {sample_period!r} s: expected a positive multiple of dt = {dt} s")
    n = int(round(duration / dt))
    check_controller(controller)
    device = TwinDevice(params, x0, n, dt, per_sample, idle, noise_seed, max_pulse_ms,
                        name=controller_name(controller))
    ClosedLoop(controller, device).run()
    return device.trajectory()


class TwinDevice:
    """The twin as a device of :class:`~pendulum_twin.control.loop.ClosedLoop`: :func:`run`'s
    idealised firmware on a :class:`~pendulum_twin.device.plant.Plant` and the ``dt`` grid.

    ``read()`` is the sample at step ``k`` (the counts of the measurement model, noise
    from ``noise_seed``, the accelerometer ``sensors.accel_delay`` late; the true state);
    ``act(command)`` drives it: a Pulse for its length (the next sample as it ends), a
    Voltage or idle for ``per_sample`` steps.  ``refuse``: pulses longer than
    ``max_pulse_ms``.  :meth:`trajectory` is the run so far on the grid ``k dt``.
    """

    def __init__(self, params: Params, x0, n: int, dt: float, per_sample: int, idle: str = "brake",
                 noise_seed: int | None = None, max_pulse_ms: int = 1000, name: str = "the controller"):
        self.params, self.n, self.dt, self.per_sample = params, n, dt, per_sample
        self.max_pulse_ms, self.name = max_pulse_ms, name
        self.plant = Plant(params, as_state(x0), dt, name="the run")
        self.rng = np.random.default_rng(noise_seed) if noise_seed is not None else None
        self.idle_u = idle_command(idle)
        self.delay = int(round(params.sensors.accel_delay / dt))
        self.states = np.empty((n + 1, N_STATE))
        self.states[0] = self.plant.state
        self.u = np.full(n, self.idle_u)
        self.last: Command = None
        self.k = 0

    def read(self) -> Observation | None:
        k = self.k
        if k >= self.n:
            return None
        s, u = self.states[k], self.u
        # the accelerometer shows the state accel_delay before the sample (MODEL.md)
        kd = max(0, k - self.delay)
        shown, u_shown = (self.states[kd], u[kd]) if kd < k else (s, u[k - 1] if k else self.idle_u)
        nx, nz = (self.rng.standard_normal(2) if self.rng is not None else (0.0, 0.0))
        ax, az, enc = self.plant.read(shown, u_shown, nx, nz)
        return Observation(k * self.dt, enc, ax, az, self.last, s.copy())

    def refuse(self, command: Command) -> str | None:
        if isinstance(command, Pulse) and abs(command.ms) > self.max_pulse_ms:
            return f"the longest allowed is {self.max_pulse_ms} ms"
        return None

    def act(self, command: Command) -> Command:
        k, n = self.k, self.n
        if isinstance(command, Pulse):
            # drive, then sample at once, as both firmwares do (no sample while it drives)
            m = min(max(1, int(round(command.seconds / self.dt))), n - k)
        else:
            m = min(self.per_sample, n - k)
        if command is not None:
            self.u[k:k + m] = kernel_value(command)
        self.last = command
        try:
            self.plant.advance(self.u[k:k + m], self.states[k:k + m + 1])
        except SimulationError as exc:
            raise ControllerError(f"{self.name}: {exc}") from None
        self.k = k + m
        return command

    def trajectory(self) -> Trajectory:
        n, u = self.n, self.u
        t = np.arange(n + 1) * self.dt
        return Trajectory(t, self.states, np.append(u, u[-1] if n else self.idle_u), self.params)

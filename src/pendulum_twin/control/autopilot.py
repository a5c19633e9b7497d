"""A controller at the wheel of the interactive twin (``play``'s key ``g``).

:class:`Autopilot` drives a :class:`~pendulum_twin.sim.live.LiveTwin` with a
:class:`~pendulum_twin.control.base.Controller` the way the letters firmware would: it
samples the twin every 25 ms (at once after a pulse, none during one) through the
measurement model (the accelerometer shows the state ``sensors.accel_delay`` before), hands the controller the encoder and accelerometer counts, and
presses the pulse it answers as a key press.  The twin advances in blocks that end at the
samples, so a pulse starts exactly at the sample that asked for it (no latency: the
twin's firmware).  The student's own presses still go through: the controller has to
live with them.  The sample -> decide -> act is the one loop of every controller
(:class:`~pendulum_twin.control.loop.ClosedLoop`); the twin is its :class:`LiveTwinDevice`.
"""

from __future__ import annotations

import math

import numpy as np

from ..device.clock import SAMPLE_PERIOD
from ..device.commands import KEY_LENGTHS, Command, Observation, Pulse
from ..device.plant import accelerometer_counts_of
from ..physics import sensors
from ..physics.layout import S_X
from .loop import ClosedLoop


class LiveTwinDevice:
    """The real-time twin as a device of :class:`~pendulum_twin.control.loop.ClosedLoop`,
    with the letters firmware's keys.

    ``read()`` is the sample due now (:attr:`next`; the accelerometer shows the state
    ``sensors.accel_delay`` before, kept in :attr:`shown` by the pacing of
    :class:`Autopilot`); ``act(command)`` presses a pulse as a key press (the next sample
    at once after it, none during it); ``refuse``: anything but a pulse of a key's length.
    """

    name = "the live twin"

    def __init__(self, twin, sample_period: float = SAMPLE_PERIOD):
        self.twin, self.T = twin, sample_period
        self.sa = sensors.sensor_array(twin.params)
        # the accelerometer shows the state accel_delay before the sample (MODEL.md)
        self.delay = int(round(twin.params.sensors.accel_delay / twin.dt))
        self.restart()

    def restart(self) -> None:
        """Samples from the twin's time now."""
        self.t0 = self.next = self.twin.t
        self.last: Command = None
        self.shown = None  # (state, command) the next sample's accelerometer shows
        self.pulses: list[tuple[float, int]] = []

    def read(self) -> Observation:
        twin = self.twin
        t = twin.t
        s, u = self.shown if self.shown is not None else (twin.state, twin.command_now())
        self.shown = None
        ax, az = accelerometer_counts_of(s, u, twin.p, self.sa)
        self._t = t
        return Observation(t - self.t0, float(sensors.encoder_reading(twin.state[S_X], self.sa)), ax, az,
                           self.last, np.array(twin.state))

    def refuse(self, command: Command) -> str | None:
        if not isinstance(command, Pulse):
            return "the live twin takes pulses only (the letters firmware's keys)"
        if command.ms and abs(command.ms) not in KEY_LENGTHS:
            return f"the letters firmware gives pulses of {', '.join(map(str, KEY_LENGTHS))} ms"
        return None

    def act(self, command: Command) -> Command:
        twin, t = self.twin, self._t
        self.last = command
        self.next = t + self.T
        if isinstance(command, Pulse) and command.ms:
            press = twin.press(command.ms)
            self.pulses.append((t, command.ms))
            self.next = max(self.next if abs(command.ms) * 1e-3 < self.T else -math.inf,
                            press.start + abs(command.ms) * 1e-3)
            return command
        return None


class Autopilot:
    """Drive ``twin`` with ``controller`` (its samples start at the twin's time now):
    :class:`~pendulum_twin.control.loop.ClosedLoop` on a :class:`LiveTwinDevice`, paced by
    the blocks of :meth:`advance`.  A ControllerError (named by the loop) is raised from
    :meth:`advance`; the loop then acts no more and the twin runs on.

    Attributes: ``pulses`` (list of (twin time [s], signed ms) pressed), ``loop``.
    """

    def __init__(self, twin, controller, sample_period: float = SAMPLE_PERIOD):
        self.twin, self.controller, self.T = twin, controller, sample_period
        self.device = LiveTwinDevice(twin, sample_period)
        self.name = self.device.name
        self.reset()

    @property
    def pulses(self) -> list[tuple[float, int]]:
        return self.device.pulses

    def reset(self) -> None:
        """A new run from the twin's present state."""
        self.device.restart()
        self.loop = ClosedLoop(self.controller, self.device)
        self.name = self.loop.name

    def advance(self, n_steps: int) -> list:
        """Advance the twin ``n_steps`` physics steps, sampling and acting on the way;
        the blocks of :meth:`LiveTwin.advance <pendulum_twin.sim.live.LiveTwin.advance>`."""
        twin, dev, blocks, d = self.twin, self.device, [], self.device.delay
        while n_steps > 0:
            if not self.loop.active:
                blocks.append(twin.advance(n_steps))
                break
            due = int(round((dev.next - twin.t) / twin.dt))
            if due <= 0:
                self.loop.step(dev.read())
                continue
            if dev.shown is None and due <= d:
                dev.shown = (twin.state.copy(), twin.command_now())
            m = min(n_steps, due - d if dev.shown is None else due)
            blocks.append(twin.advance(m))
            n_steps -= m
        return blocks

"""A controller at the wheel of the interactive twin (``play``'s key ``g``).

:class:`Autopilot` drives a :class:`~pendulum_twin.sim.live.LiveTwin` with a
:class:`~pendulum_twin.control.base.Controller` the way the letters firmware would: it
samples the twin every 25 ms (at once after a pulse, none during one) through the
measurement model (the accelerometer shows the state ``sensors.accel_delay`` before), hands the controller the encoder and accelerometer counts, and
presses the pulse it answers as a key press.  The twin advances in blocks that end at the
samples, so a pulse starts exactly at the sample that asked for it (no latency: the
twin's firmware).  The student's own presses still go through: the controller has to
live with them.
"""

from __future__ import annotations

import math

import numpy as np

from ..device.clock import SAMPLE_PERIOD
from ..device.commands import Pulse
from ..device.plant import accelerometer_counts_of
from ..physics import sensors
from .base import Observation, check_command


class Autopilot:
    """Drive ``twin`` with ``controller`` (its samples start at the twin's time now).

    Attributes: ``pulses`` (list of (twin time [s], signed ms) pressed).
    """

    def __init__(self, twin, controller, sample_period: float = SAMPLE_PERIOD):
        self.twin, self.controller, self.T = twin, controller, sample_period
        self.name = getattr(controller, "name", type(controller).__name__)
        self._sa = sensors.sensor_array(twin.params)
        # the accelerometer shows the state accel_delay before the sample (MODEL.md)
        self._delay = int(round(twin.params.sensors.accel_delay / twin.dt))
        self.reset()

    def reset(self) -> None:
        """A new run from the twin's present state."""
        self.controller.reset()
        self._t0 = self._next = self.twin.t
        self._last = None
        self._shown = None  # (state, command) the next sample's accelerometer shows
        self.pulses: list[tuple[float, int]] = []

    def advance(self, n_steps: int) -> list:
        """Advance the twin ``n_steps`` physics steps, sampling and acting on the way;
        the blocks of :meth:`LiveTwin.advance <pendulum_twin.sim.live.LiveTwin.advance>`."""
        twin, blocks, d = self.twin, [], self._delay
        while n_steps > 0:
            due = int(round((self._next - twin.t) / twin.dt))
            if due <= 0:
                self._sample()
                continue
            if self._shown is None and due <= d:
                self._shown = (twin.state.copy(), twin.command_now())
            m = min(n_steps, due - d if self._shown is None else due)
            blocks.append(twin.advance(m))
            n_steps -= m
        return blocks

    def _sample(self) -> None:
        twin, p = self.twin, self.twin.p
        t = twin.t
        s, u = self._shown if self._shown is not None else (twin.state, twin.command_now())
        self._shown = None
        ax, az = accelerometer_counts_of(s, u, p, self._sa)
        obs = Observation(t - self._t0, float(sensors.encoder_reading(twin.state[0], self._sa)), ax, az,
                          self._last, np.array(twin.state))
        command = check_command(self.controller(obs), obs.t, self.name)
        self._last = command
        self._next = t + self.T
        if isinstance(command, Pulse) and command.ms:
            press = twin.press(command.ms)
            self.pulses.append((t, command.ms))
            self._next = max(self._next if abs(command.ms) * 1e-3 < self.T else -math.inf,
                             press.start + abs(command.ms) * 1e-3)

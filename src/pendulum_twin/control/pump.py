"""Energy pumping with the firmware's pulses, from the rig's readings alone.

The worked example of a controller on the :class:`~pendulum_twin.control.base.Controller`
protocol (docs/architecture.md): it sees only what the rig gives (accelerometer and
encoder counts with their time) and answers a :class:`~pendulum_twin.device.commands.Pulse`
or nothing, so the same object runs in the twin (:func:`~pendulum_twin.control.base.run`)
and on the rig.

The law: the cart's acceleration a puts the torque ``-m l cos(theta) a`` on the rod, so
the rod's swing energy changes at ``-m l cos(theta) theta_dot a``.  A pulse accelerates
the cart first, so a pulse towards ``-sign(cos(theta) theta_dot)`` adds energy; pulses
stop when the swing energy reaches that of the target amplitude, and none is sent that
would push the cart further out beyond ``x_limit``.  While the cart brakes after a pulse
(several g for some 60 ms) the accelerometer's angle is off by tenths of a radian, so the
samples within ``quiet`` [s] of a pulse are not used.
"""

from __future__ import annotations

import math

from ..device.commands import Command, Observation, Pulse
from ..errors import ParameterError
from ..physics import sensors
from ..physics.conventions import wrap_angle
from ..physics.dynamics import swing_energy
from ..physics.params import Params


class EnergyPump:
    """Pump the swing to ``amplitude`` [rad] with pulses of ``pulse_ms`` [ms].

    gate : |cos(theta) theta_dot| [rad/s] below which no pulse is sent (near the swing's
        turning points the sign of the pumping direction is not known well enough).
    x_limit : no pulse that pushes the cart further out once |x| exceeds it [m]
        (default: half the track's half length).
    quiet : time after a pulse's start [s] whose samples are not read (the braking cart
        biases the accelerometer's angle).
    """

    name = "energy-pump"

    def __init__(self, params: Params, amplitude: float = math.radians(60), pulse_ms: int = 100,
                 gate: float = 0.2, x_limit: float | None = None, quiet: float = 0.1):
        if not 0 < amplitude <= math.pi:
            raise ParameterError(f"amplitude = {amplitude!r} rad: expected a number in (0, pi]")
        if not (isinstance(pulse_ms, int) and 0 < pulse_ms <= 1000):
            raise ParameterError(f"pulse_ms = {pulse_ms!r}: expected whole milliseconds in 1..1000")
        self.params = params
        self.target = float(swing_energy(amplitude, 0.0, params))
        self.pulse_ms, self.gate, self.quiet = pulse_ms, gate, quiet
        self.x_limit = 0.5 * params.track.half_length if x_limit is None else x_limit
        self._sa = sensors.sensor_array(params)
        self.reset()

    def reset(self) -> None:
        self._prev: tuple[float, float] | None = None
        self._encoder0: float | None = None
        self._last_pulse = -float("inf")

    def __call__(self, obs: Observation) -> Command:
        if obs.t < self._last_pulse + self.quiet:
            self._prev = None
            return None
        theta = sensors.reading_angle(obs.accel_x, obs.accel_z, self._sa)
        if self._encoder0 is None:
            self._encoder0 = obs.encoder
        x = -(obs.encoder - self._encoder0) * self.params.sensors.encoder_metres_per_count
        prev, self._prev = self._prev, (obs.t, theta)
        if prev is None or obs.t <= prev[0]:
            return None
        theta_dot = wrap_angle(theta - prev[1]) / (obs.t - prev[0])
        if swing_energy(theta, theta_dot, self.params) >= self.target:
            return None
        c = math.cos(theta) * theta_dot
        if abs(c) < self.gate:
            return None
        sign = -1 if c > 0 else 1
        if sign * x > self.x_limit:
            return None
        self._last_pulse = obs.t
        return Pulse(sign * self.pulse_ms)

"""Shadow mode: the twin runs alongside the rig with the same commands.

The twin runs on the rig's clock, not the PC's: it is advanced from one received sample
to the next by the time between them (``micros`` for the letters firmware, the PC's
receive time for the millis firmware, which sends no time stamp).  A command sent to the
rig is queued; the firmware drives a pulse and then samples at once, so the first gap in
the stream that can hold the queued pulse is where it ran, and it ended at the sample
that closes the gap.  The twin brakes for the rest of that gap and drives the pulse
into that sample: the twin's pulse and the rig's are then aligned to the physics step.
The ``ours`` firmware samples during its pulses and says in each sample which command is
in force and since when: the twin runs exactly that (:meth:`ShadowTwin._follow_echo`),
no gap needed.

The comparison (:class:`Comparison`, one per sample) is made both ways MODEL.md allows:

* the measurement model: the counts the twin's state would read (no noise) against the
  counts received -- valid during motion;
* the rest angle: ``atan2`` of the raw axes against the twin's angle -- the true angle
  only when the rod is at rest, so :meth:`ShadowTwin.summary` reports it on the samples
  where the twin is at rest;
* the cart position: the encoder against the twin's ``x``.

``track=True`` (``live --track``) keeps the twin on the measurements with the
calibration's estimator, :class:`~pendulum_twin.estimate.kalman.OnlineEKF`: the twin's
state is the filter's, predicted from sample to sample through the same commands by the
same compiled code as the batch EKF/RTS, and updated with each sample's encoder position
and accelerometer angle (through the measurement model).  The comparison is made before
the update: it is the twin's forecast of the sample, 25 ms (a gap: a pulse) ahead.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from ..device.clock import MICROS_WRAP, time_step
from ..device.commands import IDLE, duty_value, pulse_value
from ..device.ours import COAST, DRIVE, FULL_DUTY
from ..device.plant import Plant
from ..device.wire import Sample, echo_drive
from ..errors import SimulationError
from ..estimate.kalman import OnlineEKF
from ..physics import dynamics, layout, sensors
from ..physics.conventions import wrap_angle
from ..physics.dynamics import swing_energy
from ..physics.params import Params
from ..physics.sensors import accelerometer_counts

#: A queued pulse is placed in the first gap at least this much shorter than expected [ms].
GAP_TOLERANCE_MS = 5.0
#: The twin is "at rest" (atan2 is then the angle) below this swing amplitude [rad] ...
REST_AMPLITUDE = math.radians(0.5)
#: ... and this cart speed [m/s].
REST_SPEED = 0.002
#: A queued pulse that found no gap within this long after it was sent is dropped [s].
PULSE_EXPIRY = 1.0

log = logging.getLogger(__name__)


def measured_angle(sample: Sample, params: Params) -> float:
    """``atan2`` of the calibrated tangential and along-rod axes [rad]
    (:func:`pendulum_twin.physics.sensors.reading_angle`).

    The true angle only when the rod is at rest (MODEL.md, Sensors).
    """
    return sensors.reading_angle(float(sample.ax), float(sample.az), sensors.sensor_array(params))


def measured_position(sample: Sample, params: Params, encoder_zero: float = 0.0) -> float:
    """Cart position from the encoder [m] (counts grow towards -x)."""
    return -(sample.encoder - encoder_zero) * params.sensors.encoder_metres_per_count



@dataclass
class Comparison:
    """Rig against twin at one sample (SI units; counts for the accelerometer)."""

    t: float  # rig time since the first sample [s]
    x_rig: float
    x_twin: float
    angle_rig: float  # atan2 of the raw axes (the true angle only at rest)
    theta_twin: float
    ax_rig: int
    az_rig: int
    ax_twin: float
    az_twin: float
    twin_at_rest: bool
    pulses: tuple  # signed ms of the pulses placed in the gap that ends here

    @property
    def dx(self) -> float:
        return self.x_rig - self.x_twin

    @property
    def dangle(self) -> float:
        return wrap_angle(self.angle_rig - self.theta_twin)

    @property
    def theta_twin_wrapped(self) -> float:
        """The twin's angle in the rig's atan2 convention, [-pi, pi) [rad]: what a display
        shows beside ``angle_rig`` (the state's own is unwrapped: -361.6 deg shows as -1.6)."""
        return wrap_angle(self.theta_twin)


class ShadowTwin:
    """The twin, fed the rig's commands and clocked by the rig's samples.

    Parameters
    ----------
    params : Params
        The twin's parameters.
    track : bool
        Keep the twin on the measurements with an
        :class:`~pendulum_twin.estimate.kalman.OnlineEKF` (``live --track``; it needs
        ``motor.inductance = 0``); False: open loop.
    steps_per_ms : int
        Physics steps (RK4) per millisecond.
    """

    def __init__(self, params: Params, track: bool = False, steps_per_ms: int = 1):
        self.params = params
        self.tracker = OnlineEKF(params) if track else None
        self.steps_per_ms = steps_per_ms
        self.plant = Plant(params, dt=1e-3 / steps_per_ms, name="the shadow twin")
        self._p = self.plant.p
        self.s = self.plant.state  # the twin's state, advanced in place by the plant
        self._u = np.empty(1)
        self._out = np.empty((2, layout.N_STATE))
        self._outputs = np.empty((1, 6))
        self.pending: deque[tuple[float, int]] = deque()  # (pc time sent [s], signed ms)
        self.placed: list[tuple[float, int]] = []  # (rig time of the pulse start [s], ms)
        self.expired: list[tuple[float, int]] = []
        self.history: list[Comparison] = []
        self.started = False
        self._t_us = 0.0  # rig time of the last sample [us], unwrapped
        self._t0_us = 0.0
        self._twin_ms = 0  # the twin's time on its 1 ms grid (queued commands included)
        self._segments: list[tuple[int, float]] = []  # (ms, command [V]) not yet run
        self._last_micros = None
        self._last_pc = 0.0
        self._encoder_zero = 0.0
        self._echo = None  # ours: (command, its start [us, the twin's clock], seq) at the last sample
        self._u_now = 0.0  # the bridge's command at the last sample (ours; the others brake there)

    def warm_up(self) -> None:
        """Load (or compile) the engine's machine code before the first sample arrives,
        so that the first samples are not held up (and a stall not taken for a pulse)."""
        s = self.s.copy()
        self.plant.warm_up()
        self._predicted_counts()
        if self.tracker is not None:
            self.tracker.start(s)
            self.tracker.predict(np.zeros(2), 1e-3)
            self.tracker.update(0.0, 0.0)

    # -- inputs ---------------------------------------------------------------------------
    def command(self, ms: int, pc_time: float) -> None:
        """A pulse of ``ms`` (signed) was sent to the rig at PC time ``pc_time`` [s]."""
        self.pending.append((pc_time, int(ms)))

    def rig_reset(self) -> None:
        """The board rebooted: its clock and encoder restart; the twin keeps its state."""
        self._last_micros = None
        self._encoder_zero = None  # re-anchored at the next sample

    # -- physics ----------------------------------------------------------------------
    def _advance(self, ms: int, u: float) -> None:
        """Queue ``ms`` milliseconds of command u [V] (run by :meth:`_run`)."""
        if ms <= 0:
            return
        self._segments.append((ms, u))
        self._twin_ms += ms

    def _run(self) -> None:
        """Advance the twin through the queued commands: open loop, or the tracker's
        prediction (state and covariance) over the same steps."""
        segs, self._segments = self._segments, []
        if not segs:
            return
        n = self.steps_per_ms
        if self.tracker is not None:
            self.tracker.predict(np.repeat([u for _, u in segs], [ms * n for ms, _ in segs]), 1e-3 / n)
            self._take_estimate(segs[-1][1])
            return
        for ms, u in segs:
            self._u[0] = u
            try:
                self.plant.advance(self._u, self._out, substeps=ms * n)
            except SimulationError as exc:  # the twin stays where it was; the rig goes on
                log.warning("%s", exc)

    def _take_estimate(self, u: float) -> None:
        """The twin's state from the tracker's (the current slot: algebraic, L = 0)."""
        x = self.tracker.x
        if np.all(np.isfinite(x)):
            self.s[:4] = x
            self.s[layout.S_I] = dynamics.motor_current(x[layout.S_XD], 0.0, u, self._p)

    def _predicted_counts(self) -> tuple[float, float]:
        self._u[0] = self._u_now  # the bridge at the sample (the course firmwares brake there)
        dynamics.outputs(self.s[None, :], self._u, self._p, self._outputs)
        ax, az = accelerometer_counts(self.s[layout.S_TH], self.s[layout.S_THD], self._outputs[0, 3],
                                      self._outputs[0, 2], self.params, rng=None, quantize=False)
        return float(ax), float(az)

    def swing_amplitude(self) -> float:
        """Amplitude [rad] of the twin's swing about hanging, from its swing energy.

        A turning point of a swing has zero angular velocity but is not rest: the
        tangential reading there carries the angular acceleration (MODEL.md, Sensors).
        """
        p = self.params
        th, thd = self.s[layout.S_TH], self.s[layout.S_THD]
        mgl = p.pendulum.mass * p.world.g * p.pendulum.length
        c = 1.0 - float(swing_energy(th, thd, p)) / mgl
        return math.pi if c <= -1.0 else math.acos(min(1.0, c))

    # -- one sample ---------------------------------------------------------------------
    def observe(self, sample: Sample, pc_time: float, time_us: float | None = None) -> Comparison | None:
        """Advance the twin to this sample and compare.

        ``pc_time`` [s] is when the line arrived; ``time_us`` the sample's time on the
        PC's clock [us] for a firmware without time stamps (default ``pc_time``).
        Returns None for a glitched sample, which cannot be compared (the twin's clock
        still advances).
        """
        p = self.params
        # the rig's clock: micros (unwrapped) or, without it, the PC's receive time
        if sample.micros is not None:
            if self._last_micros is None:
                # first sample, or the first after a reset: the PC's clock bridges the gap
                step_us = 0.0 if not self.started else (pc_time - self._last_pc) * 1e6
            else:
                step_us, _ = time_step(self._last_micros, sample.micros)
            self._last_micros = sample.micros
            t_us = self._t_us + step_us
        else:
            t_us = pc_time * 1e6 if time_us is None else float(time_us)
        self._last_pc = pc_time
        glitch = sample.glitch is not None
        if not self.started:
            if glitch:
                return None
            self.started = True
            self._t0_us = t_us
            self._t_us = t_us
            self._encoder_zero = float(sample.encoder)
            self.s[:] = 0.0
            self.s[layout.S_X] = 0.0
            self.s[layout.S_TH] = measured_angle(sample, p)
            if self.tracker is not None:
                self.tracker.start(self.s)
            pulses = ()
            if sample.command is not None:
                self._echo = None
                self._follow_echo(sample, t_us, 0)
        else:
            gap_ms = (t_us - self._t_us) / 1000.0
            self._t_us = t_us
            target_ms = int(math.floor((t_us - self._t0_us) / 1000.0))
            if sample.command is not None:
                pulses = self._follow_echo(sample, t_us, target_ms)
            else:
                pulses = self._place_pulses(gap_ms, pc_time)
                drive_ms = sum(abs(ms) for ms in pulses)
                self._advance(target_ms - drive_ms - self._twin_ms, 0.0)
                for ms in pulses:
                    self.placed.append(((self._twin_ms) / 1000.0, ms))
                    self._advance(abs(ms), pulse_value(ms))
                self._advance(target_ms - self._twin_ms, 0.0)
            self._run()
        if self._encoder_zero is None:  # after a reset: the new count is where the twin is now
            self._encoder_zero = sample.encoder + self.s[layout.S_X] / p.sensors.encoder_metres_per_count
        x_meas = measured_position(sample, p, self._encoder_zero)
        if glitch:
            if self.tracker is not None:  # the encoder is read; the accelerometer's axes are not
                self._correct(x_meas, math.nan)
            return None
        angle = measured_angle(sample, p)
        # compared before the correction: the twin's forecast of this sample
        ax_t, az_t = self._predicted_counts()
        at_rest = self.swing_amplitude() < REST_AMPLITUDE and abs(self.s[layout.S_XD]) < REST_SPEED
        c = Comparison((t_us - self._t0_us) / 1e6, x_meas, float(self.s[layout.S_X]), angle,
                       float(self.s[layout.S_TH]), sample.ax, sample.az, ax_t, az_t, at_rest,
                       tuple(pulses))
        self.history.append(c)
        if self.tracker is not None:
            self._correct(x_meas, angle)
        return c

    def _correct(self, x_meas: float, angle: float) -> None:
        # the course firmwares brake at every sample (none during a pulse); ours says
        self.tracker.update(x_meas, angle, self._u_now)
        self._take_estimate(self._u_now)

    def _bridge_value(self, command: str) -> float:
        """The engine's command for a command the ours firmware echoes."""
        mode, duty, _ = echo_drive(command)
        if mode == DRIVE:
            return duty_value(duty, self.params.drive.supply_voltage)
        return IDLE["coast"] if mode == COAST else IDLE["brake"]

    def _follow_echo(self, sample, t_us: float, target_ms: int) -> list[int]:
        """ours: queue the bridge since the last sample from the commands the two samples
        name: the last one's to its end (or to the new one's start), the brake between, the
        new one from its start to this sample (a command that began and ended between two
        samples is not seen).  The full-duty drives begun here, signed ms."""
        age = (sample.micros - sample.command_start) % MICROS_WRAP
        cur = (sample.command, t_us - age, sample.seq)
        prev, self._echo = self._echo, cur

        def tick(us: float) -> int:
            return int(math.floor((us - self._t0_us) / 1000.0))

        pulses: list[int] = []
        if prev is not None and prev[1:] != cur[1:]:
            _, _, length = echo_drive(prev[0])
            end = prev[1] + 1000.0 * length if length is not None else math.inf
            self._advance(tick(min(end, cur[1])) - self._twin_ms, self._bridge_value(prev[0]))
            self._advance(tick(cur[1]) - self._twin_ms, IDLE["brake"])
            mode, duty, length = echo_drive(cur[0])
            if mode == DRIVE and abs(duty) == FULL_DUTY:
                ms = length if duty > 0 else -length
                pulses.append(ms)
                self.placed.append((max(tick(cur[1]), self._twin_ms) / 1000.0, ms))
                self._place_pulses(0.0, self._last_pc)  # the queue's old ones expire
                if self.pending:
                    self.pending.popleft()  # the command sent that the board now runs
        self._u_now = self._bridge_value(cur[0])
        self._advance(target_ms - self._twin_ms, self._u_now)
        return pulses

    def _place_pulses(self, gap_ms: float, pc_time: float) -> list[int]:
        """The queued pulses the rig ran in a gap of ``gap_ms`` (oldest first)."""
        while self.pending and pc_time - self.pending[0][0] > PULSE_EXPIRY + abs(self.pending[0][1]) / 1000:
            self.expired.append(self.pending.popleft())
        placed, total = [], 0.0
        while self.pending and total + abs(self.pending[0][1]) <= gap_ms + GAP_TOLERANCE_MS:
            ms = self.pending.popleft()[1]
            placed.append(ms)
            total += abs(ms)
        return placed

    # -- report -----------------------------------------------------------------------------
    def summary(self) -> dict:
        """Divergence statistics over the run (empty dict before any sample)."""
        h = self.history
        if not h:
            return {}
        dx = np.array([c.dx for c in h])
        rest = [c for c in h if c.twin_at_rest]
        dang = np.array([c.dangle for c in rest])
        res = np.array([(c.ax_rig - c.ax_twin, c.az_rig - c.az_twin) for c in h])
        out = {
            "samples": len(h),
            "x_final_rig_cm": h[-1].x_rig * 100, "x_final_twin_cm": h[-1].x_twin * 100,
            "dx_rms_cm": float(np.sqrt(np.mean(dx**2)) * 100), "dx_max_cm": float(np.max(np.abs(dx)) * 100),
            "rest_samples": len(rest),
            "counts_residual_rms": (float(np.sqrt(np.mean(res[:, 0] ** 2))), float(np.sqrt(np.mean(res[:, 1] ** 2)))),
            "pulses_placed": len(self.placed), "pulses_expired": len(self.expired),
            "pulses_pending": len(self.pending),
        }
        if rest:
            out["rest_angle_rms_deg"] = float(np.degrees(np.sqrt(np.mean(dang**2))))
            out["rest_angle_max_deg"] = float(np.degrees(np.max(np.abs(dang))))
        return out

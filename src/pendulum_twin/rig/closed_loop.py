"""A controller on the rig's stream: lines in, pulses out, the same code on every rig.

:class:`RigDevice` is the rig's stream as a device of the one closed loop
(:class:`pendulum_twin.control.loop.ClosedLoop`, where the controller is asked and its
answer checked, the same loop as the twin's :func:`~pendulum_twin.control.base.run` and
``play``'s autopilot).  For each sample

1. the device puts the sample on the board's clock (:class:`SampleClock`: ``micros`` for
   the letters firmware; for millis, which sends none, the PC's receive times snapped to
   the 25 ms loop, a pulse's sample later by the pulse's length);
2. it makes the :class:`~pendulum_twin.device.commands.Observation` (a row of I2C garbage
   has NaN accelerometer counts) and the one loop asks the controller;
3. the loop checks the answer: a :class:`~pendulum_twin.device.commands.Pulse` the firmware
   can give (else :class:`~pendulum_twin.errors.ControllerError` naming the sample, and
   the run stops with the motor braked), at most one in flight;
4. the device acts one command at a time: none until the previous one has shown as run
   and the board must have read and driven it (its delay and length, by the board's
   clock); a command held back is reported to the controller as not sent
   (``last_command`` None);
5. the end-stop guard, whatever the controller: its own estimate of the state (the same
   EKF) rolled forward on the twin through the pulse; a pulse that would take the cart
   within ``stop_margin`` of an end stop is refused (counted, not sent);
6. the watchdog (the device's ``fault``): the run stops when the estimate diverges from
   the readings (the encoder's innovation beyond ``divergence`` on
   ``divergence_samples`` samples running).

The firmware brakes whenever it does not drive, so "stopping the motor" is sending
nothing more: a pulse already sent runs to its end (200 ms at most).

:func:`run_in_process` is the one loop on an :class:`InProcessRig` (a
:class:`~pendulum_twin.device.firmware.Firmware` without a port: tests, the robustness
benchmark); ``live --control`` and ``LiveRig-v0`` push the serial link's samples into
:class:`ClosedLoop` (the one loop on a :class:`RigDevice`) one at a time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..control.base import Actuation
from ..control.estimator import PulseTracker, predict_pulses
from ..control.loop import ClosedLoop as OneLoop
from ..control.loop import check_controller
from ..device.clock import SAMPLE_PERIOD, time_step
from ..device.commands import Command, Observation, Pulse
from ..device.firmware import Firmware
from ..device.wire import Garbled, Sample, format_pulse, parse_line
from ..physics.layout import S_TH, S_X
from ..physics.params import Params
from ..sim.metrics import UPRIGHT_BAND, upright_stats

#: Well-formed samples the link must give before a controller may send its first pulse
#: (``live --control``) or the first step is taken (``LiveRig-v0``); fewer: not a rig.
READY_SAMPLES = 8


def _off_loops(gap: float) -> float:
    """How far ``gap`` [s] is from a whole number (at least one) of 25 ms loops [s]."""
    return abs(gap - SAMPLE_PERIOD * max(1, round(gap / SAMPLE_PERIOD)))


class SampleClock:
    """Board time [s] of each sample, from the run's first.

    letters: ``micros`` (unwrapped).  millis: the PC's receive time times
    ``time_scale`` (the virtual rig's speed), snapped to whole 25 ms loops, plus the
    pulse's length for the sample that ends one (``pending_ms``: the pulse in flight;
    taken as run when whole loops and it explain the gap at least as well as whole loops
    alone, lost lines).
    """

    def __init__(self, time_scale: float = 1.0):
        self.time_scale = time_scale
        self.t: float | None = None
        self._micros: int | None = None
        self._rx: float | None = None

    def time(self, sample: Sample, rx: float, pending_ms: int = 0) -> float:
        if self.t is None:
            self.t, self._micros, self._rx = 0.0, sample.micros, rx
            return 0.0
        if sample.micros is not None and self._micros is not None:
            step, _ = time_step(self._micros, sample.micros)
            self.t += step * 1e-6
        else:
            gap = (rx - self._rx) * self.time_scale
            pulse = abs(pending_ms) * 1e-3
            # the pulse ran if whole loops and it explain the gap at least as well as whole
            # loops alone (a garbled line lost: a 40 ms pulse's gap is 65 ms, a lost line's 50)
            ran = bool(pending_ms) and gap > SAMPLE_PERIOD + 0.5 * pulse \
                and _off_loops(gap - pulse) <= _off_loops(gap)
            loops = max(1, round((gap - (pulse if ran else 0.0)) / SAMPLE_PERIOD))
            self.t += loops * SAMPLE_PERIOD + (pulse if ran else 0.0)
        self._micros, self._rx = sample.micros, rx
        return self.t


@dataclass
class LoopStats:
    """What a closed-loop run did (for the report)."""

    samples: int = 0
    garbled: int = 0
    glitches: int = 0
    pulses: list = field(default_factory=list)  # (board time [s], signed ms) sent
    refused: list = field(default_factory=list)  # (board time [s], signed ms) the guard refused
    stopped: str | None = None  # why the loop stopped acting (None: it did not)
    t: list = field(default_factory=list)  # board time [s] of each sample
    x: list = field(default_factory=list)  # estimated cart position [m]
    theta: list = field(default_factory=list)  # estimated angle [rad]

    def summary(self, upright: float = UPRIGHT_BAND) -> dict:
        """Time to upright [s] (first sample within ``upright`` [rad] of pi), the longest hold
        [s] (:func:`pendulum_twin.sim.metrics.upright_stats`), the pulses sent and refused,
        the largest cart excursion [m] (the estimate)."""
        t, x, th = np.asarray(self.t), np.asarray(self.x), np.asarray(self.theta)
        out = {"samples": self.samples, "garbled": self.garbled, "glitches": self.glitches,
               "pulses_sent": len(self.pulses), "pulses_refused": len(self.refused),
               "stopped": self.stopped}
        out.update(upright_stats(t, th, upright))
        out["max_abs_x"] = float(np.max(np.abs(x))) if x.size else 0.0
        return out


class RigDevice:
    """The rig's stream as a device of :class:`~pendulum_twin.control.loop.ClosedLoop`:
    the board's samples through the PC-side tracker, pulses out through ``send``.

    :meth:`observe` turns a parsed sample into the Observation (steps 1-2 of the module's
    list; the tracker's estimate recorded in :attr:`stats`); :meth:`fault` is the watchdog
    (6); :meth:`refuse` the firmware's lengths, pulses only (3); :meth:`act` one command
    at a time and the end-stop guard, then ``send`` (4-5); :meth:`halt` records why the
    loop stopped.  Parameters as :class:`ClosedLoop`'s.
    """

    name = "the rig"
    stop_note = "the motor is braked"

    def __init__(self, params: Params, actuation: Actuation, send: Callable[[int], bool],
                 time_scale: float = 1.0, stop_margin: float = 0.05, divergence: float = 0.03,
                 divergence_samples: int = 4):
        self.params, self.actuation, self.send = params, actuation, send
        self.clock = SampleClock(time_scale)
        self.guard = PulseTracker(params, actuation)
        self.stop_margin, self.divergence, self.divergence_samples = stop_margin, divergence, divergence_samples
        self.stats = LoopStats()
        self._p = params.to_array()
        self._last: Command = None
        self._busy_until = -math.inf
        self._diverging = 0
        self._t = 0.0

    def observe(self, sample: Sample, rx: float) -> Observation:
        """One well-formed sample received at PC time ``rx`` [s] as the controller sees it."""
        st = self.stats
        t = self._t = self.clock.time(sample, rx, self.guard.pending)
        glitch = sample.glitch is not None
        st.glitches += glitch
        ax, az = (math.nan, math.nan) if glitch else (float(sample.ax), float(sample.az))
        obs = Observation(t, float(sample.encoder), ax, az, self._last)
        self.guard.observe(obs)
        st.samples += 1
        st.t.append(t)
        st.x.append(float(self.guard.x[S_X]))
        st.theta.append(float(self.guard.x[S_TH]))
        return obs

    def fault(self, obs: Observation) -> str | None:
        """The watchdog: why to stop before deciding (the estimate left the readings)."""
        if abs(self.guard.innovation[0]) > self.divergence:
            self._diverging += 1
            if self._diverging >= self.divergence_samples:
                return (f"the estimate diverged from the readings at t = {obs.t:.3f} s (the encoder "
                        f"{self.guard.innovation[0] * 100:+.1f} cm off the forecast for "
                        f"{self._diverging} samples)")
        else:
            self._diverging = 0
        return None

    def refuse(self, command: Command) -> str | None:
        if not isinstance(command, Pulse):
            return "the rig takes pulses only"
        if not self.actuation.can_give(command.ms):
            return f"the {self.actuation.firmware} firmware gives {_lengths(self.actuation)}"
        return None

    def halt(self, why: str) -> None:
        if self.stats.stopped is None:
            self.stats.stopped = why

    def act(self, command: Command) -> Command:
        t, st = self._t, self.stats
        self._last = None  # what the next observation reports as sent: only what went out
        if command is None:
            return None
        ms = command.ms
        if self.guard.pending or t < self._busy_until:
            # one command at a time: the millis firmware would merge a second into the
            # first's number ("50" then "-200" reads as 50200 ms), letters would queue it
            return None
        if not self._safe(ms):
            st.refused.append((t, ms))
            return None
        if self.send(ms):
            self.guard.asked(ms, t)
            st.pulses.append((t, ms))
            self._last = command
            # the board is reading and driving it until at least then, whatever the
            # stream seems to say (a lost line can look like the pulse's gap); the sample
            # that ends the pulse comes at that time, and the next command may go out
            # then (half a sample's slack for the clocks' rounding)
            a = self.actuation
            latency = max([a.latency] + self.guard.latencies[-5:])
            a = Actuation(a.firmware, a.lengths, min(latency, 1.0))
            self._busy_until = t + a.start_delay(ms) + abs(ms) * 1e-3 - 0.5 * SAMPLE_PERIOD
            return command
        return None

    def _safe(self, ms: int) -> bool:
        """Whether the twin, from the guard's estimate, keeps the cart clear of the stops
        through the pulse and the cart's coast-down after it."""
        delay = int(round(1000 * self.actuation.start_delay(ms)))
        horizon = delay + abs(ms) + 300
        traj = predict_pulses(self._p, self.guard.state(), [delay], [ms], horizon)
        limit = self.params.track.half_length - self.stop_margin
        return bool(np.max(np.abs(traj[0, :, S_X])) < limit)


class ClosedLoop(OneLoop):
    """A controller on a rig's samples, pushed one at a time (the serial link of ``live
    --control``, ``LiveRig-v0``): the one loop
    (:class:`~pendulum_twin.control.loop.ClosedLoop`) on a :class:`RigDevice`.

    Parameters
    ----------
    controller : a :class:`~pendulum_twin.control.base.Controller`.
    params : the twin's parameters (the guard's and the watchdog's model).
    actuation : the firmware's pulses (checked against every command).
    send : called with a pulse [signed ms] to send; returns whether it went.
    time_scale : rig seconds per PC second (a virtual rig's ``speed``; 1 on a real rig).
    stop_margin : the guard refuses a pulse the twin predicts takes the cart within this
        of an end stop [m].
    divergence, divergence_samples : the watchdog's limit on the encoder's innovation
        [m] and how many samples in a row it may exceed it.
    """

    def __init__(self, controller, params: Params, actuation: Actuation, send: Callable[[int], bool],
                 time_scale: float = 1.0, stop_margin: float = 0.05, divergence: float = 0.03,
                 divergence_samples: int = 4):
        check_controller(controller)
        device = RigDevice(params, actuation, send, time_scale, stop_margin, divergence, divergence_samples)
        super().__init__(controller, device)
        self.params, self.actuation, self.send = params, actuation, send

    @property
    def stats(self) -> LoopStats:
        return self.device.stats

    @property
    def guard(self) -> PulseTracker:
        return self.device.guard

    @property
    def clock(self) -> SampleClock:
        return self.device.clock

    def garbled(self) -> None:
        self.device.stats.garbled += 1

    def on_sample(self, sample: Sample, rx: float) -> int:
        """One well-formed sample received at PC time ``rx`` [s]; the pulse sent (0: none)."""
        sent = self.step(self.device.observe(sample, rx))
        return sent.ms if sent is not None else 0


def _lengths(a: Actuation) -> str:
    return ("pulses of 50, 100, 150, 200 ms" if a.firmware == "letters"
            else "pulses of 1 to 200 ms" if a.firmware == "millis" else "any pulse")


@dataclass
class InProcessRun:
    """A closed-loop run on an in-process firmware: the true states at the samples."""

    t: np.ndarray  # (n,) board time [s]
    states: np.ndarray  # (n, N_STATE) the rig's true state at each sample
    driven: list  # (start [s], signed ms) the pulses the board drove
    stats: LoopStats
    ignored: list

    def summary(self, upright: float = UPRIGHT_BAND) -> dict:
        """:meth:`LoopStats.summary` on the true states, and whether the cart hit a stop."""
        out = self.stats.summary(upright)
        out.update(upright_stats(self.t, self.states[:, S_TH], upright))
        out["max_abs_x"] = float(np.max(np.abs(self.states[:, S_X])))
        return out


def run_in_process(controller, model, params: Params, duration: float, latency: float = 0.0,
                   actuation: Actuation | None = None, until: Callable[[float, np.ndarray], bool] | None = None,
                   **loop_options) -> InProcessRun:
    """Run ``controller`` on ``model`` (a :class:`~pendulum_twin.device.rig.RigModel`)
    through its firmware (:class:`~pendulum_twin.device.firmware.Firmware`) for
    ``duration`` [s] of rig time, commands reaching the board ``latency`` [s] after the
    sample that asked for them.  ``params`` is the twin's (the guard's model); the
    controller stops (and the run goes on braked) when :class:`ClosedLoop` stops it.
    ``until(t [s], true state)``, called at every sample, ends the run early when True.
    """
    check_controller(controller)
    fw = Firmware(model, 1000.0 * latency)
    actuation = actuation or getattr(controller, "actuation", None) or Actuation(model.firmware)
    device = InProcessRig(fw, params, actuation, duration, until, **loop_options)
    OneLoop(controller, device).run(keep_going=True)  # stopped: the run goes on braked, as on the rig
    driven = [(tk / 1000.0, ms) for tk, ms in model.pulses]
    return InProcessRun(np.asarray(device.t), np.asarray(device.states), driven, device.stats,
                        fw.ignored_commands)


class InProcessRig(RigDevice):
    """A :class:`RigDevice` on an in-process :class:`~pendulum_twin.device.firmware.Firmware`,
    driven as fast as the machine goes: ``read()`` runs the firmware to its next
    well-formed line (garbled ones counted) through the wire format; ``send`` hands the
    pulse's bytes to the board at the sample's tick.  Records the rig's true state at each
    sample (``t``, ``states``); the run ends after ``duration`` [s] of rig time or when
    ``until(t, state)`` is True at a sample."""

    def __init__(self, fw: Firmware, params: Params, actuation: Actuation, duration: float,
                 until: Callable[[float, np.ndarray], bool] | None = None, **loop_options):
        super().__init__(params, actuation, self._send_bytes, **loop_options)
        self.fw, self.model, self.until = fw, fw.model, until
        self._tick = self.model.tick
        self._end = self.model.tick + int(round(duration * 1000))
        self.t: list[float] = []
        self.states: list[np.ndarray] = []

    def _send_bytes(self, ms: int) -> bool:
        self.fw.receive(format_pulse(ms, self.model.firmware), self._tick)
        return True

    def read(self) -> Observation | None:
        model = self.model
        if self.t and self.until is not None and self.until(self.t[-1], model.s):
            return None
        while model.tick < self._end:
            tick, line, _ = self.fw.emit()
            self._tick = tick
            res = parse_line(line, model.firmware)
            if isinstance(res, Garbled):
                self.stats.garbled += 1
                continue
            self.t.append(tick / 1000.0)
            self.states.append(model.s.copy())
            return self.observe(res, tick / 1000.0)
        return None

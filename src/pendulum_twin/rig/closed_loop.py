"""A controller on the rig's stream: lines in, pulses out, the same code on every rig.

:class:`ClosedLoop` sits between the rig's parsed samples and a
:class:`~pendulum_twin.control.base.Controller`.  For each sample it

1. puts the sample on the board's clock (:class:`SampleClock`: ``micros`` for the letters
   firmware; for millis, which sends none, the PC's receive times snapped to the 25 ms
   loop, a pulse's sample later by the pulse's length);
2. makes the :class:`~pendulum_twin.control.base.Observation` (a row of I2C garbage has
   NaN accelerometer counts) and asks the controller;
3. checks the answer: a :class:`~pendulum_twin.control.base.Pulse` the firmware can give
   (else :class:`~pendulum_twin.errors.ControllerError` naming the sample, and the run
   stops with the motor braked), at most one in flight;
4. one command at a time: none until the previous one has shown as run and the board
   must have read and driven it (its delay and length, by the board's clock); a command
   held back is reported to the controller as not sent (``last_command`` None);
5. the end-stop guard, whatever the controller: its own estimate of the state (the same
   EKF) rolled forward on the twin through the pulse; a pulse that would take the cart
   within ``stop_margin`` of an end stop is refused (counted, not sent);
6. the watchdog: the run stops when the estimate diverges from the readings (the
   encoder's innovation beyond ``divergence`` on ``divergence_samples`` samples running).

The firmware brakes whenever it does not drive, so "stopping the motor" is sending
nothing more: a pulse already sent runs to its end (200 ms at most).

:func:`run_in_process` is the loop on a :class:`~pendulum_twin.rig.firmware.Firmware`
without a port (tests, ``simulate --controller``, the robustness benchmark); ``live
--control`` is the same :class:`ClosedLoop` on the serial link.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..control.base import Actuation, Command, Observation, check_command
from ..control.estimator import PulseTracker, predict_pulses
from ..device.clock import SAMPLE_PERIOD, time_step
from ..device.commands import Voltage
from ..device.firmware import Firmware
from ..device.wire import Garbled, Sample, format_pulse, parse_line
from ..errors import ControllerError
from ..physics.conventions import wrap_angle
from ..physics.layout import S_TH, S_X
from ..physics.params import Params

#: Upright: within this of theta = pi [rad] (17 degrees).
UPRIGHT = 0.3
#: Well-formed samples the link must give before a controller may send its first pulse
#: (``live --control``) or the first step is taken (``LiveRig-v0``); fewer: not a rig.
READY_SAMPLES = 8


class SampleClock:
    """Board time [s] of each sample, from the run's first.

    letters: ``micros`` (unwrapped).  millis: the PC's receive time times
    ``time_scale`` (the virtual rig's speed), snapped to whole 25 ms loops, plus the
    pulse's length for the sample that ends one (``pending_ms``: the pulse in flight).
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
            ran = pending_ms and gap > SAMPLE_PERIOD + 0.5 * pulse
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

    def summary(self, upright: float = UPRIGHT) -> dict:
        """Time to upright [s] (first sample within ``upright`` of pi), the longest hold
        [s], the pulses sent and refused, the largest cart excursion [m] (the estimate)."""
        t, x, th = np.asarray(self.t), np.asarray(self.x), np.asarray(self.theta)
        out = {"samples": self.samples, "garbled": self.garbled, "glitches": self.glitches,
               "pulses_sent": len(self.pulses), "pulses_refused": len(self.refused),
               "stopped": self.stopped}
        out.update(upright_stats(t, th, upright))
        out["max_abs_x"] = float(np.max(np.abs(x))) if x.size else 0.0
        return out


def upright_stats(t: np.ndarray, theta: np.ndarray, upright: float = UPRIGHT) -> dict:
    """``time_to_upright`` [s] (None if never), ``hold`` [s]: the longest stretch within
    ``upright`` of pi, and ``hold_from`` [s], when it began."""
    if t.size == 0:
        return {"time_to_upright": None, "hold": 0.0, "hold_from": None}
    up = np.abs(wrap_angle(theta - math.pi)) < upright
    first = int(np.argmax(up)) if up.any() else None
    best, best_from, start = 0.0, None, None
    for k in range(t.size):
        if up[k] and start is None:
            start = k
        if start is not None and (not up[k] or k == t.size - 1):
            end = k if up[k] else k - 1
            if t[end] - t[start] > best:
                best, best_from = float(t[end] - t[start]), float(t[start])
            start = None
    return {"time_to_upright": None if first is None else float(t[first]), "hold": best,
            "hold_from": best_from}


class ClosedLoop:
    """A controller on a rig's samples.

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
        if not (callable(controller) and callable(getattr(controller, "reset", None))):
            raise ControllerError(f"{controller!r}: a controller needs reset() and __call__(observation)")
        self.controller = controller
        self.name = getattr(controller, "name", type(controller).__name__)
        self.params, self.actuation, self.send = params, actuation, send
        self.clock = SampleClock(time_scale)
        self.guard = PulseTracker(params, actuation)
        self.stop_margin, self.divergence, self.divergence_samples = stop_margin, divergence, divergence_samples
        self.stats = LoopStats()
        self._p = params.to_array()
        self._last: Command = None
        self._busy_until = -math.inf
        self._diverging = 0
        controller.reset()

    @property
    def active(self) -> bool:
        """False once the loop has stopped (an error, the watchdog): it sends nothing more."""
        return self.stats.stopped is None

    def stop(self, why: str) -> None:
        """Send nothing more (the firmware brakes once its pulse, if any, has ended)."""
        if self.stats.stopped is None:
            self.stats.stopped = why

    def garbled(self) -> None:
        self.stats.garbled += 1

    def on_sample(self, sample: Sample, rx: float) -> int:
        """One well-formed sample received at PC time ``rx`` [s]; the pulse sent (0: none)."""
        st = self.stats
        t = self.clock.time(sample, rx, self.guard.pending)
        glitch = sample.glitch is not None
        st.glitches += glitch
        ax, az = (math.nan, math.nan) if glitch else (float(sample.ax), float(sample.az))
        obs = Observation(t, float(sample.encoder), ax, az, self._last)
        self.guard.observe(obs)
        st.samples += 1
        st.t.append(t)
        st.x.append(float(self.guard.x[0]))
        st.theta.append(float(self.guard.x[2]))
        if not self.active:
            return 0
        if abs(self.guard.innovation[0]) > self.divergence:
            self._diverging += 1
            if self._diverging >= self.divergence_samples:
                self.stop(f"the estimate diverged from the readings at t = {t:.3f} s (the encoder "
                          f"{self.guard.innovation[0] * 100:+.1f} cm off the forecast for "
                          f"{self._diverging} samples)")
                return 0
        else:
            self._diverging = 0
        try:
            command = check_command(self.controller(obs), t, self.name)
        except ControllerError as exc:
            self.stop(str(exc))
            raise
        except Exception as exc:
            self.stop(f"{self.name} raised at the sample t = {t:.3f} s")
            raise ControllerError(f"{self.name} raised at the sample t = {t:.3f} s (sample "
                                  f"{st.samples}): {exc!r}; the motor is braked") from exc
        self._last = None  # what the next observation reports as sent: only what went out
        if command is None:
            return 0
        if isinstance(command, Voltage):
            self.stop(f"{self.name} asked for a voltage at t = {t:.3f} s")
            raise ControllerError(f"{self.name} returned {command!r} at the sample t = {t:.3f} s: the rig "
                                  "takes pulses only; the motor is braked")
        ms = command.ms
        if not self.actuation.can_give(ms):
            self.stop(f"{self.name} asked for a {ms} ms pulse at t = {t:.3f} s")
            raise ControllerError(f"{self.name} asked for a {ms} ms pulse at the sample t = {t:.3f} s; the "
                                  f"{self.actuation.firmware} firmware gives {_lengths(self.actuation)}; "
                                  "the motor is braked")
        if self.guard.pending or t < self._busy_until:
            # one command at a time: the millis firmware would merge a second into the
            # first's number ("50" then "-200" reads as 50200 ms), letters would queue it
            return 0
        if not self._safe(ms):
            st.refused.append((t, ms))
            return 0
        if self.send(ms):
            self.guard.asked(ms, t)
            st.pulses.append((t, ms))
            self._last = command
            # the board is reading and driving it until at least then, whatever the
            # stream seems to say (a lost line can look like the pulse's gap)
            a = self.actuation
            latency = max([a.latency] + self.guard.latencies[-5:])
            a = Actuation(a.firmware, a.lengths, min(latency, 1.0))
            self._busy_until = t + a.start_delay(ms) + abs(ms) * 1e-3 + (SAMPLE_PERIOD if a.firmware == "millis" else 0.0)
            return ms
        return 0

    def _safe(self, ms: int) -> bool:
        """Whether the twin, from the guard's estimate, keeps the cart clear of the stops
        through the pulse and the cart's coast-down after it."""
        delay = int(round(1000 * self.actuation.start_delay(ms)))
        horizon = delay + abs(ms) + 300
        traj = predict_pulses(self._p, self.guard.state(), [delay], [ms], horizon)
        limit = self.params.track.half_length - self.stop_margin
        return bool(np.max(np.abs(traj[0, :, S_X])) < limit)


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

    def summary(self, upright: float = UPRIGHT) -> dict:
        """:meth:`LoopStats.summary` on the true states, and whether the cart hit a stop."""
        out = self.stats.summary(upright)
        out.update(upright_stats(self.t, self.states[:, S_TH], upright))
        out["max_abs_x"] = float(np.max(np.abs(self.states[:, S_X])))
        return out


def run_in_process(controller, model, params: Params, duration: float, latency: float = 0.0,
                   actuation: Actuation | None = None, until: Callable[[float, np.ndarray], bool] | None = None,
                   **loop_options) -> InProcessRun:
    """Run ``controller`` on ``model`` (a :class:`~pendulum_twin.rig.virtual.RigModel`)
    through its firmware (:class:`~pendulum_twin.rig.firmware.Firmware`) for
    ``duration`` [s] of rig time, commands reaching the board ``latency`` [s] after the
    sample that asked for them.  ``params`` is the twin's (the guard's model); the
    controller stops (and the run goes on braked) when :class:`ClosedLoop` stops it.
    ``until(t [s], true state)``, called at every sample, ends the run early when True.
    """
    fw = Firmware(model, 1000.0 * latency)
    actuation = actuation or getattr(controller, "actuation", None) or Actuation(model.firmware)
    now = {"tick": model.tick}

    def send(ms: int) -> bool:
        fw.receive(format_pulse(ms, model.firmware), now["tick"])
        return True

    loop = ClosedLoop(controller, params, actuation, send, **loop_options)
    t, states = [], []
    end = model.tick + int(round(duration * 1000))
    while model.tick < end:
        tick, line, _ = fw.emit()
        now["tick"] = tick
        res = parse_line(line, model.firmware)
        if isinstance(res, Garbled):
            loop.garbled()
            continue
        t.append(tick / 1000.0)
        states.append(model.s.copy())
        try:
            loop.on_sample(res, tick / 1000.0)
        except ControllerError:
            pass  # stopped: the run goes on braked, as on the rig
        if until is not None and until(t[-1], model.s):
            break
    driven = [(tk / 1000.0, ms) for tk, ms in model.pulses]
    return InProcessRun(np.asarray(t), np.asarray(states), driven, loop.stats, fw.ignored_commands)

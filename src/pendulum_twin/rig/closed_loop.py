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
   the readings (the encoder's innovation beyond ``divergence`` plus half the travel the
   forecast predicted, on ``divergence_samples`` samples running), or when the drive the
   guard learns (:class:`~pendulum_twin.control.adapt.RigLearner`) is none a rig has;
7. the deadline (``live``: :func:`pendulum_twin.rig.realtime.deadline`, the next sample's
   expected arrival less a margin): a pulse decided after it is not sent (the
   controller hears it was not, as for 4) and counted late; the decision time of each
   sample, from its arrival to the pulse sent or not, is kept (:class:`LoopStats`).

The firmware brakes whenever it does not drive, so "stopping the motor" is sending
nothing more: a pulse already sent runs to its end (200 ms at most).

:func:`run_in_process` is the one loop on an :class:`InProcessRig` (a
:class:`~pendulum_twin.device.firmware.Firmware` without a port: tests, the robustness
benchmark); ``live --control`` and ``LiveRig-v0`` push the serial link's samples into
:class:`ClosedLoop` (the one loop on a :class:`RigDevice`) one at a time.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..control.adapt import RigLearner
from ..control.base import Actuation
from ..control.estimator import PulseTracker, predict_pulses
from ..control.loop import ClosedLoop as OneLoop
from ..control.loop import check_controller
from ..device.clock import SAMPLE_PERIOD, time_step
from ..device.commands import Command, Observation, Pulse
from ..device.firmware import Firmware, make_firmware
from ..device.wire import Garbled, Sample, format_pulse, parse_line
from ..errors import ControllerError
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
    """What a closed-loop run did (for the report).

    The times ``t`` are the board's (:class:`SampleClock`: ``micros`` for the letters
    firmware), from the first sample the loop was given; ``t0_micros`` is the board's
    ``micros`` there (None for millis), to put them on the board's own clock.  The
    decisions' fields are filled by :meth:`ClosedLoop.on_sample` given deadlines.
    """

    samples: int = 0
    garbled: int = 0
    glitches: int = 0
    pulses: list = field(default_factory=list)  # (board time [s], signed ms) sent
    refused: list = field(default_factory=list)  # (board time [s], signed ms) the guard refused
    dropped: list = field(default_factory=list)  # (board time [s], signed ms) decided after the deadline
    stopped: str | None = None  # why the loop stopped acting (None: it did not)
    t: list = field(default_factory=list)  # board time [s] of each sample
    x: list = field(default_factory=list)  # estimated cart position [m]
    theta: list = field(default_factory=list)  # estimated angle [rad]
    t0_micros: int | None = None  # the board's micros at the first sample (letters)
    decision: list = field(default_factory=list)  # arrival to pulse sent or not [s], each decided sample
    late: int = 0  # decisions that ended after their deadline
    budget: float | None = None  # the deadline after a sample's arrival [s of the PC's clock]
    priority: str | None = None  # what the deciding thread got (rig.realtime.raise_priority)

    def summary(self, upright: float = UPRIGHT_BAND) -> dict:
        """What the run did, for the report (times [s], lengths [m]).

        ``time_to_upright`` (the first sample within ``upright`` [rad] of pi), ``hold``
        (the longest stretch within it) and ``hold_from`` (when it began;
        :func:`pendulum_twin.sim.metrics.upright_stats`): board time from the loop's first
        sample, by the estimate.  ``board_t0``: the board's own clock there (``micros`` /
        1e6, letters; None for millis, which sends no clock), and ``upright_at_board``,
        ``hold_from_board`` the same two times on it (None without it): what a virtual
        rig's truth is stamped with.  The pulses sent, refused and dropped late, the
        largest cart excursion (the estimate).  ``decision`` (None when no sample had a
        deadline: a run in process): ``samples`` decided, the decision times' ``p50_ms``,
        ``p99_ms``, ``max_ms`` (a sample's arrival to its pulse sent or not), the
        ``deadline_ms`` after the arrival, ``late`` (decisions that ended after it),
        ``dropped`` (their pulses, not sent) and the deciding thread's ``priority``."""
        t, x, th = np.asarray(self.t), np.asarray(self.x), np.asarray(self.theta)
        out = {"samples": self.samples, "garbled": self.garbled, "glitches": self.glitches,
               "pulses_sent": len(self.pulses), "pulses_refused": len(self.refused),
               "pulses_dropped": len(self.dropped), "stopped": self.stopped}
        out.update(upright_stats(t, th, upright))
        t0 = None if self.t0_micros is None else self.t0_micros * 1e-6
        out["board_t0"] = t0
        for key, rel in (("upright_at_board", "time_to_upright"), ("hold_from_board", "hold_from")):
            out[key] = None if t0 is None or out[rel] is None else t0 + out[rel]
        out["max_abs_x"] = float(np.max(np.abs(x))) if x.size else 0.0
        out["decision"] = None
        if self.decision:
            d = np.asarray(self.decision) * 1e3
            out["decision"] = {"samples": int(d.size), "p50_ms": float(np.percentile(d, 50)),
                               "p99_ms": float(np.percentile(d, 99)), "max_ms": float(d.max()),
                               "deadline_ms": None if self.budget is None else self.budget * 1e3,
                               "late": self.late, "dropped": len(self.dropped), "priority": self.priority}
        return out


class RigDevice:
    """The rig's stream as a device of :class:`~pendulum_twin.control.loop.ClosedLoop`:
    the board's samples through the PC-side tracker, pulses out through ``send``.

    :meth:`observe` turns a parsed sample into the Observation (steps 1-2 of the module's
    list; the tracker's estimate recorded in :attr:`stats`); :meth:`fault` is the watchdog
    (6); :meth:`refuse` the firmware's lengths, pulses only (3); :meth:`act` one command
    at a time and the end-stop guard, then ``send`` (4-5); :meth:`halt` records why the
    loop stopped.  Parameters as :class:`ClosedLoop`'s.

    :attr:`deadline` [s, the ``now`` clock]: the current sample's (None: none); a pulse
    that would go out after it is dropped (7).
    """

    name = "the rig"
    stop_note = "the motor is braked"

    def __init__(self, params: Params, actuation: Actuation, send: Callable[[int], bool],
                 time_scale: float = 1.0, stop_margin: float = 0.05, divergence: float = 0.03,
                 divergence_samples: int = 4, now: Callable[[], float] = time.monotonic):
        self.params, self.actuation, self.now = params, actuation, now
        self._send, self.send = send, self._send_in_time  # act() sends through the deadline (7)
        self.deadline: float | None = None
        self.clock = SampleClock(time_scale)
        self.guard = PulseTracker(params, actuation)
        # the guard learns the rig's drive too (whatever the controller does): a drive unlike
        # the twin's would otherwise read as a diverging estimate, and the stops be misjudged
        self.learner = RigLearner(params)
        self.guard.learn(self.learner)
        self._learner_fault: str | None = None
        self.stop_margin, self.divergence, self.divergence_samples = stop_margin, divergence, divergence_samples
        self.stats = LoopStats()
        self._last: Command = None
        self._busy_until = -math.inf
        self._diverging = 0
        self._t = 0.0

    def observe(self, sample: Sample, rx: float) -> Observation:
        """One well-formed sample received at PC time ``rx`` [s] as the controller sees it."""
        st = self.stats
        if self.clock.t is None:
            st.t0_micros = sample.micros
        t = self._t = self.clock.time(sample, rx, self.guard.pending)
        glitch = sample.glitch is not None
        st.glitches += glitch
        ax, az = (math.nan, math.nan) if glitch else (float(sample.ax), float(sample.az))
        obs = Observation(t, float(sample.encoder), ax, az, self._last)
        try:
            self.guard.observe(obs)
        except ControllerError as exc:  # what the guard learnt is not a rig: the watchdog stops
            self._learner_fault = self._learner_fault or str(exc)
        st.samples += 1
        st.t.append(t)
        st.x.append(float(self.guard.x[S_X]))
        st.theta.append(float(self.guard.x[S_TH]))
        return obs

    def fault(self, obs: Observation) -> str | None:
        """The watchdog: why to stop before deciding (the estimate left the readings, or
        the drive it learnt is none a rig has)."""
        if self._learner_fault:
            return self._learner_fault
        # a pulse's travel may be off by half while the drive is being learnt (the rigs of
        # the course differ by factors); a blocked cart or a lost encoder is off by all of it
        if abs(self.guard.innovation[0]) > self.divergence + 0.5 * abs(self.guard.forecast_travel):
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

    def _send_in_time(self, ms: int) -> bool:
        """``send``, unless the sample's :attr:`deadline` has passed (7): then the pulse is
        dropped (counted in ``stats.dropped``) and, as for any pulse not sent, the
        controller hears so at the next sample (``last_command`` None)."""
        if self.deadline is not None and self.now() > self.deadline:
            # the next sample is (nearly) here and the plan assumed this one's state
            self.stats.dropped.append((self._t, ms))
            return False
        return self._send(ms)

    def _safe(self, ms: int) -> bool:
        """Whether the twin, from the guard's estimate, keeps the cart clear of the stops
        through the pulse and the cart's coast-down after it."""
        delay = int(round(1000 * self.actuation.start_delay(ms)))
        horizon = delay + abs(ms) + 300
        p = self.learner.arrays_for()[1 if ms > 0 else -1]  # the drive learnt that way
        traj = predict_pulses(p, self.guard.state(), [delay], [ms], horizon)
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
    now : the clock of the receive times and deadlines [s] (``live``: the link's).

    Notes
    -----
    Thread-safe: :meth:`on_sample` (the deciding thread) and :meth:`stop` (any thread)
    take one lock, so once :meth:`stop` has returned nothing more is sent.
    """

    def __init__(self, controller, params: Params, actuation: Actuation, send: Callable[[int], bool],
                 time_scale: float = 1.0, stop_margin: float = 0.05, divergence: float = 0.03,
                 divergence_samples: int = 4, now: Callable[[], float] = time.monotonic):
        check_controller(controller)
        device = RigDevice(params, actuation, send, time_scale, stop_margin, divergence, divergence_samples, now)
        super().__init__(controller, device)
        self.params, self.actuation, self.send = params, actuation, send
        self._lock = threading.RLock()  # re-entered: a fault stops the loop inside on_sample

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

    def stop(self, why: str) -> None:
        with self._lock:
            super().stop(why)

    def on_sample(self, sample: Sample, rx: float, deadline: float | None = None) -> int:
        """One well-formed sample received at ``rx`` [s, the ``now`` clock]; the pulse sent
        (0: none).  With a ``deadline`` [s, the same clock] a pulse decided after it is
        dropped, and the decision time (``rx`` to the pulse sent or not) is recorded."""
        with self._lock:
            dev = self.device
            dev.deadline = deadline
            deciding = self.active and deadline is not None
            try:
                sent = self.step(dev.observe(sample, rx))
            finally:
                if deciding:
                    end = dev.now()
                    st = dev.stats
                    st.decision.append(end - rx)
                    st.late += end > deadline
                    st.budget = round(deadline - rx, 9)  # the same each sample: no float noise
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
                   variant: str | None = None, **loop_options) -> InProcessRun:
    """Run ``controller`` on ``model`` (a :class:`~pendulum_twin.device.rig.RigModel`)
    through its firmware (:class:`~pendulum_twin.device.firmware.Firmware`) for
    ``duration`` [s] of rig time, commands reaching the board ``latency`` [s] after the
    sample that asked for them.  ``params`` is the twin's (the guard's model); the
    controller stops (and the run goes on braked) when :class:`ClosedLoop` stops it.
    ``until(t [s], true state)``, called at every sample, ends the run early when True.
    ``variant``: the firmware loop (``device.firmware.VARIANTS``; default the model's
    firmware; ``ours-sil`` the ours firmware's C++ core).
    """
    check_controller(controller)
    fw = make_firmware(model, 1000.0 * latency, variant)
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
                if res.kind != "event":  # the ours firmware's event lines are not garbled
                    self.stats.garbled += 1
                continue
            self.t.append(tick / 1000.0)
            self.states.append(model.s.copy())
            return self.observe(res, tick / 1000.0)
        return None

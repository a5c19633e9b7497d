"""The one closed loop: sample, decide, act, whatever the rig behind it.

Every place a controller drives something goes through :class:`ClosedLoop`:

- :func:`pendulum_twin.control.base.run`: the twin with an idealised firmware
  (:class:`~pendulum_twin.control.base.TwinDevice`, a Plant on the ``dt`` grid);
- :class:`pendulum_twin.control.autopilot.Autopilot`: ``play``'s key ``g``, the real-time
  :class:`~pendulum_twin.sim.live.LiveTwin` (:class:`~pendulum_twin.control.autopilot.LiveTwinDevice`);
- :func:`pendulum_twin.rig.closed_loop.run_in_process` and ``live --control`` /
  ``LiveRig-v0``: the rig's stream through the wire format, the PC-side tracker, the
  end-stop guard and the watchdog (:class:`~pendulum_twin.rig.closed_loop.RigDevice`, on
  an in-process :class:`~pendulum_twin.device.firmware.Firmware` or on the serial link).

(The Observation and Command types are :mod:`pendulum_twin.device.commands`';
:mod:`pendulum_twin.control.base` builds on this module.)  A *device* is anything with

``read() -> Observation | None``
    its next sample (None: the run is over);
``act(command) -> Command``
    carry out the (checked) command decided at that sample; returns what went out (None:
    nothing, e.g. a pulse the rig's guard held back);

and optionally ``refuse(command) -> str | None`` (why it cannot carry a command out:
the longest pulse, the firmware's lengths, pulses only), ``fault(obs) -> str | None``
(a reason to stop acting before deciding, e.g. the rig's watchdog), ``halt(why)`` (told
once when the loop stops acting), ``stop_note`` (what the device does then, added to the
error: the rig's "the motor is braked") and ``name``.

The per-sample checks live here and only here: a controller that raises becomes a
:class:`~pendulum_twin.errors.ControllerError` "<name> raised at the sample t = ... s:
<exception>"; an answer of the wrong type is refused by
:func:`~pendulum_twin.control.base.check_command` ("<name> returned ... at the sample t =
... s"); a command the device refuses is "<name> asked for a <ms> ms pulse at the sample
t = ... s; <why>" (a pulse) or "<name> returned <command> at the sample t = ... s: <why>".
Each stops the loop (``stopped`` says why) and is raised; :meth:`ClosedLoop.run` with
``keep_going`` goes on reading (a rig: braked) instead.  What the loop records: the
time of every sample (``t``) and every command that went out (``sent``: (t [s],
command)).
"""

from __future__ import annotations

from typing import Protocol

from ..device.commands import Command, Idle, Observation, Pulse, Voltage
from ..errors import ControllerError


def check_command(command, t: float, name: str) -> "Command":
    """The command, or a ControllerError naming the controller and the sample time."""
    if command is None or isinstance(command, (Pulse, Voltage, Idle)):
        return command
    raise ControllerError(f"{name} returned {command!r} at the sample t = {t:.3f} s; expected a Pulse, "
                          "a Voltage, BRAKE, COAST or None")


class Device(Protocol):
    """What a controller drives: the next sample, and a command carried out."""

    def read(self) -> Observation | None: ...

    def act(self, command: Command) -> Command: ...


def controller_name(controller) -> str:
    """The name a controller is reported by (its ``name``, else its class's)."""
    return getattr(controller, "name", type(controller).__name__)


def check_controller(controller) -> None:
    """A ControllerError unless ``controller`` has reset() and __call__(observation)."""
    if not (callable(controller) and callable(getattr(controller, "reset", None))):
        raise ControllerError(f"{controller_name(controller)}: a controller needs reset() and "
                              "__call__(observation)")


class ClosedLoop:
    """``controller`` driving ``device``: one sample at a time, sample -> decide -> act.

    Parameters
    ----------
    controller : a :class:`~pendulum_twin.control.base.Controller` (reset here).
    device : a :class:`Device`.
    reset : call ``controller.reset()`` now (a new run).

    Attributes
    ----------
    stopped : why the loop stopped acting (None: it has not).
    t : list of the samples' times [s].
    sent : list of (t [s], command) that went out.
    """

    def __init__(self, controller, device, reset: bool = True):
        check_controller(controller)
        self.controller, self.device = controller, device
        self.name = controller_name(controller)
        self.stopped: str | None = None
        self.t: list[float] = []
        self.sent: list[tuple[float, Command]] = []
        if reset:
            controller.reset()

    @property
    def active(self) -> bool:
        """False once the loop has stopped: it decides and sends nothing more."""
        return self.stopped is None

    def stop(self, why: str) -> None:
        """Decide and send nothing more (the device is told once: ``halt(why)``)."""
        if self.stopped is None:
            self.stopped = why
            halt = getattr(self.device, "halt", None)
            if halt is not None:
                halt(why)

    def decide(self, obs: Observation) -> Command:
        """The controller's checked answer to ``obs`` (a ControllerError naming the sample)."""
        t, name = obs.t, self.name
        try:
            command = self.controller(obs)
        except ControllerError:
            raise
        except Exception as exc:
            raise ControllerError(f"{name} raised at the sample t = {t:.3f} s: {exc!r}") from exc
        command = check_command(command, t, name)
        refuse = getattr(self.device, "refuse", None)
        why = refuse(command) if (refuse is not None and command is not None) else None
        if why:
            if isinstance(command, Pulse):
                raise ControllerError(f"{name} asked for a {command.ms} ms pulse at the sample t = {t:.3f} s; {why}")
            raise ControllerError(f"{name} returned {command!r} at the sample t = {t:.3f} s: {why}")
        return command

    def step(self, obs: Observation) -> Command:
        """One sample: record it, decide, act; returns what went out (None: nothing).

        A ControllerError stops the loop and is raised."""
        self.t.append(obs.t)
        if not self.active:
            return None
        fault = getattr(self.device, "fault", None)
        why = fault(obs) if fault is not None else None
        if why:
            self.stop(why)
            return None
        try:
            command = self.decide(obs)
        except ControllerError as exc:
            note = getattr(self.device, "stop_note", None)
            if not note:
                self.stop(str(exc))
                raise
            err = ControllerError(f"{exc}; {note}")
            self.stop(str(err))
            raise err from (exc.__cause__ or exc)
        out = self.device.act(command)
        if out is not None:
            self.sent.append((obs.t, out))
        return out

    def run(self, keep_going: bool = False) -> "ClosedLoop":
        """Step through the device's samples until it has no more.

        keep_going : after a ControllerError the loop stops acting but reads on (the rig
            brakes; the run's record goes to its end) instead of raising.
        """
        while (obs := self.device.read()) is not None:
            try:
                self.step(obs)
            except ControllerError:
                if not keep_going:
                    raise
        return self

"""The ESP32's firmware loops on a rig model (:class:`~pendulum_twin.device.rig.RigModel`), event by event.

:class:`Firmware` is the board without a clock or a port: bytes are handed to it with
the rig time at which they reach the board (:meth:`Firmware.receive`), and it says when
its next line will be printed (:meth:`Firmware.due`) and prints it (:meth:`Firmware.emit`),
running the physics up to then.  The virtual rig on a pseudo-terminal
(:class:`~pendulum_twin.rig.virtual.VirtualRig`) is this object paced by the wall clock;
the in-process closed loop (:func:`pendulum_twin.rig.closed_loop.run_in_process`) is the
same object driven as fast as the machine goes.  So a controller that runs in the twin
meets exactly the firmware that the pty serves.

The two loops (shared/data/rig/README.md; docs/recordings.md):

``letters``
    a line every 25 ms paced on ``micros``; a key byte that reaches the board before the
    next sample is due is driven at once, to its end (full supply, then brake), and the
    bytes that came in meanwhile after it; the loop then finds 25 ms elapsed and samples
    at once.  So a pulse ends at the sample that follows it.
``millis``
    one loop per 25 ms: it reads ONE byte of a command; a loop that finds no byte
    waiting while a command was being read drives that pulse; every loop then samples.
    A command of n characters therefore starts n + 1 loops after it arrives, and it,
    too, ends at the sample that follows it.

Latency: bytes reach the board ``latency_ms`` after they were written (the round trip of
the USB link and the PC's turn-around put on the command path).
"""

from __future__ import annotations

import logging
import math
from collections import deque

from ..errors import ParameterError
from .clock import SAMPLE_PERIOD_MS
from .wire import MillisCommandParser, decode_letters

log = logging.getLogger(__name__)


class Firmware:
    """One of the rig's firmware loops on a rig model.

    Parameters
    ----------
    model : RigModel
        The rig (physics, sensors, faults); its ``firmware`` names the loop.
    latency_ms : float
        Delay from a byte's write to its arrival at the board [ms].

    Attributes
    ----------
    ignored_commands : list of int
        millis: commands the virtual board refused because the real one would hang
        (``delay()`` of a negative number: a first byte below ``'0'``).
    """

    def __init__(self, model, latency_ms: float = 0.0):
        if not (math.isfinite(latency_ms) and latency_ms >= 0):
            raise ParameterError(f"latency {latency_ms!r} ms: expected a number >= 0", argument="latency")
        self.model = model
        self.latency_ms = float(latency_ms)
        self.ignored_commands: list[int] = []
        self.restart()

    def restart(self) -> None:
        """Forget the bytes in flight and the command being read (power-on, a reboot)."""
        self._inbox: deque[tuple[float, int]] = deque()  # (arrival tick [ms], byte)
        self._parser = MillisCommandParser()
        self._next = self.model.tick  # letters: next sample; millis: next loop [ms]

    # -- input ------------------------------------------------------------------------
    def receive(self, data: bytes, tick: float) -> None:
        """Bytes written at rig time ``tick`` [ms]; they arrive ``latency_ms`` later."""
        arrival = float(tick) + self.latency_ms
        for b in data:
            self._inbox.append((arrival, b))

    # -- output -------------------------------------------------------------------------
    def due(self) -> int:
        """Rig time [ms] of the next line, given the bytes received so far.

        Bytes received later can move it only if they arrive before it.
        """
        m = self.model
        nxt = max(self._next, m.tick)
        if m.firmware == "letters":
            plan, _ = self._letters_plan(nxt)
            return plan[-1][0] + abs(plan[-1][1]) if plan else nxt
        ms = self._millis_pulse(nxt)
        return nxt + (abs(ms) if ms else 0)

    def emit(self) -> tuple[int, bytes, str]:
        """Run the loop to its next line: (rig time [ms], the line, its kind: "sample",
        "glitch" or "noise")."""
        m = self.model
        nxt = max(self._next, m.tick)
        if m.firmware == "letters":
            plan, used = self._letters_plan(nxt)
            for _ in range(used):
                self._inbox.popleft()
            for start, ms in plan:
                m.advance_to(start)
                m.drive(ms)
            m.advance_to(nxt if not plan else m.tick)
        else:
            m.advance_to(nxt)
            if self._inbox and self._inbox[0][0] <= nxt:
                self._parser.feed_byte(self._inbox.popleft()[1])
            else:
                ms = self._parser.idle()
                if ms is not None and self._parser.sign > 0 and ms < 0:
                    self.ignored_commands.append(ms)
                    log.warning("virtual rig: ignored a command that would hang the firmware (delay(%d))", ms)
                elif ms:
                    m.drive(ms)
        line, kind = m.sample_line()
        self._next = m.tick + SAMPLE_PERIOD_MS
        return m.tick, line, kind

    # -- the loops' plans ---------------------------------------------------------------
    def _letters_plan(self, nxt: int) -> tuple[list[tuple[int, int]], int]:
        """letters: the pulses (start tick, signed ms) run before the sample due at
        ``nxt``, and how many bytes of the inbox they use."""
        plan: list[tuple[int, int]] = []
        t = self.model.tick
        used = 0
        for arrival, byte in self._inbox:
            # before any pulse: a byte that came before the sample was due; after one:
            # a byte that came in while it drove (the firmware's while (Serial.available()))
            if (arrival >= nxt) if not plan else (arrival > t):
                break
            used += 1
            for ms in decode_letters(bytes([byte])):
                start = max(t, int(math.floor(arrival)))
                plan.append((start, ms))
                t = start + abs(ms)
        return plan, used

    def _millis_pulse(self, loop: int) -> int | None:
        """millis: the signed pulse the loop at tick ``loop`` drives (None: it reads a byte
        or has no command)."""
        if self._inbox and self._inbox[0][0] <= loop:
            return None
        p = self._parser
        if not p.in_command:
            return None
        ms = p.sign * p.value
        return None if (p.sign > 0 and ms < 0) else ms



def run_offline(firmware: Firmware, duration_ms: float, writes=()) -> list[tuple]:
    """The board with no wall clock and no port: what the virtual rig would stream.

    writes : [(rig time [ms], bytes)], the bytes as if written to the port then (they
        arrive ``firmware.latency_ms`` later, as on the virtual rig);
    duration_ms : lines are emitted while they are due by this rig time [ms].
    Returns every line as (rig time [ms], the line, its kind, the true state then
    (N_STATE,)).  Synthetic recordings are this run (:mod:`pendulum_twin.data.synthetic`);
    :class:`~pendulum_twin.rig.virtual.VirtualRig` is the same loop paced by the wall clock.
    """
    for tick, data in sorted(writes, key=lambda w: w[0]):
        firmware.receive(bytes(data), float(tick))
    lines = []
    while firmware.due() <= duration_ms:
        tick, line, kind = firmware.emit()
        lines.append((tick, line, kind, firmware.model.s.copy()))
    return lines

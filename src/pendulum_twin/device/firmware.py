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

``ours`` (this project's firmware: :class:`TickFirmware`)
    non-blocking: its core (:class:`~pendulum_twin.device.ours.OursCore`, the Python
    model, or :class:`~pendulum_twin.device.sil.SilCore`, the C++ compiled for the PC:
    the variant ``ours-sil``) is polled on the rig's millisecond ticks: the bytes that
    reached the board by then, the encoder's count, the accelerometer read at each
    sample; it sets the bridge (a pulse, a PWM duty, brake, coast) and prints samples
    during pulses too, and event lines.  A byte is read at the first tick at or after
    its arrival.  The physics runs in one piece between the core's wake-ups (its next
    sample, a byte's arrival) and a tick at a time while it drives (the safeties watch
    every pass).

Latency: bytes reach the board ``latency_ms`` after they were written (the round trip of
the USB link and the PC's turn-around put on the command path).

Every loop has ``due()`` (the rig time of its next step) and ``step()`` (run to it: the
lines printed then, maybe none for ``ours``), and ``emit()`` (the next line).
"""

from __future__ import annotations

import logging
import math
from collections import deque

from ..errors import LinkError, ParameterError
from .clock import SAMPLE_PERIOD_MS
from .commands import IDLE, duty_value
from .ours import COAST, DRIVE, FULL_DUTY, OursCore
from .wire import FIRMWARES, MillisCommandParser, decode_letters, parse_line

#: The firmwares a virtual board runs, by name: each protocol of
#: :data:`~pendulum_twin.device.wire.FIRMWARES`, and ``ours-sil``: the ``ours`` firmware's
#: compiled C++ core (:mod:`pendulum_twin.device.sil`) in place of its Python model.
VARIANTS = (*FIRMWARES, "ours-sil")

log = logging.getLogger(__name__)

#: The board's serial receive buffer [bytes] (the ESP32 Arduino core's default): bytes the
#: firmware has not read yet beyond it are dropped, as the UART drops them, and counted
#: (``dropped_input``), so a client that floods the port cannot queue work without bound.
RX_BUFFER = 256


def _receive(fw, data: bytes, tick: float) -> None:
    """Bytes written at rig time ``tick`` [ms] into ``fw``'s inbox (arriving
    ``latency_ms`` later), at most :data:`RX_BUFFER` unread; the rest dropped and counted."""
    arrival = float(tick) + fw.latency_ms
    room = max(0, RX_BUFFER - len(fw._inbox))
    kept = data[:room]
    fw._inbox.extend((arrival, b) for b in kept)
    lost = len(data) - len(kept)
    if lost:
        if not fw.dropped_input:
            log.warning("virtual rig: the board's %d-byte receive buffer is full: command bytes dropped",
                        RX_BUFFER)
        fw.dropped_input += lost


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
        self.dropped_input = 0  #: command bytes dropped: the receive buffer was full
        self.restart()

    def restart(self) -> None:
        """Forget the bytes in flight and the command being read (power-on, a reboot)."""
        self._inbox: deque[tuple[float, int]] = deque()  # (arrival tick [ms], byte)
        self._parser = MillisCommandParser()
        self._next = self.model.tick  # letters: next sample; millis: next loop [ms]

    # -- input ------------------------------------------------------------------------
    def receive(self, data: bytes, tick: float) -> None:
        """Bytes written at rig time ``tick`` [ms]; they arrive ``latency_ms`` later (at
        most :data:`RX_BUFFER` unread: the rest is dropped, counted in ``dropped_input``)."""
        _receive(self, data, tick)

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

    def step(self) -> list[tuple[int, bytes, str]]:
        """Run to :meth:`due`: the lines printed then (one, for these loops)."""
        return [self.emit()]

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


class TickFirmware:
    """The ``ours`` firmware on a rig model: its core polled on the rig's ms ticks.

    Parameters
    ----------
    model : RigModel
        The rig (``firmware="ours"``).
    latency_ms : float
        Delay from a byte's write to its arrival at the board [ms].
    sil : bool
        Run the C++ core compiled for the PC (:class:`~pendulum_twin.device.sil.SilCore`;
        built on first use, :class:`~pendulum_twin.errors.FirmwareBuildError` without a
        compiler) instead of its Python model.
    every_tick : bool
        Poll the core at every tick, not only at its wake-ups (the same lines and states:
        between wake-ups a pass has nothing to do; ``tests/test_firmware.py`` holds it).

    ``due``/``step``/``emit``/``receive``/``restart`` as :class:`Firmware`'s; the lines'
    kinds are "sample", "glitch", "noise" and "event" (the firmware's ``#`` lines).
    """

    def __init__(self, model, latency_ms: float = 0.0, sil: bool = False, every_tick: bool = False):
        if model.firmware != "ours":
            raise LinkError(f"the ours firmware on a rig model of the {model.firmware} firmware's lines; "
                            "make it RigModel(firmware='ours')")
        if not (math.isfinite(latency_ms) and latency_ms >= 0):
            raise ParameterError(f"latency {latency_ms!r} ms: expected a number >= 0", argument="latency")
        self.model = model
        self.latency_ms = float(latency_ms)
        self.sil = bool(sil)
        self.every_tick = bool(every_tick)
        self.ignored_commands: list[int] = []  # as Firmware's: the ours board ignores none silently
        self.dropped_input = 0  #: command bytes dropped: the receive buffer was full
        self._supply = model.params.drive.supply_voltage
        self.restart()

    def restart(self) -> None:
        """Power-on (a reboot): a fresh core, begun at the next step; the bytes in flight lost."""
        if self.sil:
            from .sil import SilCore
            self.core = SilCore(self._accel)
        else:
            self.core = OursCore(self._accel)
        self._inbox: deque[tuple[float, int]] = deque()
        self._out: deque[tuple[int, bytes, str]] = deque()
        self._polled: int | None = None  # the tick of the last pass
        self._until_us = 0  # us from the last pass to the next one due
        self._u = IDLE["brake"]  # the engine's command, as the bridge was set
        self._drive: tuple | None = None  # a full-duty drive: (start tick, sign, (start us, seq))

    def _accel(self) -> tuple[int, int, int]:
        s = self.model.read()
        return s.ax, s.ay, s.az

    def receive(self, data: bytes, tick: float) -> None:
        """Bytes written at rig time ``tick`` [ms]; they arrive ``latency_ms`` later (at
        most :data:`RX_BUFFER` unread: the rest is dropped, counted in ``dropped_input``)."""
        _receive(self, data, tick)

    def due(self) -> int:
        """Rig time [ms] of the next step: a pass of the core (a line printed earlier and
        not yet emitted: its tick)."""
        if self._out:
            return self._out[0][0]
        if self._polled is None:
            return self.model.tick
        nxt = self._polled + (1 if self.every_tick else max(1, -(-self._until_us // 1000)))
        if self._inbox:
            nxt = min(nxt, max(self._polled + 1, math.ceil(self._inbox[0][0])))
        return nxt

    def step(self) -> list[tuple[int, bytes, str]]:
        """Run to :meth:`due`: the lines printed then, (rig time [ms], line, kind) each."""
        if not self._out:
            self._pass()
        out = list(self._out)
        self._out.clear()
        return out

    def emit(self) -> tuple[int, bytes, str]:
        """Run to the next line printed: (rig time [ms], the line, its kind)."""
        while not self._out:
            self._pass()
        return self._out.popleft()

    def _pass(self) -> None:
        m = self.model
        t = self.due()
        m.hold(t - m.tick, self._u)  # the bridge as the last pass set it
        data = bytearray()
        while self._inbox and self._inbox[0][0] <= t:
            data.append(self._inbox.popleft()[1])
        if data:
            self.core.feed(bytes(data))
        now = m.micros
        if self._polled is None:
            self.core.begin(now)
        bridge = self.core.poll(now, m.encoder())  # (mode, duty, until due [us], start [us], seq)
        self._polled, self._until_us = t, bridge[2]
        self._set_bridge(bridge, t)
        for line in self.core.take().splitlines(keepends=True):
            self._out.append((t, *self._kind(line)))

    def _set_bridge(self, bridge: tuple, tick: int) -> None:
        """The bridge as the pass left it, from now on; a full-duty drive that ended (or was
        replaced) goes into the model's ``pulses`` as (start tick, signed ms driven)."""
        mode, duty, _, start, seq = bridge
        full = mode == DRIVE and abs(duty) == FULL_DUTY
        ident = (start, seq) if full else None
        if self._drive is not None and self._drive[2] != ident:
            begun, sign, _ = self._drive
            self.model.pulses.append((begun, sign * (tick - begun)))
            self._drive = None
        if full and self._drive is None:
            self._drive = (tick, 1 if duty > 0 else -1, ident)
        self._u = (IDLE["coast"] if mode == COAST else duty_value(duty, self._supply) if mode == DRIVE
                   else IDLE["brake"])

    def _kind(self, line: bytes) -> tuple[bytes, str]:
        m = self.model
        if line.startswith(b"#"):
            kind = "event"
        else:
            res = parse_line(line, "ours")
            kind = "glitch" if getattr(res, "glitch", None) else "sample"
        if m.noise_rate and m.rng.random() < m.noise_rate:
            return m._corrupt(line), "noise"
        return line, kind


def make_firmware(model, latency_ms: float = 0.0, variant: str | None = None):
    """The firmware loop of ``variant`` (one of :data:`VARIANTS`; default the model's
    ``firmware``) on ``model``: :class:`TickFirmware` for ``ours`` and ``ours-sil``, else
    :class:`Firmware`."""
    variant = model.firmware if variant is None else variant
    if variant not in VARIANTS:
        raise LinkError(f"firmware '{variant}' is not one of {', '.join(VARIANTS)}")
    if protocol(variant) != model.firmware:
        raise LinkError(f"firmware '{variant}' on a rig model of the {model.firmware} firmware's lines")
    if model.firmware == "ours":
        return TickFirmware(model, latency_ms, sil=variant == "ours-sil")
    return Firmware(model, latency_ms)


def protocol(variant: str) -> str:
    """The protocol (lines and commands, :data:`~pendulum_twin.device.wire.FIRMWARES`) a
    firmware variant speaks: ``ours-sil`` speaks ``ours``."""
    if variant not in VARIANTS:
        raise LinkError(f"firmware '{variant}' is not one of {', '.join(VARIANTS)}")
    return "ours" if variant == "ours-sil" else variant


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
        for tick, line, kind in firmware.step():
            lines.append((tick, line, kind, firmware.model.s.copy()))
    return lines

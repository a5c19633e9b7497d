"""A live session with the rig: the link, the recorder and the shadow twin, one poll at a time.

:class:`LiveSession` is what ``pendulum-twin live`` runs and what a window drives: call
:meth:`LiveSession.poll` once per frame (it reads whatever lines have arrived, records
them, advances the twin and returns the new comparisons) and :meth:`LiveSession.press`
for a key.  Nothing in it blocks for longer than the link's ``poll`` time, except a
reconnect after the port vanished (bounded by the link's ``reconnect_timeout``).

``live --control`` puts a closed loop on the session's samples (:func:`attach_loop`) and
checks the link each poll (:func:`watch`: a port that gives no rig's lines, silence).
"""

from __future__ import annotations

import math
import sys
from collections import Counter
from typing import Callable

from ..device.clock import SAMPLE_PERIOD, time_step
from ..device.commands import KEY_PULSES
from ..device.wire import FIRMWARES, Garbled, Sample, check_firmware, format_pulse, is_boot_banner, parse_line
from ..errors import LinkError
from .link import SerialLink, StreamRecorder
from .shadow import Comparison, ShadowTwin


class LiveStatus:
    """Counters of a live session and the latest rig/twin comparison."""

    def __init__(self):
        self.t = 0.0  # seconds since the port was opened
        self.samples = 0
        self.glitches = 0
        self.garbled = Counter()  # Garbled.kind -> count
        self.examples = {}  # Garbled.kind -> the first such line
        self.other_firmware = 0  # garbled lines that the other firmware's shape accepts
        self.resets = 0
        self.commands_sent = 0
        self.commands_failed = 0
        self.last: Comparison | None = None

    def line(self) -> str:
        """One status line (the headless display prints it)."""
        s = f"t {self.t:6.1f} s  rows {self.samples:5d}"
        c = self.last
        if c is not None:
            s += (f"  x rig {c.x_rig * 100:+6.1f} twin {c.x_twin * 100:+6.1f} cm"
                  f"  angle rig {math.degrees(c.angle_rig):+6.1f} twin {math.degrees(c.theta_twin):+6.1f} deg")
        n_bad = sum(self.garbled.values())
        if n_bad or self.glitches:
            s += f"  garbled {n_bad} glitches {self.glitches}"
        return s


def _stderr(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


class LiveSession:
    """The rig's stream in, commands out, recorded, with the twin alongside.

    Parameters
    ----------
    link : SerialLink
        An open link.
    firmware : {"letters", "millis"}
        The rig's firmware (line shape and command format).
    twin : ShadowTwin
        The shadow twin (gets the same commands, clocked by the samples).
    recorder : StreamRecorder or None
        Where the stream is recorded.
    on_message : callable
        Called with a line of text for every reset (default: print to stderr).
    on_sample : callable or None
        Called with every well-formed sample and its PC receive time [s], after it was
        recorded (``live --control`` puts its closed loop here).
    """

    def __init__(self, link: SerialLink, firmware: str, twin: ShadowTwin,
                 recorder: StreamRecorder | None = None,
                 on_message: Callable[[str], None] = _stderr,
                 on_sample: Callable[[Sample, float], None] | None = None):
        self.link = link
        self.firmware = check_firmware(firmware)
        self.twin = twin
        self.recorder = recorder
        self.on_message = on_message
        self.on_sample = on_sample
        self.status = LiveStatus()
        self._last_micros = None
        self._banner = False  # a boot banner was seen since the last sample
        self._pc_us = None  # the last `time` given to a sample without micros [us]

    # -- commands ---------------------------------------------------------------------
    def send_pulse(self, ms: int) -> bool:
        """Ask the rig for a pulse (signed ms, negative = left); the twin gets it too."""
        if self.link.send(format_pulse(ms, self.firmware)):
            self.status.commands_sent += 1
            if self.recorder:
                self.recorder.note_sent(ms)
            self.twin.command(ms, self.link.now())
            return True
        self.status.commands_failed += 1
        return False

    def press(self, key: str) -> bool:
        """One of the rig's keys (a s d f ; l k j); other keys are ignored (False)."""
        return key in KEY_PULSES and self.send_pulse(KEY_PULSES[key])

    # -- the stream -----------------------------------------------------------------------
    def poll(self) -> list[Comparison]:
        """Handle the lines that have arrived; the new rig/twin comparisons."""
        new = []
        batch = self.link.read_lines()
        for j, (pc_t, line) in enumerate(batch):
            # lines that came in one read left the rig one loop (>= 25 ms) apart: spread
            # them back from the arrival, so a clock without micros still rises
            c = self.handle_line(line, pc_t, pc_t - (len(batch) - 1 - j) * SAMPLE_PERIOD)
            if c is not None:
                new.append(c)
        self.status.t = self.link.now()
        return new

    def handle_line(self, line: bytes, pc_t: float, sent_t: float | None = None) -> Comparison | None:
        """One whole line received at PC time ``pc_t`` [s].

        ``sent_t`` [s, PC clock]: when the rig sent it, if known better than ``pc_t``;
        the clock of a firmware without time stamps (``time`` in the recording).
        """
        st = self.status
        res = parse_line(line, self.firmware)
        if isinstance(res, Garbled):
            if is_boot_banner(line):
                self._banner = True
            st.garbled[res.kind] += 1
            st.examples.setdefault(res.kind, res)
            if not isinstance(parse_line(line), Garbled):
                st.other_firmware += 1
            return None
        # a reset shows as the ROM's banner and (letters) as micros going back; a banner
        # before any sample is the reset that opening the port gives many ESP32 boards
        went_back = (res.micros is not None and self._last_micros is not None
                     and time_step(self._last_micros, res.micros)[1])
        if (self._banner and st.samples) or went_back:
            self._reset(pc_t, res.micros if went_back else None)
        self._banner = False
        self._last_micros = res.micros
        time_us = None
        if res.micros is None:
            # the millis firmware sends no time stamp: its `time` is the PC's [us],
            # strictly rising like a real micros column
            t = round((pc_t if sent_t is None else sent_t) * 1e6)
            time_us = self._pc_us = t if self._pc_us is None else max(t, self._pc_us + 1)
        if self.recorder:
            self.recorder.write(res, pc_t, time_us)
        st.samples += 1
        if res.glitch:
            st.glitches += 1
        c = self.twin.observe(res, pc_t, time_us)
        if c is not None:
            st.last = c
        if self.on_sample is not None:
            self.on_sample(res, pc_t)
        return c

    def _reset(self, pc_t: float, micros: int | None) -> None:
        self.status.resets += 1
        self.twin.rig_reset()
        where = ""
        if self.recorder and self.recorder.rows_in_file:
            where = f"; recording goes on in {self.recorder.new_segment()}"
        clock = f" (micros {self._last_micros} -> {micros})" if micros is not None else ""
        self.on_message(f"live: {pc_t:7.2f} s  the rig was reset{clock}{where}")

    def close(self) -> None:
        self.link.close()
        if self.recorder:
            self.recorder.close()


def attach_loop(session: LiveSession, controller, params, send: Callable[[int], bool] | None = None,
                time_scale: float = 1.0):
    """A :class:`~pendulum_twin.rig.closed_loop.ClosedLoop` on the session's samples
    (``live --control``); it acts once the link has given ``READY_SAMPLES`` well-formed
    samples and stops when the rig is reset.

    ``send(ms) -> bool`` sends a pulse (default :meth:`LiveSession.send_pulse`; a dry run
    gives one that only says what it would send); ``time_scale``: the virtual rig's speed.
    """
    from .closed_loop import READY_SAMPLES, ClosedLoop

    loop = ClosedLoop(controller, params, controller.actuation, send or session.send_pulse,
                      time_scale=time_scale)
    state = {"resets": 0}

    def on_sample(sample, pc_t):
        if session.status.samples < READY_SAMPLES:
            return
        if session.status.resets != state["resets"]:
            loop.stop("the rig was reset (its clock and encoder restarted)")
        loop.on_sample(sample, pc_t)

    session.on_sample = on_sample
    return loop


def watch(loop, session: LiveSession, firmware: str, silence: float, port: str) -> None:
    """Refuse a port that is not a rig (fewer than ``READY_SAMPLES`` lines in the
    firmware's format within ``silence`` s: :class:`~pendulum_twin.errors.LinkError`);
    stop the controller on silence."""
    from .closed_loop import READY_SAMPLES
    link = session.link
    if session.status.samples < READY_SAMPLES and link.now() > silence:
        other = [f for f in FIRMWARES if f != firmware][0]
        raise LinkError(f"{port}: {session.status.samples} lines in the {firmware} firmware's format "
                        f"within {silence:g} s: not a rig, or not this firmware (--firmware {other}?); "
                        "no pulse was sent")
    if loop.active and any(e.kind == "silence" for e in link.events):
        loop.stop("the rig fell silent")

"""A live session with the rig: the link, the recorder and the shadow twin, one poll at a time.

:class:`LiveSession` is what ``pendulum-twin live`` runs and what a window drives: call
:meth:`LiveSession.poll` once per frame (it handles whatever lines have arrived, records
them, advances the twin and returns the new comparisons) and :meth:`LiveSession.press`
for a key.  Nothing in it blocks for longer than the link's ``poll`` time, except (on
the reading thread) a reconnect after the port vanished (bounded by the link's
``reconnect_timeout``).

Two ways to read the port.  By default :meth:`~LiveSession.poll` reads it itself.  After
:meth:`LiveSession.start` (what ``live`` does) a thread of its own reads it
(:class:`~pendulum_twin.rig.realtime.LinkReader`): it stamps each line on arrival,
parses it, puts it on a queue for :meth:`~LiveSession.poll` (the main thread: status,
recorder, shadow twin, display) and then hands each well-formed sample to ``on_sample``
on that thread: ``live --control``'s closed loop decides there, with the sample's
deadline, whatever the main thread is doing.  Commands from either thread go out through
the link's lock (one writer at a time); their bookkeeping (the counters, the recording's
``sent`` column, the shadow twin) is queued in order with the lines.

``live --control`` puts a closed loop on the session's samples (:func:`attach_loop`) and
checks the link each poll (:func:`watch`: a port that gives no rig's lines, silence).
"""

from __future__ import annotations

import math
import queue
import sys
from collections import Counter
from typing import Callable

from ..device.clock import SAMPLE_PERIOD, time_step
from ..device.commands import KEY_PULSES
from ..device.wire import (FIRMWARES, Garbled, Sample, check_firmware, format_pulse, is_boot_banner, parse_event,
                           parse_line)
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
        self.other_firmware = 0  # garbled lines that another firmware's shape accepts
        self.other_name: str | None = None  # ... the last such firmware
        self.resets = 0
        self.commands_sent = 0
        self.commands_failed = 0
        self.events = Counter()  # the ours firmware's event lines: Event.kind -> count
        self.firmware_version: str | None = None  # its version line's text
        self.last: Comparison | None = None

    def line(self) -> str:
        """One status line (the headless display prints it)."""
        s = f"t {self.t:6.1f} s  rows {self.samples:5d}"
        c = self.last
        if c is not None:
            s += (f"  x rig {c.x_rig * 100:+6.1f} twin {c.x_twin * 100:+6.1f} cm"
                  f"  angle rig {math.degrees(c.angle_rig):+6.1f} twin {math.degrees(c.theta_twin_wrapped):+6.1f} deg")
        n_bad = sum(self.garbled.values())
        if n_bad or self.glitches:
            s += f"  garbled {n_bad} glitches {self.glitches}"
        return s


def _stderr(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


class SampleStream:
    """Lines to samples, and the board's resets: the state of the stream as read, kept by
    whichever thread reads the link.

    :meth:`classify` parses a line in the firmware's shape and says whether the board was
    reset before it: its ROM banner then a sample (a banner before any sample is the reset
    that opening the port gives many ESP32 boards), or ``micros`` going back (letters).
    ``samples`` and ``resets`` count the well-formed lines and the resets so far.
    """

    def __init__(self, firmware: str):
        self.firmware = check_firmware(firmware)
        self.samples = 0
        self.resets = 0
        self._last_micros: int | None = None
        self._banner = False  # a boot banner was seen since the last sample

    def classify(self, line: bytes) -> tuple[Sample | Garbled, tuple | None]:
        """(The Sample or Garbled, None or (micros before, micros after or None) when the
        board was reset before this sample)."""
        res = parse_line(line, self.firmware)
        if isinstance(res, Garbled):
            if is_boot_banner(line):
                self._banner = True
            return res, None
        went_back = (res.micros is not None and self._last_micros is not None
                     and time_step(self._last_micros, res.micros)[1])
        reset = None
        if (self._banner and self.samples) or went_back:
            reset = (self._last_micros, res.micros if went_back else None)
            self.resets += 1
        self._banner = False
        self._last_micros = res.micros
        self.samples += 1
        return res, reset


class LiveSession:
    """The rig's stream in, commands out, recorded, with the twin alongside.

    Parameters
    ----------
    link : SerialLink
        An open link.
    firmware : {"letters", "millis", "ours"}
        The rig's firmware (line shape and command format).
    twin : ShadowTwin
        The shadow twin (gets the same commands, clocked by the samples).
    recorder : StreamRecorder or None
        Where the stream is recorded.
    on_message : callable
        Called with a line of text for every reset (default: print to stderr).
    on_sample : callable or None
        Called with every well-formed sample and its receive time [s, the link's clock;
        spread back a sample period per line that came after it in the same read]: on
        the main thread after it was recorded, or after :meth:`start` on the reading
        thread as soon as it was queued (``live --control`` puts its closed loop here).
    time_scale : float
        Board seconds per PC second (a virtual rig's speed; 1 on a real rig).
    """

    def __init__(self, link: SerialLink, firmware: str, twin: ShadowTwin,
                 recorder: StreamRecorder | None = None,
                 on_message: Callable[[str], None] = _stderr,
                 on_sample: Callable[[Sample, float], None] | None = None,
                 time_scale: float = 1.0):
        self.link = link
        self.firmware = check_firmware(firmware)
        self.twin = twin
        self.recorder = recorder
        self.on_message = on_message
        self.on_sample = on_sample
        self.time_scale = float(time_scale)
        self.status = LiveStatus()
        self.stream = SampleStream(self.firmware)
        self.reader = None  # the LinkReader after start()
        self._events: queue.SimpleQueue | None = None
        self._pc_us = None  # the last `time` given to a sample without micros [us]

    # -- the reading thread -----------------------------------------------------------------
    def start(self, priority: bool = True):
        """Read the link on a thread of its own from now on (see the module's notes); with
        ``priority``, at a raised priority where the system allows it.  Returns the
        :class:`~pendulum_twin.rig.realtime.LinkReader`."""
        from .realtime import LinkReader
        if self.reader is None:
            self._events = queue.SimpleQueue()
            self.reader = LinkReader(self.link, self._read_on_thread, lambda exc: self._events.put(("error", exc)),
                                     self.time_scale, priority).start()
        return self.reader

    def _read_on_thread(self, line: bytes, pc_t: float, sent_t: float) -> None:
        res, reset = self.stream.classify(line)
        self._events.put(("line", line, pc_t, sent_t, res, reset))
        if self.on_sample is not None and not isinstance(res, Garbled):
            self.on_sample(res, sent_t)

    def stop(self) -> None:
        """Stop the reading thread (if started) and handle what it had queued."""
        if self.reader is not None:
            self.reader.stop()
            self._drain(raise_errors=False)

    # -- commands ---------------------------------------------------------------------
    def send_pulse(self, ms: int) -> bool:
        """Ask the rig for a pulse (signed ms, negative = left); the twin gets it too.
        From any thread after :meth:`start` (the bookkeeping is queued with the lines)."""
        ok = self.link.send(format_pulse(ms, self.firmware))
        if self._events is not None:
            self._events.put(("sent", ms, self.link.now(), ok))
        else:
            self._sent(ms, self.link.now(), ok)
        return ok

    def _sent(self, ms: int, t: float, ok: bool) -> None:
        if ok:
            self.status.commands_sent += 1
            if self.recorder:
                self.recorder.note_sent(ms)
            self.twin.command(ms, t)
        else:
            self.status.commands_failed += 1

    def press(self, key: str) -> bool:
        """One of the rig's keys (a s d f ; l k j); other keys are ignored (False)."""
        return key in KEY_PULSES and self.send_pulse(KEY_PULSES[key])

    # -- the stream -----------------------------------------------------------------------
    def poll(self) -> list[Comparison]:
        """Handle the lines that have arrived (waiting up to the link's ``poll`` s for
        one); the new rig/twin comparisons.  After :meth:`start`, an error of the reading
        thread (a port gone for good, a controller's error) is raised here."""
        if self._events is not None:
            new = self._drain(wait=self.link.poll)
        else:
            new = []
            batch = self.link.read_lines()
            period = SAMPLE_PERIOD / self.time_scale
            for j, (pc_t, line) in enumerate(batch):
                # lines that came in one read left the rig one loop (>= 25 ms) apart: spread
                # them back from the arrival, so a clock without micros still rises
                c = self.handle_line(line, pc_t, pc_t - (len(batch) - 1 - j) * period)
                if c is not None:
                    new.append(c)
        self.status.t = self.link.now()
        return new

    def _drain(self, wait: float = 0.0, raise_errors: bool = True) -> list[Comparison]:
        new = []
        events = self._events
        try:
            ev = events.get(timeout=wait) if wait > 0 else events.get_nowait()
        except queue.Empty:
            return new
        while True:
            kind = ev[0]
            if kind == "line":
                c = self._consume(*ev[1:])
                if c is not None:
                    new.append(c)
            elif kind == "sent":
                self._sent(*ev[1:])
            elif raise_errors:
                raise ev[1]
            try:
                ev = events.get_nowait()
            except queue.Empty:
                return new

    def handle_line(self, line: bytes, pc_t: float, sent_t: float | None = None) -> Comparison | None:
        """One whole line received at PC time ``pc_t`` [s].

        ``sent_t`` [s, PC clock]: when the rig sent it, if known better than ``pc_t``;
        the clock of a firmware without time stamps (``time`` in the recording), and the
        receive time ``on_sample`` gets.
        """
        res, reset = self.stream.classify(line)
        c = self._consume(line, pc_t, sent_t, res, reset)
        if self.on_sample is not None and not isinstance(res, Garbled):
            self.on_sample(res, pc_t if sent_t is None else sent_t)
        return c

    def _consume(self, line: bytes, pc_t: float, sent_t: float | None, res, reset) -> Comparison | None:
        """The main thread's part of a line: counters, recording, shadow twin."""
        st = self.status
        if isinstance(res, Garbled) and res.kind == "event":
            self._event(parse_event(line), pc_t)
            return None
        if isinstance(res, Garbled):
            st.garbled[res.kind] += 1
            st.examples.setdefault(res.kind, res)
            other = next((f for f in FIRMWARES if f != self.firmware
                          and not isinstance(parse_line(line, f), Garbled)), None)
            if other is not None:
                st.other_firmware += 1
                st.other_name = other
            return None
        if reset is not None:
            self._reset(pc_t, *reset)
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
        return c

    def _event(self, ev, pc_t: float) -> None:
        """An event line of the ours firmware: counted; what it refused or stopped said."""
        self.status.events[ev.kind] += 1
        if ev.kind == "version":
            self.status.firmware_version = ev.text
        elif ev.kind in ("error", "refused", "stop"):
            self.on_message(f"live: {pc_t:7.2f} s  the rig: {ev.kind} (its line {ev.seq}): {ev.text}")

    def _reset(self, pc_t: float, before: int | None, micros: int | None) -> None:
        self.status.resets += 1
        self.twin.rig_reset()
        where = ""
        if self.recorder and self.recorder.rows_in_file:
            where = f"; recording goes on in {self.recorder.new_segment()}"
        clock = f" (micros {before} -> {micros})" if micros is not None else ""
        self.on_message(f"live: {pc_t:7.2f} s  the rig was reset{clock}{where}")

    def close(self) -> None:
        """Stop the reading thread, close the link and the recording."""
        self.stop()
        self.link.close()
        if self.recorder:
            self.recorder.close()


def attach_loop(session: LiveSession, controller, params, send: Callable[[int], bool] | None = None,
                time_scale: float | None = None):
    """A :class:`~pendulum_twin.rig.closed_loop.ClosedLoop` on the session's samples
    (``live --control``); it acts once the link has given ``READY_SAMPLES`` well-formed
    samples and stops when the rig is reset (and is given no more samples: the board's
    clock restarted).  Each sample's decision has its deadline
    (:func:`pendulum_twin.rig.realtime.deadline`, from its receive time).

    ``send(ms) -> bool`` sends a pulse (default :meth:`LiveSession.send_pulse`; a dry run
    gives one that only says what it would send); ``time_scale``: the virtual rig's speed
    (default the session's).
    """
    from .closed_loop import READY_SAMPLES, ClosedLoop
    from .realtime import deadline

    scale = session.time_scale if time_scale is None else time_scale
    loop = ClosedLoop(controller, params, controller.actuation, send or session.send_pulse,
                      time_scale=scale, now=session.link.now)
    stream = session.stream
    resets = stream.resets

    def on_sample(sample, rx):
        if stream.samples < READY_SAMPLES:
            return
        if stream.resets != resets:
            loop.stop("the rig was reset (its clock and encoder restarted)")
            return
        if loop.stats.priority is None:  # where the decisions run, for the report
            reader = session.reader
            loop.stats.priority = reader.priority if reader is not None else "main thread (poll)"
        loop.on_sample(sample, rx, deadline(rx, scale))

    session.on_sample = on_sample
    return loop


def watch(loop, session: LiveSession, firmware: str, silence: float, port: str) -> None:
    """Refuse a port that is not a rig (fewer than ``READY_SAMPLES`` lines in the
    firmware's format within ``silence`` s: :class:`~pendulum_twin.errors.LinkError`);
    stop the controller on silence."""
    from .closed_loop import READY_SAMPLES
    link = session.link
    if session.status.samples < READY_SAMPLES and link.now() > silence:
        other = " or ".join(f for f in FIRMWARES if f != firmware)
        raise LinkError(f"{port}: {session.status.samples} lines in the {firmware} firmware's format "
                        f"within {silence:g} s: not a rig, or not this firmware (--firmware {other}?); "
                        "no pulse was sent")
    if loop.active and any(e.kind == "silence" for e in link.events):
        loop.stop("the rig fell silent")

"""The serial link to the rig (pyserial) and the raw-stream recorder.

:class:`SerialLink` reads whole lines from the port and survives what a lab bench does
to a USB cable: silence (reported once per episode, and again when data is back), a
port that vanishes (the partial line is dropped and counted, the port is reopened
every ``retry_every`` s until ``reconnect_timeout``; then :class:`~pendulum_twin.errors.
LinkError` with a clear message).  It never raises pyserial's own exceptions.  The port
is a device (/dev/ttyUSB0, COM3) or any pyserial URL (``serial.serial_for_url``):
``socket://HOST:PORT`` (a virtual rig's socket, a serial-to-TCP bridge), ``loop://``, and
``spy://PORT`` for a hex dump of the traffic.  The link does spy:// itself, with pyserial's
own options and formatters, so that it also wraps a URL (pyserial's wraps only a device)
and one dump file covers the whole session, reconnects included (pyserial's would reopen
and empty it at each one).

:class:`StreamRecorder` writes the rig's lines in the format of shared/data/rig
(``xAccl,yAccl,zAccl,newPosition,time,pcTime,sent``), one row per well-formed line, flushed
to the operating system as soon as the line is whole: a killed process loses no row it
had received.  A board reset (``micros`` going back) starts a new file, ``NAME.2.csv``,
``NAME.3.csv`` ..., so that each file has one clock.
"""

from __future__ import annotations

import select
import sys
import errno
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from ..device.wire import RECORDING_HEADER, LineSplitter, Sample
from ..errors import LinkError, require


@dataclass
class LinkEvent:
    """Something that happened on the link: kind, time [s since open], message."""

    kind: str  # "silence", "data", "vanished", "reconnected", "partial", "write-failed"
    t: float
    message: str


@dataclass
class SerialLink:
    """Whole lines from a serial port, with reconnects.

    Parameters
    ----------
    port : str
        Device path, e.g. /dev/ttyUSB0, COM3 or a virtual rig's /dev/pts/N, or a pyserial
        URL: ``socket://HOST:PORT`` (e.g. a virtual rig on a socket), ``loop://``, or
        ``spy://PORT`` (PORT a device or one of these URLs): the traffic as a hex dump on
        stderr, or in a file with ``?file=dump.txt`` (pyserial's spy options: ``file``,
        ``color``, ``raw``, ``all``).
    baud : int
        Baud rate (both firmwares use 115200).
    silence : float
        Report silence after this many seconds without a byte [s].
    reconnect_timeout : float
        How long to keep trying to reopen a vanished port before giving up [s]
        (0: give up at once).
    retry_every : float
        Time between reopen attempts [s].
    poll : float
        Longest wait of one :meth:`read_lines` for the first byte [s].
    on_event : callable or None
        Called with every :class:`LinkEvent` as it happens (e.g. to print it), on the
        thread that met it.

    Notes
    -----
    Threads: one thread reads (:meth:`read_lines`, which also reconnects); any thread
    may :meth:`send`, one writer at a time (a lock, also held while the port is swapped
    on a reconnect, so a command never goes to a port being closed).
    """

    port: str
    baud: int = 115200
    silence: float = 1.0
    reconnect_timeout: float = 5.0
    retry_every: float = 0.2
    poll: float = 0.02
    on_event: Callable[[LinkEvent], None] | None = None
    events: list = field(default_factory=list)
    bytes_in: int = 0
    lines_in: int = 0
    partial_dropped: int = 0
    reconnects: int = 0

    def __post_init__(self):
        self._serial_mod = require("serial", "rig")
        self._ser: _Port | None = None
        self._spy = None  # spy://: (the port inside, its formatter, show_all), for the session
        self._splitter = LineSplitter()
        self._write_lock = threading.Lock()  # one writer at a time; held to swap the port
        self._cancel = threading.Event()  # cancel(): a reconnect in progress gives up
        self._t0 = time.monotonic()
        self._last_byte = self._t0
        self._silent = False

    # -- time -------------------------------------------------------------------------
    def now(self) -> float:
        """Seconds since the link was created (the clock of ``pcTime``)."""
        return time.monotonic() - self._t0

    def _event(self, kind: str, message: str) -> None:
        ev = LinkEvent(kind, self.now(), message)
        self.events.append(ev)
        if self.on_event:
            self.on_event(ev)

    # -- open / close -----------------------------------------------------------------
    def _try_open(self):
        """The open port, or the exception that prevented it."""
        serial = self._serial_mod
        try:
            target, spy = self.port, None
            if self.port.lower().startswith("spy://"):
                if self._spy is None:  # the dump's options (and file) once per session
                    self._spy = _parse_spy(self.port)
                target, *spy = self._spy
            is_socket = target.lower().startswith("socket://")  # serial_for_url's own test
            # serial_for_url: a device path as serial.Serial takes it, or a URL.  A socket is
            # opened non-blocking: _Port waits for its first byte itself (see _Port.chunks)
            # a device exclusively (flock on POSIX; Windows opens a COM port for one program
            # only anyway): a second reader would get half the lines, spliced
            extra = {} if is_socket or "://" in target else {"exclusive": True}
            ser = serial.serial_for_url(target, self.baud, timeout=0 if is_socket else self.poll,
                                        write_timeout=0.5, **extra)
        except (serial.SerialException, OSError, ValueError) as exc:
            return exc
        port = _Port(ser, is_socket, *(spy or (None, False)))
        port.note("OPEN", target)
        return port

    def open(self) -> "SerialLink":
        """Open the port or raise LinkError naming it and the reason."""
        res = self._try_open()
        if isinstance(res, Exception):
            raise LinkError(f"cannot open serial port {self.port}: {_reason(res)}")
        with self._write_lock:
            self._ser = res
        self._cancel.clear()
        self._t0 = self._last_byte = time.monotonic()  # pcTime counts from here
        return self

    def cancel(self) -> None:
        """Make a reconnect in progress (on the reading thread) give up at once, with
        :class:`~pendulum_twin.errors.LinkError` (thread-safe: the session is ending)."""
        self._cancel.set()

    def _close_port(self) -> None:
        with self._write_lock:
            ser, self._ser = self._ser, None
        if ser is not None:
            ser.close()

    def close(self) -> None:
        """Close the port (and a spy:// dump's file: the session ends)."""
        self._close_port()
        if self._spy is not None:
            _close_dump(self._spy[1])
            self._spy = None

    @property
    def is_open(self) -> bool:
        return self._ser is not None

    @property
    def pending(self) -> bytes:
        """The partial line received so far."""
        return self._splitter.pending

    # -- reading ----------------------------------------------------------------------
    def read_lines(self) -> list[tuple[float, bytes]]:
        """Whole lines received, each with its receive time [s since open].

        Waits up to ``poll`` s for the first byte.  A vanished port is reopened (or
        LinkError when it does not come back within ``reconnect_timeout``).
        """
        if self._ser is None:
            self._reconnect("port not open")
        serial = self._serial_mod
        chunks = []
        try:
            chunks.extend(self._ser.chunks(self.poll))
        except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
            # TypeError/AttributeError: pyserial racing a closed fd inside read().
            # The lines completed by what the first reads got arrived whole: keep them.
            data = b"".join(chunks)
            t = self.now()
            lines = self._splitter.feed(data) if data else []
            self.bytes_in += len(data)
            self.lines_in += len(lines)
            self._lost(_reason(exc))
            return [(t, line) for line in lines]
        data = b"".join(chunks)
        t = self.now()
        if data:
            self.bytes_in += len(data)
            self._last_byte = time.monotonic()
            if self._silent:
                self._silent = False
                self._event("data", f"data again on {self.port}")
        elif not self._silent and time.monotonic() - self._last_byte > self.silence:
            self._silent = True
            self._event("silence", f"no data from {self.port} for {self.silence:g} s "
                        "(rig off, wrong baud rate, or a pulse still driving?)")
        lines = self._splitter.feed(data) if data else []
        self.lines_in += len(lines)
        return [(t, line) for line in lines]

    def _lost(self, reason: str) -> None:
        tail = self._splitter.reset()
        if tail:
            self.partial_dropped += 1
            self._event("partial", f"a partial line of {len(tail)} bytes was cut off: {tail!r}")
        self._close_port()
        self._event("vanished", f"port {self.port} vanished ({reason})")
        self._reconnect(reason)

    def _reconnect(self, reason: str) -> None:
        give_up = time.monotonic() + self.reconnect_timeout
        last = reason
        while True:
            res = self._try_open()
            if not isinstance(res, Exception):
                with self._write_lock:
                    self._ser = res
                self._last_byte = time.monotonic()
                self._silent = False
                self.reconnects += 1
                self._event("reconnected", f"port {self.port} is back (reconnect {self.reconnects})")
                return
            last = _reason(res)
            if time.monotonic() >= give_up or self._cancel.is_set():
                raise LinkError(f"serial port {self.port} vanished and did not come back within "
                                f"{self.reconnect_timeout:g} s (last error: {last})")
            if self._cancel.wait(self.retry_every):
                raise LinkError(f"serial port {self.port} vanished; the session ended before it came back")

    # -- writing ----------------------------------------------------------------------
    def send(self, data: bytes) -> bool:
        """Write a command; False (and an event) when the port is gone.  Thread-safe: one
        writer at a time."""
        with self._write_lock:
            ser = self._ser
            if ser is not None:
                try:
                    ser.write(data)
                    return True
                except (self._serial_mod.SerialException, OSError, TypeError, AttributeError) as exc:
                    why = _reason(exc)
            else:
                why = f"port {self.port} is not open"
        self._event("write-failed", f"command {data!r} not sent: {why}")
        return False


class _Port:
    """An open pyserial port as the link reads and writes it, with the spy:// dump.

    Parameters
    ----------
    ser : serial.SerialBase
        The port (from ``serial_for_url``).
    is_socket : bool
        Whether it is pyserial's socket:// handler (opened with timeout 0).
    dump : formatter or None
        spy://: pyserial's formatter (hex dump or raw) that the traffic is shown to.
    show_all : bool
        spy://: also show the reads that got nothing (pyserial's ``all`` option).
    """

    def __init__(self, ser, is_socket: bool = False, dump=None, show_all: bool = False):
        self.ser, self.is_socket, self.dump, self.show_all = ser, is_socket, dump, show_all

    def note(self, name: str, value: str) -> None:
        """A line in the dump for what is not traffic (the port opened or closed)."""
        if self.dump is not None:
            self.dump.control(name, value)

    def chunks(self, poll: float):
        """Yield the bytes waiting, in chunks, after waiting up to ``poll`` s for the first
        one (nothing if none came).  A generator: when a later read fails, the caller
        keeps the chunks read before it."""
        ser = self.ser
        if self.is_socket:
            # socket://'s in_waiting is 0 or 1 (readable or not), not a count, and read(n)
            # waits for all n bytes: wait for the first byte here, then take what is there
            # (timeout 0) in one read
            if not select.select([ser.fileno()], [], [], poll)[0] and not self.show_all:
                return
            reads = [lambda: ser.read(1 << 16)]
        else:
            # a device's in_waiting counts the bytes: one read waits for the first (the
            # port's timeout is ``poll``), the next takes what came meanwhile
            reads = [lambda: ser.read(max(1, ser.in_waiting)), lambda: ser.read(ser.in_waiting)]
        for read in reads:
            data = read()
            if self.dump is not None and (data or self.show_all):
                self.dump.rx(data)
            if not data:
                return
            yield data

    def write(self, data: bytes) -> None:
        if self.dump is not None:
            self.dump.tx(data)
        self.ser.write(data)
        self.ser.flush()

    def close(self) -> None:
        self.note("CLOSE", self.ser.portstr or "")
        try:
            self.ser.close()
        except Exception:  # noqa: BLE001 - closing a dead port must not raise
            pass


def _parse_spy(url: str):
    """``spy://PORT?options`` as (PORT, the dump's formatter, show_all), by pyserial's own
    parser (which opens ``file=``): the options and the dump's format are pyserial's."""
    from serial.urlhandler import protocol_spy
    parser = protocol_spy.Serial(None)  # never opened: only its from_url is used
    target = parser.from_url(url)
    if not target:
        raise ValueError(f"{url}: expected spy://PORT, e.g. spy:///dev/ttyUSB0 or spy://COM3")
    return target, parser.formatter, parser.show_all


def _close_dump(formatter) -> None:
    """Close a spy:// dump's file (stderr stays open)."""
    out = getattr(formatter, "output", None)
    if out is not None and out not in (sys.stderr, sys.__stderr__):
        try:
            out.close()
        except OSError:
            pass


def _reason(exc: BaseException) -> str:
    """pyserial's messages wrap the OS error; keep them short and in one line."""
    msg = str(exc) or type(exc).__name__
    if "exclusively lock" in msg or getattr(exc, "errno", None) in (errno.EAGAIN, errno.EWOULDBLOCK) \
            and "lock" in msg.lower():
        return ("another program has it open (a second live session, the course software, screen?): one "
                "reader at a time, or each would get half the lines; close the other one first")
    return " ".join(msg.split())


class StreamRecorder:
    """Write the rig's samples as a recording in the format of shared/data/rig.

    Parameters
    ----------
    path : str or Path
        The file to write (its directory must exist).  After a board reset the rows go
        to ``<stem>.2<suffix>``, ``<stem>.3<suffix>`` ... (see :attr:`files`).

    Notes
    -----
    Each row is written and flushed as one ``write`` of a whole line, so the file only
    ever ends in a whole row, and a killed process loses none that it had received.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.files: list[Path] = []
        self.rows = 0
        self.rows_in_file = 0
        self._fh = None
        self._sent: list[int] = []
        self._open(self.path)

    def _open(self, path: Path) -> None:
        try:
            self._fh = open(path, "w", encoding="ascii", newline="")
            self._fh.write(",".join(RECORDING_HEADER) + "\n")
            self._fh.flush()
        except OSError as exc:
            raise LinkError(f"cannot write the recording {path}: {exc.strerror}") from None
        self.files.append(path)

    def note_sent(self, ms: int) -> None:
        """A pulse command [signed ms] was sent: the next row's ``sent`` column says so."""
        self._sent.append(int(ms))

    def write(self, sample: Sample, pc_time: float, time_us: int | None = None) -> None:
        """One row: the sample's fields, ``time`` [us], ``pcTime`` [ms] and ``sent``
        (the pulse sent since the previous row, signed ms; the sum if there were several).

        ``time_us`` replaces the sample's micros (the millis firmware sends none; the
        caller passes the PC's receive time then).
        """
        fields = sample.csv_fields()
        if time_us is not None:
            fields[4] = str(int(time_us))
        fields.append(f"{pc_time * 1000.0:.3f}")
        fields.append(str(sum(self._sent)) if self._sent else "")
        self._sent.clear()
        self._fh.write(",".join(fields) + "\n")
        self._fh.flush()
        self.rows += 1
        self.rows_in_file += 1

    def new_segment(self) -> Path:
        """Close the current file and go on in the next one (after a board reset)."""
        self._fh.close()
        n = len(self.files) + 1
        path = self.path.with_name(f"{self.path.stem}.{n}{self.path.suffix}")
        self._open(path)
        self.rows_in_file = 0
        return path

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None

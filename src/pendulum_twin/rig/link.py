"""The serial link to the rig (pyserial) and the raw-stream recorder.

:class:`SerialLink` reads whole lines from the port and survives what a lab bench does
to a USB cable: silence (reported once per episode, and again when data is back), a
port that vanishes (the partial line is dropped and counted, the port is reopened
every ``retry_every`` s until ``reconnect_timeout``; then :class:`~pendulum_twin.errors.
LinkError` with a clear message).  It never raises pyserial's own exceptions.

:class:`StreamRecorder` writes the rig's lines in the format of shared/data/rig
(``xAccl,yAccl,zAccl,newPosition,time,pcTime,sent``), one row per well-formed line, flushed
to the operating system as soon as the line is whole: a killed process loses no row it
had received.  A board reset (``micros`` going back) starts a new file, ``NAME.2.csv``,
``NAME.3.csv`` ..., so that each file has one clock.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from ..errors import LinkError, require
from .protocol import RECORDING_HEADER, LineSplitter, Sample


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
        URL: ``spy:///dev/ttyUSB0`` (and a hex dump of the traffic on stderr),
        ``socket://HOST:PORT``, ``loop://``.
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
        Called with every :class:`LinkEvent` as it happens (e.g. to print it).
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
        self._ser = None
        self._splitter = LineSplitter()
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
        serial = self._serial_mod
        try:
            # serial_for_url: a device path as serial.Serial takes it, or a URL: loop://,
            # spy://PORT (a hex dump of the traffic, to debug a student's rig), socket://HOST:PORT
            return serial.serial_for_url(self.port, self.baud, timeout=self.poll, write_timeout=0.5)
        except (serial.SerialException, OSError, ValueError) as exc:
            return exc

    def open(self) -> "SerialLink":
        """Open the port or raise LinkError naming it and the reason."""
        res = self._try_open()
        if isinstance(res, Exception):
            raise LinkError(f"cannot open serial port {self.port}: {_reason(res)}")
        self._ser = res
        self._t0 = self._last_byte = time.monotonic()  # pcTime counts from here
        return self

    def close(self) -> None:
        if self._ser is not None:
            try:
                self._ser.close()
            except Exception:  # noqa: BLE001 - closing a dead port must not raise
                pass
            self._ser = None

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
        data = b""
        try:
            data = self._ser.read(max(1, self._ser.in_waiting))
            if data and self._ser.in_waiting:
                data += self._ser.read(self._ser.in_waiting)
        except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
            # TypeError/AttributeError: pyserial racing a closed fd inside read().
            # The lines completed by what the first read got arrived whole: keep them.
            t = self.now()
            lines = self._splitter.feed(data) if data else []
            self.bytes_in += len(data)
            self.lines_in += len(lines)
            self._lost(_reason(exc))
            return [(t, line) for line in lines]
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
        self.close()
        self._event("vanished", f"port {self.port} vanished ({reason})")
        self._reconnect(reason)

    def _reconnect(self, reason: str) -> None:
        give_up = time.monotonic() + self.reconnect_timeout
        last = reason
        while True:
            res = self._try_open()
            if not isinstance(res, Exception):
                self._ser = res
                self._last_byte = time.monotonic()
                self._silent = False
                self.reconnects += 1
                self._event("reconnected", f"port {self.port} is back (reconnect {self.reconnects})")
                return
            last = _reason(res)
            if time.monotonic() >= give_up:
                raise LinkError(f"serial port {self.port} vanished and did not come back within "
                                f"{self.reconnect_timeout:g} s (last error: {last})")
            time.sleep(self.retry_every)

    # -- writing ----------------------------------------------------------------------
    def send(self, data: bytes) -> bool:
        """Write a command; False (and an event) when the port is gone."""
        if self._ser is None:
            self._event("write-failed", f"command {data!r} not sent: port {self.port} is not open")
            return False
        try:
            self._ser.write(data)
            self._ser.flush()
            return True
        except (self._serial_mod.SerialException, OSError, TypeError, AttributeError) as exc:
            self._event("write-failed", f"command {data!r} not sent: {_reason(exc)}")
            return False


def _reason(exc: BaseException) -> str:
    """pyserial's messages wrap the OS error; keep them short and in one line."""
    msg = str(exc) or type(exc).__name__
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

"""The ESP32 rig's serial protocol as pure functions on bytes (no I/O here).

Three firmware variants (two from the course, shared/data/rig/README.md); each streams
one line per sample, ``Serial.println`` terminated (``\\r\\n``) at 115200 baud:

``letters`` (the firmware of the recordings in shared/data/rig)
    line ``xAccl,yAccl,zAccl,encoder,micros``, a sample every 25 ms paced on
    ``micros()``; a command is one byte per key, ``a s d f`` = left pulses of
    200 150 100 50 ms, ``; l k j`` = right pulses.  The firmware reads every byte waiting
    and drives each pulse to its end before it samples again.
``millis`` (the course firmware)
    line ``xAccl,yAccl,zAccl,encoder,`` (a trailing comma, no time stamp), one sample
    per loop of ``delay(25)``; a command is the signed pulse length in ms as text, with
    no terminator (``b"-200"``: negative = left, as :data:`~pendulum_twin.sim.schedule.
    KEY_PULSES`).  The firmware reads ONE byte per loop and runs the pulse in the first
    loop that finds no byte waiting, so a command of n characters starts about
    n * 25 ms after it is sent, and two commands sent within 25 ms merge into one
    number.  A newline must not be sent: the firmware takes the first byte of a command
    as a digit whatever it is (``'\\n' - '0'`` = -38 ms, a ``delay`` of 49 days).

``ours`` (this project's firmware, ``pendulum_twin/firmware``; docs/firmware.md)
    line ``xAccl,yAccl,zAccl,encoder,micros,command,commandStart,seq``: the stock
    columns first, then the command in force as the board echoes it, the ``micros`` it
    started at and the number of the command line that set it; 40 samples a second by
    default (``S<hz>``: up to 200), during pulses too.  A command is a line (``P-200\\n``:
    a pulse of 1 to 1000 ms; the rest in docs/firmware.md), taken whole as it arrives;
    what the board has to say otherwise is an event line ``#kind,seq,micros[,text]``
    (:func:`parse_event`): its version at start, its settings, a refused or malformed
    command, a safety's stop.

What goes wrong on the wire, and what the functions here make of it:

* a line cut by a reset or an overrun, bytes of noise, the ESP32 boot banner: not a
  sample; :func:`parse_line` returns a :class:`Garbled` with the reason;
* an I2C read failure: the firmware prints whatever is in its buffer, e.g. 67110626;
  the line is well formed, so it is a :class:`Sample` (a recording keeps it, as the real
  ones do) whose :attr:`Sample.glitch` names the value outside the 12-bit range;
* a board reset: the ROM prints its banner (:func:`is_boot_banner`), ``micros`` starts
  again near 0 and the encoder at 0; :func:`time_step` tells a reset from the 32-bit
  wrap of ``micros`` (every 71.6 minutes).

The sign of the encoder: counts grow when the cart moves to the rig's left (-x).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

from ..errors import LinkError, ScheduleError
from ..physics.sensors import COUNT_MAX, COUNT_MIN
from .clock import MICROS_WRAP
from .commands import KEY_PULSES, key_for_pulse
from .ours import BRAKE, COAST, DRIVE, FULL_DUTY
from .ours import MAX_MS as OURS_MAX_MS

FIRMWARES = ("letters", "millis", "ours")
#: Header of a recording in the format of shared/data/rig (``live --record`` writes it).
#: The recorder's columns: the rig's stream as in shared/data/rig, the PC's receive time
#: [ms] and ``sent``, the command the recorder sent since the previous row (signed ms,
#: empty for none): a pulse is then known, not guessed from a gap.
#: The log's columns, each with the canonical field the reader makes of it (the one table
#: both the writer, :class:`~pendulum_twin.rig.link.StreamRecorder`, and the reader's
#: format, :data:`pendulum_twin.data.formats.ESP32`, are built from); the first five are
#: the firmware's stream, the last two the recorder's own.
LOG_COLUMNS: tuple[tuple[str, str], ...] = (
    ("xAccl", "ax"), ("yAccl", "ay"), ("zAccl", "az"), ("newPosition", "encoder"), ("time", "time"),
    ("pcTime", "pc_time"), ("sent", "sent"))
RECORDING_HEADER = tuple(name for name, _ in LOG_COLUMNS)
#: The columns the firmware itself prints (a stream without the recorder's).
STREAM_COLUMNS = RECORDING_HEADER[:5]
#: The ``ours`` firmware's columns after the stock ones: the command in force (as the
#: board echoes it), the ``micros`` it started at, the number of the line that set it.
OURS_COLUMNS = ("command", "commandStart", "seq")
#: What the firmware prints in xAccl when an I2C read fails (its uninitialised buffer:
#: the value seen in shared/data/rig); the virtual rig draws values of this size.
I2C_GLITCH = 67110626
#: A line longer than this without a newline is noise, not a sample [bytes].
MAX_LINE = 120


class Sample(NamedTuple):
    """One well-formed line of the stream.

    Attributes
    ----------
    ax, ay, az : int
        Accelerometer counts (x tangential to the swing, y across it, z along the rod).
    encoder : int
        Motor encoder count (grows towards the rig's left, -x).
    micros : int or None
        The ESP32's ``micros()`` at the sample [us]; None for the ``millis`` firmware.
    command, command_start, seq
        None here; the ``ours`` firmware's samples (:class:`OursSample`) have them.
    """

    ax: int
    ay: int
    az: int
    encoder: int
    micros: int | None
    command = None
    command_start = None
    seq = None

    @property
    def glitch(self) -> str | None:
        """Why the accelerometer values cannot be real (an I2C read failure), or None."""
        for name, v in (("xAccl", self.ax), ("yAccl", self.ay), ("zAccl", self.az)):
            if not COUNT_MIN <= v <= COUNT_MAX:
                return f"{name} {v} outside the 12-bit range [{COUNT_MIN}, {COUNT_MAX}]"
        return None

    def csv_fields(self) -> list[str]:
        """The first five fields of a recording row (time empty when the line had none)."""
        return [str(self.ax), str(self.ay), str(self.az), str(self.encoder),
                "" if self.micros is None else str(self.micros)]


class OursSample(Sample):
    """A sample of the ``ours`` firmware: a :class:`Sample` (the stock columns: the same
    tuple, so everything that reads a sample reads it) with what it adds.

    command : the command in force as the board echoes it (``P-200``, ``D-500:120``, ``B``,
        ``C``); command_start : the ``micros`` it started at [us]; seq : the number of the
        command line that set it (the board counts the non-empty lines it received; 0:
        power-on).
    """

    def __new__(cls, ax, ay, az, encoder, micros, command: str, command_start: int, seq: int):
        self = super().__new__(cls, ax, ay, az, encoder, micros)
        self.command, self.command_start, self.seq = command, command_start, seq
        return self

    def __repr__(self) -> str:
        return (f"OursSample({', '.join(map(repr, self))}, command={self.command!r}, "
                f"command_start={self.command_start!r}, seq={self.seq!r})")


class Event(NamedTuple):
    """A line of the ``ours`` firmware that is not a sample (``#kind,seq,micros[,text]``).

    kind : "version", "config" (the settings), "error" (a malformed or oversized line,
        ignored), "refused" (a command the board will not run), "stop" (a safety stopped
        the drive), "armed" (after ``R``).
    seq : the number of the command line it answers (0: power-on).
    micros : the board's ``micros()`` then [us].
    text : the rest of the line.
    """

    kind: str
    seq: int
    micros: int
    text: str


#: The kinds of :class:`Event` the ``ours`` firmware prints.
EVENT_KINDS = ("version", "config", "error", "refused", "stop", "armed")


def parse_event(line: bytes) -> Event | None:
    """The ``ours`` firmware's event line as an :class:`Event` (None: not one)."""
    try:
        text = bytes(line).rstrip(b"\r\n").decode("ascii")
    except UnicodeDecodeError:
        return None
    if not text.startswith("#"):
        return None
    parts = text[1:].split(",", 3)
    if len(parts) < 3 or parts[0] not in EVENT_KINDS or not (parts[1].isdigit() and parts[2].isdigit()):
        return None
    return Event(parts[0], int(parts[1]), int(parts[2]), parts[3] if len(parts) > 3 else "")


def _ours_command(text: str) -> bool:
    """Whether ``text`` is a command as the ``ours`` board echoes it (P-200, D500:10, B, C)."""
    if text in ("B", "C"):
        return True
    body = text[1:]
    if text[:1] == "P":
        body = body.removeprefix("-")
        return body.isdigit() and body.isascii()
    if text[:1] == "D":
        duty, sep, ms = body.removeprefix("-").partition(":")
        return bool(sep) and duty.isdigit() and ms.isdigit() and (duty + ms).isascii()
    return False


def echo_drive(command: str) -> tuple[int, int, int | None]:
    """What an ``ours`` sample's command (:attr:`OursSample.command`) has the bridge do:
    (mode: :data:`~pendulum_twin.device.ours.BRAKE`, ``COAST`` or ``DRIVE``; the signed
    duty [permille]; the drive's length [ms], None for brake and coast, held until
    replaced).  ``P-200`` -> (DRIVE, -1000, 200), ``D300:20`` -> (DRIVE, 300, 20)."""
    if not _ours_command(command):
        raise LinkError(f"command '{command}' is not one the ours firmware echoes (P<ms>, D<permille>:<ms>, B, C)")
    if command == "B":
        return BRAKE, 0, None
    if command == "C":
        return COAST, 0, None
    if command[0] == "P":
        ms = int(command[1:])
        return DRIVE, FULL_DUTY if ms > 0 else -FULL_DUTY, abs(ms)
    duty, ms = command[1:].split(":")
    return DRIVE, int(duty), int(ms)


class Garbled(NamedTuple):
    """A line that is not a sample.

    ``kind`` is a short class ("empty", "non-ascii", "fields", "not-integer",
    "micros-range"), ``reason`` says why in words, ``raw`` is the line as received.
    """

    kind: str
    reason: str
    raw: bytes


def parse_line(line: bytes, firmware: str | None = None) -> Sample | Garbled:
    """Parse one line of the stream (with or without its ``\\r\\n``).

    Parameters
    ----------
    line : bytes
        One line as split from the stream.
    firmware : {"letters", "millis", "ours"} or None
        With a firmware, only its exact shape is a sample (``x,y,z,enc,micros`` /
        ``x,y,z,enc,`` / ``x,y,z,enc,micros,command,start,seq``), so a line that lost a
        field or a comma is caught; the ``ours`` firmware's event lines (``#...``,
        :func:`parse_event`) are Garbled of kind "event".  None accepts any of the
        shapes and also ``x,y,z,enc`` (hand-made files).

    Returns
    -------
    Sample or Garbled
        A :class:`Sample`, or a :class:`Garbled` naming the reason.
    """
    if firmware is not None:
        check_firmware(firmware)
    raw = bytes(line)
    body = raw.rstrip(b"\r\n")
    if not body.strip():
        return Garbled("empty", "empty line", raw)
    try:
        text = body.decode("ascii")
    except UnicodeDecodeError:
        return Garbled("non-ascii", "non-ASCII bytes (noise on the line, or a wrong baud rate)", raw)
    if text.startswith("#") and firmware in ("ours", None) and parse_event(raw) is not None:
        return Garbled("event", "an event line of the ours firmware (not a sample)", raw)
    fields = text.split(",")
    ours = None
    if len(fields) == 8 and firmware in ("ours", None):
        ours = fields[5:]
        fields = fields[:5]
        if not _ours_command(ours[0]):
            return Garbled("not-command", f"command '{ours[0]}' is not one the ours firmware echoes", raw)
    elif firmware == "ours":
        return Garbled("fields", f"{len(fields)} fields; the ours firmware sends "
                       "xAccl,yAccl,zAccl,encoder,micros,command,commandStart,seq", raw)
    trailing_comma = len(fields) == 5 and fields[4] == ""
    if trailing_comma:
        fields = fields[:4]  # the course firmware ends every line with a comma
    if ours is not None and len(fields) != 5:
        return Garbled("fields", "no micros: the ours firmware sends "
                       "xAccl,yAccl,zAccl,encoder,micros,command,commandStart,seq", raw)
    if firmware == "letters" and len(fields) != 5:
        return Garbled("fields", f"{len(fields)} fields; the letters firmware sends "
                       "xAccl,yAccl,zAccl,encoder,micros", raw)
    if firmware == "millis" and not (len(fields) == 4 and trailing_comma):
        return Garbled("fields", f"{len(text.split(','))} fields; the millis firmware sends "
                       "xAccl,yAccl,zAccl,encoder, (with the trailing comma)", raw)
    if len(fields) not in (4, 5):
        return Garbled("fields", f"{len(fields)} fields; expected xAccl,yAccl,zAccl,encoder[,micros]", raw)
    values = []
    for name, f in zip(("xAccl", "yAccl", "zAccl", "encoder", "micros"), fields):
        f = f.strip()
        # int() would accept "+5", "1_000" and unicode digits; the firmware prints none
        digits = f[1:] if f.startswith("-") else f
        if not digits.isdigit() or not digits.isascii():
            return Garbled("not-integer", f"{name} '{f}' is not an integer", raw)
        values.append(int(f))
    micros = values[4] if len(values) == 5 else None
    if micros is not None and not 0 <= micros < MICROS_WRAP:
        return Garbled("micros-range", f"micros {micros} outside the 32-bit range of micros()", raw)
    if ours is None:
        return Sample(values[0], values[1], values[2], values[3], micros)
    start, seq = (f.strip() for f in ours[1:])
    for name, f in (("commandStart", start), ("seq", seq)):
        if not (f.isdigit() and f.isascii() and int(f) < MICROS_WRAP):
            return Garbled("not-integer", f"{name} '{f}' is not a 32-bit count", raw)
    return OursSample(values[0], values[1], values[2], values[3], micros, ours[0], int(start), int(seq))


class LineSplitter:
    """Split a byte stream into whole lines, keeping a partial line across reads.

    ``feed(b"1,2,3,4,5\\r\\n6,7")`` returns ``[b"1,2,3,4,5\\r\\n"]`` and keeps ``b"6,7"``
    until the rest arrives.  A run of more than ``max_line`` bytes without a newline is
    noise: it is dropped and counted in :attr:`overlong`, so a stream that lost its
    newlines cannot grow the buffer without bound.
    """

    def __init__(self, max_line: int = MAX_LINE):
        self.max_line = max_line
        self._buf = bytearray()
        self.overlong = 0

    def feed(self, data: bytes) -> list[bytes]:
        """Add received bytes; return the lines completed by them (each with its ``\\n``)."""
        self._buf += data
        lines = []
        start = 0
        while True:
            end = self._buf.find(b"\n", start)
            if end < 0:
                break
            lines.append(bytes(self._buf[start:end + 1]))
            start = end + 1
        del self._buf[:start]
        if len(self._buf) > self.max_line:
            self._buf.clear()
            self.overlong += 1
        return lines

    @property
    def pending(self) -> bytes:
        """The partial line received so far (not a line yet)."""
        return bytes(self._buf)

    def reset(self) -> bytes:
        """Drop the partial line (e.g. when the port is reopened); returns what was dropped."""
        tail = bytes(self._buf)
        self._buf.clear()
        return tail


def check_firmware(firmware: str) -> str:
    if firmware not in FIRMWARES:
        raise LinkError(f"firmware '{firmware}' is not one of {', '.join(FIRMWARES)}")
    return firmware


def format_pulse(ms: int, firmware: str) -> bytes:
    """The bytes that ask the rig for a pulse of ``ms`` (signed, negative = left) ms.

    ``letters`` can only send the eight key pulses (+/-50, 100, 150, 200 ms); ``millis``
    sends any non-zero whole number of ms as text, e.g. ``-200`` -> ``b"-200"``; ``ours``
    a command line of 1 to 1000 ms, ``-200`` -> ``b"P-200\n"``.
    """
    check_firmware(firmware)
    if isinstance(ms, float):
        if not ms.is_integer():
            raise ScheduleError(f"pulse {ms} ms: the firmware takes whole milliseconds")
        ms = int(ms)
    if ms == 0:
        raise ScheduleError("pulse of 0 ms: nothing to send")
    if firmware == "letters":
        return key_for_pulse(ms).encode("ascii")
    if firmware == "ours":
        if abs(ms) > OURS_MAX_MS:
            raise ScheduleError(f"pulse of {ms} ms: the ours firmware drives 1 to {OURS_MAX_MS} ms")
        return f"P{ms}\n".encode("ascii")
    return str(ms).encode("ascii")


def format_key(key: str, firmware: str) -> bytes:
    """The bytes for one of the rig's keys (a s d f ; l k j) in either firmware."""
    if key not in KEY_PULSES:
        raise ScheduleError(f"unknown key '{key}'; the rig's keys are {' '.join(KEY_PULSES)}")
    return format_pulse(KEY_PULSES[key], firmware)


def format_sample(sample: Sample, firmware: str) -> bytes:
    """The line the firmware prints for a sample (used by the virtual rig)."""
    check_firmware(firmware)
    head = f"{sample.ax},{sample.ay},{sample.az},{sample.encoder},"
    if firmware == "letters":
        return f"{head}{sample.micros}\r\n".encode("ascii")
    if firmware == "ours":
        return (f"{head}{sample.micros},{sample.command},{sample.command_start},{sample.seq}\r\n"
                .encode("ascii"))
    return f"{head}\r\n".encode("ascii")


def decode_letters(data: bytes) -> list[int]:
    """Pulses [signed ms] the ``letters`` firmware runs for received bytes (others ignored)."""
    keys = {k.encode("ascii")[0]: ms for k, ms in KEY_PULSES.items()}
    return [keys[b] for b in data if b in keys]


@dataclass
class MillisCommandParser:
    """The ``millis`` firmware's command reader, byte by byte, as its loop does it.

    :meth:`feed_byte` is a loop that found a byte waiting; :meth:`idle` is a loop that
    found none, which ends a command in progress and returns its signed length [ms]
    (None when no command was in progress).  Like the firmware, the first byte of a
    command is taken as a digit whatever it is, except ``-``; later non-digits are
    ignored.
    """

    in_command: bool = False
    sign: int = 1
    value: int = 0

    def feed_byte(self, byte: int) -> None:
        if not self.in_command:
            if byte == ord("-"):
                self.sign, self.value = -1, 0
            else:
                self.sign, self.value = 1, byte - ord("0")
            self.in_command = True
        elif ord("0") <= byte <= ord("9"):
            self.value = self.value * 10 + (byte - ord("0"))

    def idle(self) -> int | None:
        if not self.in_command:
            return None
        self.in_command = False
        return self.sign * self.value


def is_boot_banner(line: bytes) -> bool:
    """True for the first lines an ESP32 prints when it boots (``ets ...``, ``rst:0x..``).

    The millis firmware sends no time stamp, so its banner is how a reset shows.
    """
    body = line.lstrip(b"\x00\xff")
    return body.startswith(b"ets ") or body.startswith(b"rst:0x")


#: What an ESP32 prints at 115200 baud when it boots (the ROM's banner), line by line.
BOOT_BANNER = (
    b"ets Jun  8 2016 00:22:57\r\n",
    b"\r\n",
    b"rst:0x1 (POWERON_RESET),boot:0x13 (SPI_FAST_FLASH_BOOT)\r\n",
    b"configsip: 0, SPIWP:0xee\r\n",
    b"mode:DIO, clock div:1\r\n",
    b"load:0x3fff0030,len:1344\r\n",
    b"entry 0x400805f0\r\n",
)

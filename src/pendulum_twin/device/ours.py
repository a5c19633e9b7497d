"""The ``ours`` rig firmware's core, modelled in Python: the C++ core's twin, pass for pass.

The firmware (``pendulum_twin/firmware/pendulum_rig``: a portable C++ core behind a small
hardware interface, the Arduino sketch a thin layer; docs/firmware.md) is non-blocking:
each pass of its loop (:meth:`OursCore.poll`) takes the time, reads every byte waiting
(a whole command line is a command at once), ends the drive in force or stops it for a
safety, and prints a sample when one is due.  This module is the same function for
function as ``rig_core.cpp`` (change both); :mod:`pendulum_twin.device.sil` runs the
compiled C++ behind the same methods, and ``tests/test_firmware.py`` holds the two equal
tick for tick.

Times are the board's ``micros()`` [us], unsigned 32-bit (they wrap), the duty is in
permille, signed like a pulse (negative towards -x, the rig's left: the encoder counts
grow).  A core is used as ``begin(now)`` once, then ``feed(bytes)`` for what reached the
board and ``poll(now, encoder)`` for each pass, which returns the bridge's state
``(mode, duty, until_due, start, seq)``; :meth:`take` gives the bytes printed so far.  ``accel`` is
the accelerometer's read, called at each sample: ``() -> (x, y, z)`` counts.
"""

from __future__ import annotations

from typing import Callable

from .clock import SAMPLE_PERIOD_MS

#: The bridge's states as the core sets them (rig::Bridge).
BRAKE, COAST, DRIVE = 0, 1, 2
NAME = "pendulum-rig"
PROTOCOL = 1
MAX_LINE = 32  #: bytes of a command line without its \r\n
MAX_MS = 1000  #: a drive's length: 1..MAX_MS ms
FULL_DUTY = 1000  #: permille
MAX_HZ = 200  #: the sample rate: 1..MAX_HZ Hz
DEFAULT_PERIOD_US = SAMPLE_PERIOD_MS * 1000  #: 40 Hz, the course firmwares' rate
MIN_WATCHDOG_MS, MAX_WATCHDOG_MS, DEFAULT_WATCHDOG_MS = 10, 5000, 250
MAX_STOP = 100_000  #: |end-stop limit| [encoder counts]
DEFAULT_STOP_LO, DEFAULT_STOP_HI = -300, 300  #: about +/-38 cm from where the board started
DEFAULT_DUTY_LIMIT = 500  #: permille sustained
MAX_DUTY_WINDOW_MS, DEFAULT_DUTY_WINDOW_MS = 10_000, 1000  #: ms at full duty from rest
#: the commands, as the unknown-command error lists them
COMMANDS = "P D B C R S W E U ?"

_U32 = 0xFFFF_FFFF
_DIGITS = frozenset(b"0123456789")


def _s32(v: int) -> int:
    """A uint32 difference read as int32 (C's ``(int32_t)(a - b)``)."""
    v &= _U32
    return v - (1 << 32) if v >= 1 << 31 else v


def _number(line: bytes, p: int, sign: bool) -> tuple[int | None, int]:
    """A whole number at ``line[p:]``: an optional sign (if ``sign``), then 1..7 digits;
    (value or None, the position after it)."""
    neg = False
    if sign and p < len(line) and line[p] in b"-+":
        neg = line[p] == ord("-")
        p += 1
    start = p
    while p < len(line) and line[p] in _DIGITS:
        if p - start >= 7:
            return None, p
        p += 1
    if p == start:
        return None, p
    v = int(line[start:p])
    return (-v if neg else v), p


class OursCore:
    """The ``ours`` firmware's core (rig::Core) in Python; see the module's notes."""

    def __init__(self, accel: Callable[[], tuple[int, int, int]] | None = None):
        self.accel = accel or (lambda: (0, 0, 0))
        self._rx = bytearray()
        self._tx = bytearray()
        self._enc = 0  # the encoder as the pass read it (hw_.encoder())
        self._reset(0)

    # -- the hardware's side ---------------------------------------------------------------
    def feed(self, data: bytes) -> None:
        """Bytes that reached the board (read at the next pass)."""
        self._rx += data

    def take(self) -> bytes:
        """The bytes printed since the last call."""
        out = bytes(self._tx)
        self._tx.clear()
        return out

    def state(self, now: int) -> tuple[int, int, int, int, int]:
        """(bridge mode, duty [permille], us until the next pass is due, the command in
        force's start [us] and the number of the line that set it) at ``now``."""
        return self.mode, self.duty, self.until_due(now), self._start, self._seq

    # -- rig::Core ---------------------------------------------------------------------------
    def _reset(self, now: int) -> None:
        self.mode, self.duty = BRAKE, 0
        self._length = 0
        self._start = now
        self._seq = 0
        self._cmd = "B"
        self._period = DEFAULT_PERIOD_US
        self._watchdog = DEFAULT_WATCHDOG_MS * 1000
        self._lo, self._hi = DEFAULT_STOP_LO, DEFAULT_STOP_HI
        self._limit, self._window = DEFAULT_DUTY_LIMIT, DEFAULT_DUTY_WINDOW_MS
        self._next = now
        self._last_rx = now
        self._last_poll = now
        self._level = 0
        self._tripped = False
        self._lines = 0
        self._line = bytearray()
        self._overflow = False

    def begin(self, now: int) -> None:
        """Power-on at ``now`` [us]: brake, the version and config lines, a sample due at once."""
        self._reset(now)
        self._version(0, now)
        self._config(0, now)

    def until_due(self, now: int) -> int:
        if self.mode == DRIVE:
            return 0
        return max(0, _s32(self._next - now))

    def poll(self, now: int, encoder: int) -> tuple[int, int, int, int, int]:
        """One pass of the loop at ``now`` [us] with the encoder at ``encoder``; the bridge's
        state after it, as :meth:`state`."""
        now &= _U32
        self._enc = int(encoder)
        # 1. the duty budget since the last pass, at the bridge as it was then
        dt = (now - self._last_poll) & _U32
        self._last_poll = now
        load = (abs(self.duty) if self.mode == DRIVE else 0) - self._limit
        self._level = max(0, self._level + load * dt)
        # 2. every byte waiting
        if self._rx:
            data = bytes(self._rx)
            self._rx.clear()
            for c in data:
                self._rx_byte(c, now)
        # 3. the drive in force: its end, else the safeties
        if self.mode == DRIVE:
            enc = self._enc
            if (now - self._start) & _U32 >= self._length:
                self._set_idle(BRAKE, "B", self._seq, now)
            elif (now - self._last_rx) & _U32 >= self._watchdog:
                self._tripped = True
                self._safety_stop(now, f"watchdog: no byte for {self._watchdog // 1000} ms")
            elif self._towards_stop(self.duty, enc):
                self._safety_stop(now, f"end stop: encoder {enc} beyond {self._hi if self.duty < 0 else self._lo}")
            elif abs(self.duty) > self._limit and self._level >= self._cap():
                self._safety_stop(now, f"duty limit: {self._limit} permille sustained, "
                                       f"{self._window} ms at full duty")
        # 4. the sample
        if _s32(now - self._next) >= 0:
            self._sample(now)
            self._next = (self._next + self._period) & _U32
            if _s32(now - self._next) >= 0:
                self._next = (now + self._period) & _U32
        return self.state(now)

    def _rx_byte(self, c: int, now: int) -> None:
        self._last_rx = now
        if c == 0x0A:
            self._end_line(now)
        elif c == 0x0D:
            pass
        elif len(self._line) < MAX_LINE:
            self._line.append(c)
        else:
            self._overflow = True

    def _end_line(self, now: int) -> None:
        if not self._line and not self._overflow:
            return  # a keep-alive
        self._lines = (self._lines + 1) & _U32
        seq = self._lines
        if self._overflow:
            self._event("error", seq, now, f"line longer than {MAX_LINE} bytes")
        else:
            self._command(bytes(self._line), seq, now)
        self._line.clear()
        self._overflow = False

    def _command(self, line: bytes, seq: int, now: int) -> None:
        if any(b < 0x20 or b > 0x7E for b in line):
            return self._event("error", seq, now, "malformed: not printable ASCII")
        op, n = chr(line[0]), len(line)
        if op == "P":
            a, p = _number(line, 1, True)
            if a is None or p != n:
                return self._event("error", seq, now, "malformed: expected P<ms>")
            if a == 0 or abs(a) > MAX_MS:
                return self._event("refused", seq, now, "length: 1..1000 ms")
            return self._start_drive(-FULL_DUTY if a < 0 else FULL_DUTY, abs(a), f"P{a}", seq, now)
        if op == "D":
            a, p = _number(line, 1, True)
            b = None
            if a is not None and p < n and line[p] == ord(":"):
                b, p = _number(line, p + 1, False)
            if a is None or b is None or p != n:
                return self._event("error", seq, now, "malformed: expected D<permille>:<ms>")
            if a == 0 or abs(a) > FULL_DUTY:
                return self._event("refused", seq, now, "duty: 1..1000 permille")
            if not 1 <= b <= MAX_MS:
                return self._event("refused", seq, now, "length: 1..1000 ms")
            return self._start_drive(a, b, f"D{a}:{b}", seq, now)
        if op in "BC":
            if n != 1:
                return self._event("error", seq, now, f"malformed: expected {op}")
            return self._set_idle(BRAKE if op == "B" else COAST, op, seq, now)
        if op == "R":
            if n != 1:
                return self._event("error", seq, now, "malformed: expected R")
            self._tripped = False
            return self._event("armed", seq, now, "")
        if op == "?":
            if n != 1:
                return self._event("error", seq, now, "malformed: expected ?")
            self._version(seq, now)
            return self._config(seq, now)
        if op == "S":
            a, p = _number(line, 1, False)
            if a is None or p != n:
                return self._event("error", seq, now, "malformed: expected S<hz>")
            if not 1 <= a <= MAX_HZ:
                return self._event("refused", seq, now, "rate: 1..200 Hz")
            self._period = 1_000_000 // a
            self._next = now
            return self._config(seq, now)
        if op == "W":
            a, p = _number(line, 1, False)
            if a is None or p != n:
                return self._event("error", seq, now, "malformed: expected W<ms>")
            if not MIN_WATCHDOG_MS <= a <= MAX_WATCHDOG_MS:
                return self._event("refused", seq, now, "watchdog: 10..5000 ms")
            self._watchdog = a * 1000
            return self._config(seq, now)
        if op in "EU":
            a, p = _number(line, 1, op == "E")
            b = None
            if a is not None and p < n and line[p] == ord(":"):
                b, p = _number(line, p + 1, op == "E")
            if a is None or b is None or p != n:
                return self._event("error", seq, now, "malformed: expected E<lo>:<hi>" if op == "E"
                                   else "malformed: expected U<permille>:<ms>")
            if op == "E":
                if a >= b or abs(a) > MAX_STOP or abs(b) > MAX_STOP:
                    return self._event("refused", seq, now, "end stops: lo < hi, each within +/-100000 counts")
                self._lo, self._hi = a, b
            else:
                if not (1 <= a <= FULL_DUTY and 1 <= b <= MAX_DUTY_WINDOW_MS):
                    return self._event("refused", seq, now, "duty limit: 1..1000 permille, 1..10000 ms")
                self._limit, self._window = a, b
                self._level = min(self._level, self._cap())
            return self._config(seq, now)
        return self._event("error", seq, now, f"unknown command ({COMMANDS})")

    def _start_drive(self, duty: int, ms: int, text: str, seq: int, now: int) -> None:
        enc = self._enc
        if self._tripped:
            return self._event("refused", seq, now, "watchdog stop: send R to re-arm")
        if self._towards_stop(duty, enc):
            return self._event("refused", seq, now, "end stop: no drive towards it")
        if abs(duty) > self._limit and self._level >= self._cap():
            return self._event("refused", seq, now, "duty limit: budget spent")
        self.mode, self.duty = DRIVE, duty
        self._length = ms * 1000
        self._start, self._seq, self._cmd = now, seq, text

    def _set_idle(self, mode: int, text: str, seq: int, now: int) -> None:
        self.mode, self.duty = mode, 0
        self._length = 0
        self._start, self._seq, self._cmd = now, seq, text

    def _safety_stop(self, now: int, why: str) -> None:
        self._set_idle(BRAKE, "B", self._seq, now)
        self._event("stop", self._seq, now, why)

    def _towards_stop(self, duty: int, enc: int) -> bool:
        # counts grow towards -x: a drive towards -x (duty < 0) meets the stop at the high count
        return (duty < 0 and enc >= self._hi) or (duty > 0 and enc <= self._lo)

    def _cap(self) -> int:
        return (FULL_DUTY - self._limit) * self._window * 1000

    def _sample(self, now: int) -> None:
        ax, ay, az = self.accel()
        self._tx += (f"{int(ax)},{int(ay)},{int(az)},{self._enc},{now},"
                     f"{self._cmd},{self._start},{self._seq}\r\n").encode("ascii")

    def _event(self, kind: str, seq: int, now: int, text: str) -> None:
        self._tx += f"#{kind},{seq},{now}{',' + text if text else ''}\r\n".encode("ascii")

    def _version(self, seq: int, now: int) -> None:
        self._event("version", seq, now, f"{NAME},{PROTOCOL},dropped=0")

    def _config(self, seq: int, now: int) -> None:
        self._event("config", seq, now, f"period_us={self._period},watchdog_ms={self._watchdog // 1000},"
                                        f"stop={self._lo}:{self._hi},duty={self._limit}/{self._window}")

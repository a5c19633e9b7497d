"""A virtual ESP32 rig: the twin's physics behind the rig's serial protocol, on a pty or a socket.

The board without I/O is :class:`~pendulum_twin.device.rig.RigModel` (physics, sensors,
faults).  :class:`VirtualRig` runs one in real time (or ``speed`` times faster)
with the firmware's loop, :class:`~pendulum_twin.device.firmware.Firmware` (``letters`` or
``millis``: a line every 25 ms, none during a pulse; see that module) or
:class:`~pendulum_twin.device.firmware.TickFirmware` (``ours``: the project's firmware,
its core's Python model, or ``ours-sil``: its C++ core compiled for the PC, driving the
twin tick by tick), the same objects the in-process closed loop drives.  The loop talks through a *transport*, the rig's end
of what a client opens as the serial port (:attr:`VirtualRig.port`):

- :class:`PtyTransport`: a pseudo-terminal (``os.openpty``, POSIX only); the client opens
  its slave end, e.g. /dev/pts/5, as it opens a USB adapter's /dev/ttyUSB0;
- :class:`SocketTransport`: a TCP server on localhost (Windows has no pseudo-terminals);
  the client opens ``socket://127.0.0.1:PORT`` with pyserial's socket:// handler.

Both carry the same bytes both ways; ``transport="auto"`` (the default) takes the pty
where there is one and the socket elsewhere.  Between pulses the bridge brakes (both
inputs LOW), as after the firmware's setup.

``truth=PATH`` also writes the rig's true state at every line it emits
(:class:`TruthRecorder`): what a controller's estimate can be judged against.
"""

from __future__ import annotations

import logging
import math
import os
import select
import socket
import threading
import time
from pathlib import Path

from ..device.clock import BOOT_MICROS
from ..device.firmware import VARIANTS, make_firmware
from ..device.rig import RigModel
from ..device.wire import BOOT_BANNER, FIRMWARES
from ..errors import LinkError, OutputError, ParameterError
from ..outputs import CSV_SUFFIXES, check_output, metadata_text
from ..physics.layout import S_TH, S_THD, S_X, S_XD

try:  # POSIX only (tty needs termios): the pty transport; Windows serves on a socket
    import tty
except ImportError:
    tty = None

#: Whether this system has pseudo-terminals (POSIX), i.e. whether :class:`PtyTransport` works.
HAS_PTY = tty is not None and hasattr(os, "openpty") and hasattr(os, "ttyname")
#: The transports :class:`VirtualRig` serves on, by name ("auto" picks one of them).
TRANSPORTS = ("pty", "socket")

log = logging.getLogger(__name__)


# -- transports: the rig's end of the port ------------------------------------------------
#
# A transport carries bytes between the firmware loop and one client, and never blocks on
# a write: a UART drops what nobody reads.  ``read(timeout)`` returns the bytes a client
# wrote (b"" after ``timeout`` s without any), ``write(line)`` is True when the whole line
# went out, ``close(partial)`` writes ``partial`` last and ends the port (for a client it
# vanishes).  Only the serving thread reads and writes; ``close`` comes after it stopped.


def default_transport() -> str:
    """"pty" where the system has pseudo-terminals (POSIX), else "socket" (Windows)."""
    return "pty" if HAS_PTY else "socket"


def parse_address(text: str, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """``[HOST:]PORT`` as (host, port): ``5555``, ``0.0.0.0:5555``, ``[::1]:5555``;
    port 0 lets the system choose a free one."""
    host, sep, port = str(text).strip().rpartition(":")
    host = host.strip("[]") if sep else default_host
    try:
        number = int(port)
    except ValueError:
        number = -1
    if not (0 <= number <= 65535) or (sep and not host):
        raise LinkError(f"address {text!r}: expected [HOST:]PORT, e.g. 5555 or 127.0.0.1:5555 "
                        "(port 0: a free one)")
    return host, number


class PtyTransport:
    """The rig's end of a pseudo-terminal; clients open :attr:`port` (e.g. /dev/pts/5).

    The rig keeps the slave end open itself, so a client may close and reopen the port
    while the board streams on (as a real board on a USB adapter).  Lines nobody reads
    wait in the pty's buffer (a client's pyserial discards them when it opens the port);
    when it is full, they are dropped.

    Parameters
    ----------
    link : str or None
        Also make a symlink at this path pointing to the pty (a stable port name).
    """

    def __init__(self, link: str | None = None):
        if not HAS_PTY:
            raise LinkError("pseudo-terminals exist only on POSIX (Linux, macOS); "
                            "use --transport socket (transport='socket')")
        try:
            self._master, self._slave = os.openpty()
        except OSError as exc:
            raise LinkError(f"cannot open a pseudo-terminal: {exc.strerror}; "
                            "use --transport socket (transport='socket')") from None
        # raw: no echo of our own output back to us, no \n -> \r\n mapping, no line editing
        tty.setraw(self._slave)
        tty.setraw(self._master)
        os.set_blocking(self._master, False)
        self.port = os.ttyname(self._slave)
        self.link = link
        if link:
            try:
                if os.path.islink(link):
                    os.unlink(link)
                os.symlink(self.port, link)
            except OSError as exc:
                self.close()
                raise LinkError(f"cannot make the link {link} -> {self.port}: {exc.strerror}") from None

    def describe(self) -> str:
        """The port for a person: the path, and the link to it."""
        return f"{self.port} (link {self.link})" if self.link else self.port

    def read(self, timeout: float) -> bytes:
        try:
            r, _, _ = select.select([self._master], [], [], max(0.0, timeout))
            if r:
                return os.read(self._master, 4096)
        except BlockingIOError:
            pass
        except OSError:
            # EIO: no client has the port open right now (we keep the slave, so rare);
            # wait a little rather than spin
            time.sleep(min(max(0.0, timeout), 0.01))
        return b""

    def write(self, data: bytes) -> bool:
        try:
            return os.write(self._master, data) == len(data)  # the rest is lost, as on a UART
        except OSError:  # BlockingIOError: the buffer is full (nobody reads)
            return False

    def close(self, partial: bytes = b"") -> None:
        if partial:
            self.write(partial)
            # Linux discards a pty's unread input when the master closes: give the
            # client time to read the bytes that "went through before the cable went"
            time.sleep(0.1)
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
        if self.link and os.path.islink(self.link):
            try:
                os.unlink(self.link)
            except OSError:
                pass


class SocketTransport:
    """A TCP server for one client at a time; clients open :attr:`port`,
    ``socket://HOST:PORT``, with pyserial's socket:// handler (``serial_for_url``).

    It mirrors the pty: the board streams on whether a client is connected or not (lines
    are dropped while none is), a client may disconnect and connect again, and a new
    connection does not reset the board (the pty's open does not either; many real ESP32
    boards reset when the port opens and DTR toggles, which neither models).  A second
    client while one is connected is refused (accepted and closed at once: for it the port
    vanishes), as Windows refuses a second open of a COM port; a client that has gone
    (its end closed) makes way for the next one.

    Parameters
    ----------
    host : str
        Address to listen on: 127.0.0.1 (this machine only, the default); 0.0.0.0 lets
        other machines in (no authentication: a lab's own network only).
    port : int
        TCP port; 0 (the default) lets the system choose a free one (see :attr:`port`).
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0):
        self._server = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET)
        try:
            if os.name != "nt":  # on Windows SO_REUSEADDR would let another process take the port
                # a rig restarted on the same port need not wait for the old one's TIME_WAIT
                self._server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._server.bind((host, int(port)))
            self._server.listen(4)
        except (OSError, OverflowError) as exc:
            self._server.close()
            raise LinkError(f"cannot listen on {host}:{port}: {getattr(exc, 'strerror', None) or exc}") from None
        self._server.setblocking(False)
        self._client: socket.socket | None = None
        self.address = self._server.getsockname()[:2]  #: (host, port) listened on
        self.connections = 0  #: clients accepted so far
        self.refused = 0  #: clients refused because another one was connected
        # where to connect: a wildcard address means this machine too
        shown = {"0.0.0.0": "127.0.0.1", "::": "::1", "": "127.0.0.1"}.get(self.address[0], self.address[0])
        self.port = f"socket://{f'[{shown}]' if ':' in shown else shown}:{self.address[1]}"

    @property
    def public(self) -> bool:
        """Whether the socket listens beyond this machine (a wildcard or a non-loopback address)."""
        import ipaddress
        host = self.address[0]
        try:
            return not ipaddress.ip_address(host.split("%")[0]).is_loopback
        except ValueError:
            return True

    def describe(self) -> str:
        """The port for a person: the URL to open and, for a wildcard or an outside address,
        the address really listened on (reachable from other machines)."""
        host, port = self.address[:2]
        if not self.public:
            return self.port
        shown = f"[{host}]" if ":" in host else host
        return (f"{self.port} (listening on {shown}:{port}: every interface, reachable from the network; "
                f"from another machine socket://THIS-MACHINE:{port})" if host in ("0.0.0.0", "::", "") else
                f"{self.port} (listening on {shown}:{port}, reachable from the network)")

    @property
    def connected(self) -> bool:
        """Whether a client is connected now."""
        return self._client is not None

    def read(self, timeout: float) -> bytes:
        socks = [self._server] if self._client is None else [self._server, self._client]
        try:
            r, _, _ = select.select(socks, [], [], max(0.0, timeout))
        except (OSError, ValueError):  # a socket closed under us
            return b""
        data = self._receive() if self._client is not None and self._client in r else b""
        if self._server in r:
            data += self._accept()
        return data

    def _receive(self) -> bytes:
        """What the client sent (b"" if nothing); its end closing drops it."""
        try:
            data = self._client.recv(4096)
        except BlockingIOError:
            return b""
        except OSError:  # reset by the peer
            data = b""
        if not data:
            self._drop()
        return data

    def _accept(self) -> bytes:
        """Take the waiting connection, or refuse it if a client is still connected.

        Returns what the previous client sent last (its bytes reach the board before it
        goes, as on a serial line).
        """
        try:
            conn, _ = self._server.accept()
        except OSError:  # it went before we took it
            return b""
        data = b""
        # a client that closed and reconnected at once: its end's closing may wait unread
        # behind its last bytes; read up to it before deciding
        while self._client is not None:
            chunk = self._receive()
            if not chunk:
                break
            data += chunk
        if self._client is not None:
            self.refused += 1
            log.warning("virtual rig: refused a second client on %s (one at a time)", self.port)
            conn.close()
            return data
        conn.setblocking(False)
        # a line goes out when written, not when Nagle's algorithm has gathered more
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._client = conn
        self.connections += 1
        return data

    def _drop(self) -> None:
        if self._client is not None:
            try:
                self._client.close()
            except OSError:
                pass
            self._client = None

    def write(self, data: bytes) -> bool:
        if self._client is None:
            return False  # nobody connected: the line is lost, as on an unplugged UART
        try:
            return self._client.send(data) == len(data)  # the rest is lost, as on a UART
        except BlockingIOError:  # the client reads nothing and its buffers are full
            return False
        except OSError:  # the client went
            self._drop()
            return False

    def close(self, partial: bytes = b"") -> None:
        if self._client is not None:
            if partial:
                self.write(partial)
            try:
                # unread input would make close() reset the connection, and the client
                # could lose the bytes (``partial``) still on their way to it
                while self._client is not None and self._receive():
                    pass
            finally:
                self._drop()
        self._server.close()


def make_transport(transport: str = "auto", link: str | None = None,
                   address: str | tuple[str, int] | None = None):
    """A transport by name: "pty", "socket" or "auto" (:func:`default_transport`).

    ``link``: the pty's symlink; ``address``: the socket's ``[HOST:]PORT`` or (host, port)
    (default 127.0.0.1 and a free port).  Each belongs to its transport only.
    """
    name = default_transport() if transport == "auto" else transport
    if name not in TRANSPORTS:
        raise LinkError(f"transport {transport!r}: expected one of auto, {', '.join(TRANSPORTS)}")
    if name == "pty":
        if address is not None:
            raise LinkError("an address (--listen) is for the socket transport; a pty has a path")
        return PtyTransport(link)
    if link:
        raise LinkError("a symlink (--link) is for the pty transport; a socket has an address")
    host, port = (parse_address(address) if isinstance(address, str)
                  else address if address is not None else ("127.0.0.1", 0))
    return SocketTransport(host, port)


# -- the truth file: the rig's true state at each line ---------------------------------------

#: The truth file's columns and their units: ``t`` the board's clock, ``micros`` / 1e6 as
#: the letters firmware stamps its lines (the rig's time since power-on, which ``live``'s
#: report also gives its times on), but unwrapped and on through reboots; the rest the
#: true state (SI).
TRUTH_UNITS = {"t": "s", "x": "m", "x_dot": "m/s", "theta": "rad", "theta_dot": "rad/s"}
TRUTH_COLUMNS = tuple(TRUTH_UNITS)


def truth_time(tick: int) -> float:
    """The truth file's ``t`` [s] of rig time ``tick`` [ms]: the board's ``micros`` then
    (from power-on, :data:`~pendulum_twin.device.clock.BOOT_MICROS` at the first line)."""
    return (BOOT_MICROS + 1000 * int(tick)) * 1e-6


def check_truth_path(path, overwrite: bool = False, argument: str = "truth") -> Path:
    """The truth file's path, checked before anything starts: a .csv that can be written,
    an existing file refused unless ``overwrite`` (as ``live --record``)."""
    p = check_output(path, argument, CSV_SUFFIXES)
    if p.exists() and not overwrite:
        raise OutputError(f"{argument} {path}: the file exists; a truth file is not overwritten "
                          "(give another name, or --overwrite)", argument=argument)
    return p


def read_truth(path) -> dict:
    """A truth file's columns (:data:`TRUTH_COLUMNS`, each an (n,) array), as
    :class:`TruthRecorder` wrote them (its ``# key: value`` lines skipped)."""
    import numpy as np
    from ..inputs import MAX_RECORDING_BYTES, read_text
    text = read_text(path, "a truth file (CSV)", max_bytes=MAX_RECORDING_BYTES)
    lines = [ln for ln in text.splitlines() if ln and not ln.startswith("#")]
    names = lines[0].split(",")
    data = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]]).reshape(-1, len(names))
    return {n: data[:, j] for j, n in enumerate(names)}


class TruthRecorder:
    """The rig's true state at each line it emits, as CSV (:data:`TRUTH_COLUMNS`).

    The file starts with the ``# key: value`` lines of every CSV of the twin (the rig's
    true parameters, the units, what made it); then one row per line the firmware
    emitted (a sample, an I2C glitch or a line garbled on the wire; also one no client
    took), the values exact (``repr``: they read back bit for bit).  Each row is one
    ``write`` of a whole line, flushed, as :class:`~pendulum_twin.rig.link.StreamRecorder`
    does: the file only ever ends in a whole row, and a killed process loses none.

    path : the file (checked by :func:`check_truth_path` first); model : the rig.
    """

    def __init__(self, path, model: RigModel, overwrite: bool = False):
        from ..sim.trajectory import run_metadata

        self.path = check_truth_path(path, overwrite)
        self.rows = 0
        m = model
        noise = m.params.sensors.accel_noise
        inputs = (f"virtual rig: the true state at each line it emitted ({m.firmware} firmware, "
                  f"seed {m.seed if isinstance(m.seed, (int, type(None))) else 'a generator'}, "
                  f"disturbance {m.disturbance:g} N m rms (corner {m.disturbance_corner:g} Hz), "
                  f"accel_noise {noise:g} counts, glitch_rate {m.glitch_rate:g}, noise_rate {m.noise_rate:g}); "
                  "t: the board's clock, micros / 1e6 from power-on (unwrapped, on through reboots)")
        meta = run_metadata(m.params, TRUTH_UNITS, inputs=inputs)
        try:
            self._fh = open(self.path, "w", encoding="ascii", newline="")
            self._fh.write(metadata_text(meta) + ",".join(TRUTH_COLUMNS) + "\n")
            self._fh.flush()
        except OSError as exc:
            raise OutputError(f"truth {path}: cannot be written ({exc.strerror or exc})", argument="truth") from None

    def write(self, tick: int, state) -> None:
        """One row: rig time ``tick`` [ms] and the state (N_STATE,) then."""
        values = (truth_time(tick), state[S_X], state[S_XD], state[S_TH], state[S_THD])
        self._fh.write(",".join(repr(float(v)) for v in values) + "\n")
        self._fh.flush()
        self.rows += 1

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()


#: The longest the serving loop waits for bytes before it looks at :meth:`VirtualRig.stop` [s].
WAIT_MAX = 0.05


class VirtualRig:
    """A :class:`RigModel` behind a serial port (a pty or a socket), paced like the ESP32.

    Parameters
    ----------
    model : RigModel
        The rig (physics, sensors, firmware variant, faults).
    speed : float
        Rig time runs ``speed`` times faster than the wall clock (1: real time).
    link : str or None
        pty: also make a symlink at this path pointing to the pty (a stable port name).
    keep_log : bool
        Keep every line written whole in :attr:`sent` as (kind, line) pairs.
    latency : float
        Rig time [s] from a command's write to its arrival at the board (the link's
        round trip; 0: at once).
    transport : {"auto", "pty", "socket"} or a transport
        Where clients connect (:attr:`port`): a pseudo-terminal (POSIX), a TCP socket,
        or "auto": the pty where there is one, else the socket.  Or a transport object
        (:class:`PtyTransport`, :class:`SocketTransport`).
    address : str or (host, port) or None
        socket: ``[HOST:]PORT`` to listen on (default 127.0.0.1, a free port).
    truth : path or None
        Also write the rig's true state at each line it emits to this CSV
        (:class:`TruthRecorder`); an existing file is refused unless ``overwrite``.
    overwrite : bool
        Let ``truth`` replace an existing file.
    variant : str or None
        The firmware loop (:data:`~pendulum_twin.device.firmware.VARIANTS`; default the
        model's ``firmware``): ``ours-sil`` runs the ``ours`` firmware's C++ core.

    Notes
    -----
    Clients may come and go; the board streams on (see the transports).  Writes never
    block: lines no client can take are dropped (counted in :attr:`dropped`), as a UART
    drops bytes nobody reads.
    """

    def __init__(self, model: RigModel, speed: float = 1.0, link: str | None = None,
                 keep_log: bool = False, latency: float = 0.0, transport="auto",
                 address: str | tuple[str, int] | None = None, truth=None, overwrite: bool = False,
                 variant: str | None = None):
        if not (math.isfinite(speed) and speed > 0):
            raise ParameterError(f"speed {speed}: expected a positive factor", argument="speed")
        if truth is not None:  # refused before the port opens
            check_truth_path(truth, overwrite)
        # the firmware before the port too: a variant that cannot be built fails first
        firmware = make_firmware(model, 1000.0 * latency, variant)
        # the port first: a system without the transport asked for fails before the warm-up
        if isinstance(transport, str):
            self.transport = make_transport(transport, link, address)
        elif link or address is not None:
            raise LinkError("link and address are for a transport made by name; "
                            "give them to the transport object instead")
        else:
            self.transport = transport
        self.model = model
        self.truth: TruthRecorder | None = None
        if truth is not None:
            try:
                self.truth = TruthRecorder(truth, model, overwrite)
            except OutputError:
                self.transport.close()
                raise
        model.warm_up()
        self.speed = float(speed)
        self.keep_log = keep_log
        self.sent: list[tuple[str, bytes]] = []
        self.counts = {"sample": 0, "glitch": 0, "noise": 0, "banner": 0, "event": 0}
        self.dropped = 0
        self.firmware = firmware
        self._stop = threading.Event()
        self._reboot = threading.Event()
        self._lock = threading.Lock()
        self._closed = False
        self._serving = None  # the thread in serve(), joined before the transport closes
        self.link = link
        self._t0 = time.monotonic()

    @property
    def port(self) -> str:
        """What a client opens: a pty's path (/dev/pts/N) or ``socket://HOST:PORT``."""
        return self.transport.port

    # -- clock ------------------------------------------------------------------------
    def _now_tick(self) -> float:
        return (time.monotonic() - self._t0) * self.speed * 1000.0

    def _sleep_until(self, tick: float) -> None:
        while not self._stop.is_set():
            dt = (tick - self._now_tick()) / (1000.0 * self.speed)
            if dt <= 0:
                return
            self._stop.wait(min(dt, 0.05))

    # -- I/O --------------------------------------------------------------------------
    def _write(self, line: bytes, kind: str) -> None:
        if not self.transport.write(line):
            self.dropped += 1
            return
        self.counts[kind] += 1
        if self.keep_log:
            with self._lock:
                self.sent.append((kind, line))

    def _do_reboot(self) -> None:
        self._reboot.clear()
        for line in BOOT_BANNER:
            self._write(line, "banner")
        self.model.reboot()
        self.firmware.restart()
        self._sleep_until(self.model.tick)

    # -- the firmware loop ----------------------------------------------------------------
    def serve(self, duration: float | None = None) -> None:
        """Run the firmware loop until :meth:`stop` (or ``duration`` s of wall time).

        The loop is :class:`~pendulum_twin.device.firmware.Firmware`, paced by the wall
        clock: bytes read from the port are handed to it with the rig time they came
        in, and each line is written when the rig time reaches it (none during a pulse).
        """
        if self._closed:
            raise LinkError("the virtual rig is closed")
        self._serving = threading.current_thread()
        end = None if duration is None else time.monotonic() + duration
        self._t0 = time.monotonic() - self.model.tick / (1000.0 * self.speed)
        fw = self.firmware
        read = self.transport.read
        while not self._stop.is_set() and (end is None or time.monotonic() < end):
            if self._reboot.is_set():
                self._do_reboot()
            due = fw.due()
            now = self._now_tick()
            if now < due:
                # at most WAIT_MAX s at a time: a stop (SIGTERM) is honoured within it even
                # while a long chain of pulses is driven
                data = read(min((due - now) / (1000.0 * self.speed), WAIT_MAX))
                if data:
                    fw.receive(data, self._now_tick())
                continue
            data = read(0.0)
            if data:
                fw.receive(data, self._now_tick())
                if fw.due() != due:  # a key that came before the sample: it drives (or is read) first
                    continue
            for tick, line, kind in fw.step():
                if self.truth is not None:  # first: the truth has every row a client can have
                    self.truth.write(tick, self.model.s)
                self._write(line, kind)

    # -- control from other threads ---------------------------------------------------
    def stop(self) -> None:
        """Ask :meth:`serve` to return (thread-safe)."""
        self._stop.set()

    @property
    def ignored_commands(self) -> list[int]:
        """millis commands refused because the real board would hang on them."""
        return self.firmware.ignored_commands

    @property
    def stopped(self) -> bool:
        return self._stop.is_set()

    def request_reboot(self) -> None:
        """Reboot the board at the next loop (thread-safe)."""
        self._reboot.set()

    def close(self, partial: bytes = b"") -> None:
        """Stop serving, then close the port: for a client it vanishes.

        ``partial``: bytes written last, e.g. half a line, as when a cable is pulled in
        the middle of a line.
        """
        if self._closed:
            return
        self._stop.set()
        t = self._serving
        if t is not None and t is not threading.current_thread() and t.is_alive():
            # the serving thread must not use a closed port (a pty's fd number may be reused)
            t.join(timeout=5.0)
        self._closed = True
        self.transport.close(partial)
        if self.truth is not None:
            self.truth.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def start_in_thread(rig: VirtualRig) -> threading.Thread:
    """Run ``rig.serve()`` in a daemon thread (tests, and ``live --virtual``)."""
    t = threading.Thread(target=rig.serve, name="virtual-rig", daemon=True)
    t.start()
    return t


__all__ = ["VirtualRig", "TruthRecorder", "TRUTH_COLUMNS", "check_truth_path", "read_truth", "PtyTransport",
           "SocketTransport", "make_transport",
           "default_transport", "parse_address", "start_in_thread", "HAS_PTY", "TRANSPORTS",
           "FIRMWARES", "VARIANTS"]

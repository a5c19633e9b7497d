"""A rig as the remote lab serves it: a virtual rig per visitor, or the real rig at the gateway.

A :class:`Station` turns a rig's stream of samples into state messages
(:func:`pendulum_twin.web.protocol.state_message`) and the operator's keys into pulses.
On the real rig (the gateway) everything that drives it goes through the project's one
closed loop on a rig's stream, :class:`pendulum_twin.rig.closed_loop.ClosedLoop`: the
operator's keys are its controller (:class:`KeyController`: the key pressed last, asked
at the next sample), and so is the play window's ``g``
(:class:`~pendulum_twin.control.pulse_mpc.PulseSwingUp`), so the end-stop guard (a pulse
the tracker predicts takes the cart within 5 cm of a stop is refused), the watchdog (the
estimate leaving the readings stops the loop), one pulse at a time and each decision's
deadline hold for a student's keys as for a controller.  A virtual rig's keys go straight
to its board (``guarded`` False: it cannot break, its stops are its physics, and the
tracker's 0.2 ms a sample is saved for the class's twenty rigs); its ``g`` is the same
closed loop.  At most one key waits (a key while one waits is refused: a flood of keys
cannot queue pulses), and a waiting key is dropped when the operator leaves, so a client
that disconnects mid-pulse leaves the rig to end that pulse and brake (the firmware
brakes whenever it does not drive).

- :class:`VirtualStation`: a :class:`~pendulum_twin.rig.virtual.VirtualRig` (the board
  model and its firmware loop, paced by the wall clock, on a thread) whose transport is
  in memory (:class:`MemoryTransport`): the lines it prints are parsed here, the pulses
  go to it as the wire's bytes.  The state shown is the rig's true state at the sample.
- :class:`SerialStation`: the real rig's serial port
  (:class:`~pendulum_twin.rig.link.SerialLink`) in a
  :class:`~pendulum_twin.rig.session.LiveSession` (its reading thread; the shadow twin,
  drawn beside the rig); the state shown is the tracker's estimate.  A port that is
  missing or dies is reported in the station's status and reopened every
  ``retry_every`` s; the server keeps serving.

Recordings are the rig's log (:class:`~pendulum_twin.rig.link.StreamRecorder`, the
format :func:`pendulum_twin.data.recording.load_recording` reads) in a folder of the
server's own (no path ever comes from a client), at most ``max_record_rows`` rows.

Threads: samples arrive on the rig's thread (the virtual rig's, or the link's reading
thread); :attr:`Station.publish` is called there with each message (the app hands it to
its event loop).  :meth:`Station.press` and the other commands may come from any thread.
"""

from __future__ import annotations

import itertools
import logging
import math
import queue
import threading
import time
from pathlib import Path
from typing import Callable

import numpy as np

from ..control.base import Actuation
from ..device.clock import SAMPLE_PERIOD
from ..device.commands import Pulse
from ..device.plant import Plant
from ..device.wire import Garbled, format_pulse, parse_line
from ..errors import ControllerError, LinkError
from ..physics import dynamics
from ..physics.layout import N_STATE, S_TH, S_X
from ..physics.params import Params
from ..rig.closed_loop import READY_SAMPLES, ClosedLoop
from ..rig.link import StreamRecorder
from ..rig.realtime import deadline
from .protocol import state_message

log = logging.getLogger(__name__)

#: A key not sent within this time (the guard refusing it, the loop stopped) is dropped [s].
KEY_EXPIRY = 1.0
_ids = itertools.count(1)


class KeyController:
    """The operator's keys as a controller of the one closed loop: the waiting key's pulse
    at each sample until it went out; with :attr:`auto` on, the pulse swing-up and balance
    (built on first use) decides instead."""

    name = "the operator's keys"

    def __init__(self, params: Params, actuation: Actuation):
        self.params, self.actuation = params, actuation
        self.waiting: int = 0
        self.auto = None
        self.auto_on = False

    def reset(self) -> None:
        self.waiting = 0
        if self.auto is not None:
            self.auto.reset()

    def build_auto(self):
        """The pulse swing-up and balance (``play``'s ``g``), built once (slow: call it
        outside the station's lock)."""
        if self.auto is None:
            from ..control.pulse_mpc import PulseSwingUp
            auto = PulseSwingUp(self.params, self.actuation, mode="swingup-balance")
            auto.warm_up()
            self.auto = auto
        return self.auto

    def set_auto(self, on: bool) -> None:
        if on:
            self.build_auto()
        if on and not self.auto_on:
            self.auto.reset()
        self.auto_on = bool(on)
        self.waiting = 0

    def __call__(self, obs):
        if self.auto_on:
            return self.auto(obs)
        return Pulse(self.waiting) if self.waiting else None


class Station:
    """One rig served to the page: its samples as messages, the operator's commands.

    Parameters
    ----------
    params : the twin's parameters (the guard's and the tracker's model; the energy).
    firmware : the rig's firmware protocol (``letters`` or ``millis``).
    context_url : the JSON-LD context every message names.
    folder : where recordings go (the server's own).
    max_record_rows : a recording stops after this many rows.
    time_scale : board seconds per PC second.
    """

    mode = "station"
    #: the operator's keys through the closed loop (the end-stop guard, the watchdog); a
    #: virtual rig's go straight to the board (it cannot break; its stops are its physics)
    guarded = True

    def __init__(self, params: Params, firmware: str, context_url: str, folder: Path,
                 max_record_rows: int = 72000, time_scale: float = 1.0, name: str | None = None):
        self.id = name or f"rig-{next(_ids)}"
        self.params, self.firmware, self.context_url = params, firmware, context_url
        self.folder, self.max_record_rows, self.time_scale = Path(folder), int(max_record_rows), time_scale
        self.actuation = Actuation(firmware)
        self.created = time.monotonic()
        self.publish: Callable[[dict], None] = lambda msg: None
        self.status = {"link": "starting", "error": None, "loop": "armed"}
        self.seq = 0
        self.samples = 0
        self.late_frames = 0  # virtual rigs: lines that went out more than a sample period late
        self.late_max = 0.0  # [s]
        self.pulses_sent = 0
        self.last: dict | None = None
        self.recorder: StreamRecorder | None = None
        self.recordings: list[Path] = []
        self._waiting_since = 0.0
        self._busy_until = -math.inf  # unguarded keys: the board drives the last one until then
        self._in_flight = 0
        self._lock = threading.RLock()
        self._p = Plant(params, None, 1e-3, name="the remote lab's energy").p
        self._u = np.zeros(1)
        self._out = np.empty((1, 6))
        self.keys = KeyController(params, self.actuation)
        self._arm()

    # -- the closed loop ----------------------------------------------------------------------
    def _now(self) -> float:
        return time.monotonic()

    def _arm(self) -> None:
        self.loop = ClosedLoop(self.keys, self.params, self.actuation, self._send, time_scale=self.time_scale,
                               now=self._now)
        self._ready_at = self.samples + READY_SAMPLES
        self.status["loop"] = "armed"

    def rearm(self) -> None:
        """A new closed loop (after the watchdog stopped one)."""
        with self._lock:
            self.keys.reset()
            self._arm()
        self._status()

    def _send(self, ms: int) -> bool:  # on the deciding thread, under the loop's lock
        ok = self.write(format_pulse(ms, self.firmware))
        if ok:
            self.pulses_sent += 1
            if self.recorder is not None:
                self.recorder.note_sent(ms)
        return ok

    def write(self, data: bytes) -> bool:
        raise NotImplementedError

    # -- commands (any thread) --------------------------------------------------------------------
    def press(self, ms: int) -> str | None:
        """The operator's pulse [signed ms]: None when it waits for the next sample, else why
        it is refused."""
        with self._lock:
            if not self.loop.active:
                return f"the closed loop stopped ({self.loop.stopped}); send {{\"rearm\": true}}"
            if self.keys.auto_on:
                return "the controller drives (send {\"control\": \"off\"} to take the keys back)"
            if ms == 0:
                return None
            if self.keys.waiting:
                return f"a {self.keys.waiting:+d} ms pulse is still waiting; one key at a time"
            if not self.guarded and time.monotonic() >= self._busy_until:
                self._direct(int(ms))  # straight to the board: it drives a byte as it arrives
                return None
            self.keys.waiting = int(ms)
            self._waiting_since = time.monotonic()
        return None

    def _direct(self, ms: int) -> None:
        """An unguarded rig's key: sent now; the next waits until the board has driven it
        and sampled after it."""
        if self._send(ms):
            self._in_flight = ms
            self._busy_until = time.monotonic() + (abs(ms) * 1e-3 + 0.5 * SAMPLE_PERIOD) / self.time_scale

    def drop_keys(self) -> None:
        """The operator left: nothing more goes out; the pulse in flight ends, then the rig brakes."""
        with self._lock:
            self.keys.waiting = 0
            if self.keys.auto_on:
                self.keys.set_auto(False)

    def control(self, on: bool | None) -> str | None:
        """The controller hand-over (``g``); None or why not.  Building the controller the
        first time takes a while: call it off the server's event loop."""
        if on is not False and not self.keys.auto_on:
            self.keys.build_auto()
        with self._lock:
            if not self.loop.active:
                return f"the closed loop stopped ({self.loop.stopped}); send {{\"rearm\": true}}"
            on = (not self.keys.auto_on) if on is None else on
            if on and not self.keys.auto_on and not self.guarded:
                self._arm()  # the loop's tracker follows from now on (it did not while the keys drove)
            self.keys.set_auto(on)
        self._status()
        return None

    def start_recording(self) -> Path:
        with self._lock:
            if self.recorder is None:
                path = self.folder / f"{self.id}-{len(self.recordings) + 1}.csv"
                self.recorder = StreamRecorder(path)
                self.recordings.append(path)
        self._status()
        return self.recordings[-1]

    def stop_recording(self) -> Path | None:
        with self._lock:
            rec, self.recorder = self.recorder, None
            if rec is not None:
                rec.close()
        self._status()
        return self.recordings[-1] if self.recordings else None

    # -- samples (the rig's thread) --------------------------------------------------------------
    def on_sample(self, sample, rx: float, truth=None, twin=None) -> None:
        """A well-formed sample received at ``rx`` [s, monotonic]: the loop decides, the
        recorder writes, the message goes out.  ``truth``: the rig's true state (virtual)."""
        with self._lock:
            self.samples += 1
            # the row first: a pulse decided on this sample is logged in the next row's
            # ``sent`` (as the live session's recorder does)
            if self.recorder is not None:
                self.recorder.write(sample, rx)
                if self.recorder.rows >= self.max_record_rows:
                    self.recorder.close()
                    self.recorder = None
                    self.publish({"msg": "error", "error": f"the recording stopped at its limit of "
                                  f"{self.max_record_rows} rows"})
                    self._status()
            loop = self.loop
            use_loop = self.guarded or self.keys.auto_on
            if not use_loop:
                if self.keys.waiting and time.monotonic() >= self._busy_until:
                    self._direct(self.keys.waiting)
                    self.keys.waiting = 0
            elif loop.active and self.samples > self._ready_at:
                refused = len(loop.stats.refused)
                try:
                    sent = loop.on_sample(sample, rx, deadline(rx, self.time_scale))
                except ControllerError as exc:
                    sent = 0
                    self.status["loop"] = f"stopped: {exc}"
                    self.publish({"msg": "error", "error": f"the closed loop stopped: {exc}"})
                if self.keys.waiting and (sent == self.keys.waiting or len(loop.stats.refused) > refused):
                    if sent != self.keys.waiting:
                        self.publish({"msg": "error", "error": f"the end-stop guard refused the "
                                      f"{self.keys.waiting:+d} ms pulse (the cart would reach a stop)"})
                    self.keys.waiting = 0
                elif self.keys.waiting and time.monotonic() - self._waiting_since > KEY_EXPIRY:
                    self.keys.waiting = 0
                if not loop.active and self.status["loop"] == "armed":
                    self.status["loop"] = f"stopped: {loop.stopped}"
                    self._status()
            elif loop.active:
                loop.device.observe(sample, rx)  # the tracker follows from the first sample
            guard = loop.device.guard
            est = guard.state() if use_loop and guard.x is not None else None
            state = truth if truth is not None else est if est is not None else np.zeros(N_STATE)
            command = guard.pending if use_loop else self._in_flight if time.monotonic() < self._busy_until else 0
            self._out[:] = 0.0
            dynamics.outputs(np.asarray(state, dtype=float).reshape(1, N_STATE), self._u, self._p, self._out)
            board = sample.micros * 1e-6 if sample.micros is not None else loop.device.clock.t or 0.0
            self.seq += 1
            msg = state_message(self.context_url, self.id, self.seq, board, time.time(), state, command,
                                float(self._out[0, 4]), encoder=sample.encoder,
                                accel=(sample.ax, sample.ay, sample.az), drive="drive" if command else "brake",
                                controller="auto" if self.keys.auto_on else "keys", twin=twin,
                                estimate=None if truth is None or est is None else (est[S_X], est[S_TH]))
            self.last = msg
        self.publish(msg)

    def _status(self) -> None:
        self.publish(self.info())

    def info(self) -> dict:
        """What the page and the instructor's list show about the station."""
        return {"msg": "status", "rig": self.id, "mode": self.mode, "firmware": self.firmware,
                "link": self.status["link"], "error": self.status["error"], "loop": self.status["loop"],
                "controller": "auto" if self.keys.auto_on else "keys",
                "recording": self.recorder is not None, "recordings": len(self.recordings),
                "samples": self.samples, "pulses": self.pulses_sent,
                "late_frames": self.late_frames, "late_max_ms": round(self.late_max * 1e3, 2), "age": round(time.monotonic() - self.created, 1)}

    def close(self) -> None:
        self.loop.stop("the station closed")
        self.stop_recording()


class MemoryTransport:
    """A :class:`~pendulum_twin.rig.virtual.VirtualRig` transport in memory: the rig's lines
    go to ``on_line`` (on the rig's thread), the bytes put by :meth:`send` reach the board."""

    port = "memory://"

    def __init__(self, on_line: Callable[[bytes], None]):
        self.on_line = on_line
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()

    def describe(self) -> str:
        return "memory (the remote lab)"

    def send(self, data: bytes) -> None:
        self._inbox.put(data)

    def read(self, timeout: float) -> bytes:
        try:
            return self._inbox.get(timeout=timeout) if timeout > 0 else self._inbox.get_nowait()
        except queue.Empty:
            return b""

    def write(self, data: bytes) -> bool:
        self.on_line(data)
        return True

    def close(self, partial: bytes = b"") -> None:
        pass


class VirtualStation(Station):
    """A virtual rig of its own (one per visitor): the board model on a thread, paced by the
    wall clock; ``model`` a :class:`~pendulum_twin.device.rig.RigModel`."""

    mode = "virtual"
    guarded = False

    def __init__(self, model, context_url: str, folder: Path, params: Params | None = None, **kw):
        from ..rig.virtual import VirtualRig, start_in_thread
        super().__init__(params or model.params, model.firmware, context_url, folder, **kw)
        self.transport = MemoryTransport(self._line)
        self.rig = VirtualRig(model, transport=self.transport)
        self.status["link"] = "up"
        self.thread = start_in_thread(self.rig)

    def _line(self, line: bytes) -> None:
        rig = self.rig
        # how far behind its board time the line went out (the server's own lateness)
        late = time.monotonic() - (rig._t0 + rig.model.tick / (1000.0 * rig.speed))
        self.late_max = max(self.late_max, late)
        self.late_frames += late > SAMPLE_PERIOD
        res = parse_line(line, self.firmware)
        if not isinstance(res, Garbled):
            self.on_sample(res, time.monotonic(), truth=self.rig.model.s.copy())

    def write(self, data: bytes) -> bool:
        self.transport.send(data)
        return True

    @property
    def pulses(self) -> list:
        """(start tick [ms], signed ms) of every pulse the board drove."""
        return list(self.rig.model.pulses)

    def close(self) -> None:
        super().close()
        self.rig.close()


class SerialStation(Station):
    """The real rig on a serial port (the gateway beside it): ``port`` a device or a
    pyserial URL.  The state shown is the tracker's estimate; the shadow twin beside it."""

    mode = "gateway"

    def __init__(self, port: str, params: Params, firmware: str, context_url: str, folder: Path,
                 baud: int = 115200, retry_every: float = 2.0, **kw):
        super().__init__(params, firmware, context_url, folder, **kw)
        self.port, self.baud, self.retry_every = port, baud, retry_every
        self.session = None
        self._twin_xy: tuple[float, float] | None = None
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name=f"gateway {port}", daemon=True)
        self.thread.start()

    def write(self, data: bytes) -> bool:
        s = self.session
        return s is not None and s.link.send(data)

    def _fail(self, why: str) -> None:
        self.status.update(link="down", error=why)
        log.warning("serve: %s", why)
        self._status()

    def _run(self) -> None:
        from ..rig.link import SerialLink
        from ..rig.session import LiveSession
        from ..rig.shadow import ShadowTwin
        twin = ShadowTwin(self.params)
        twin.warm_up()
        while not self._stop.is_set():
            link = SerialLink(self.port, self.baud, reconnect_timeout=min(5.0, self.retry_every),
                              on_event=lambda ev: self.publish({"msg": "link", "event": ev.kind,
                                                                "text": ev.message}))
            try:
                link.open()
            except LinkError as exc:
                self._fail(str(exc))
                self._stop.wait(self.retry_every)
                continue
            session = LiveSession(link, self.firmware, twin, on_message=lambda m: self.publish(
                {"msg": "link", "event": "message", "text": m}),
                on_sample=lambda sample, rx: self.on_sample(sample, link._t0 + rx, twin=self._twin_xy))
            with self._lock:
                self.session = session
                self._arm()
            self.status.update(link="up", error=None)
            self._status()
            session.start()
            try:
                while not self._stop.is_set():
                    for c in session.poll():
                        self._twin_xy = (c.x_twin, c.theta_twin)
            except LinkError as exc:
                self._fail(str(exc))
            finally:
                with self._lock:
                    self.session = None
                session.close()
            self._stop.wait(self.retry_every)

    def close(self) -> None:
        self._stop.set()
        s = self.session
        if s is not None:
            s.link.cancel()
        super().close()
        self.thread.join(timeout=5.0)


class _Offline(Station):
    def write(self, data: bytes) -> bool:
        self.sent = getattr(self, "sent", b"") + data
        return True


def warm_up(params: Params, firmware: str = "letters") -> None:
    """Load (or compile) what a station runs, once, before the first visitor: the board, the
    tracker, the guard's forecast, the energy; a few samples of an in-process board with a
    key pressed."""
    import tempfile

    from ..device.firmware import make_firmware
    from ..device.rig import RigModel
    model = RigModel(params, firmware=firmware)
    fw = make_firmware(model)
    model.warm_up()
    with tempfile.TemporaryDirectory() as folder:
        st = _Offline(params, firmware, "urn:warm-up", Path(folder))
        for k in range(READY_SAMPLES + 24):
            if k in (READY_SAMPLES + 1, READY_SAMPLES + 12):
                st.press(50 if k == READY_SAMPLES + 1 else -200)
            tick, line, _ = fw.emit()
            res = parse_line(line, firmware)
            if not isinstance(res, Garbled):
                st.on_sample(res, tick / 1000.0, truth=model.s.copy())
        st.close()


def warm_up_controller(params: Params, firmware: str = "letters") -> None:
    """Load (or compile) the pulse swing-up and balance's machine code (``g``)."""
    KeyController(params, Actuation(firmware)).build_auto()

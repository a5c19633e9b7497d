"""The rig as a board sees it, without I/O: physics, sensors and the board's faults.

:class:`RigModel` is the cart-pendulum advanced by the compiled engine (through a
:class:`~pendulum_twin.device.plant.Plant`) in whole milliseconds, read through MODEL.md's
measurement model (the accelerometer showing the state ``sensors.accel_delay`` before the
sample; noise, quantisation, clipping to 12 bits; the encoder's count), with the faults
of the real board: I2C read failures (a garbage value of the size of
:data:`~pendulum_twin.device.wire.I2C_GLITCH` in xAccl, the other axes stale, as the
firmware prints its uninitialised buffer), noise on the line, a reboot (``micros`` and the
encoder from zero).

A real rig also vibrates (the motor, the strap, the table), and its pivot never rests on
its dry friction alone; the virtual one would (a rod at rest upright is held by the
``pendulum.dry`` torque within a fraction of a degree).  ``RigModel(disturbance=NM)``
adds a band-limited random torque of rms NM [N m] on the rod
(:class:`PivotDisturbance`), applied as impulses between short chunks of the engine's
rollout (:func:`torque_kick`), so that only a controller, not luck, keeps a rod up.

The firmware loop (:class:`~pendulum_twin.device.firmware.Firmware`) drives it; the
virtual rig (:mod:`pendulum_twin.rig.virtual`) serves it on a port in real time, and
synthetic recordings (:mod:`pendulum_twin.data.synthetic`) are the same board run offline.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from ..checks import positive
from ..errors import LinkError, ParameterError, SimulationError
from ..physics import layout
from ..physics.dynamics import accelerations, friction_modes, motor_current, rhs
from ..physics.equations import constants
from ..physics.layout import C_IND, C_JP, C_MEQ, C_ML, C_TAUS
from ..physics.params import Params
from ..physics.sensors import encoder_counts
from .clock import BOOT_MICROS, BOOT_MS, MICROS_WRAP
from .commands import pulse_value
from .plant import Plant
from .wire import Sample, check_firmware, format_sample


#: The disturbance's own stream: a child of the rig's seed, so that the sensor noise and
#: the faults draw exactly what they draw without it.
DISTURBANCE_STREAM = int.from_bytes(b"pivot", "big")


def torque_kick(state, torque: float, dt: float, params, u: float = 0.0) -> tuple[float, float]:
    """The velocity change of a torque ``torque`` [N m] on the rod about the pivot, held for
    ``dt`` [s], taken as one impulse ``J = torque * dt`` [N m s] (the operator splitting of
    :class:`RigModel`'s disturbance).

    The torque is an external couple on the rod alone (the rig's vibration: no force, so
    the generalised forces are ``[0, J]``): the velocities change by ``M dq_dot = [0, J]``
    with MODEL.md's mass matrix ``M = [[M_eq, m l cos(theta)], [m l cos(theta), J_p]]``.
    A free cart (sliding, or without dry friction) therefore keeps the system's
    horizontal momentum ``M_eq x_dot + m l cos(theta) theta_dot``; a cart held by its dry
    friction (``x_dot == 0`` exactly and the engine's contact mode held: the bridge
    brakes it; the couple's reaction, ``m l cos(theta) / J_p`` times the torque, is far
    below its break-away force) stays put, its friction taking the horizontal impulse, and
    only the rod turns: ``d theta_dot = J / J_p``.  A rod held by the pivot's dry friction
    (``theta_dot == 0`` exactly, held by the engine's contact mode) stays held while the
    torque it must hold, the disturbance's included, is within the static limit.

    state : (N_STATE,) ``[x, x_dot, theta, theta_dot, current]``; params : a
    :class:`~pendulum_twin.physics.params.Params` or its packed array (``to_array``);
    u : the engine command in force (``0`` brake, ``+/-inf`` a full pulse, ``nan`` coast).
    Returns ``(d x_dot [m/s], d theta_dot [rad/s])``.
    """
    p = params.to_array() if isinstance(params, Params) else np.ascontiguousarray(params, dtype=np.float64)
    return _kick(state, float(torque) * float(dt), float(torque), p, constants(p), float(u))


def _kick(state, impulse: float, torque: float, p: np.ndarray, c: tuple, u: float) -> tuple[float, float]:
    """:func:`torque_kick` with the impulse [N m s], the packed parameters and the constants given."""
    if impulse == 0.0:
        return 0.0, 0.0
    x, xd, th, thd, i = (float(v) for v in state[:layout.N_STATE])
    cart_held = False
    if xd == 0.0 or thd == 0.0:
        # a body at rest: is it held by its dry friction (the engine's own contact modes)?
        cur = motor_current(xd, i, u, p)
        sx, sth = friction_modes(x, xd, th, thd, cur, p)
        cart_held = xd == 0.0 and sx == 0
        if thd == 0.0 and sth == 0:
            xdd, _ = accelerations(xd, th, thd, cur, p, sx, sth)
            _, a12, _, _, b2 = rhs(xd, th, thd, cur, p, sx, sth)
            if abs(b2 - a12 * xdd + torque) <= c[C_TAUS]:
                return 0.0, 0.0  # the pivot's friction holds the rod against the disturbance too
    a11, a12, a22 = c[C_MEQ], c[C_ML] * math.cos(th), c[C_JP]
    if cart_held:
        return 0.0, impulse / a22
    det = a11 * a22 - a12 * a12  # > 0 always (MODEL.md)
    return -a12 * impulse / det, a11 * impulse / det


class PivotDisturbance:
    """A band-limited random torque [N m]: white noise through a second-order low-pass
    (Butterworth, damping 1/sqrt(2): flat to ``corner``, -40 dB a decade above it, so
    ``|H(f)|^2 = 1 / (1 + (f / corner)^4)``), sampled every ``step`` s.

    The filter is the state space ``z = [tau, d tau/dt]``, ``dz = A z dt + noise``,
    discretised exactly over ``step``: ``z_{k+1} = Phi z_k + L n_k`` with ``Phi =
    exp(A step)``, ``L L^T = P - Phi P Phi^T`` and ``n_k`` standard normal pairs, where
    ``P = rms^2 diag(1, (2 pi corner)^2)`` is the stationary covariance; the first state
    is drawn from ``P``, so the sequence is stationary from its first value, its rms
    ``rms`` whatever ``step``.

    Parameters
    ----------
    rms : float
        Stationary rms torque [N m] (> 0).
    corner : float
        Corner frequency [Hz] (> 0).
    step : float
        Time between values [s] (> 0).
    rng : numpy.random.Generator
        The stream of the white noise (two normals a value).
    """

    DAMPING = 1.0 / math.sqrt(2.0)

    def __init__(self, rms: float, corner: float, step: float, rng: np.random.Generator):
        self.rms = positive("disturbance", rms, unit="N m", argument="disturbance")
        self.corner = positive("disturbance_corner", corner, unit="Hz", argument="disturbance_corner")
        self.step = positive("step", step, unit="s", argument="step")
        self.rng = rng
        w, z, h = 2.0 * math.pi * self.corner, self.DAMPING, self.step
        wd = w * math.sqrt(1.0 - z * z)
        e, cs, sn = math.exp(-z * w * h), math.cos(wd * h), math.sin(wd * h)
        phi = e * np.array([[cs + z * w / wd * sn, sn / wd],
                            [-w * w / wd * sn, cs - z * w / wd * sn]])
        P = np.diag([1.0, w * w])  # per unit rms
        chol = np.linalg.cholesky(P - phi @ P @ phi.T) * self.rms
        self._phi = tuple(float(v) for v in phi.ravel())
        self._chol = (float(chol[0, 0]), float(chol[1, 0]), float(chol[1, 1]))
        n = rng.standard_normal(2)
        self._z = (self.rms * float(n[0]), self.rms * w * float(n[1]))

    def torques(self, n: int) -> np.ndarray:
        """The next ``n`` torques [N m] of the sequence (the stream is the same however it
        is asked for: ``torques(3)`` then ``torques(2)`` is ``torques(5)``)."""
        n = int(n)
        out = np.empty(n)
        if n <= 0:
            return out
        noise = self.rng.standard_normal((n, 2))
        f00, f01, f10, f11 = self._phi
        l00, l10, l11 = self._chol
        z0, z1 = self._z
        # two multiply-adds a value, one value a chunk of the rig's rollout (the compiled
        # core has no torque input; the chunks are Python calls anyway)
        for k, (n0, n1) in enumerate(noise.tolist()):
            out[k] = z0
            z0, z1 = f00 * z0 + f01 * z1 + l00 * n0, f10 * z0 + f11 * z1 + l10 * n0 + l11 * n1
        self._z = (z0, z1)
        return out


def disturbance_rng(rng: np.random.Generator) -> np.random.Generator:
    """The disturbance's generator: a child (:data:`DISTURBANCE_STREAM`) of ``rng``'s seed
    sequence, made without drawing from ``rng`` (a generator without a seed sequence, which
    numpy's own never lack, gets a fresh unseeded one)."""
    ss = getattr(rng.bit_generator, "seed_seq", None)
    if getattr(ss, "entropy", None) is None:
        return np.random.default_rng()
    return np.random.default_rng(np.random.SeedSequence(ss.entropy, spawn_key=(*ss.spawn_key, DISTURBANCE_STREAM)))


@dataclass
class RigModel:
    """The rig's physics and sensors, advanced in whole milliseconds (no I/O).

    Parameters
    ----------
    params : Params
        The rig's "true" parameters (dynamics and sensors).
    firmware : {"letters", "millis", "ours"}
        The line format printed by :meth:`sample_line` (``ours``: the firmware's core
        prints its own lines, :class:`~pendulum_twin.device.firmware.TickFirmware`).
    glitch_rate : float
        Probability per sample of an I2C read failure (a well-formed line with a garbage
        xAccl and stale yAccl, zAccl).
    noise_rate : float
        Probability per sample that the line is corrupted on the wire (bytes of noise
        inserted, or a span with a comma lost): never a well-formed line.
    seed : int or None
        Seed of the noise generator.
    state : array (5,) or None
        Initial state ``[x, x_dot, theta, theta_dot, current]``; default hanging at rest.
    steps_per_ms : int
        Physics steps (RK4) per millisecond.
    accel_y_offset : float
        Reading of the y axis (across the swing) [counts]: the planar model has no force
        there, the real rig reads a mounting-tilt offset (40-100 counts) plus noise.
    disturbance : float
        Rms [N m] of a band-limited random torque on the rod about the pivot (the rig's
        vibration; :class:`PivotDisturbance`); 0 (the default): none, the rig exactly as
        without it.  Applied every ``disturbance_chunk_ms`` of rig time as an impulse
        (:func:`torque_kick`) between chunks of the engine's rollout.  Drawn from its own
        stream (:func:`disturbance_rng` of ``seed``): the sensor noise and the faults are
        the same with or without it.  A function of rig time alone: however the firmware
        splits the rollout, the same seed gives the same torques at the same ticks.  The
        accelerometer does not feel the torque directly (the core's accelerations have no
        torque input), only the motion it causes: at the rig's 2x pivot friction, a few
        mrad/s^2 of theta_ddot, well under a count.
    disturbance_corner : float
        Its corner frequency [Hz].
    disturbance_chunk_ms : int
        Rig time [ms] between its impulses (the chunks of the rollout, aligned on rig
        ticks that are multiples of it).
    accel_noise : float or None
        The accelerometer's noise [counts rms]: replaces ``params.sensors.accel_noise``
        (None: the parameters' own).
    """

    params: Params
    firmware: str = "letters"
    glitch_rate: float = 0.0
    noise_rate: float = 0.0
    seed: int | None = None
    state: np.ndarray | None = None
    steps_per_ms: int = 1
    accel_y_offset: float = 0.0
    disturbance: float = 0.0
    disturbance_corner: float = 3.0
    disturbance_chunk_ms: int = 2
    accel_noise: float | None = None
    tick: int = 0  #: rig time [ms] since the first sample after power-on
    pulses: list = field(default_factory=list)  #: (start tick [ms], signed ms) driven

    def __post_init__(self):
        check_firmware(self.firmware)
        for name in ("glitch_rate", "noise_rate"):
            v = getattr(self, name)
            if not (0.0 <= v <= 1.0):
                raise LinkError(f"{name} (--{name.replace('_', '-')}) {v}: expected a probability in [0, 1]")
        if self.accel_noise is not None:
            sigma = positive("accel_noise", self.accel_noise, unit="counts", allow_zero=True,
                             argument="accel_noise")
            self.params = self.params.replace({"sensors.accel_noise": sigma})
        self.disturbance = positive("disturbance", self.disturbance, unit="N m", allow_zero=True,
                                    argument="disturbance")
        chunk = self.disturbance_chunk_ms
        if isinstance(chunk, bool) or not isinstance(chunk, (int, np.integer)) or chunk < 1:
            raise ParameterError(f"disturbance_chunk_ms = {chunk!r}: expected a whole number of ms >= 1",
                                 argument="disturbance_chunk_ms")
        self.plant = Plant(self.params, self.state, dt=1e-3 / self.steps_per_ms, name="the virtual rig")
        self._p = self.plant.p
        self.s = self.plant.state  # advanced in place by the plant
        self.rng = np.random.default_rng(self.seed)
        #: the disturbance's torque sequence (None without one) and the last torque applied [N m]
        self.disturber: PivotDisturbance | None = None
        self.torque = 0.0
        if self.disturbance > 0.0:
            self.disturber = PivotDisturbance(self.disturbance, self.disturbance_corner,
                                              1e-3 * self.disturbance_chunk_ms, disturbance_rng(self.rng))
            self._c = constants(self._p)
        self._u_last = 0.0  # the command of the last step taken (the current slot's)
        self._micros_base = BOOT_MICROS  # micros() at tick == _tick_base
        self._tick_base = 0
        self._encoder_offset = 0.0
        self._last_axes = (0, 0, 0)  # what the firmware's I2C buffer held last
        # the accelerometer shows the state sensors.accel_delay before the sample (MODEL.md)
        self._delay_ms = int(round(self.params.sensors.accel_delay * 1000))
        self._history: deque = deque(maxlen=max(1, self._delay_ms))

    # -- physics --------------------------------------------------------------------
    def _advance(self, ms: int, u: float) -> None:
        if ms <= 0:
            return
        # the state every ms, so that the accelerometer can show the state accel_delay ago
        out = np.empty((ms + 1, layout.N_STATE))
        commands = np.full(ms, float(u))
        try:
            if self.disturber is None:
                self.plant.advance(commands, out, substeps=self.steps_per_ms)
            else:
                self._advance_disturbed(commands, out)
        except SimulationError as exc:
            raise SimulationError(f"{exc} (rig time {self.tick / 1000:.3f} s)") from None
        self._u_last = float(u)
        d = self._delay_ms
        for k in range(max(0, ms - d), ms):
            self._history.append((self.tick + k, out[k], u))  # state at a tick, command from it on
        self.tick += ms

    def _advance_disturbed(self, commands: np.ndarray, out: np.ndarray) -> None:
        """The rollout in chunks of ``disturbance_chunk_ms``, the disturbance's impulse over
        each chunk applied at its start (operator splitting: kick, then the engine); ``out``
        row k is the state after k ms (a chunk's first row after its kick)."""
        chunk, t0, ms = self.disturbance_chunk_ms, self.tick, commands.shape[0]
        first = -(-t0 // chunk) * chunk  # the first kick at or after t0
        torques = self.disturber.torques(len(range(first, t0 + ms, chunk)))
        dt = 1e-3 * chunk
        s, k, j = self.s, 0, 0
        while k < ms:
            phase = (t0 + k) % chunk
            if phase == 0:
                tau = float(torques[j])
                j += 1
                dxd, dthd = _kick(s, tau * dt, tau, self._p, self._c, float(commands[k]))
                if dxd or dthd:
                    s[layout.S_XD] += dxd
                    s[layout.S_THD] += dthd
                    if dxd and self._c[C_IND] == 0.0:  # the current slot: the engine's for the new x_dot
                        s[layout.S_I] = motor_current(s[layout.S_XD], s[layout.S_I], self._u_last, self._p)
                self.torque = tau
            n = min(chunk - phase, ms - k)
            self.plant.advance(commands[k:k + n], out[k:k + n + 1], substeps=self.steps_per_ms)
            self._u_last = float(commands[k])
            k += n

    def advance_to(self, tick: int) -> None:
        """Brake (the bridge's idle state) until rig time ``tick`` [ms]."""
        self._advance(int(tick) - self.tick, 0.0)

    def hold(self, ms: int, u: float) -> None:
        """Run ``ms`` ms with the engine command ``u`` held (0 brake, nan coast, +/-inf a
        full-supply drive, else volts: :mod:`pendulum_twin.device.commands`)."""
        self._advance(int(ms), float(u))

    def encoder(self) -> int:
        """The encoder's count now (as the board's counter holds it; no noise)."""
        return int(encoder_counts(self.s[layout.S_X], self.params, offset=self._encoder_offset))

    def drive(self, ms: int) -> None:
        """Drive a pulse of ``ms`` ms (signed, negative = left = -x) at full supply."""
        self.pulses.append((self.tick, int(ms)))
        self._advance(abs(int(ms)), pulse_value(ms))

    def warm_up(self) -> None:
        """Load (or compile) the engine's machine code now, so the first line is on time."""
        rng_state = self.rng.bit_generator.state
        self.plant.warm_up()
        self.read()
        if self.disturber is not None:  # the kick's compiled helpers (a rod at rest: all of them)
            _kick(np.zeros(layout.N_STATE), 1e-9, 1e-6, self._p, self._c, 0.0)
        self.rng.bit_generator.state = rng_state
        self._last_axes = (0, 0, 0)

    # -- sensors --------------------------------------------------------------------
    @property
    def micros(self) -> int:
        return (self._micros_base + (self.tick - self._tick_base) * 1000) % MICROS_WRAP

    def _shown(self) -> tuple[np.ndarray, float]:
        """The state and the command the accelerometer shows now: ``accel_delay`` ago."""
        if self._delay_ms and self._history and self._history[0][0] == self.tick - self._delay_ms:
            _, s, u = self._history[0]
            return s, u
        return self.s, 0.0

    def read(self) -> Sample:
        """Read the sensors now (noise, quantisation, clipping, I2C failures); the
        accelerometer shows the state ``sensors.accel_delay`` before (as the twin's model)."""
        p = self.params
        shown, u_shown = self._shown()
        nx, nz = self.rng.normal(size=2) if p.sensors.accel_noise > 0 else (0.0, 0.0)
        ax, az, _ = self.plant.read(shown, u_shown, nx, nz)
        ay = np.clip(np.round(self.accel_y_offset + self.rng.normal(0.0, p.sensors.accel_noise)),
                     -2048, 2047)
        enc = self.encoder()
        if self.glitch_rate and self.rng.random() < self.glitch_rate:
            # a failed I2C read leaves the firmware's buffer as it was: uninitialised
            # bytes (in the real stream an address-like 67110626) in xAccl, stale y, z
            axes = (int(self.rng.integers(0x3FF0_0000, 0x4010_0000)) // 16,
                    self._last_axes[1], self._last_axes[2])
        else:
            axes = (int(ax), int(ay), int(az))
            self._last_axes = axes
        micros = self.micros if self.firmware == "letters" else None
        return Sample(axes[0], axes[1], axes[2], enc, micros)

    def sample_line(self) -> tuple[bytes, str]:
        """The next line on the wire and its kind: "sample", "glitch" or "noise"."""
        sample = self.read()
        line = format_sample(sample, self.firmware)
        if self.noise_rate and self.rng.random() < self.noise_rate:
            return self._corrupt(line), "noise"
        return line, "glitch" if sample.glitch else "sample"

    def _corrupt(self, line: bytes) -> bytes:
        body = bytearray(line.rstrip(b"\r\n"))
        if self.rng.random() < 0.5:
            # bytes of noise (a bad cable, a ground loop): never ASCII
            for _ in range(int(self.rng.integers(1, 4))):
                pos = int(self.rng.integers(0, len(body) + 1))
                body[pos:pos] = bytes([int(self.rng.integers(0x80, 0x100))])
        else:
            # an overrun: a span with at least one comma is lost
            commas = [i for i, b in enumerate(body) if b == ord(",")]
            c = commas[int(self.rng.integers(0, len(commas)))]
            lo = int(self.rng.integers(max(0, c - 4), c + 1))
            hi = int(self.rng.integers(c + 1, min(len(body), c + 5) + 1))
            del body[lo:hi]
        return bytes(body) + b"\r\n"

    def reboot(self) -> None:
        """Reset the board: micros and the encoder count start again; the cart stays put."""
        self.advance_to(self.tick + BOOT_MS)
        # setup() ends with encoder.setCount(0)
        self._encoder_offset = -encoder_counts(self.s[layout.S_X], self.params, offset=0.0)
        self._micros_base = BOOT_MICROS
        self._tick_base = self.tick

"""The rig as a board sees it, without I/O: physics, sensors and the board's faults.

:class:`RigModel` is the cart-pendulum advanced by the compiled engine (through a
:class:`~pendulum_twin.device.plant.Plant`) in whole milliseconds, read through MODEL.md's
measurement model (the accelerometer showing the state ``sensors.accel_delay`` before the
sample; noise, quantisation, clipping to 12 bits; the encoder's count), with the faults
of the real board: I2C read failures (a garbage value of the size of
:data:`~pendulum_twin.device.wire.I2C_GLITCH` in xAccl, the other axes stale, as the
firmware prints its uninitialised buffer), noise on the line, a reboot (``micros`` and the
encoder from zero).

The firmware loop (:class:`~pendulum_twin.device.firmware.Firmware`) drives it; the
virtual rig (:mod:`pendulum_twin.rig.virtual`) serves it on a port in real time, and
synthetic recordings (:mod:`pendulum_twin.data.synthetic`) are the same board run offline.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from ..errors import LinkError, SimulationError
from ..physics import layout
from ..physics.params import Params
from ..physics.sensors import encoder_counts
from .clock import BOOT_MICROS, BOOT_MS, MICROS_WRAP
from .commands import pulse_value
from .plant import Plant
from .wire import Sample, check_firmware, format_sample


@dataclass
class RigModel:
    """The rig's physics and sensors, advanced in whole milliseconds (no I/O).

    Parameters
    ----------
    params : Params
        The rig's "true" parameters (dynamics and sensors).
    firmware : {"letters", "millis"}
        The line format printed by :meth:`sample_line`.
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
    """

    params: Params
    firmware: str = "letters"
    glitch_rate: float = 0.0
    noise_rate: float = 0.0
    seed: int | None = None
    state: np.ndarray | None = None
    steps_per_ms: int = 1
    accel_y_offset: float = 0.0
    tick: int = 0  #: rig time [ms] since the first sample after power-on
    pulses: list = field(default_factory=list)  #: (start tick [ms], signed ms) driven

    def __post_init__(self):
        check_firmware(self.firmware)
        for name in ("glitch_rate", "noise_rate"):
            v = getattr(self, name)
            if not (0.0 <= v <= 1.0):
                raise LinkError(f"{name} (--{name.replace('_', '-')}) {v}: expected a probability in [0, 1]")
        self.plant = Plant(self.params, self.state, dt=1e-3 / self.steps_per_ms, name="the virtual rig")
        self._p = self.plant.p
        self.s = self.plant.state  # advanced in place by the plant
        self.rng = np.random.default_rng(self.seed)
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
        try:
            self.plant.advance(np.full(ms, float(u)), out, substeps=self.steps_per_ms)
        except SimulationError as exc:
            raise SimulationError(f"{exc} (rig time {self.tick / 1000:.3f} s)") from None
        d = self._delay_ms
        for k in range(max(0, ms - d), ms):
            self._history.append((self.tick + k, out[k], u))  # state at a tick, command from it on
        self.tick += ms

    def advance_to(self, tick: int) -> None:
        """Brake (the bridge's idle state) until rig time ``tick`` [ms]."""
        self._advance(int(tick) - self.tick, 0.0)

    def drive(self, ms: int) -> None:
        """Drive a pulse of ``ms`` ms (signed, negative = left = -x) at full supply."""
        self.pulses.append((self.tick, int(ms)))
        self._advance(abs(int(ms)), pulse_value(ms))

    def warm_up(self) -> None:
        """Load (or compile) the engine's machine code now, so the first line is on time."""
        rng_state = self.rng.bit_generator.state
        self.plant.warm_up()
        self.read()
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
        x = self.s[layout.S_X]
        ay = np.clip(np.round(self.accel_y_offset + self.rng.normal(0.0, p.sensors.accel_noise)),
                     -2048, 2047)
        enc = int(encoder_counts(x, p, offset=self._encoder_offset))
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

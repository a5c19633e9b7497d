"""The rig's recordings (shared/data/rig/README.md): :class:`Recording` and :func:`load_recording`.

The formats are registered in :mod:`.formats`; the two the course uses:

* ``esp32``: the ESP32 stream as logged on the PC, ``xAccl,yAccl,zAccl,newPosition,time``
  with an optional ``pcTime`` column (columns are found by name; missing optional ones
  are nan, extra ones are ignored and reported).  ``time`` is the board's micros() [us].
* ``course``: the course software's log ``time,theta,x_pivot``: PC time [ms], the raw
  xAccl counts and the negated encoder count.  It has no z axis.

Every load returns a :class:`Recording` whose :attr:`Recording.report` lists what was
dropped or flagged and why (one :class:`~.reader.Note` per reason, with the rows).
:func:`load_recording` runs the three jobs, each in its module:

1. :mod:`.reader`: the file (checked by :func:`pendulum_twin.inputs.open_text`) through
   the format registry into raw canonical columns; unparsable lines dropped;
2. :mod:`.cleaning`: time stamps (unit, wrap-around, repeated, backward, breaks), stale
   first rows, I2C failures, absurd encoder counts, a frozen or dead accelerometer
   (refused with :class:`~pendulum_twin.errors.RecordingError`), single-sample spikes;
3. :mod:`.pulses`: the motor pulses, from the recorder's log (``sent`` or a Lab
   ``action`` column) or from the sampling gaps (the firmware blocks while it drives)
   and the encoder's velocity change across each (:func:`~.pulses.recover_pulses`; on the
   course log's PC clock too, from the cart's motion, when it has no action column);
   the pulses that did not move the cart apart (``blocked_pulses``).
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import RecordingError
from ..inputs import MAX_RECORDING_BYTES
from ..physics.sensors import angle_from_counts, angle_from_x_counts
from .cleaning import clean_columns, mask_spikes
from .pulses import Pulse, actions_as_sent, recover_pulses
from .reader import Note, read_columns, writable


@dataclass
class Recording:
    """A cleaned recording.

    Attributes
    ----------
    path : the file read; ``format``: the :class:`~.formats.Format`'s name ('esp32',
        'esp32+pc' with the PC's receive time, 'course', ...).
    line_numbers : (n,) the file's line number of each sample (for messages).
    lost_gaps : [(index of the sample before, seconds)] of the sampling gaps that are not
        pulses (lost samples, breaks; :func:`~.pulses.recover_pulses`).
    sent : (n,) the command the recorder logged as sent before each sample [signed ms,
        nan: none], or None when the file has no such column.
    has_z, clock : what the format gives (:class:`~.formats.Format`): the axis along the
        rod, and whether ``time`` is the board's micros() ("board") or the PC's ("pc").
    time_us : (n,) int64 time stamps as in the file (micros(); for the course format the PC
        time in ms times 1000), unwrapped.
    t : (n,) float seconds since the first kept sample.
    ax, ay, az : (n,) accelerometer counts; nan where masked (or absent: ay in some files,
        ay and az in the course format).
    encoder : (n,) encoder counts (growing towards -x).
    pc_time : (n,) PC receive time [ms] or None.
    report : list of :class:`~.reader.Note`.
    pulses : list of :class:`~.pulses.Pulse` recovered from the gaps (the ones the twin
        simulates).
    blocked_pulses : the pulses after which the encoder did not move at all (blocked, at
        an end stop, held by a hand): reported, simulated with the driver idle.
    """

    path: Path
    format: str
    time_us: np.ndarray
    t: np.ndarray
    ax: np.ndarray
    ay: np.ndarray
    az: np.ndarray
    encoder: np.ndarray
    pc_time: np.ndarray | None
    report: list[Note]
    pulses: list[Pulse] = field(default_factory=list)
    n_lines: int = 0
    has_z: bool = True
    clock: str = "board"
    sent: np.ndarray | None = None
    line_numbers: np.ndarray | None = None
    lost_gaps: list = field(default_factory=list)
    blocked_pulses: list = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.t)

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def valid(self) -> np.ndarray:
        """(n,) bool: samples with usable accelerometer x (and z where the format has it)."""
        ok = np.isfinite(self.ax)
        if self.has_z:
            ok &= np.isfinite(self.az)
        return ok

    @property
    def duration(self) -> float:
        return float(self.t[-1]) if len(self.t) else 0.0

    def to_dataframe(self):
        """The samples as a ``pandas.DataFrame``: ``time_us`` (int64), ``t`` [s], ``ax``,
        ``ay``, ``az`` [counts, nan: masked or absent], ``encoder`` [counts], and
        ``pc_time`` [ms] / ``sent`` [signed ms] when the file has them; ``df.attrs``: the
        units, ``path``, ``format``, ``clock`` and the recovered ``pulses`` (a dict each)."""
        from dataclasses import asdict

        from ..outputs import dataframe
        cols = {"time_us": self.time_us, "t": self.t, "ax": self.ax, "ay": self.ay, "az": self.az,
                "encoder": self.encoder}
        if self.pc_time is not None:
            cols["pc_time"] = self.pc_time
        if self.sent is not None:
            cols["sent"] = self.sent
        units = {"time_us": "us", "t": "s", "ax": "counts", "ay": "counts", "az": "counts", "encoder": "counts",
                 "pc_time": "ms", "sent": "ms (signed)"}
        return dataframe(cols, units, path=str(self.path), format=self.format, clock=self.clock,
                         pulses=[asdict(p) for p in self.pulses],
                         blocked_pulses=[asdict(p) for p in self.blocked_pulses])

    def reading_angle(self, params) -> np.ndarray:
        """(n,) the angle the accelerometer shows [rad] under ``params``' sensor calibration:
        atan2 of both axes, or, in the course format (x axis only), the arcsine of the
        tangential axis, valid for |theta| < 90 degrees (nan where |x| exceeds 1 g)."""
        if not self.has_z:
            return angle_from_x_counts(self.ax, params)
        return angle_from_counts(self.ax, self.az, params)

    def cart_position(self, params) -> np.ndarray:
        """(n,) cart position [m] from the encoder, 0 at the first sample (counts grow towards -x)."""
        return -(self.encoder - self.encoder[0]) * params.sensors.encoder_metres_per_count

    def summary(self) -> str:
        """One paragraph: what was read, dropped, masked, and the pulses found."""
        head = (f"{self.name}: {self.format}, {len(self)} samples of {self.n_lines} data lines, "
                f"{self.duration:.2f} s")
        lines = [head] + [f"  {n}" for n in self.report]
        if self.pulses:
            lines.append("  pulses: " + ", ".join(
                f"{p.ms:+d} ms at {p.start:.3f} s ({p.travel:+.0f} counts)" for p in self.pulses))
        if self.blocked_pulses:
            lines.append("  pulses that did not move the cart (not simulated): " + ", ".join(
                f"{abs(p.ms)} ms at {p.start:.3f} s" for p in self.blocked_pulses))
        return "\n".join(lines)


def load_recording(path: str | Path, min_rows: int = 10, max_bytes: int = MAX_RECORDING_BYTES) -> Recording:
    """Read and clean one recording (any registered format); see the module docstring.

    min_rows : fewest usable samples accepted; max_bytes : largest file read [bytes].

    Raises
    ------
    RecordingError naming the file and the reason: missing file, a folder, a device or a
    pipe, too large, UTF-16 or binary, unknown format, no usable rows, a frozen or dead
    accelerometer.
    """
    path = Path(path)
    fmt, name, cols, lines, notes, n_lines, index = read_columns(path, max_bytes)
    if len(lines) < min_rows:
        raise RecordingError(f"{path}: no usable rows: {len(lines)} parsable data line(s), "
                             f"at least {min_rows} needed")
    board = fmt.clock == "board"
    actions_as_sent(path, cols, lines)
    cols, lines = clean_columns(path, fmt, cols, lines, notes, min_rows)
    tt = cols["time"]
    time_us = np.round(tt).astype(np.int64)
    t = (tt - tt[0]) * 1e-6
    if board:
        pc = cols["pc_time"] if np.isfinite(cols["pc_time"]).any() else None
    else:
        pc = tt / 1000.0
    # the columns themselves (this function's own arrays, not copied: a long file's memory)
    rec = Recording(path, name, time_us, t, writable(cols.pop("ax")), writable(cols.pop("ay")),
                    writable(cols.pop("az")), writable(cols.pop("encoder")), pc, notes, [], n_lines, has_z=fmt.has_z, clock=fmt.clock,
                    line_numbers=lines.copy())
    if np.isfinite(cols["sent"]).any():
        rec.sent = cols["sent"].copy()
    del cols, tt  # the rest of the columns: a long file's memory goes to the pulses and spikes
    # a PC clock's gaps are the board's, shifted by the link's latency and each sample's
    # part of a poll: the pulses are placed the same way, from the commands logged or,
    # without them, from the cart's motion across the gaps
    rec.pulses = recover_pulses(rec)
    mask_spikes(rec, lines)
    if np.count_nonzero(rec.valid) < min_rows:
        raise RecordingError(f"{path}: no usable rows: only {np.count_nonzero(rec.valid)} samples with a valid "
                             "accelerometer reading")
    return rec


def read_text_recording(text: str, name: str = "<text>") -> Recording:
    """Load a recording from a string (tests, pipes)."""
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / name
        p.write_text(text)
        rec = load_recording(p)
    return rec


__all__ = ["Recording", "load_recording", "read_text_recording"]

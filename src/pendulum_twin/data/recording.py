"""Readers for the rig's recordings (shared/data/rig/README.md) and pulse recovery.

The formats are registered in :mod:`.formats`; the two the course uses:

* ``esp32``: the ESP32 stream as logged on the PC, ``xAccl,yAccl,zAccl,newPosition,time``
  with an optional ``pcTime`` column (columns are found by name; missing optional ones
  are nan, extra ones are ignored and reported).  ``time`` is the board's micros() [us].
* ``course``: the course software's log ``time,theta,x_pivot``: PC time [ms], the raw
  xAccl counts and the negated encoder count.  It has no z axis.

Every load returns a :class:`Recording` whose :attr:`Recording.report` lists what was
dropped or flagged and why (one :class:`Note` per reason, with the rows).  The quirks
handled, in the order they are applied:

1. unparsable lines (truncated last line, text in a number field, wrong number of fields):
   dropped;
2. time stamps: micros() wrap-around unwrapped; repeated or backward time stamps dropped;
3. stale first rows after the board starts (irregular spacing or the same reading held
   before the stream settles): dropped;
4. I2C read failures (a value outside the 12-bit range [-2048, 2047]): the row is kept
   (its time stamp still tells where the pulses were) but its accelerometer values are
   masked (nan);
5. single-sample spikes (one sample far from both neighbours while the neighbours agree):
   masked;
6. a frozen or dead accelerometer (the same reading repeated through the file, or no
   gravity at all) is refused with :class:`~pendulum_twin.errors.RecordingError`.

Pulses are recovered from the sampling gaps (the firmware blocks while it drives) and
from the direction the encoder moves across the gap: see :func:`recover_pulses`.
"""

from __future__ import annotations

import csv
import io
import itertools
import math
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..device.commands import ACTION_PULSES, KEY_PULSES
from ..errors import RecordingError
from ..physics.sensors import angle_from_counts, angle_from_x_counts
from ..sim.schedule import from_pulses
from . import formats
from .formats import FIELDS

#: Sampling period of the firmware [s].
SAMPLE_PERIOD = 0.025
#: Pulse lengths the rig's keys send [ms].
STANDARD_PULSES_MS = (50, 100, 150, 200)
#: micros() is a 32-bit counter: it wraps after 2**32 us (71.6 min).
MICROS_WRAP = 2 ** 32
COUNT_MIN, COUNT_MAX = -2048, 2047
#: A sample is a spike when it is this far [counts] from both neighbours ...
SPIKE_COUNTS = 300.0
#: ... and the neighbours differ by less than this fraction of that distance.
SPIKE_NEIGHBOUR_FRACTION = 0.35
#: ... or its angle is this far [rad] off the line through its neighbours.
SPIKE_ANGLE = 0.12
#: No spike is flagged this long [s] after a pulse: braking really is that violent.
SPIKE_QUIET_AFTER_PULSE = 0.5
#: Time between the end of the drive and the first sample after the gap [s] (the
#: firmware samples as soon as it stops blocking; the shortest gaps in the data exceed
#: the pulse by 0.36 ms).
PULSE_END_LAG = 0.3e-3
#: The longest pulse the firmwares send [s]; a longer sampling gap is a break in the stream.
MAX_PULSE = 1.0
#: A break in the time stamps longer than this [s] ends a stretch of the recording (the
#: logger stopped, or a stamp jumped by 10^12 us): the reader keeps the longest stretch
#: and reports the rows of the others, so that nothing downstream allocates the gap
#: (a 25 ms grid or a 1 ms command grid over it).
MAX_BREAK = 60.0



@dataclass
class Note:
    """One thing a load dropped or flagged: ``action`` is 'dropped', 'masked' or 'flagged'."""

    action: str
    reason: str
    rows: list[int] = field(default_factory=list)  # 1-based line numbers in the file

    def __str__(self) -> str:
        shown = ", ".join(str(r) for r in self.rows[:8]) + (" ..." if len(self.rows) > 8 else "")
        where = f" (line{'s' if len(self.rows) > 1 else ''} {shown})" if self.rows else ""
        return f"{self.action} {len(self.rows) or ''} {self.reason}{where}".replace("  ", " ")


@dataclass
class Pulse:
    """A motor pulse recovered from a sampling gap.

    start : drive start [s] on the recording's time axis; ``ms`` signed length
    (negative: left, towards -x, encoder counts growing); ``gap`` the sampling gap [s];
    ``index`` the sample before the gap; ``travel`` encoder counts moved until the cart
    stopped (or until the next pulse); ``standard`` whether ``ms`` is a key's length.
    """

    start: float
    ms: int
    gap: float
    index: int
    travel: float
    standard: bool = True

    @property
    def end(self) -> float:
        return self.start + abs(self.ms) / 1000.0

    @property
    def key(self) -> str:
        for k, v in KEY_PULSES.items():
            if v == self.ms:
                return k
        return "?"


@dataclass
class Recording:
    """A cleaned recording.

    Attributes
    ----------
    path : the file read; ``format``: the :class:`~.formats.Format`'s name ('esp32',
        'esp32+pc' with the PC's receive time, 'course', ...).
    line_numbers : (n,) the file's line number of each sample (for messages).
    lost_gaps : [(index of the sample before, seconds)] of the sampling gaps that are not
        pulses (lost samples, breaks; :func:`recover_pulses`).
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
    report : list of :class:`Note`.
    pulses : list of :class:`Pulse` recovered from the gaps.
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
                         pulses=[asdict(p) for p in self.pulses])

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
        return "\n".join(lines)


# -- parsing -------------------------------------------------------------------------
def _parse_number(text: str) -> float:
    v = float(text)
    if not math.isfinite(v):
        raise ValueError(text)
    return v


#: Lines parsed at a time: the file is read in chunks of this many lines, never whole.
CHUNK_LINES = 100_000


def _read_table(path: Path, fh):
    """The file's :class:`~.formats.Format`, its canonical columns (file units; the encoder
    with its sign) and the numeric rows' line numbers, with notes on what was dropped.

    ``fh``: the open text file, read in chunks of :data:`CHUNK_LINES` lines (a 200 MB
    recording is never held as text or as Python lists): a chunk whose lines all have
    the same number of fields and only finite numbers is parsed by numpy at once; any
    other chunk line by line, with the same rules (so the result does not depend on
    which path a chunk took)."""
    first, n_before = None, 0
    for line in fh:
        n_before += 1
        if line.strip() and not line.lstrip().startswith("#"):  # "# key: value" metadata lines
            first = line.rstrip("\r\n")
            break
    if first is None:
        raise RecordingError(f"{path}: the file is empty (no header, no rows)")
    header = [h.strip().lower() for h in next(csv.reader([first]))]
    notes: list[Note] = []
    try:
        [_parse_number(h) for h in header]
        numeric_header = True
    except ValueError:
        numeric_header = False
    if numeric_header:
        fmt = next((f for f in formats.FORMATS if f.headerless and len(header) in
                    (len(f.headerless) - 1, len(f.headerless))), None)
        if fmt is None:
            raise RecordingError(f"{path}: unknown format: no header and {len(header)} columns per line; "
                                 f"expected {formats.expected()}")
        notes.append(Note("flagged", f"no header line: assumed the {fmt.name} column order "
                                     f"{','.join(fmt.headerless)}"))
        header = list(fmt.headerless[:len(header)])
        pending, first_lineno = [first], n_before  # the first line is a data row
    else:
        fmt = next((f for f in formats.FORMATS if f.sniff(set(header))), None)
        if fmt is None:
            raise RecordingError(f"{path}: unknown format: header {','.join(header)!r}; expected "
                                 f"{formats.expected()}")
        pending, first_lineno = [], n_before + 1
    colmap = fmt.columns
    index = {}
    extra = []
    for j, h in enumerate(header):
        key = colmap.get(h)
        if key is None or key in index:
            extra.append(h or f"#{j + 1}")
        else:
            index[key] = j
    missing = [k for k in fmt.required if k not in index]
    if missing:
        inv = {v: k for k, v in colmap.items()}
        raise RecordingError(f"{path}: {fmt.name} format without the column(s) "
                             f"{', '.join(inv[m] for m in missing)} (header: {','.join(header)})")
    if extra:
        notes.append(Note("flagged", f"extra column(s) ignored: {', '.join(extra)}"))
    if fmt.has_z and "ay" not in index:
        notes.append(Note("flagged", "no yAccl column (not needed by the twin)"))
    width = len(header)
    # optional trailing columns may be absent from some rows (pcTime in the pulse files)
    needed = max(index[k] for k in fmt.required) + 1
    # only the file's own columns are stored (the format's others are nan, filled at the end)
    keys = [k for k in dict.fromkeys(colmap.values()) if k in index]
    store = _Columns(keys, path)
    bad_fields, bad_numbers = [], []
    n_lines = 0
    lineno = first_lineno
    while True:
        chunk = pending + [ln.rstrip("\r\n") for ln in itertools.islice(fh, CHUNK_LINES)]
        pending = []
        if not chunk:
            break
        n_lines += len(chunk)
        store.expect(chunk)
        arr = _fast_chunk(chunk, index, keys, width, needed, bool(extra))
        if arr is not None:
            store.put(arr, np.arange(lineno, lineno + len(chunk), dtype=np.int64))
        else:
            rows, linenos = [], []
            for n, line in enumerate(chunk, lineno):
                if not line.strip():
                    continue
                fields = line.split(",")
                if len(fields) < needed or (len(fields) > width and not extra):
                    bad_fields.append(n)
                    continue
                try:
                    rows.append([_parse_field(fields[index[k]], k) if index[k] < len(fields)
                                 else math.nan for k in keys])
                    linenos.append(n)
                except ValueError:
                    bad_numbers.append(n)
            store.put(np.array(rows, dtype=np.float64).reshape(-1, len(keys)), np.array(linenos, dtype=np.int64))
            del rows
        lineno += len(chunk)
        del arr, chunk
    if bad_fields:
        notes.append(Note("dropped", f"line(s) with the wrong number of fields (expected {width}; "
                                     "a truncated last line, a partial write)", bad_fields))
    if bad_numbers:
        notes.append(Note("dropped", "line(s) with a field that is not a finite number", bad_numbers))
    cols, linenos = store.columns()
    for k in keys:  # an optional column with no number at all (pcTime absent from every row)
        if k not in fmt.required and not np.isfinite(cols[k]).any():
            cols[k] = _nan_column(len(linenos))
    n_rows = len(linenos)
    for k in FIELDS:
        cols.setdefault(k, _nan_column(n_rows))
    if fmt.encoder_sign != 1:
        cols["encoder"] = cols["encoder"] * fmt.encoder_sign  # (a column the file lacks is read-only)
    name = fmt.name
    if fmt.clock == "board" and "pc_time" in index and np.isfinite(cols["pc_time"]).any():
        name += "+pc"
    return fmt, name, cols, linenos, notes, n_lines, index


def _nan_column(n: int) -> np.ndarray:
    """(n,) nan, read-only and of no memory (a column the file does not have)."""
    return np.broadcast_to(np.float64(np.nan), (n,))


def _writable(a: np.ndarray) -> np.ndarray:
    return np.array(a) if a.strides == (0,) else a


class _Columns:
    """The parsed rows, one preallocated float64 array per column: sized from the file's
    size and the first chunk's line length, grown (doubled) if the guess was short, so a
    long file is neither held twice nor as a list of pieces."""

    def __init__(self, keys: list, path: Path):
        self.keys, self.n, self.cap = keys, 0, 0
        self.data = {k: np.empty(0) for k in keys}
        self.lines = np.empty(0, dtype=np.int64)
        try:
            self.size = path.stat().st_size
        except OSError:
            self.size = 0

    def expect(self, chunk: list[str]) -> None:
        if self.cap == 0 and chunk:
            per_line = max(sum(len(ln) + 1 for ln in chunk[:1000]) / min(len(chunk), 1000), 1.0)
            self._grow(max(int(self.size / per_line * 1.02) + 16, len(chunk)))

    def _grow(self, cap: int) -> None:
        for k in self.keys:
            new = np.empty(cap)
            new[:self.n] = self.data[k][:self.n]
            self.data[k] = new
        new = np.empty(cap, dtype=np.int64)
        new[:self.n] = self.lines[:self.n]
        self.lines, self.cap = new, cap

    def put(self, arr: np.ndarray, linenos: np.ndarray) -> None:
        m = len(linenos)
        if self.n + m > self.cap:
            self._grow(max(2 * self.cap, self.n + m))
        for j, k in enumerate(self.keys):
            self.data[k][self.n:self.n + m] = arr[:, j]
        self.lines[self.n:self.n + m] = linenos
        self.n += m

    def columns(self) -> tuple[dict, np.ndarray]:
        """The columns trimmed to the rows read (a view when the guess was close, a copy when
        more than 10 % of it is unused) and the rows' line numbers."""
        def trim(a):
            return a[:self.n] if self.n >= 0.9 * len(a) else a[:self.n].copy()
        out = {}
        for k in self.keys:
            out[k] = trim(self.data.pop(k))
        return out, trim(self.lines)


def _fast_chunk(chunk: list[str], index: dict, keys: list, width: int, needed: int, extra: bool):
    """The rows of ``chunk`` parsed by numpy, (n, len(keys)), or None if any line needs the
    line-by-line rules (a blank line, another number of fields, a field that is not a
    finite number, an empty command field)."""
    n_fields = chunk[0].count(",") + 1
    if n_fields < needed or (n_fields > width and not extra):
        return None
    present = [k for k in keys if index[k] < n_fields]
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            arr = np.loadtxt(chunk, delimiter=",", comments=None, usecols=[index[k] for k in present],
                             dtype=np.float64, ndmin=2)
    except (ValueError, UserWarning, IndexError, TypeError):
        return None
    if arr.shape[0] != len(chunk) or not np.isfinite(arr).all():
        return None
    if any(ln.count(",") + 1 != n_fields for ln in chunk):  # loadtxt ignores surplus fields
        return None
    out = np.full((len(chunk), len(keys)), np.nan)
    for j, k in enumerate(keys):
        if k in present:
            out[:, j] = arr[:, present.index(k)]
    return out


def _parse_field(text: str, key: str) -> float:
    """A number; the recorder's ``sent`` column is empty where nothing was sent (nan)."""
    if key in ("sent", "action") and not text.strip():
        return math.nan
    return _parse_number(text)


def _actions_as_sent(path: Path, cols: dict, lines: np.ndarray) -> None:
    """A Lab action column (0 none, 1-8 the pulses of ACTION_PULSES) read as ``sent`` [ms]."""
    a = cols["action"]
    if not np.isfinite(a).any():
        return
    bad = np.isfinite(a) & ((a != np.round(a)) | (a < 0) | (a >= len(ACTION_PULSES)))
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise RecordingError(f"{path}: line {int(lines[k])}: action {a[k]:g}; expected a Lab action index 0-8")
    ms = np.array(ACTION_PULSES, dtype=float)
    idx = np.where(np.isfinite(a), a, 0).astype(int)
    cols["sent"] = np.where(np.isfinite(cols["sent"]), cols["sent"], np.where(idx > 0, ms[idx], np.nan))


def _time_scale(path: Path, fmt, time: np.ndarray, notes: list) -> float:
    """Microseconds per unit of the file's ``time`` column.

    The format says what it should be; a board clock is checked against its 25 ms
    sampling period (a firmware or logger that writes millis() or seconds is recognised by
    its median step and converted, with a note); a step that fits no unit is refused."""
    steps = np.diff(time[np.isfinite(time)])
    steps = steps[steps > 0]
    if fmt.clock != "board" or steps.size < 5:
        return fmt.time_scale
    step_us = float(np.median(steps)) * fmt.time_scale
    if abs(step_us / (SAMPLE_PERIOD * 1e6) - 1.0) < 0.2:
        return fmt.time_scale
    median = float(np.median(steps))
    for scale, unit in ((1.0, "microseconds"), (1e3, "milliseconds"), (1e6, "seconds")):
        if abs(median * scale / (SAMPLE_PERIOD * 1e6) - 1.0) < 0.2:
            notes.append(Note("flagged", f"time stamps in {unit} (median step {median:g}, a 25 ms sample "
                                         f"period): converted to microseconds"))
            return scale
    raise RecordingError(f"{path}: cannot tell the unit of the time column: its median step is {median:g}; "
                         "the firmware samples every 25 ms (expected about 25000 in micros, 25 in millis or "
                         "0.025 in seconds)")


def _time_outliers(tt: np.ndarray) -> np.ndarray:
    """(n,) bool: single time stamps that leave the stream and come back (a stamp with an
    extra digit, a corrupted byte): the row before and the row after it are in order and
    close, it is not.  Without this, the running maximum that drops backward stamps would
    drop every row after a stamp far in the future."""
    out = np.zeros(len(tt), dtype=bool)
    if len(tt) < 3:
        return out
    prev, mid, nxt = tt[:-2], tt[1:-1], tt[2:]
    span = nxt - prev
    ordered = (span > 0) & (span < 10e6)  # the neighbours are in order and within 10 s
    out[1:-1] = ordered & ((mid > nxt) | (mid < prev))
    # a bad last stamp far from the trend
    if len(tt) >= 3 and (tt[-1] - tt[-2] > 100 * max(tt[-2] - tt[-3], 1.0) or tt[-1] < tt[-2]):
        out[-1] = tt[-1] - tt[-2] > 10e6
    return out


def _keep(cols: dict, lines: np.ndarray, mask: np.ndarray):
    n = int(np.count_nonzero(mask))
    return {k: _nan_column(n) if v.strides == (0,) else v[mask] for k, v in cols.items()}, lines[mask]


def load_recording(path: str | Path, min_rows: int = 10) -> Recording:
    """Read and clean one recording (either format); see the module docstring.

    Raises
    ------
    RecordingError naming the file and the reason: missing file, unknown format, no usable
    rows, a frozen or dead accelerometer.
    """
    path = Path(path)
    try:
        with open(path, encoding="utf-8", errors="replace", newline=None) as fh:
            fmt, name, cols, lines, notes, n_lines, index = _read_table(path, fh)
    except FileNotFoundError:
        raise RecordingError(f"{path}: recording not found") from None
    except IsADirectoryError:
        raise RecordingError(f"{path}: is a directory, not a recording") from None
    except OSError as exc:
        raise RecordingError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if len(lines) < min_rows:
        raise RecordingError(f"{path}: no usable rows: {len(lines)} parsable data line(s), "
                             f"at least {min_rows} needed")
    board = fmt.clock == "board"
    _actions_as_sent(path, cols, lines)
    # -- time stamps --------------------------------------------------------------------
    tt = cols["time"] * _time_scale(path, fmt, cols["time"], notes)  # -> us
    outliers = _time_outliers(tt)
    if outliers.any():
        notes.append(Note("dropped", "row(s) whose time stamp leaves the stream and comes back (a corrupted "
                                     "stamp, e.g. an extra digit)", [int(lines[k]) for k in np.flatnonzero(outliers)]))
        cols, lines = _keep(cols, lines, ~outliers)
        tt = tt[~outliers]
    if board:
        # micros() wrap-around: a drop by nearly 2**32
        wraps = np.flatnonzero(np.diff(tt) < -MICROS_WRAP / 2)
        if wraps.size:
            tt = tt + MICROS_WRAP * np.concatenate([[0], np.cumsum(np.isin(np.arange(len(tt) - 1), wraps))])
            notes.append(Note("flagged", "micros() wrapped around: unwrapped", [int(lines[w + 1]) for w in wraps]))
    # drop rows whose time is not after the largest time kept so far (repeated, backward)
    running = np.maximum.accumulate(tt)
    keep = np.ones(len(tt), dtype=bool)
    keep[1:] = tt[1:] > running[:-1]
    if not keep.all():
        rep = np.flatnonzero(~keep)
        repeated = [int(lines[k]) for k in rep if tt[k] == running[k - 1]]
        backward = [int(lines[k]) for k in rep if tt[k] < running[k - 1]]
        if repeated:
            notes.append(Note("dropped", "row(s) with a repeated time stamp", repeated))
        if backward:
            notes.append(Note("dropped", "row(s) with a time stamp before an earlier row's", backward))
    cols["time"] = tt
    if not keep.all():  # (a copy of every column: only when a row goes)
        cols, lines = _keep(cols, lines, keep)
    cols, lines = _longest_stretch(cols, lines, notes)
    # -- accelerometer range (I2C failures): mask, keep the row for its time stamp ------
    acc_keys = ("ax", "ay", "az") if fmt.has_z else ("ax",)
    bad_range = np.zeros(len(lines), dtype=bool)
    for k in acc_keys:
        v = cols[k]
        bad_range |= np.isfinite(v) & ((v < COUNT_MIN) | (v > COUNT_MAX))
    enc = cols["encoder"]
    enc_bad = ~np.isfinite(enc) | (np.abs(enc) > 1e6)
    # stale first rows: before the stream settles to its period (not for the PC-timed course log)
    start = _settled_start(cols["time"], cols, board)
    if start:
        notes.append(Note("dropped", "stale first row(s) before the stream settled "
                                     "(irregular spacing or a reading held over)", [int(x) for x in lines[:start]]))
        cols = {k: v[start:] for k, v in cols.items()}
        lines, bad_range, enc_bad = lines[start:], bad_range[start:], enc_bad[start:]
    if bad_range.any():
        notes.append(Note("masked", f"accelerometer reading(s) outside the 12-bit range [{COUNT_MIN}, {COUNT_MAX}] "
                                    "(an I2C read failure)", [int(x) for x in lines[bad_range]]))
        for k in acc_keys:
            cols[k] = np.where(bad_range, np.nan, cols[k])
    if enc_bad.any():
        notes.append(Note("dropped", "row(s) with an absurd encoder count", [int(x) for x in lines[enc_bad]]))
        cols, lines = _keep(cols, lines, ~enc_bad)
    if not board and len(lines) > 1:
        # a PC logger that polls faster than the board samples logs each sample several
        # times: keep its first arrival
        same = np.ones(len(lines), dtype=bool)
        for k in acc_keys + ("encoder",):
            v = cols[k]
            same[1:] &= (v[1:] == v[:-1]) | (np.isnan(v[1:]) & np.isnan(v[:-1]))
        same[0] = False
        # a command logged on a repeated row belongs to the next new sample
        for k in np.flatnonzero(same & np.isfinite(cols["sent"])):
            nxt = k + 1 + int(np.argmax(~same[k + 1:])) if (~same[k + 1:]).any() else None
            if nxt is not None and not np.isfinite(cols["sent"][nxt]):
                cols["sent"][nxt] = cols["sent"][k]
        if same.any():
            notes.append(Note("dropped", "row(s) repeating the previous reading (the PC logger polls faster "
                                         "than the board samples)", [int(x) for x in lines[same]]))
            cols, lines = _keep(cols, lines, ~same)
    if len(lines) < min_rows:
        raise RecordingError(f"{path}: no usable rows: {len(lines)} left after cleaning, at least {min_rows} needed")
    _refuse_dead_sensor(path, cols, acc_keys, fmt.has_z)
    tt = cols["time"]
    time_us = np.round(tt).astype(np.int64)
    t = (tt - tt[0]) * 1e-6
    if board:
        pc = cols["pc_time"] if np.isfinite(cols["pc_time"]).any() else None
    else:
        pc = tt / 1000.0
    # the columns themselves (this function's own arrays, not copied: a long file's memory)
    rec = Recording(path, name, time_us, t, _writable(cols.pop("ax")), _writable(cols.pop("ay")),
                    _writable(cols.pop("az")), _writable(cols.pop("encoder")), pc, notes, [], n_lines, has_z=fmt.has_z, clock=fmt.clock,
                    line_numbers=lines.copy())
    if np.isfinite(cols["sent"]).any():
        rec.sent = cols["sent"].copy()
    del cols, tt  # the rest of the columns: a long file's memory goes to the pulses and spikes
    if board or rec.sent is not None:
        # a PC clock's gaps are the board's, shifted by the link's latency: with the
        # commands logged, the pulses are placed the same way
        rec.pulses = recover_pulses(rec)
    _mask_spikes(rec, lines)
    if np.count_nonzero(rec.valid) < min_rows:
        raise RecordingError(f"{path}: no usable rows: only {np.count_nonzero(rec.valid)} samples with a valid "
                             "accelerometer reading")
    return rec


def _longest_stretch(cols: dict, lines: np.ndarray, notes: list):
    """Cut the (ordered) rows at breaks longer than MAX_BREAK; keep the longest stretch."""
    tt = cols["time"]
    if len(tt) < 2:
        return cols, lines
    d = np.diff(tt)
    cuts = np.flatnonzero(d > MAX_BREAK * 1e6)
    if not cuts.size:
        return cols, lines
    bounds = np.concatenate([[0], cuts + 1, [len(tt)]])
    best = int(np.argmax(np.diff(bounds)))
    a, b = int(bounds[best]), int(bounds[best + 1])
    mask = np.zeros(len(tt), dtype=bool)
    mask[a:b] = True
    notes.append(Note("dropped", f"row(s) beyond {len(cuts)} break(s) in the time stamps longer than {MAX_BREAK:g} s "
                                 f"(the longest {d[cuts].max() * 1e-6:.3g} s: a stopped logger or a jumped stamp); "
                                 f"kept the longest stretch, lines {int(lines[a])}-{int(lines[b - 1])} (split the "
                                 "file at the break to use the rest)", [int(x) for x in lines[~mask]]))
    return _keep(cols, lines, mask)


def _settled_start(tt: np.ndarray, cols: dict, board: bool) -> int:
    """Index of the first row of the settled stream (stale rows before it)."""
    n = len(tt)
    if not board:
        # the course logger writes 0 for theta and x_pivot before the board answers
        k = 0
        while k < n and all(cols[c][k] == 0 for c in ("ax", "encoder")):
            k += 1
        return k if k >= 3 else 0
    dt = np.diff(tt) * 1e-6
    regular = np.abs(dt - SAMPLE_PERIOD) < 0.2 * SAMPLE_PERIOD
    for k in range(min(n - 3, 50)):
        if regular[k:k + 3].all():
            return k
    return 0


def _refuse_dead_sensor(path: Path, cols: dict, acc_keys, has_z: bool) -> None:
    # column by column (no (n, 3) copies: a long recording's peak memory)
    present = [cols[k] for k in acc_keys if np.isfinite(cols[k]).any()]
    ok = np.ones(len(cols[acc_keys[0]]), dtype=bool)
    for a in present:
        ok &= np.isfinite(a)
    n_ok = int(np.count_nonzero(ok))
    if not present or n_ok < 2:
        raise RecordingError(f"{path}: dead accelerometer: no valid reading at all")
    same = np.ones(n_ok - 1, dtype=bool)
    for a in present:
        v = a[ok]
        same &= v[1:] == v[:-1]
        del v
    frac = same.mean()
    # a live MMA8452Q has a few counts of noise on every axis: the whole triple repeating
    # sample after sample means the sensor is not being read
    threshold = 0.8 if has_z else 0.97  # one axis alone repeats more often
    if frac > threshold:
        v = np.column_stack([a[ok] for a in present])
        uniq, counts = np.unique(v, axis=0, return_counts=True)
        top = tuple(int(x) for x in uniq[np.argmax(counts)])
        raise RecordingError(f"{path}: frozen accelerometer: the same reading {top} repeats in "
                             f"{counts.max()} of {len(v)} samples ({100 * frac:.0f} % of consecutive samples "
                             "identical); the sensor was not read, the recording is unusable")
    if has_z:
        mag = np.sqrt(np.square(cols["ax"][ok]) + np.square(cols["az"][ok]))
        if np.median(mag) < 200:
            raise RecordingError(f"{path}: dead accelerometer: median |(x, z)| = {np.median(mag):.0f} counts, "
                                 "no gravity (about 1016 counts expected)")


#: Long recordings are searched for spikes in blocks of this many samples (overlapping
#: by SPIKE_OVERLAP): the temporaries stay bounded; shorter ones in one piece.
SPIKE_BLOCK = 1 << 18
SPIKE_OVERLAP = 256


def _mask_spikes(rec: Recording, lines: np.ndarray) -> None:
    """Mask single-sample spikes (rod vibration) in ax and az, away from the pulses."""
    quiet = np.ones(len(rec), dtype=bool)
    for p in rec.pulses:
        # t >= start - 0.05 and t <= end + SPIKE_QUIET_AFTER_PULSE (sorted t: two searches)
        a = np.searchsorted(rec.t, p.start - 0.05, side="left")
        b = np.searchsorted(rec.t, p.end + SPIKE_QUIET_AFTER_PULSE, side="right")
        quiet[a:b] = False
    n = len(rec)
    if n <= SPIKE_BLOCK:
        flagged = _spike_flags(rec.ax, rec.az, rec.has_z, quiet)
    else:
        flagged = np.zeros(n, dtype=bool)
        for a in range(0, n, SPIKE_BLOCK):
            b = min(a + SPIKE_BLOCK, n)
            lo, hi = max(a - SPIKE_OVERLAP, 0), min(b + SPIKE_OVERLAP, n)
            part = _spike_flags(rec.ax[lo:hi], rec.az[lo:hi], rec.has_z, quiet[lo:hi])
            flagged[a:b] = part[a - lo:b - lo]
    if flagged.any():
        rec.report.append(Note("masked", f"single-sample spike(s) (> {SPIKE_COUNTS:.0f} counts or > "
                                         f"{SPIKE_ANGLE} rad off the line through both neighbours)",
                               [int(x) for x in lines[flagged]]))
        rec.ax[flagged] = np.nan
        rec.az[flagged] = np.nan


def _spike_flags(ax: np.ndarray, az: np.ndarray, has_z: bool, quiet: np.ndarray) -> np.ndarray:
    """(n,) bool: the single-sample spikes of :func:`_mask_spikes` (``quiet``: away from pulses)."""
    flagged = np.zeros(len(ax), dtype=bool)
    for a in (ax, az):
        if not np.isfinite(a).any() or len(a) < 3:
            continue
        mid = a[1:-1]
        lo, hi = a[:-2], a[2:]
        d = mid - 0.5 * (lo + hi)
        spike = (np.abs(d) > SPIKE_COUNTS) & (np.abs(hi - lo) < SPIKE_NEIGHBOUR_FRACTION * np.abs(d))
        spike &= np.isfinite(d)
        idx = np.flatnonzero(spike) + 1
        idx = idx[quiet[idx]]
        flagged[idx] = True
    if has_z and len(ax) >= 3:
        # the angle of a free rigid rod sampled every 25 ms bends by at most
        # (g / L_eq) dt^2 ~ 0.03 rad between neighbours: a reading that leaves the line
        # through its neighbours by more than SPIKE_ANGLE is the rod vibrating, not the
        # swing (this is not applied right after pulses, where the cart's acceleration
        # really does move the reading that fast)
        th_all = np.arctan2(ax, az)
        for _ in range(3):
            # on the samples still valid: the worst offender of each neighbourhood only
            # (its neighbours are off the line by half as much because of it)
            keep = np.flatnonzero(np.isfinite(th_all) & ~flagged)
            if len(keep) < 3:
                break
            th = th_all[keep]
            d = np.zeros(len(keep))
            d[1:-1] = (np.angle(np.exp(1j * (th[1:-1] - th[:-2])))
                       - 0.5 * np.angle(np.exp(1j * (th[2:] - th[:-2]))))
            ad = np.abs(d)
            peak = np.zeros(len(keep), dtype=bool)
            peak[1:-1] = (ad[1:-1] >= ad[:-2]) & (ad[1:-1] >= ad[2:])
            hit = keep[peak & (ad > SPIKE_ANGLE) & quiet[keep]]
            if not hit.size:
                break
            flagged[hit] = True
    return flagged


# -- pulses --------------------------------------------------------------------------
def _velocity_change(t, enc, g, nxt) -> float:
    """Change of the encoder's velocity [counts/s] that the pulse in the gap after sample
    g made: the velocity just after the gap minus the one braking alone would have left.

    Velocities are finite differences of neighbouring samples (t [s], enc counts), taken
    at the middle of their interval.  Without a pulse the shorted motor only brakes: it
    slows the cart towards 0 (at most at the deceleration seen before the gap, never
    through 0); so a reversal, a speed-up, or a slow-down beyond braking is the pulse's
    doing, whichever way the cart was rolling.  nxt is the index of the next gap's
    first sample (the interval after it is not clean).  Returns 0.0 when the change is
    below half a count per sample period (nothing to tell).
    """
    def vel(i):
        return (enc[i + 1] - enc[i]) / (t[i + 1] - t[i]), 0.5 * (t[i] + t[i + 1])

    vb, tb = vel(g - 1) if g >= 1 else (0.0, t[g])
    decel = 0.0  # braking deceleration before the gap [counts/s^2], >= 0
    if g >= 2 and vb != 0.0:
        v2, t2 = vel(g - 2)
        decel = max(0.0, (abs(v2) - abs(vb)) / (tb - t2)) if v2 * vb > 0 else 0.0
    # first the interval just after the gap; if that shows nothing (the cart stopped
    # inside the gap), the gap's own mean velocity
    for i in ((g + 1, g) if g + 2 < len(t) and g + 1 < nxt else (g,)):
        va, ta = vel(i)
        dv = va - math.copysign(max(0.0, abs(vb) - decel * (ta - tb)), vb)
        if abs(dv) >= 0.5 / SAMPLE_PERIOD:
            return dv
    return 0.0


def recover_pulses(rec: Recording, settle: float = 1.0) -> list[Pulse]:
    """The motor pulses of a board-clocked recording, from its sampling gaps and evidence.

    The firmware takes no sample while it drives, so every pulse is a gap; but not every
    gap is a pulse (lost serial lines, rows the reader dropped, a paused logger).  A gap
    is a pulse only when the evidence says so:

    1. the recorder's own log (``rec.sent``, the ``sent`` column) names the command: the
       pulse is that command, in the first gap at or after the row that logged it, and no
       other gap is a pulse;
    2. otherwise the encoder's velocity changes across the gap as a drive would change it
       (:func:`_velocity_change`: a reversal, a speed-up or more slowing than braking);
    3. otherwise, a gap that is a whole number of the file's own sample periods (within
       0.5 ms: samples lost on the board's steady clock) is not a pulse, and one whose
       length fits a key's pulse (50/100/150/200 ms plus 0-30 ms) is a pulse that did not
       move the cart (flagged; direction from the accelerometer's jump).
    Gaps longer than :data:`MAX_PULSE` plus a period are never pulses (a break in the
    stream).  Every gap that is not a pulse is reported in ``rec.report`` and listed in
    ``rec.lost_gaps`` (index of the sample before it, its length [s]); the simulation goes
    on through it with the driver idle.

    A pulse's length is the key length that the gap exceeds by -3 ... +30 ms, otherwise
    gap - 12.5 ms rounded (flagged); its drive ends PULSE_END_LAG before the first sample
    after the gap; its direction is that of the encoder's velocity change (counts growing:
    left, -x), not of its displacement (a cart still rolling from the previous pulse can
    keep moving its way through a short pulse against it).
    """
    t = rec.t
    rec.lost_gaps = []
    if len(t) < 2:
        return []
    dt = np.diff(t)
    regular = dt[dt < 1.6 * SAMPLE_PERIOD]
    period = float(np.median(regular)) if regular.size >= 5 else SAMPLE_PERIOD
    gaps = np.flatnonzero(dt > 1.6 * SAMPLE_PERIOD)
    logged = _logged_pulses(rec, gaps)
    pulses: list[Pulse] = []
    unknown, odd, lost, breaks = [], [], [], []
    for j, g in enumerate(gaps):
        gap = float(dt[g])
        nxt = gaps[j + 1] if j + 1 < len(gaps) else len(t) - 1
        sign = 0
        if logged is not None:
            if g not in logged:
                lost.append(g)
                continue
            ms_logged = logged[g]
            sign = 1 if ms_logged > 0 else -1
        elif gap > MAX_PULSE + 0.03:
            breaks.append(g)
            continue
        ms = None
        for cand in sorted(STANDARD_PULSES_MS, reverse=True):
            if -0.003 <= gap - cand / 1000.0 <= 0.030:
                ms = cand
                break
        standard = ms is not None
        if logged is not None:
            ms, standard = abs(ms_logged), abs(ms_logged) in STANDARD_PULSES_MS
        dv = _velocity_change(t, rec.encoder, g, nxt)
        if logged is None and dv == 0.0:
            cycles = gap / period
            if abs(cycles - round(cycles)) * period < 0.5e-3 or not standard:
                lost.append(g)  # on the sampling grid, or no key's length: samples lost
                continue
        if ms is None:
            ms = int(round((gap - 0.0125) * 1000.0))
            odd.append(g)
            if ms <= 0:
                continue
        end = t[g + 1] - PULSE_END_LAG
        start = end - ms / 1000.0
        stop = min(nxt, np.searchsorted(t, t[g + 1] + settle * 3))
        seg = rec.encoder[g + 1:stop + 1]
        travel = float(seg[-1] - rec.encoder[g]) if seg.size else 0.0
        if sign == 0:
            if dv == 0.0:
                unknown.append(g)
                # the rod's tangential axis jumps against the cart's acceleration
                a = rec.ax
                after = a[g + 1] if np.isfinite(a[g + 1]) else 0.0
                before = a[g] if np.isfinite(a[g]) else 0.0
                sign = 1 if after - before < 0 else -1
            else:
                sign = -1 if dv > 0 else 1  # counts grow towards -x (left)
        pulses.append(Pulse(float(start), sign * ms, gap, int(g), travel, standard))
    rows = rec.line_numbers if rec.line_numbers is not None else np.arange(len(t))
    if unknown:
        rec.report.append(Note("flagged", "pulse(s) of a key's length that did not move the encoder: direction "
                                          "taken from the accelerometer", [int(rows[g + 1]) for g in unknown]))
    if odd:
        rec.report.append(Note("flagged", "sampling gap(s) taken as pulses that match no key's length "
                                          "(taken as gap - 12.5 ms)", [int(rows[g + 1]) for g in odd]))
    if lost:
        why = ("no command logged before them" if logged is not None else
               "no drive in them: the encoder does not move as a pulse would")
        rec.report.append(Note("flagged", f"sampling gap(s) with {why}: samples lost, not pulses "
                                          "(simulated with the driver idle)", [int(rows[g + 1]) for g in lost]))
    if breaks:
        rec.report.append(Note("flagged", f"break(s) in the stream longer than any pulse ({MAX_PULSE:g} s): "
                                          "samples lost", [int(rows[g + 1]) for g in breaks]))
    rec.lost_gaps = [(int(g), float(dt[g])) for g in sorted(lost + breaks)]
    return pulses


def _logged_pulses(rec: Recording, gaps: np.ndarray) -> dict[int, int] | None:
    """Gap index -> signed ms for the commands the recorder logged (``rec.sent``), each
    in the first gap at or after the sample before the row that logged it; None when the
    file has no log."""
    if rec.sent is None:
        return None
    out: dict[int, int] = {}
    for k in np.flatnonzero(np.isfinite(rec.sent) & (rec.sent != 0)):
        later = gaps[gaps >= k - 1]
        if later.size and later[0] - k < 8:  # the pulse follows within a few samples
            out[int(later[0])] = int(rec.sent[k])
    return out


def pulse_schedule(rec: Recording, idle: str = "brake"):
    """The recovered pulses as a :class:`~pendulum_twin.sim.schedule.Schedule` on ``rec.t``."""
    return from_pulses([(p.start, p.ms) for p in rec.pulses], idle)


def read_text_recording(text: str, name: str = "<text>") -> Recording:
    """Load a recording from a string (tests, pipes)."""
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / name
        p.write_text(text)
        rec = load_recording(p)
    return rec


__all__ = ["Recording", "Pulse", "Note", "load_recording", "recover_pulses", "pulse_schedule",
           "read_text_recording", "SAMPLE_PERIOD", "STANDARD_PULSES_MS"]
del io

"""The recording reader: a file through the format registry into raw canonical columns.

:func:`read_columns` finds the file's :class:`~.formats.Format` (from its header, or the
column count of a file without one), maps its columns onto the canonical fields
(:data:`~.formats.FIELDS`) and parses the rows, chunk by chunk: unparsable lines
(a truncated last line, text in a number field, a wrong number of fields) are dropped and
reported as :class:`Note`.  Nothing is cleaned here (:mod:`.cleaning` does that) and no
pulse is recovered (:mod:`.pulses`); :func:`~.recording.load_recording` runs all three.
"""

from __future__ import annotations

import csv
import itertools
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import RecordingError
from ..inputs import MAX_RECORDING_BYTES, open_text, quote
from . import formats
from .formats import FIELDS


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


# -- parsing -------------------------------------------------------------------------
def _parse_number(text: str) -> float:
    v = float(text)
    if not math.isfinite(v):
        raise ValueError(text)
    return v


#: Lines parsed at a time: the file is read in chunks of this many lines, never whole.
CHUNK_LINES = 100_000


def read_columns(path: Path, max_bytes: int = MAX_RECORDING_BYTES):
    """Read ``path`` into its format and raw canonical columns (see :func:`_read_table`):
    ``(fmt, name, cols, line_numbers, notes, n_lines, index)``.

    The file goes through :func:`pendulum_twin.inputs.open_text` (a regular file of at
    most ``max_bytes`` [bytes], UTF-8 text, a byte-order mark and CRLF tolerated); a byte
    that is not UTF-8 further on becomes U+FFFD and its line is dropped as unparsable.
    Raises RecordingError naming the file: missing, a folder, a device or a pipe, too
    large, UTF-16 or binary, unreadable, unknown format."""
    with open_text(path, "a recording (CSV text)", max_bytes=max_bytes, error=RecordingError) as fh:
        try:
            return _read_table(path, fh)
        except OSError as exc:
            raise RecordingError(f"{path}: cannot be read ({exc.strerror or exc})") from None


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
            raise RecordingError(f"{path}: unknown format: header {quote(','.join(header))}; expected "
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
                             f"{', '.join(inv[m] for m in missing)} (header: {quote(','.join(header), 80)})")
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
            cols[k] = nan_column(len(linenos))
    n_rows = len(linenos)
    for k in FIELDS:
        cols.setdefault(k, nan_column(n_rows))
    if fmt.encoder_sign != 1:
        cols["encoder"] = cols["encoder"] * fmt.encoder_sign  # (a column the file lacks is read-only)
    name = fmt.name
    if fmt.clock == "board" and "pc_time" in index and np.isfinite(cols["pc_time"]).any():
        name += "+pc"
    return fmt, name, cols, linenos, notes, n_lines, index


def nan_column(n: int) -> np.ndarray:
    """(n,) nan, read-only and of no memory (a column the file does not have)."""
    return np.broadcast_to(np.float64(np.nan), (n,))


def writable(a: np.ndarray) -> np.ndarray:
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

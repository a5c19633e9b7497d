"""Cleaning a recording's raw columns: time stamps, glitches, dead sensors, spikes.

The quirks handled, in the order they are applied (after :mod:`.reader` dropped the
unparsable lines):

1. time stamps: the unit checked against the 25 ms period; single corrupted stamps,
   micros() wrap-around (unwrapped), repeated or backward stamps (dropped); breaks longer
   than :data:`MAX_BREAK` (the longest stretch kept);
2. stale first rows after the board starts (irregular spacing or the same reading held
   before the stream settles): dropped;
3. I2C read failures (a value outside the 12-bit range [-2048, 2047]): the row is kept
   (its time stamp still tells where the pulses were) but its accelerometer values are
   masked (nan);
4. absurd encoder counts, rows a fast PC logger repeated: dropped;
5. a frozen or dead accelerometer (the same reading repeated through the file, or no
   gravity at all) is refused with :class:`~pendulum_twin.errors.RecordingError`;
6. single-sample spikes (one sample far from both neighbours while the neighbours agree),
   once the pulses are known: masked (:func:`mask_spikes`).

Every row dropped or value masked is a :class:`~.reader.Note` of the report.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..device.clock import MICROS_WRAP, SAMPLE_PERIOD
from ..errors import RecordingError
from ..physics.sensors import COUNT_MAX, COUNT_MIN
from .reader import Note, nan_column

#: A sample is a spike when it is this far [counts] from both neighbours ...
SPIKE_COUNTS = 300.0
#: ... and the neighbours differ by less than this fraction of that distance.
SPIKE_NEIGHBOUR_FRACTION = 0.35
#: ... or its angle is this far [rad] off the line through its neighbours.
SPIKE_ANGLE = 0.12
#: No spike is flagged this long [s] after a pulse: braking really is that violent.
SPIKE_QUIET_AFTER_PULSE = 0.5
#: A break in the time stamps longer than this [s] ends a stretch of the recording (the
#: logger stopped, or a stamp jumped by 10^12 us): the reader keeps the longest stretch
#: and reports the rows of the others, so that nothing downstream allocates the gap
#: (a 25 ms grid or a 1 ms command grid over it).
MAX_BREAK = 60.0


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
    # a controller pulsing back to back (balancing) leaves more pulse gaps than sample
    # periods, and the median step is a pulse's: a quarter of the steps one period long
    # still tells the unit
    if np.mean(np.abs(steps * fmt.time_scale / (SAMPLE_PERIOD * 1e6) - 1.0) < 0.2) >= 0.25:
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
    return {k: nan_column(n) if v.strides == (0,) else v[mask] for k, v in cols.items()}, lines[mask]


def clean_columns(path: Path, fmt, cols: dict, lines: np.ndarray, notes: list, min_rows: int):
    """The raw columns of :func:`~.reader.read_columns` cleaned (steps 1-5 of the module
    docstring): ``(cols, lines)``, ``cols["time"]`` in microseconds, unwrapped and
    increasing; what was dropped or masked appended to ``notes``.

    Raises RecordingError naming the file: fewer than ``min_rows`` rows left, a frozen or
    dead accelerometer, a time column of no known unit."""
    board = fmt.clock == "board"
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
    return cols, lines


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


def mask_spikes(rec, lines: np.ndarray) -> None:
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
    """(n,) bool: the single-sample spikes of :func:`mask_spikes` (``quiet``: away from pulses)."""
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

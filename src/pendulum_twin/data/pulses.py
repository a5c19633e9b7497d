"""Pulse recovery: the motor pulses of a recording, from the recorder's log or its gaps.

The firmware takes no sample while it drives, so every pulse is a sampling gap; which
gaps are pulses is told by the recorder's own log (the ``sent`` column, or a Lab
``action`` column read as ``sent`` by :func:`actions_as_sent`), else by the encoder's
velocity change across the gap (:func:`recover_pulses`).  :func:`pulse_schedule` turns
the pulses into the :class:`~pendulum_twin.sim.schedule.Schedule` the twin replays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..device.clock import SAMPLE_PERIOD
from ..device.commands import ACTION_PULSES, KEY_LENGTHS, KEY_PULSES
from ..errors import RecordingError
from ..sim.schedule import from_pulses
from .reader import Note

# The functions here take a :class:`~.recording.Recording` (``rec``) by its attributes
# (t, encoder, ax, sent, line_numbers, report): recording.py imports this module.

#: Time between the end of the drive and the first sample after the gap [s] (the
#: firmware samples as soon as it stops blocking; the shortest gaps in the data exceed
#: the pulse by 0.36 ms).
PULSE_END_LAG = 0.3e-3
#: The longest pulse the firmwares send [s]; a longer sampling gap is a break in the stream.
MAX_PULSE = 1.0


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


def actions_as_sent(path: Path, cols: dict, lines: np.ndarray) -> None:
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


def _hardest_braking(t, enc, clean) -> float:
    """The largest braking deceleration [counts/s^2] between two neighbouring clean
    intervals of the recording (t [s], enc counts; ``clean`` (n - 1,) bool: interval k
    holds no gap), 0 if there is none: how fast the shorted motor can slow this cart."""
    v = np.diff(enc) / np.diff(t)
    both = clean[1:] & clean[:-1] & (v[1:] * v[:-1] > 0)
    slowing = (np.abs(v[:-1]) - np.abs(v[1:])) / (0.5 * (t[2:] - t[:-2]))
    return float(np.max(slowing[both], initial=0.0))


def _velocity_change(t, enc, g, nxt, clean, hardest) -> float:
    """Change of the encoder's velocity [counts/s] that the pulse in the gap after sample
    g made: the velocity just after the gap minus the one braking alone would have left.

    Velocities are finite differences of neighbouring samples (t [s], enc counts), taken
    at the middle of their interval.  Without a pulse the shorted motor only brakes: it
    slows the cart towards 0 (at most at the deceleration seen before the gap, never
    through 0); so a reversal, a speed-up, or a slow-down beyond braking is the pulse's
    doing, whichever way the cart was rolling.  nxt is the index of the next gap's
    first sample (the interval after it is not clean); ``clean`` (n - 1,) bool: the
    intervals that hold no gap; ``hardest``: :func:`_hardest_braking`.  Returns 0.0 when
    the change is below half a count per sample period (nothing to tell).

    Pulses a few samples apart (a controller balancing the rod): where the earlier of the
    two intervals before the gap is a pulse's gap, the difference across them is no
    braking (0 or less after a pulse that sped the cart up); taken as the bound, a pulse
    that kept a fast cart going (the back-EMF leaves it little to add) looked slower than
    braking alone, a pulse the other way, so the recording's hardest braking bounds it
    instead.  Back to back (the interval before is itself a pulse's gap), the change is
    this gap's mean velocity less that one's: the pulse before left the cart beyond its
    mean its own way, so beyond it is this pulse driving on, short of it driving back.
    """
    def vel(i):
        return (enc[i + 1] - enc[i]) / (t[i + 1] - t[i]), 0.5 * (t[i] + t[i + 1])

    vb, tb = vel(g - 1) if g >= 1 else (0.0, t[g])
    if g >= 1 and not clean[g - 1]:  # back to back
        dv = vel(g)[0] - vb
        if abs(dv) >= 0.5 / SAMPLE_PERIOD:
            return dv
    decel = 0.0  # braking deceleration before the gap [counts/s^2], >= 0
    if g >= 2 and vb != 0.0:
        v2, t2 = vel(g - 2)
        if clean[g - 1] and not clean[g - 2]:
            decel = hardest
        else:
            decel = max(0.0, (abs(v2) - abs(vb)) / (tb - t2)) if v2 * vb > 0 else 0.0
    # first the interval just after the gap; if that shows nothing (the cart stopped
    # inside the gap), the gap's own mean velocity
    for i in ((g + 1, g) if g + 2 < len(t) and g + 1 < nxt else (g,)):
        va, ta = vel(i)
        dv = va - math.copysign(max(0.0, abs(vb) - decel * (ta - tb)), vb)
        if abs(dv) >= 0.5 / SAMPLE_PERIOD:
            return dv
    return 0.0


def recover_pulses(rec, settle: float = 1.0) -> list[Pulse]:
    """The motor pulses of a recording, from its sampling gaps and evidence.

    The firmware takes no sample while it drives, so every pulse is a gap; but not every
    gap is a pulse (lost serial lines, rows the reader dropped, a paused logger).  A gap
    is a pulse only when the evidence says so:

    1. the recorder's own log (``rec.sent``, the ``sent`` column) names the command: the
       pulse is that command, in the first gap at or after the row that logged it, and no
       other gap is a pulse;
    2. otherwise the encoder's velocity changes across the gap as a drive would change it
       (:func:`_velocity_change`: a reversal, a speed-up or more slowing than braking);
    3. otherwise, on the board's clock, a gap that is a whole number of the file's own
       sample periods (within 0.5 ms: samples lost on the board's steady clock) is not a
       pulse, and one whose length fits a key's pulse (50/100/150/200 ms plus 0-30 ms) is
       a pulse that did not change the cart's velocity (flagged; direction from the
       accelerometer's jump).  On a PC's clock (the course log without an action column)
       only the encoder's evidence counts: a gap there is also what dropping a repeated
       reading leaves.
    Gaps longer than :data:`MAX_PULSE` plus a period are never pulses (a break in the
    stream).  Every gap that is not a pulse is reported in ``rec.report`` and listed in
    ``rec.lost_gaps`` (index of the sample before it, its length [s]); the simulation goes
    on through it with the driver idle.

    A pulse after which the encoder has not moved at all, from the sample before the gap
    to the cart's settling (``3 * settle`` s or the next gap), did not move the cart
    (blocked, at an end stop, held by a hand): it goes to ``rec.blocked_pulses``, not to
    the returned pulses, so it is reported and simulated with the driver idle (the cart
    stays where it was), not as free travel.

    A pulse's length is the key length that the gap exceeds by -3 ... +30 ms (on a PC's
    clock widened by the spread of its regular intervals, the nearest key), otherwise
    gap - 12.5 ms rounded (flagged); its drive ends PULSE_END_LAG before the first sample
    after the gap (or starts at the sample before it, if the gap is shorter); its direction
    is that of the encoder's velocity change (counts growing: left, -x), not of its
    displacement (a cart still rolling from the previous pulse can keep moving its way
    through a short pulse against it).
    """
    t = rec.t
    rec.lost_gaps = []
    rec.blocked_pulses = []
    if len(t) < 2:
        return []
    board = getattr(rec, "clock", "board") == "board"
    dt = np.diff(t)
    regular = dt[dt < 1.6 * SAMPLE_PERIOD]
    period = float(np.median(regular)) if regular.size >= 5 else SAMPLE_PERIOD
    # a PC's receive time: each sample late by its own part of a poll, so a gap is the
    # board's within the spread of the regular intervals
    jitter = 0.0 if board or regular.size < 5 else float(np.percentile(np.abs(regular - period), 95))
    gaps = np.flatnonzero(dt > 1.6 * SAMPLE_PERIOD)
    clean = dt <= 1.6 * SAMPLE_PERIOD
    hardest = _hardest_braking(t, rec.encoder, clean)
    logged = _logged_pulses(rec, gaps, jitter)
    pulses: list[Pulse] = []
    unknown, odd, lost, breaks, blocked = [], [], [], [], []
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
        elif gap > MAX_PULSE + 0.03 + jitter:
            breaks.append(g)
            continue
        ms = _key_length(gap, jitter)
        standard = ms is not None
        if logged is not None:
            ms, standard = abs(ms_logged), abs(ms_logged) in KEY_LENGTHS
        dv = _velocity_change(t, rec.encoder, g, nxt, clean, hardest)
        if logged is None and dv == 0.0:
            cycles = gap / period
            if not board or abs(cycles - round(cycles)) * period < 0.5e-3 or not standard:
                lost.append(g)  # on the sampling grid, or no key's length: samples lost
                continue
        if ms is None:
            ms = int(round((gap - 0.0125) * 1000.0))
            odd.append(g)
            if ms <= 0:
                continue
        # the drive ends PULSE_END_LAG before the first sample after the gap, and cannot
        # have started before the sample that precedes it (the board samples, then
        # drives): a gap within the lag of the pulse's length starts at that sample
        start = max(t[g + 1] - PULSE_END_LAG - ms / 1000.0, t[g])
        stop = min(nxt, np.searchsorted(t, t[g + 1] + settle * 3))
        seg = rec.encoder[g + 1:stop + 1]
        travel = float(seg[-1] - rec.encoder[g]) if seg.size else 0.0
        if sign == 0:
            if dv == 0.0:
                # the rod's tangential axis jumps against the cart's acceleration
                a = rec.ax
                after = a[g + 1] if np.isfinite(a[g + 1]) else 0.0
                before = a[g] if np.isfinite(a[g]) else 0.0
                sign = 1 if after - before < 0 else -1
            else:
                sign = -1 if dv > 0 else 1  # counts grow towards -x (left)
        pulse = Pulse(float(start), sign * ms, gap, int(g), travel, standard)
        if np.all(rec.encoder[max(g - 1, 0):stop + 1] == rec.encoder[g]):
            blocked.append(g)
            rec.blocked_pulses.append(pulse)
            continue
        if logged is None and dv == 0.0:
            unknown.append(g)
        pulses.append(pulse)
    rows = rec.line_numbers if rec.line_numbers is not None else np.arange(len(t))
    if unknown:
        rec.report.append(Note("flagged", "pulse(s) of a key's length that did not change the cart's velocity: "
                                          "direction taken from the accelerometer", [int(rows[g + 1]) for g in unknown]))
    if blocked:
        rec.report.append(Note("flagged", "pulse(s) that did not move the cart (the encoder still from before the "
                                          "pulse until it would have settled: blocked, at an end stop or held): "
                                          "simulated with the driver idle, not as travel",
                               [int(rows[g + 1]) for g in blocked]))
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


def _key_length(gap: float, jitter: float = 0.0) -> int | None:
    """The key's pulse length [ms] a sampling gap of ``gap`` [s] holds: the gap exceeds
    it by -3 ... +30 ms (a sample every 25 ms, the first at the drive's end), widened by
    ``jitter`` [s] either way on a PC's clock; the nearest of several; None: no key's."""
    fits = [c for c in KEY_LENGTHS if -0.003 - jitter <= gap - c / 1000.0 <= 0.030 + jitter]
    return min(fits, key=lambda c: abs(gap - c / 1000.0 - 0.0135)) if fits else None


def _logged_pulses(rec, gaps: np.ndarray, jitter: float = 0.0) -> dict[int, int] | None:
    """Gap index -> signed ms for the commands the recorder logged (``rec.sent``), each
    in the first gap at or after the sample before the row that logged it, within a few
    samples; of those, the first whose length fits the command's (:func:`_key_length`,
    ``jitter`` [s] as there) across which the encoder moves, else the first that fits
    (a PC logger's gaps include the ones that dropping a repeated reading leaves, 50 ms
    like a short pulse's, before the pulse's own); None when the file has no log."""
    if rec.sent is None:
        return None
    out: dict[int, int] = {}
    dt = np.diff(rec.t)
    for k in np.flatnonzero(np.isfinite(rec.sent) & (rec.sent != 0)):
        later = gaps[(gaps >= k - 1) & (gaps - k < 8)]  # the pulse follows within a few samples
        later = later[[int(g) not in out for g in later]]
        if not later.size:
            continue
        ms = abs(int(rec.sent[k]))
        fits = [g for g in later if _key_length(float(dt[g]), jitter) == ms]
        moved = [g for g in fits if rec.encoder[g + 1] != rec.encoder[g]]  # moving during the gap
        out[int((moved or fits or list(later))[0])] = int(rec.sent[k])
    return out


def pulse_schedule(rec, idle: str = "brake"):
    """The recovered pulses as a :class:`~pendulum_twin.sim.schedule.Schedule` on ``rec.t``."""
    return from_pulses([(p.start, p.ms) for p in rec.pulses], idle)

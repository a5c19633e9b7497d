"""The fit's starting point, made from the parts of the other start modules:

* :mod:`~pendulum_twin.identify.kinds` (:func:`kind_of`): what each recording shows.
* :mod:`~pendulum_twin.identify.sensor_start`: the sensors from the recording's own rest
  and a manifest's tape readings.
* :mod:`~pendulum_twin.identify.swing_start`: the small-swing period, the free decay, the
  pivot's friction and the sensor's place on the rod.
* :mod:`~pendulum_twin.identify.drive_start`: the drive from the pulses.

Here:
* :func:`starting_point`: where the fit starts, and where each value came from: the
  sensors calibrated from the data where the data allow it (hand rotations, a manifest's
  tape readings), the equivalent length from the small-swing period, the pivot's
  friction and the sensor's place from the free decay, the drive from the recording's own
  pulses (:func:`drive_guess`); when the user gave parameters (a file, a preset) every
  value the fit does not free is theirs, untouched; without them the built-in guesses
  below fill in.
* :func:`candidate_starts`: the starting points a drive fit tries (the recording's guess,
  the given values, a drive twice and half as strong).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..estimate.calibration import calibrate_accelerometer
from ..physics.params import Params
from .drive_start import DRIVE_GUESS, DRIVE_RATIO_NAMES, STRENGTH_FACTORS, DriveGuess, drive_guess, scaled_drive
from .free import DEFAULT_FREE, EQ_LENGTH, apply_values
from .kinds import kind_of
from .sensor_start import RIG_SENSORS, SENSOR_GUESS, encoder_from_manifest, offsets_from_rest
from .swing_start import PIVOT_GUESS, pendulum_from_decay, small_swing_period

__all__ = ["BUILTIN_GUESSES", "Start", "candidate_starts", "guess_params", "kind_of", "small_swing_period",
           "starting_point"]

#: What a fit without given parameters starts from: our rig's sensors, the sensor at the
#: pivot, the drive class, the pivot friction (sensor_start, drive_start, swing_start).
BUILTIN_GUESSES = {**RIG_SENSORS, **SENSOR_GUESS, **DRIVE_GUESS, **PIVOT_GUESS}


@dataclass
class Start:
    """Where a fit starts.

    params : the starting values (the free ones guessed, the rest kept or filled in);
    reference : the same with the free drive values as given (or built in), before the
    recording's drive guess; sources : text lines, which values came from where;
    drive : the :class:`DriveGuess` or None; user : whether the caller gave parameters.
    """

    params: Params
    reference: Params
    sources: list = field(default_factory=list)
    drive: DriveGuess | None = None
    user: bool = False
    origin: str = ""


def _fitted(free) -> set:
    names = set(free)
    if EQ_LENGTH in names:
        names |= {"pendulum.length", "pendulum.inertia"}
    return names


def starting_point(recordings, base: Params | None = None, free=DEFAULT_FREE, label: str | None = None,
                   guess: bool = True) -> Start:
    """The fit's starting point (see the module docstring).

    base : the user's parameters (a file, a preset): every value ``free`` does not name is
        kept as it is, except the sensor constants the recordings calibrate (hand
        rotations: the accelerometer's offsets and gains; a manifest's tape readings: the
        encoder's scale); the free ones start from the recordings' guesses (the
        equivalent length from the swing's period, the drive from the pulses) or, where
        the recordings give none, from ``base``.  None: the lab1 preset with the built-in
        guesses (:data:`BUILTIN_GUESSES`) everywhere, the recordings' guesses over them.
    free : the names the fit will free; only they get the recordings' guesses.
    label : how to name ``base`` in the sources (e.g. "--params rig.toml").
    guess : False: no guess for the free values either (start from ``base`` as it is).
    """
    free = tuple(free)
    user = base is not None
    fitted = _fitted(free)
    origin = label or ("the given parameters" if user else "the lab1 preset")
    p = base if user else Params()
    sources = []
    set_by = {}  # name -> where it came from (everything else: origin)

    def mark(names, text):
        for n in names:
            set_by[n] = text

    if not user:
        p = p.replace(BUILTIN_GUESSES)
        mark(BUILTIN_GUESSES, "built-in guess (identify.guess: our rig's calibration and drive class)")
    calib = [r for r in recordings if kind_of(r) == "calibration"]
    if calib:
        cal = calibrate_accelerometer(calib)
        p = cal.apply(p)
        mark(("sensors.accel_x_offset", "sensors.accel_z_offset", "sensors.accel_counts_per_g",
              "sensors.accel_x_gain_ratio"), "calibrated from the hand rotations in " + ", ".join(r.name for r in calib))
    elif not user:
        rest = offsets_from_rest(recordings, p)
        if rest is not None:
            p = p.replace(rest[0])
            mark(tuple(rest[0]), rest[1])
    enc = encoder_from_manifest(recordings)
    if enc is not None:
        p = p.replace({"sensors.encoder_metres_per_count": enc[0]})
        mark(("sensors.encoder_metres_per_count",), f"the tape readings of {enc[1]} pulse(s) in manifest.csv")
    elif not user:
        mark(("sensors.encoder_metres_per_count",),
             f"WARNING: our rig's {1000 * p.sensors.encoder_metres_per_count:.4f} mm per count (no manifest.csv "
             "with tape readings beside the files; give one, or --set sensors.encoder_metres_per_count=... "
             "for your encoder)")
    if (EQ_LENGTH in free and guess) or not user:
        periods = [(r.name, small_swing_period(r)) for r in recordings if kind_of(r) in ("swing", "pulses")]
        periods = [(n, x) for n, x in periods if x is not None]
        if periods:
            # each already at zero amplitude; the median over the recordings
            T0 = float(np.median([T for _, T in periods]))
            leq = p.world.g * (T0 / (2 * math.pi)) ** 2
            p = apply_values(p, [EQ_LENGTH], [leq])
            mark((EQ_LENGTH, "pendulum.length", "pendulum.inertia"),
                 f"the small-swing period {T0:.4f} s of " + ", ".join(n for n, _ in periods))
    if guess:
        p = pendulum_from_decay(recordings, p, free, mark)
    reference = p
    dg = drive_guess(recordings, p, free) if guess else None
    if dg is not None:
        p = dg.params
        mark(dg.names, "the recording's pulses: " + dg.note())
    # which values came from where, grouped: the free ones (starting values) first
    groups: dict[tuple[bool, str], list[str]] = {}
    for n, text in set_by.items():
        if n in ("pendulum.length", "pendulum.inertia") and set_by.get(EQ_LENGTH) == text:
            continue
        groups.setdefault((n not in fitted, text), []).append(n)
    for (kept, text), names in sorted(groups.items(), key=lambda g: g[0][0]):
        sources.append(f"{'' if kept else 'start of '}{', '.join(names)}: {text}")
    rest_free = [n for n in free if n not in set_by]
    if rest_free:
        sources.append(f"start of {', '.join(rest_free)}: {origin}")
    sources.append(f"every other value: {origin}" + (" (kept as given)" if user else ""))
    return Start(p, reference, sources, dg, user, origin)


def guess_params(recordings, base: Params | None = None, free=DEFAULT_FREE) -> Params:
    """A starting point for :func:`~pendulum_twin.identify.fit.fit` (:func:`starting_point`'s
    values)."""
    return starting_point(recordings, base, free).params


def candidate_starts(start: Start, free, recordings) -> list[tuple[str, Params]]:
    """The starting points of a fit (label, values): with a free drive value and a pulse
    recording, the recording's drive guess (when there is one), the given drive (or the
    built-in guess without given parameters), and that drive twice and half as strong
    (:data:`STRENGTH_FACTORS`; motor.k scaled, or the cart's dry friction when k is
    fixed); otherwise the one start."""
    drive_free = [n for n in free if n in DRIVE_RATIO_NAMES]
    if not drive_free or not any(r.pulses for r in recordings):
        return [("start", start.params)]
    ref = f"the drive of {start.origin}" if start.user else "the built-in drive guess"
    out = [("the recording's drive guess", start.params)] if start.drive is not None else []
    out.append((ref, start.reference))
    for f in STRENGTH_FACTORS:
        q = scaled_drive(start.reference, free, f)
        if q is not None:
            out.append((f"{ref}, {f:g}x as strong", q))
    return out

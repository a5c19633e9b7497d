"""Sort recordings by what they show and make a starting point for the fit.

* :func:`kind_of`: 'calibration' (the rod turned slowly by hand: the reading stays at
  1 g while the angle covers more than 120 degrees), 'pulses' (sampling gaps), 'swing'
  (the rod moves, no pulse) or 'rest'.
* :func:`small_swing_period`: the period of the last small swings of a recording [s],
  from the zero crossings of the angle about its final rest angle.
* :func:`guess_params`: calibrated sensors, the equivalent length from the small-swing
  period (with the finite-amplitude correction), a drive of the right strength.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from scipy.ndimage import maximum_filter1d

from ..data.recording import Recording
from ..estimate.calibration import calibrate_accelerometer, encoder_scale, load_manifest
from ..physics.params import Params
from ..physics.sensors import angle_from_counts
from .free import EQ_LENGTH, apply_values

#: Sensor calibration of the rig in shared/data/rig (calib_hand_rotation_*.csv, manifest
#: tape readings); used when a fit is given no calibration recording.
RIG_SENSORS = {"sensors.accel_x_offset": -16.8, "sensors.accel_z_offset": 7.0,
               "sensors.accel_counts_per_g": 1005.8, "sensors.accel_x_gain_ratio": 1015.4 / 1005.8,
               "sensors.accel_x_sign": 1.0, "sensors.encoder_metres_per_count": 1.2584e-3,
               "sensors.accel_radius": 0.0}

#: Drive starting point: a geared motor seen through a small effective pulley radius
#: (the lab1 k = 0.0174 N m/A at r = 0.05 m moves the cart a few cm per 200 ms pulse; the rig
#: moves ~18 cm and stops within ~60 ms: k / r must be ~15 times larger, and the effective
#: mass about half the lab1 cart's).
DRIVE_GUESS = {"motor.k": 0.24, "drive.pulley_radius": 0.05, "cart.dry": 3.0, "drive.bridge_drop": 0.0,
               "cart.mass": 0.25}
#: Pivot friction starting point (Coulomb + air drag, no viscous term: see identify.fit).
PIVOT_GUESS = {"pendulum.viscous": 0.0, "pendulum.dry": 1.5e-3, "pendulum.drag": 5e-5}


def kind_of(rec: Recording, params: Params | None = None) -> str:
    if rec.pulses:
        return "pulses"
    if not rec.has_z:
        return "x-only"
    ok = rec.valid
    x, z = rec.ax[ok], rec.az[ok]
    mag = np.hypot(x, z) / np.median(np.hypot(x, z))
    ang = np.degrees(np.arctan2(x, z))
    spread = float(np.percentile(np.abs(mag - 1.0), 90))
    moving = float(np.ptp(ang)) > 10.0
    # slow hand rotation: the reading stays at 1 g (no centripetal or tangential part)
    # and the rod does not swing back and forth through the bottom
    if moving and spread < 0.08 and not _has_fast_swing(ang, rec.t):
        return "calibration"
    return "swing" if moving else "rest"


def _has_fast_swing(ang_deg: np.ndarray, t: np.ndarray) -> bool:
    # a free swing crosses the bottom many times; a hand rotation a few times at most
    a = ang_deg - np.median(ang_deg[-20:])
    crossings = np.count_nonzero(np.diff(np.sign(a[np.abs(a) > 2])) != 0)
    return crossings > 10


def small_swing_period(rec: Recording, params: Params) -> tuple[float, float] | None:
    """(period [s], amplitude [rad]) of the last clear swings (amplitude > 0.03 rad), or None."""
    th = angle_from_counts(rec.ax, rec.az, params)
    ok = np.isfinite(th)
    t, th = rec.t[ok], th[ok]
    if rec.pulses:
        keep = t > rec.pulses[-1].end + 1.0
        t, th = t[keep], th[keep]
    if len(t) < 80:
        return None
    rest = np.median(th[-40:])
    a = th - rest
    # local amplitude: rolling max of |a| over ~1.5 s
    win = 60
    amp = maximum_filter1d(np.abs(a), size=2 * (win // 2), mode="nearest")
    sel = (amp > 0.03) & (amp < 0.6)
    if np.count_nonzero(sel) < 2 * win:
        return None
    idx = np.flatnonzero(sel)
    ts, aa = t[idx], a[idx]
    s = np.sign(aa)
    k = np.flatnonzero((s[:-1] < 0) & (s[1:] > 0) & (np.diff(idx) == 1))
    if len(k) < 4:
        return None
    # linear interpolation of the upward zero crossings
    tc = ts[k] - aa[k] * (ts[k + 1] - ts[k]) / (aa[k + 1] - aa[k])
    periods = np.diff(tc)
    periods = periods[(periods > 0.2) & (periods < 5.0)]
    if len(periods) < 3:
        return None
    return float(np.median(periods)), float(np.median(amp[idx]))


def measured_frequency(rec: Recording, params: Params) -> float | None:
    """Small-swing frequency [Hz] of a recording's last swings (see small_swing_period)."""
    r = small_swing_period(rec, params)
    return None if r is None else 1.0 / r[0]


def guess_params(recordings, base: Params | None = None) -> Params:
    """A starting point for :func:`~pendulum_twin.identify.fit.fit` (see the module docstring)."""
    base = base or Params()
    p = base.replace(RIG_SENSORS).replace(DRIVE_GUESS).replace(PIVOT_GUESS)
    calib = [r for r in recordings if kind_of(r) == "calibration"]
    if calib:
        p = calibrate_accelerometer(calib).apply(p)
    enc = _encoder_from_manifest(recordings)
    if enc is not None:
        p = p.replace({"sensors.encoder_metres_per_count": enc})
    periods = [small_swing_period(r, p) for r in recordings if kind_of(r) in ("swing", "pulses")]
    periods = [x for x in periods if x is not None]
    if periods:
        # finite-amplitude correction, then the median over the recordings
        T0 = float(np.median([T / (1.0 + amp * amp / 16.0) for T, amp in periods]))
        leq = p.world.g * (T0 / (2 * math.pi)) ** 2
        p = apply_values(p, [EQ_LENGTH], [leq])
    return p


def _encoder_from_manifest(recordings) -> float | None:
    dirs = {Path(r.path).parent for r in recordings}
    pairs = []
    for d in dirs:
        if not (d / "manifest.csv").exists():
            continue
        rows = {row["file"]: row for row in load_manifest(d)}
        for r in recordings:
            row = rows.get(r.name)
            if Path(r.path).parent == d and row and (row.get("tape_cm") or "").strip() and len(r.pulses) == 1:
                pairs.append((r.name, float(r.encoder[-1] - r.encoder[0]), float(row["tape_cm"]) / 100.0))
    if not pairs:
        return None
    return encoder_scale(pairs).metres_per_count

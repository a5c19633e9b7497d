"""The sensors' starting values from the recordings themselves: the accelerometer's
offsets from the rod's own rest (:func:`offsets_from_rest`), the encoder's scale from a
manifest's tape readings (:func:`encoder_from_manifest`), and our rig's calibration
(:data:`RIG_SENSORS`) for a fit given neither parameters nor a calibration recording.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..estimate.calibration import encoder_scale, load_manifest, rest_segments
from ..physics.params import Params
from ..physics.sensors import STANDARD_G

#: Sensor calibration of the rig in shared/data/rig (calib_hand_rotation_*.csv, manifest
#: tape readings); used only when a fit is given neither parameters nor a calibration
#: recording.
RIG_SENSORS = {"sensors.accel_x_offset": -16.8, "sensors.accel_z_offset": 7.0,
               "sensors.accel_counts_per_g": 1005.8, "sensors.accel_x_gain_ratio": 1015.4 / 1005.8,
               "sensors.accel_x_sign": 1.0, "sensors.encoder_metres_per_count": 1.2584e-3}
#: Starting value of the sensor's position on the rod (at the pivot) when it is free.
SENSOR_GUESS = {"sensors.accel_radius": 0.0}


def offsets_from_rest(recordings, p: Params):
    """({sensors.accel_x_offset, sensors.accel_z_offset}, source) from the recordings' own
    rest segments (the rod hanging still: its angle is 0 within the pivot's stiction, a
    few hundredths of a radian), the axes' gains kept; None without a rest segment.
    Without a hand-rotation recording, this beats our rig's offsets for another rig."""
    xs, zs, names = [], [], []
    for rec in recordings:
        if not rec.has_z:
            continue
        for i0, i1 in rest_segments(rec):
            x, z = rec.ax[i0:i1], rec.az[i0:i1]
            ok = np.isfinite(x) & np.isfinite(z)
            # hanging, not held at an angle: x within a tenth of the reading of 0
            if np.count_nonzero(ok) >= 10 and np.median(z[ok]) > 0 and \
                    abs(np.median(x[ok])) < 0.1 * np.median(np.hypot(x[ok], z[ok])):
                xs.append(float(np.median(x[ok])))
                zs.append(float(np.median(z[ok])))
                names.append(rec.name)
    if not xs:
        return None
    one_g = p.sensors.accel_counts_per_g * p.world.g / STANDARD_G
    values = {"sensors.accel_x_offset": float(np.median(xs)),
              "sensors.accel_z_offset": float(np.median(zs)) - one_g}
    text = (f"the rest segments of {', '.join(sorted(set(names)))} (the rod hanging still, angle 0 within the "
            "pivot's stiction; no hand-rotation recording to calibrate from)")
    return values, text


def encoder_from_manifest(recordings) -> tuple[float, int] | None:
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
    return encoder_scale(pairs).metres_per_count, len(pairs)

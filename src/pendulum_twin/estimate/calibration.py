"""Sensor calibration from the rig's recordings (Lab 2's "scale and calibrate").

* :func:`calibrate_accelerometer`: offsets and gains of the x and z axes from the
  hand-rotation files (the rod turned slowly through the circle, so the reading is
  gravity alone and (x, z) lies on an ellipse: centre = offsets, semi-axes = gains).
* :func:`rest_segments` / :func:`rest_angle`: the stretches where the rod is still and the
  angle the sensor shows there (it differs between recordings and can shift after a cart
  move: the pivot's dry friction holds the rod slightly off vertical).
* :func:`encoder_scale`: metres per count from the tape-measured pulse travels
  (``manifest.csv``), a least-squares line through the origin.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..data.recording import Recording, load_recording
from ..errors import RecordingError
from ..inputs import MAX_SMALL_BYTES, read_text
from ..physics.params import Params
from ..physics.sensors import angle_from_counts


@dataclass
class AccelCalibration:
    """Ellipse fit of the hand-rotation readings (counts), with 1-sigma uncertainties."""

    x_offset: float
    z_offset: float
    x_counts_per_g: float
    z_counts_per_g: float
    sd: dict
    rms: float  # rms of the radial residual, fraction of 1 g
    n_samples: int
    coverage_deg: float  # how much of the circle the samples cover

    @property
    def x_gain_ratio(self) -> float:
        return self.x_counts_per_g / self.z_counts_per_g

    def apply(self, params: Params) -> Params:
        return params.replace({"sensors.accel_x_offset": self.x_offset, "sensors.accel_z_offset": self.z_offset,
                               "sensors.accel_counts_per_g": self.z_counts_per_g,
                               "sensors.accel_x_gain_ratio": self.x_gain_ratio})

    def __str__(self) -> str:
        sd = self.sd
        return (f"accelerometer: x offset {self.x_offset:.1f} +/- {sd['x_offset']:.1f}, z offset "
                f"{self.z_offset:.1f} +/- {sd['z_offset']:.1f} counts; gains x {self.x_counts_per_g:.1f} "
                f"+/- {sd['x_counts_per_g']:.1f}, z {self.z_counts_per_g:.1f} +/- {sd['z_counts_per_g']:.1f} "
                f"counts/g ({self.n_samples} samples over {self.coverage_deg:.0f} deg, radial rms "
                f"{100 * self.rms:.1f} % g)")


def calibrate_accelerometer(recordings: list[Recording]) -> AccelCalibration:
    """Fit offsets and gains of x and z to slow hand rotations (robust soft-L1 ellipse fit).

    Raises RecordingError if the samples cover less than 120 degrees of the circle (the
    gains and offsets are then not determined).
    """
    xs, zs = [], []
    for rec in recordings:
        if not rec.has_z:
            raise RecordingError(f"{rec.path}: the {rec.format} format has no z axis; cannot calibrate "
                                 "the accelerometer from it")
        ok = rec.valid
        xs.append(rec.ax[ok])
        zs.append(rec.az[ok])
    x, z = np.concatenate(xs), np.concatenate(zs)
    ang = np.degrees(np.arctan2(x, z))
    hist = np.histogram(ang, bins=36, range=(-180, 180))[0]
    coverage = 10.0 * np.count_nonzero(hist >= 2)
    names = ", ".join(r.name for r in recordings)
    if coverage < 120:
        raise RecordingError(f"{names}: the rotation covers only {coverage:.0f} deg of the circle; "
                             "at least 120 deg are needed to calibrate the accelerometer")

    def radial(q):
        ox, oz, gx, gz = q
        return np.hypot((x - ox) / gx, (z - oz) / gz) - 1.0

    # scipy.optimize takes ~0.2-0.5 s to import: only here, not for the live shadow twin,
    # whose start the rig does not wait for
    from scipy.optimize import least_squares

    sol = least_squares(radial, [0.0, 0.0, 1000.0, 1000.0], loss="soft_l1", f_scale=0.02)
    r = sol.fun
    dof = max(len(r) - 4, 1)
    cov = np.linalg.pinv(sol.jac.T @ sol.jac) * float(np.sum(r * r)) / dof
    sd = np.sqrt(np.diag(cov))
    keys = ("x_offset", "z_offset", "x_counts_per_g", "z_counts_per_g")
    ox, oz, gx, gz = sol.x
    return AccelCalibration(float(ox), float(oz), float(abs(gx)), float(abs(gz)),
                            dict(zip(keys, map(float, sd))), float(np.sqrt(np.mean(r * r))), len(x), coverage)


def rest_segments(rec: Recording, min_duration: float = 0.5, max_std: float = 6.0):
    """Index ranges [i0, i1) where the rod is still: x and z within ``max_std`` counts
    (rolling standard deviation over 0.25 s) for at least ``min_duration`` seconds, and no
    pulse in between."""
    n = len(rec)
    w = 10
    if n < w:
        return []
    ax = np.where(np.isfinite(rec.ax), rec.ax, np.nan)
    az = np.where(np.isfinite(rec.az), rec.az, np.nan) if rec.has_z else np.zeros(n)
    from numpy.lib.stride_tricks import sliding_window_view
    sx = np.nanstd(sliding_window_view(ax, w), axis=1)
    sz = np.nanstd(sliding_window_view(az, w), axis=1)
    still_win = (sx < max_std) & (sz < max_std)
    still = np.zeros(n, dtype=bool)
    for k in np.flatnonzero(still_win):
        still[k:k + w] = True
    for p in rec.pulses:
        still[max(p.index - 1, 0):p.index + 2] = False
    segs = []
    k = 0
    while k < n:
        if still[k]:
            j = k
            while j < n and still[j]:
                j += 1
            if rec.t[j - 1] - rec.t[k] >= min_duration:
                segs.append((k, j))
            k = j
        else:
            k += 1
    return segs


def rest_angle(rec: Recording, params: Params, segment: tuple[int, int] | None = None) -> float:
    """The angle the accelerometer shows in a rest segment [rad] (the first one by default)."""
    segs = [segment] if segment else rest_segments(rec)
    if not segs:
        raise RecordingError(f"{rec.path}: no rest segment (the rod is never still for 0.5 s)")
    i0, i1 = segs[0]
    th = angle_from_counts(rec.ax[i0:i1], rec.az[i0:i1] if rec.has_z else
                           np.full(i1 - i0, params.sensors.accel_counts_per_g), params)
    return float(np.nanmedian(th))


def load_manifest(directory: str | Path) -> list[dict]:
    """Rows of ``manifest.csv`` (file, original, kind, pulses, tape_cm) in a data directory."""
    path = Path(directory) / "manifest.csv"
    # a regular UTF-8 file of at most 1 MiB (not a folder, a device, a pipe, UTF-16 or binary)
    text = read_text(path, "a manifest of recordings (CSV)", max_bytes=MAX_SMALL_BYTES, error=RecordingError)
    return list(csv.DictReader(io.StringIO(text, newline="")))


@dataclass
class EncoderCalibration:
    metres_per_count: float
    sd: float
    rows: list  # (name, counts, tape_m, predicted_m)

    def __str__(self) -> str:
        worst = max(self.rows, key=lambda r: abs(r[3] - r[2]))
        return (f"encoder: {1e3 * self.metres_per_count:.4f} +/- {1e3 * self.sd:.4f} mm/count "
                f"({0.01 / self.metres_per_count:.2f} counts/cm) from {len(self.rows)} tape-measured pulses; "
                f"largest residual {100 * (worst[3] - worst[2]):+.2f} cm ({worst[0]})")


def encoder_scale(pairs: list[tuple[str, float, float]]) -> EncoderCalibration:
    """Least-squares metres per count through the origin from (name, |counts|, tape [m]).

    The tape is read to about +/- 1 mm whatever the distance, so every pulse counts with
    the same weight in metres; the longest pulses dominate the slope.
    """
    if len(pairs) < 1:
        raise RecordingError("no tape-measured pulse to calibrate the encoder")
    c = np.array([abs(p[1]) for p in pairs], dtype=float)
    m = np.array([p[2] for p in pairs], dtype=float)
    if not np.any(c > 0):
        raise RecordingError("the tape-measured pulses did not move the encoder")
    k = float(c @ m / (c @ c))
    res = m - k * c
    dof = max(len(c) - 1, 1)
    sd = float(math.sqrt(res @ res / dof / (c @ c)))
    return EncoderCalibration(k, sd, [(p[0], p[1], p[2], k * abs(p[1])) for p in pairs])


def calibrate_encoder(directory: str | Path) -> EncoderCalibration:
    """Encoder metres per count from the single-pulse files listed in the manifest with a
    tape reading (those present in the directory)."""
    directory = Path(directory)
    pairs = []
    for row in load_manifest(directory):
        tape = (row.get("tape_cm") or "").strip()
        if not tape or row.get("kind") != "pulse" or not (directory / row["file"]).exists():
            continue
        rec = load_recording(directory / row["file"])
        counts = rec.encoder[-1] - rec.encoder[0]
        pairs.append((row["file"], float(counts), float(tape) / 100.0))
    return encoder_scale(pairs)


def calibrate_directory(directory: str | Path, base: Params | None = None):
    """Sensor calibration of a data directory: (params with the sensors section set, notes).

    Uses the manifest's ``calibration`` files for the accelerometer and its tape-measured
    pulses for the encoder.
    """
    directory = Path(directory)
    base = base or Params()
    rows = load_manifest(directory)
    calib = [load_recording(directory / r["file"]) for r in rows if r.get("kind") == "calibration"]
    if not calib:
        raise RecordingError(f"{directory}: the manifest lists no calibration (hand-rotation) file")
    acc = calibrate_accelerometer(calib)
    enc = calibrate_encoder(directory)
    p = acc.apply(base).replace({"sensors.encoder_metres_per_count": enc.metres_per_count})
    return p, [str(acc), str(enc)]

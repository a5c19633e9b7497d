"""What a recording shows: :func:`kind_of` sorts it as 'calibration' (the rod turned
slowly by hand: the reading stays at 1 g while the angle covers more than 120 degrees),
'pulses' (sampling gaps), 'swing' (the rod moves, no pulse), 'rest', or 'x-only' (no z
axis), for the fit's starting point (:mod:`pendulum_twin.identify.guess`) and its file loop.
"""

from __future__ import annotations

import numpy as np

from ..data.recording import Recording
from ..physics.params import Params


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

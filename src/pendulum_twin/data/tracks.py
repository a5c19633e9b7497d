"""Recordings played back beside the live twin (``play --replay``): one small interface.

The viewer needs, from any recording, only the cart position and the pendulum angle
over time.  :class:`ReplayTrack` is that interface; :func:`load_replay` picks a reader
by the file's header:

* a twin CSV (``simulate --out`` or ``play --record``: columns ``t, x, theta, ...``) is
  read with :func:`pendulum_twin.sim.trajectory.read_csv`;
* a real-rig recording (the ESP32 stream ``xAccl,yAccl,zAccl,newPosition,time[,pcTime]``
  or the course software's ``time,theta,x_pivot``) through :func:`.recording.load_recording`:
  the cart from the encoder, the angle the accelerometer shows.

More readers can be added with :func:`register_reader` without touching the viewer.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..device.wire import STREAM_COLUMNS
from ..errors import RecordingError
from ..inputs import open_text, quote
from ..physics.param_files import preset
from ..physics.params import Params
from ..sim.trajectory import read_csv
from .recording import load_recording


@dataclass
class ReplayTrack:
    """Cart position and pendulum angle of a recording over time.

    Attributes
    ----------
    name : a label for the display (usually the file name)
    t : (n,) sample times [s], increasing, from 0 at the start of the recording
    x : (n,) cart position [m] (+x right, 0 at the track centre, MODEL.md)
    theta : (n,) pendulum angle [rad] (0 hanging, unwrapped)
    action : (n,) Lab action index at each sample (-1: none), or None if unknown
    kind : ``"twin"`` or ``"rig"``
    """

    name: str
    t: np.ndarray
    x: np.ndarray
    theta: np.ndarray
    action: np.ndarray | None = None
    kind: str = "twin"

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t, dtype=float)
        self.x = np.asarray(self.x, dtype=float)
        self.theta = np.asarray(self.theta, dtype=float)
        n = len(self.t)
        if n == 0 or self.x.shape != (n,) or self.theta.shape != (n,):
            raise RecordingError(f"{self.name}: replay needs equal, non-empty t, x, theta arrays "
                                 f"(got {self.t.shape}, {self.x.shape}, {self.theta.shape})")
        if np.any(np.diff(self.t) <= 0):
            k = int(np.flatnonzero(np.diff(self.t) <= 0)[0]) + 1
            raise RecordingError(f"{self.name}: time must increase; row {k} has t = {self.t[k]} s "
                                 f"after {self.t[k - 1]} s")

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    def at(self, t: float) -> tuple[float, float]:
        """(x [m], theta [rad]) at ``t`` [s] from the recording's start (held past its ends)."""
        tt = self.t[0] + t
        return float(np.interp(tt, self.t, self.x)), float(np.interp(tt, self.t, self.theta))

    def window(self, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Samples with ``t0 <= t < t1`` (times from the start): (t, x, theta)."""
        rel = self.t - self.t[0]
        i0, i1 = np.searchsorted(rel, [t0, t1])
        return rel[i0:i1], self.x[i0:i1], self.theta[i0:i1]


def from_trajectory(tr, name: str = "trajectory") -> ReplayTrack:
    """A :class:`~pendulum_twin.sim.trajectory.Trajectory` as a replay track."""
    return ReplayTrack(name, tr.t, tr.x, tr.theta, tr.action, "twin")


#: (does this header belong to me?, read(path, params) -> ReplayTrack), tried in order.
Reader = tuple[Callable[[list[str]], bool], Callable[[Path, Params | None], ReplayTrack]]
_READERS: list[Reader] = []

TWIN_COLUMNS = ("t", "x", "theta")
RIG_COURSE_COLUMNS = ("time", "theta", "x_pivot")


def register_reader(sniff: Callable[[list[str]], bool],
                    read: Callable[[Path, Params | None], ReplayTrack], first: bool = False) -> None:
    """Add a recording format: ``sniff(header_fields)`` says if it is yours."""
    _READERS.insert(0, (sniff, read)) if first else _READERS.append((sniff, read))


def _read_twin(path: Path, params: Params | None) -> ReplayTrack:
    tr = read_csv(path, params)
    return ReplayTrack(path.name, tr.t, tr.x, tr.theta, tr.action, "twin")


def _read_rig(path: Path, params: Params | None) -> ReplayTrack:
    """A real-rig recording through its reader: the cart from the encoder, the angle the
    accelerometer shows under the parameters' sensor calibration (``rig`` by default)."""
    rec = load_recording(path)
    params = params if params is not None else preset("rig")
    theta = rec.reading_angle(params)
    ok = np.isfinite(theta)
    if not ok.any():
        raise RecordingError(f"{path}: no sample with a usable accelerometer reading to replay")
    theta = np.unwrap(np.interp(rec.t, rec.t[ok], theta[ok]))  # masked samples bridged
    return ReplayTrack(path.name, rec.t, rec.cart_position(params), theta, None, "rig")


register_reader(lambda h: all(c in h for c in TWIN_COLUMNS) and "x_pivot" not in h, _read_twin)
register_reader(lambda h: all(c in h for c in STREAM_COLUMNS[:4])
                or all(c in h for c in RIG_COURSE_COLUMNS), _read_rig)


def load_replay(path: str | Path, params: Params | None = None) -> ReplayTrack:
    """Read any supported recording as a :class:`ReplayTrack` (the format from its header)."""
    path = Path(path)
    # a regular text file of at most 512 MiB (not a folder, a device, a pipe, UTF-16 or binary)
    try:
        with open_text(path, "a recording or a twin CSV", error=RecordingError) as fh:
            first = next((ln for ln in fh if not ln.startswith("#")), "")  # past a twin CSV's metadata
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read it as a CSV ({exc.strerror or exc})") from None
    header = [h.strip() for h in first.strip().split(",")]
    for sniff, read in _READERS:
        if sniff(header):
            return read(path, params)
    raise RecordingError(
        f"{path}: unknown recording format (header {quote(first.strip(), 80)}); expected a twin CSV "
        f"with columns {','.join(TWIN_COLUMNS)},... or a rig recording with {','.join(STREAM_COLUMNS)}")

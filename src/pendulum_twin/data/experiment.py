"""A recording prepared for simulation: time grid, pulse commands, initial-state unknowns.

An :class:`Experiment` turns a cleaned :class:`~pendulum_twin.data.recording.Recording` into
what the compiled core needs: a start sample ``k0``, a 2 ms grid from ``t[k0]`` to the
last sample used, one command per step (the recovered pulses: full drive, then brake as
the firmware), and the grid index of every sample.  It also says which parts of the
initial state are unknown ("local" parameters of the fit and of replay):

* a recording that starts at rest (the rod still, the cart still): the rod's true angle
  ``theta0`` and the sensor's zero offset ``zero`` [rad] (they differ: the pivot's dry
  friction holds the rod slightly off vertical);
* a recording that starts with a release by hand (the rod moves before any pulse): the
  simulation starts two samples before the motion with ``theta0``, ``theta_dot0`` and
  ``zero`` unknown.

:func:`predict` runs N parameter sets / initial states of one experiment in one parallel
compiled call and returns the predicted readings at the samples.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..device.plant import rollouts
from ..errors import RecordingError
from ..physics import layout, sensors
from ..physics.conventions import wrap_angle
from ..physics.layout import N_STATE
from ..physics.params import Params
from ..physics.sensors import angle_from_counts
from . import segments as segments_mod
from .pulses import pulse_schedule
from .recording import Recording

#: Physics step of the fits and of replay [s]: RK4 at 2 ms is far inside the 1 Hz swing's
#: accuracy needs, dry-friction stops are located inside the step by the core, and a
#: pulse keeps its length exactly (its start moves by at most 1 ms).
DT = 2e-3
#: Motion threshold [rad] that marks a release by hand.
MOVE_THRESHOLD = 0.05
#: A release by hand is simulated from the first sample this far [rad] from the start.
START_ANGLE = 0.3


@dataclass
class Experiment:
    rec: Recording
    k0: int                 # first sample simulated
    k1: int                 # one past the last sample used
    u: np.ndarray           # (n_steps,) commands [V]
    grid: np.ndarray        # (k1 - k0,) grid index of each sample used
    theta_meas: np.ndarray  # (k1 - k0,) atan2 of the calibrated axes [rad] (nan: masked)
    enc_meas: np.ndarray    # (k1 - k0,) encoder counts
    x0: float               # cart position at k0 [m] (from the encoder)
    local_names: tuple
    local_init: np.ndarray
    enc0: float             # encoder count at k0
    dt: float = DT          # physics step [s]
    x_dot0: float = 0.0     # cart velocity at k0 [m/s] (from the encoder)
    kind: str = ""          # the segment's kind (swing, pulses), "" for a whole recording

    @property
    def n_steps(self) -> int:
        return len(self.u)

    @property
    def t(self) -> np.ndarray:
        return self.rec.t[self.k0:self.k1]

    @property
    def name(self) -> str:
        if not self.kind:
            return self.rec.name
        return f"{self.rec.name}[{self.kind} {self.rec.t[self.k0]:.1f}-{self.rec.t[self.k1 - 1]:.1f} s]"

    def initial_state(self, local: np.ndarray) -> tuple[np.ndarray, float]:
        """(s0 (N_STATE,), sensor zero [rad]) for the local parameters."""
        values = dict(zip(self.local_names, local))
        s0 = np.zeros(N_STATE)
        s0[layout.S_X] = self.x0
        s0[layout.S_XD] = self.x_dot0
        s0[layout.S_TH] = values["theta0"]
        s0[layout.S_THD] = values.get("theta_dot0", 0.0)
        return s0, values["zero"]


def prepare(rec: Recording, params: Params, max_after_last_pulse: float = 5.0, dt: float = DT) -> Experiment:
    """Set up the simulation of one recording (see the module docstring)."""
    if not rec.has_z or rec.clock != "board":
        raise RecordingError(f"{rec.path}: the {rec.format} format (no z axis, PC time stamps) cannot be "
                             "replayed or fitted; use the ESP32 stream")
    theta = angle_from_counts(rec.ax, rec.az, params)
    valid = np.isfinite(theta)
    if np.count_nonzero(valid) < 10:
        raise RecordingError(f"{rec.path}: fewer than 10 valid accelerometer samples")
    first = np.flatnonzero(valid)[:5]
    ref = float(np.median(theta[first]))
    moved = np.flatnonzero(valid & (np.abs(wrap_angle(theta - ref)) > MOVE_THRESHOLD))
    first_pulse = rec.pulses[0].index if rec.pulses else len(rec)
    if moved.size and moved[0] < first_pulse:
        # released by hand: start once the motion is well under way (away from the
        # release, where the fall time hangs on micro-radians near upright), angle and
        # rate unknown, started from the measured angle and its central difference
        away = np.flatnonzero(valid & (np.abs(wrap_angle(theta - ref)) > START_ANGLE))
        away = away[(away > 0) & (away < len(rec) - 1)]
        k0 = int(away[0]) if away.size else max(int(moved[0]) - 2, 0)
        th0 = float(theta[k0])
        win = np.arange(max(k0 - 3, 0), min(k0 + 4, len(rec)))
        win = win[valid[win]]
        if len(win) >= 3:
            # slope of a quadratic through the unwrapped angles around k0
            tw = rec.t[win] - rec.t[k0]
            aw = th0 + wrap_angle(theta[win] - th0)
            thd0 = float(np.polyfit(tw, aw, 2)[1])
        else:
            thd0 = 0.0
        names, init = ("theta0", "theta_dot0", "zero"), np.array([th0, thd0, 0.0])
    else:
        # at rest until the first pulse: nothing to simulate before the last 0.3 s of it
        k0 = max(first_pulse - 12, 0) if rec.pulses else 0
        names, init = ("theta0", "zero"), np.array([ref, 0.0])
    k1 = len(rec)
    if rec.pulses:
        t_end = rec.pulses[-1].end + max_after_last_pulse
        k1 = min(k1, int(np.searchsorted(rec.t, t_end)) + 1)
    t0 = rec.t[k0]
    ts = rec.t[k0:k1] - t0
    n_steps = int(math.ceil(ts[-1] / dt)) + 1
    sched = pulse_schedule(rec)
    u = sched.commands(n_steps, dt, t0=t0)
    grid = np.minimum(np.round(ts / dt).astype(np.int64), n_steps)
    mpc = params.sensors.encoder_metres_per_count
    enc0 = float(rec.encoder[k0])
    return Experiment(rec, k0, k1, np.ascontiguousarray(u), grid, theta[k0:k1], rec.encoder[k0:k1].astype(float),
                      -enc0 * mpc, names, init, enc0, dt)


#: Samples of a log without the z axis are compared up to this angle [rad] (80 degrees).
X_ONLY_LIMIT = math.radians(80)
#: Releases from a hold this close to upright [rad] are simulated from the first sample
#: START_ANGLE away (the fall time from near upright hangs on micro-radians).
NEAR_UPRIGHT = segments_mod.NEAR_UPRIGHT


def compared_angle(rec: Recording, params: Params) -> np.ndarray:
    """(n,) the measured angle the twin is compared with [rad], the one definition of the
    fit, the replay's score and its pred.csv: the reading angle (:meth:`Recording.
    reading_angle`), nan where masked and, in a log without the z axis, beyond
    :data:`X_ONLY_LIMIT` (the arcsine of the x axis cannot tell theta from pi - theta,
    and its slope vanishes at 90 degrees)."""
    theta = rec.reading_angle(params)
    if not rec.has_z:
        theta = np.where(np.abs(theta) <= X_ONLY_LIMIT, theta, np.nan)
    return theta


def prepare_all(rec: Recording, params: Params, dt: float = DT, settle_after: float = 5.0) -> list[Experiment]:
    """One :class:`Experiment` per simulated segment of the recording (free swings and
    pulse clusters; :func:`pendulum_twin.data.segments.segment`), each from its own
    initial state: a release from a hold at the first sample after the release, in the
    state of a fall from rest at the hold's angle since the release instant
    (:func:`pendulum_twin.data.segments.release`; angle and rate then refined as local
    unknowns), a swing caught moving or a pulse cluster at the smoothed angle and rate
    there, the cart's position and velocity from the encoder.

    Raises RecordingError when no segment is simulated (the reason in the message, with
    the segments found).
    """
    from ..physics.param_checks import check_swing
    check_swing(params, "a recording's segments (their swing periods)")
    sig = segments_mod.signals(rec, params)
    segs = segments_mod.segment(rec, params, settle_after=settle_after)
    theta = compared_angle(rec, params)
    mpc = params.sensors.encoder_metres_per_count
    sched = pulse_schedule(rec)
    out = []
    for seg in segs:
        if seg.kind not in ("swing", "pulses") or seg.i1 - seg.i0 < 10:
            continue
        k0, k1 = seg.i0, seg.i1
        th0, thd0 = float(sig.r[k0]), float(sig.rate[k0])
        if seg.start == "hold":
            k0 += 1  # the first sample after the release
            if math.isfinite(seg.release):
                # released at rest from the hold at the instant the fall's first samples
                # show (segments.release): the fall's state at this sample
                th, thd = segments_mod.fall(seg.held - sig.rest_angle, seg.fall_w2, [rec.t[k0] - seg.release])
                th0, thd0 = float(th[0]) + sig.rest_angle, float(thd[0])
            else:
                # near upright (the fall time hangs on micro-radians): from the first sample
                # START_ANGLE away, at the smoothed angle and rate there
                th0 = float(sig.r[k0])
                away = np.flatnonzero(np.abs(wrap_angle(sig.r[k0:k1] - th0)) > START_ANGLE)
                if away.size:
                    k0 = k0 + int(away[0])
                th0, thd0 = float(sig.r[k0]), float(sig.rate[k0])
        if seg.kind == "pulses" and sig.still[k0]:
            names, init = ("theta0", "zero"), np.array([th0, 0.0])
        else:
            names, init = ("theta0", "theta_dot0", "zero"), np.array([th0, thd0, 0.0])
        t0 = rec.t[k0]
        ts = rec.t[k0:k1] - t0
        n_steps = int(math.ceil(ts[-1] / dt)) + 1
        u = sched.commands(n_steps, dt, t0=t0)
        grid = np.minimum(np.round(ts / dt).astype(np.int64), n_steps)
        enc0 = float(rec.encoder[k0])
        xd0 = 0.0
        if 0 < k0 < len(rec) - 1 and not sig.still[k0]:
            xd0 = -float(rec.encoder[k0 + 1] - rec.encoder[k0 - 1]) / float(rec.t[k0 + 1] - rec.t[k0 - 1]) * mpc
        out.append(Experiment(rec, k0, k1, np.ascontiguousarray(u), grid, theta[k0:k1],
                              rec.encoder[k0:k1].astype(float), -enc0 * mpc, names, init, enc0, dt,
                              x_dot0=xd0, kind=seg.kind))
    if not out:
        raise RecordingError(f"{rec.path}: nothing to simulate: no free swing and no pulse in it\n"
                             + segments_mod.summary(rec, segs))
    return out


#: The cart's dry friction [N] the twin holds a cart with that the recording shows still
#: (:func:`cart_held`): no rod's reaction comes near it, so the cart sticks.
HELD_FRICTION = 1.0e6


def cart_held(exp: Experiment) -> bool:
    """Whether the recording shows the cart still over the whole experiment: no pulse
    drives it (one command throughout) and the encoder never moves.  The twin then holds
    the cart (its dry friction :data:`HELD_FRICTION`, :func:`held_rows`), a measured
    boundary condition like the initial state: a rod's swing fitted or replayed with a
    parameter set whose cart would roll under the rod (the lab1 preset's cart has no dry
    friction) is still the swing on the cart the recording shows.  A cart the parameters
    hold anyway (the rig's) runs the same equations either way (the stuck mode)."""
    return bool(exp.n_steps and np.all(exp.u == exp.u[0]) and np.ptp(exp.enc_meas) == 0)


def held_rows(exp: Experiment, P: np.ndarray) -> np.ndarray:
    """The packed parameter rows ``P`` (n, N_PARAMS) of an experiment's rigs, the cart's
    dry friction set to :data:`HELD_FRICTION` where :func:`cart_held` (in place)."""
    if cart_held(exp):
        P[:, layout.P_FC] = HELD_FRICTION
    return P


def predict(exp: Experiment, params_list: list[Params], s0: np.ndarray):
    """Predicted readings of N rigs at the experiment's samples.

    params_list : N Params; s0 : (N, N_STATE) initial states.
    Returns (theta_reading (N, n), encoder (N, n), states (N, n, N_STATE)): the angle the
    accelerometer would show (atan2 of the simulated, clipped counts, calibrated like the
    measured ones), the continuous encoder count, the simulated states at the samples.
    Rigs that turned non-finite get nan rows; a cart the recording shows still is held
    (:func:`cart_held`).
    """
    n_rigs = len(params_list)
    P = held_rows(exp, np.stack([p.to_array() for p in params_list]))
    S = np.asarray(s0, dtype=np.float64).reshape(n_rigs, N_STATE)
    out, status = rollouts(P, S, np.broadcast_to(exp.u, (n_rigs, exp.n_steps)), exp.dt)
    g = exp.grid
    # the accelerometer's reading is older than its time stamp by sensors.accel_delay
    # (the same for every rig of the batch: it is a sensor constant, not fitted here)
    ga = sensors.delayed_rows(exp.t - exp.t[0], params_list[0].sensors.accel_delay, exp.dt, exp.n_steps)
    states = out[:, g, :]
    u_s = np.ascontiguousarray(exp.u[np.minimum(ga, exp.n_steps - 1)])
    theta_r = np.full((n_rigs, len(g)), np.nan)
    enc = np.full((n_rigs, len(g)), np.nan)
    for n in range(n_rigs):
        st = np.ascontiguousarray(out[n, ga, :])
        if status[n] >= 0 and not np.all(np.isfinite(st)):
            continue
        sensors.angles_along(st, u_s, P[n], sensors.sensor_array(params_list[n]), theta_r[n], not exp.rec.has_z)
        enc[n] = -states[n, :, layout.S_X] / params_list[n].sensors.encoder_metres_per_count
    return theta_r, enc, states


def head(exp: Experiment, seconds: float) -> Experiment:
    """The first ``seconds`` of an experiment (samples and commands), for staged fits."""
    k = int(np.searchsorted(exp.t, exp.t[0] + seconds))
    if k >= len(exp.grid):
        return exp
    k = max(k, 2)
    n_steps = int(exp.grid[k - 1]) + 1
    return dataclasses.replace(exp, k1=exp.k0 + k, grid=exp.grid[:k], theta_meas=exp.theta_meas[:k],
                               enc_meas=exp.enc_meas[:k], u=np.ascontiguousarray(exp.u[:n_steps]))

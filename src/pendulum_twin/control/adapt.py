"""What a pulse controller learns of the rig it drives, from its own pulses.

A team's rig is not the twin: its drive can be 0.3-3x the preset's, its cart's dry
friction and its accelerometer's offset differ.  :class:`RigLearner` learns, while the
loop runs,

* the drive's gain per direction, ``g-`` and ``g+``: the pulse drives the motor with
  ``g`` times the full voltage (``drive.supply_voltage`` scaled; the brake, back-EMF
  through the bridge, is the twin's);
* the cart's dry friction as a factor ``f`` on ``cart.dry``;

by an extended Kalman filter on these three numbers whose measurement is a pulse's
travel: from the sample before the pulse ran to the first sample ``window`` [s] after its
end, the encoder's displacement against the twin's prediction from the tracker's
estimate there under the commands that ran (the pulse where the tracker placed it, and
any that followed within the window), through the compiled core.  The prediction's
slope in each parameter comes from the same batch (one rig per perturbed parameter).
A travel runs from a cart at rest (its encoder still for :data:`STILL_SAMPLES`: its dry
friction holds it, so its velocity is 0; the tracker's estimate of a moving cart's
velocity errs with the drive it predicts with, and a travel started there comes out
biased) to ``window`` after the pulse's end, through whatever else ran meanwhile: the
first pulse of a swing-up, a balance's from a cart at rest, every one of the
identification's.  A travel counts only with a rod swinging slowly enough that its
pull on the cart (m l theta_dot^2) is under a quarter of the cart's dry friction.  A travel still
more than :data:`GATE` standard deviations off after the update is an outlier and is
dropped.  The measurement's variance is the encoder's
quantisation at both ends and a model error of ``model_error`` of the travel (the twin is
never the rig).

It also takes the accelerometer's x offset and noise from the rod hanging at rest before
the first pulse (the reading's zero, and how much a reading is worth:
:meth:`RigLearner.rest_offset`), and reads the link latency the
tracker measures.  :meth:`RigLearner.report` says what was learned, with its 1-sigma;
:meth:`RigLearner.learned_params` is the twin with it (the gains' geometric mean on the
supply: a parameter file has one drive), for ``--save-params``.

A learned value far outside what any rig of the course has (:data:`PLAUSIBLE`) is a
:class:`~pendulum_twin.errors.ControllerError`: the loop stops rather than drive a rig it
no longer understands (a disconnected motor reads as a drive near 0).
"""

from __future__ import annotations

import datetime
import math

import numpy as np

from .._version import __version__
from ..device.plant import rollouts
from ..errors import ControllerError
from ..physics.layout import N_STATE, P_FC, P_VS, S_THD, S_X, S_XD
from ..physics.params import Params, Provenance

#: Physics step of the learner's predictions [s] (pulses are whole ms).
STEP = 1e-3
#: The learned values a rig of the course can have: (g-, g+, f) in these ranges.
PLAUSIBLE = ((0.15, 5.0), (0.15, 5.0), (0.0, 8.0))
#: A travel is measured from a cart whose encoder has not moved for this many samples
#: (one: slower than a count in 25 ms, 0.05 m/s, the cart's dry friction, 8 m/s^2 on
#: ``rig``, stops it within a few ms).
STILL_SAMPLES = 1
#: This many travels in a row within 2 encoder counts: the drive does not reach the cart.
UNMOVED_PULSES = 4
#: A travel whose innovation, after the update, is beyond this many of its standard
#: deviations is an outlier and is not learnt from.
GATE = 4.0
#: Gauss-Newton iterations of each update.
IEKF_ITERATIONS = 3
#: The prior correlation of the two directions' gains (one motor, one supply; a bridge
#: or a strap may still favour a direction by some per cent).
GAIN_CORRELATION = 0.5
#: How many sigma of the learned drive a guard allows for (:meth:`RigLearner.cautious`).
CAUTION = 2.0
NAMES = ("drive gain -x", "drive gain +x", "cart dry friction factor")


class RigLearner:
    """An EKF on (g-, g+, f) from the pulses' travel.

    Parameters
    ----------
    params : the twin's parameters (what the gains and the factor multiply).
    prior_sd : 1-sigma of the start (1, 1, 1) of (g-, g+, f): wide, the drives of the
        course differ by factors, not per cents.
    window : how long after a pulse's end its travel is measured [s] (most of the
        braking's coast: its time constant is about 0.1 s).
    model_error : the twin's relative error on a pulse's travel, as a fraction.
    drift : the parameters' random walk per pulse (1-sigma): a rig warms up, a strap
        slips; without it the filter would stop listening.

    Attributes
    ----------
    theta : (3,) the estimate (g-, g+, f).  P : (3, 3) its covariance.
    pulses : the pulses in the travels taken.  travels : how many.  accel_x_offset :
        counts, or None.
    """

    def __init__(self, params: Params, prior_sd=(0.5, 0.5, 0.3), window: float = 0.1,
                 model_error: float = 0.05, drift: float = 0.005):
        self.params = params
        self.prior_sd = np.asarray(prior_sd, dtype=float)
        self.window, self.model_error, self.drift = window, model_error, drift
        self._count = params.sensors.encoder_metres_per_count
        self._base = params.to_array()
        # the rod's pull on the cart (m l theta_dot^2) at most a quarter of its dry friction
        m_l = params.pendulum.mass * params.pendulum.length
        self._thd_calm = math.sqrt(0.25 * params.cart.dry / m_l) if m_l > 0 else math.inf
        self.reset()

    def reset(self) -> None:
        self.theta = np.ones(3)
        self.P = np.diag(self.prior_sd ** 2)
        # the two directions' gains are one motor on one supply: what one direction's
        # pulses show of the drive holds mostly for the other (a 3x rig is 3x both ways)
        self.P[0, 1] = self.P[1, 0] = GAIN_CORRELATION * self.prior_sd[0] * self.prior_sd[1]
        self.pulses = 0
        self.travels = 0
        self.accel_x_offset: float | None = None
        self.accel_noise: float | None = None
        self._open: dict | None = None  # the travel being measured: its start row, its end time
        self._log: list[tuple] = []  # (t [s], x [m], u since the previous sample (n,), state (4,), sd_xd)
        self._cache: dict = {}
        self._still = 0  # samples the encoder has not moved
        self._unmoved = 0  # travels in a row within 2 counts

    # -- the parameters ---------------------------------------------------------------
    def params_for(self, theta=None) -> dict[int, Params]:
        """The twin with the learned values: {-1: for pulses towards -x, +1: towards +x,
        0: with no pulse} (the three differ only in the supply)."""
        g_minus, g_plus, f = self.theta if theta is None else theta
        base = self.params
        dry = base.cart.dry * max(f, 0.0)
        v = base.drive.supply_voltage
        return {s: base.replace({"drive.supply_voltage": v * max(g, 1e-3), "cart.dry": dry})
                for s, g in ((-1, g_minus), (1, g_plus), (0, 1.0))}

    def arrays_for(self, theta=None) -> dict[int, np.ndarray]:
        """:meth:`params_for` as packed parameter arrays: the twin's with the supply and the
        cart's friction entries scaled (what ``to_array`` of :meth:`params_for` gives,
        without building three Params a prediction; the current theta's cached)."""
        key = tuple(self.theta if theta is None else theta)
        if key in self._cache:
            return self._cache[key]
        g_minus, g_plus, f = key
        out = {}
        for sign, g in ((-1, g_minus), (1, g_plus), (0, 1.0)):
            p = self._base.copy()
            p[P_VS] *= max(g, 1e-3)
            p[P_FC] *= max(f, 0.0)
            out[sign] = p
        if theta is None or key == tuple(self.theta):
            self._cache = {key: out}
        return out

    def learned_params(self, source: str = "learned by the pulse controller") -> Params:
        """The twin with what was learned, for a parameter file: the two gains' geometric
        mean on ``drive.supply_voltage``, ``cart.dry`` scaled, the accelerometer's x
        offset if it was read; its ``meta`` says so (``source``, today, the version, the
        learned names with their 1-sigma, the two gains in the source text)."""
        g = math.sqrt(max(self.theta[0], 1e-6) * max(self.theta[1], 1e-6))
        values = {"drive.supply_voltage": self.params.drive.supply_voltage * g,
                  "cart.dry": self.params.cart.dry * max(self.theta[2], 0.0)}
        if self.accel_x_offset is not None:
            values["sensors.accel_x_offset"] = self.accel_x_offset
        sd = self.sd
        sigma = {"drive.supply_voltage": self.params.drive.supply_voltage * g * 0.5 * math.hypot(
                     sd[0] / max(self.theta[0], 1e-6), sd[1] / max(self.theta[1], 1e-6)),
                 "cart.dry": self.params.cart.dry * sd[2]}
        meta = Provenance(source=f"{source}; {self.summary()}", date=datetime.date.today().isoformat(),
                          package_version=__version__, fitted=tuple(values), sigma=sigma)
        return self.params.replace(values).with_meta(meta)

    # -- the measurements -----------------------------------------------------------------
    def rest_offset(self, ax: np.ndarray) -> float | None:
        """The accelerometer's x offset [counts] from readings ``ax`` (n,) of a rod hanging
        at rest (the tangential axis reads only its offset there, and its noise), and its
        noise (:attr:`accel_noise`, counts rms); None when they do not look like rest: a
        spread over 4x the sensor's calibrated noise that is not white (a swing's readings
        follow each other: their lag-1 correlation is near 1, a noisier sensor's near 0)."""
        ax = np.asarray(ax, dtype=float)
        ax = ax[np.isfinite(ax)]
        if ax.size < 5:
            return None
        d = ax - ax.mean()
        spread = float(np.std(ax))
        white = spread == 0 or float(d[1:] @ d[:-1]) / float(d @ d) < 0.5
        if spread > 4 * max(self.params.sensors.accel_noise, 1.0) and not white:
            return None
        self.accel_x_offset = float(np.median(ax))
        self.accel_noise = spread
        return self.accel_x_offset

    def sample(self, t: float, x: float, u: np.ndarray, state: np.ndarray, ran: int) -> None:
        """One of the tracker's samples: time t [s], the encoder's x [m], the commands u
        (n,) [V, 1 ms each] the tracker predicted through since the previous sample, its
        estimate ``state`` (4,); ``ran`` the pulse [signed ms] that ended at this sample
        (0: none)."""
        if not (math.isfinite(x)):
            return
        if self._log and abs(x - self._log[-1][1]) < 0.5 * self._count and not np.any(np.isinf(u)):
            self._still += 1
        else:
            self._still = 0
        self._log.append((t, x, np.asarray(u, dtype=float), np.array(state[:4], dtype=float), self._still))
        w = self._open
        if w is not None and t >= w["end_t"] - 1e-9:
            self._open = None  # (a pulse that began meanwhile is in the prediction as far as it ran)
            self._update(self._log[w["start"]:])
        if ran and self._open is None and len(self._log) >= 2 and self._log[-2][4] >= STILL_SAMPLES:
            # from the cart at rest before the pulse (its dry friction held it: its velocity
            # is 0, which the tracker's estimate, 0.1-0.2 m/s uncertain, cannot say; started
            # from that estimate, a travel comes out biased by the drive the tracker
            # predicts with) to ``window`` after its end
            self._open = {"start": len(self._log) - 2, "end_t": t + self.window}
        keep = self._open["start"] if self._open else len(self._log) - 1
        if keep > 0:
            del self._log[:keep]
            if self._open:
                self._open["start"] -= keep

    def _update(self, rows) -> None:
        t0, x0, _, s0, _ = rows[0]
        x1 = rows[-1][1]
        u = np.concatenate([r[2] for r in rows[1:]])
        if u.size == 0 or not np.any(np.isinf(u)):
            return
        travel = x1 - x0
        on = np.isinf(u)
        n_pulses = int(np.count_nonzero(on[1:] & ~on[:-1]) + on[0])
        one_way = np.all(u[on] > 0) or np.all(u[on] < 0)
        self._unmoved = self._unmoved + 1 if one_way and abs(travel) < 2 * self._count else 0
        if self._unmoved >= UNMOVED_PULSES:
            raise ControllerError(
                f"the cart did not move in {self._unmoved} pulses in a row (encoder within 2 counts): the "
                "motor is not driving it (its supply off, the strap off, the encoder unplugged); the loop stopped")
        if abs(s0[S_THD]) > self._thd_calm:
            return  # the rod's swing pulls on the cart more than the prediction can say
        start = np.zeros(N_STATE)
        start[:4] = s0
        start[S_X] = x0
        r = 2 * self._count ** 2 / 12 + (self.model_error * travel) ** 2
        start[S_XD] = 0.0  # at rest: its dry friction holds it
        prior, P = self.theta.copy(), self.P + np.diag(np.full(3, self.drift ** 2))
        theta = prior.copy()
        eps = np.array([0.01, 0.01, 0.05])
        for _ in range(IEKF_ITERATIONS):
            # the iterated EKF (Gauss-Newton on prior + one travel): the travel is far from
            # linear in the friction near where the drive just overcomes it
            ends = self._travels([theta] + [theta + np.eye(3)[j] * eps[j] for j in range(3)], start, u)
            H = (ends[1:] - ends[0]) / eps
            S = H @ P @ H + r
            K = P @ H / S
            step = prior + K * (travel - ends[0] - H @ (prior - theta)) - theta
            # no more than a factor 1.5 an iteration: a rig is not learnt from one travel
            theta = np.clip(theta + step, theta / 1.5, theta * 1.5 + 1e-3)
        if (travel - ends[0]) ** 2 > GATE ** 2 * S:
            return  # an outlier (a hand on the cart, a stop, a bad start estimate): not learnt from
        self.theta = theta
        self.P = P - np.outer(K, H @ P)
        self.P = 0.5 * (self.P + self.P.T)
        self.pulses += n_pulses
        self.travels += 1
        self._cache = {}
        self.check()

    def _travels(self, thetas, start: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The twin's x displacement [m] (K,) from ``start`` (N_STATE,) under u (n,) for
        each of ``thetas`` (K of (g-, g+, f)), each pulse with its direction's parameters
        (the brake between is the same in all): one compiled batch a run of equal commands."""
        rows = [self.arrays_for(th) for th in thetas]
        k = len(rows)
        s = np.tile(start, (k, 1))
        edges = np.flatnonzero(u[1:] != u[:-1]) + 1  # (not np.diff: inf - inf)
        for seg in np.split(u, edges):
            sign = int(np.sign(seg[0])) if np.isinf(seg[0]) else 0
            p = np.stack([r[sign] for r in rows])
            traj = np.empty((k, seg.size + 1, N_STATE))
            rollouts(p, s, np.tile(seg, (k, 1)), STEP, out=traj, num_threads=1)
            s = traj[:, -1].copy()
        return s[:, S_X] - start[S_X]

    def cautious(self, k: float = CAUTION) -> tuple[float, float, float]:
        """(g-, g+, f) at their far bounds: each gain ``k`` sigma up, the friction ``k``
        sigma down (not below 0): the drive that carries the cart furthest that the
        pulses so far do not rule out."""
        sd = self.sd
        return (self.theta[0] + k * sd[0], self.theta[1] + k * sd[1], max(self.theta[2] - k * sd[2], 0.0))

    @property
    def measuring(self) -> bool:
        """Whether a pulse's travel is being measured (the cart not yet ``window`` past its end)."""
        return self._open is not None

    def uncertain(self, k: float = CAUTION, tolerance: float = 0.3) -> bool:
        """Whether a gain's ``k``-sigma bound is more than ``tolerance`` of it away (at the
        start, before a pulse in each direction has been measured)."""
        return bool(np.any(k * self.sd[:2] > tolerance * np.maximum(self.theta[:2], 1e-3)))

    # -- the checks and the report ---------------------------------------------------------
    def check(self) -> None:
        """A ControllerError when a learned value is beyond :data:`PLAUSIBLE`."""
        for name, v, (lo, hi) in zip(NAMES, self.theta, PLAUSIBLE):
            if not lo <= v <= hi:
                raise ControllerError(
                    f"the rig's {name} learned from {self.pulses} pulses is {v:.3g} (expected "
                    f"{lo:g} to {hi:g} of the twin's): the motor, its supply or the encoder is "
                    "not what the pulses expect (disconnected, stalled, or the wrong --params); "
                    "the loop stopped")

    @property
    def sd(self) -> np.ndarray:
        """1-sigma (3,) of (g-, g+, f)."""
        return np.sqrt(np.clip(np.diag(self.P), 0.0, None))

    def report(self) -> dict:
        """What was learned: {name: (value, 1-sigma)}, the pulses taken, the x offset."""
        out = {name: (float(v), float(s)) for name, v, s in zip(NAMES, self.theta, self.sd)}
        out["pulses"], out["travels"] = self.pulses, self.travels
        if self.accel_x_offset is not None:
            out["accel x offset [counts]"] = self.accel_x_offset
        if self.accel_noise is not None:
            out["accel noise [counts rms]"] = self.accel_noise
        return out

    def summary(self) -> str:
        """One line of :meth:`report`."""
        g_m, g_p, f = self.theta
        sd_m, sd_p, sd_f = self.sd
        line = (f"learned from {self.pulses} pulses ({self.travels} travels): drive gain -x {g_m:.3f} +/- {sd_m:.3f}, "
                f"+x {g_p:.3f} +/- {sd_p:.3f}; cart dry friction x{f:.2f} +/- {sd_f:.2f}")
        if self.accel_x_offset is not None:
            line += f"; accelerometer x offset {self.accel_x_offset:.1f} counts"
        if self.accel_noise is not None:
            line += f", noise {self.accel_noise:.1f} counts rms"
        return line


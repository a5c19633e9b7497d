"""The rig's state from its readings and its own pulses: what a pulse controller acts on.

:class:`PulseTracker` runs the calibration's online extended Kalman filter
(:class:`~pendulum_twin.estimate.kalman.OnlineEKF`, the same compiled prediction and
update as ``live --track`` and the batch smoother) on a stream of
:class:`~pendulum_twin.device.commands.Observation`: between two samples it predicts
through the command the rig ran (brake, or the pulse it was sent), then corrects with the
encoder's position and the accelerometer's angle (through the measurement model, which
knows the cart's and rod's accelerations; a row of I2C garbage corrects with the encoder
alone).

Where the pulse ran: both firmwares drive a pulse to its end and sample at once, so a
pulse ends at the sample that follows it; that sample comes later than the sampling
period would bring it.  A pulse that was asked for is placed, ending at the first sample
whose gap can hold it (not a gap of whole periods that ends before the usual delay
would have the pulse end: garbled lines lost); one that shows in no gap within
``expiry`` is taken as lost (and placed after all in the next gap that nothing else
explains: a slow link).

How much a reading counts: the sensor's noise where the cart is still, and the twin's
error in the cart's acceleration where it drives or brakes (``drive_error``,
``brake_error``), whose tilt the reading carries; likewise a pulse's effect on the state
is uncertain by ``drive_error``.
A cart held by its dry friction stands still: its velocity is taken as exactly 0, so
the encoder's quantised count does not read as a cart still sliding.

:func:`predict_pulses` rolls the twin forward from a state under candidate pulses (the
compiled engine, one rig per candidate): the look-ahead of the controller and of the
end-stop guard.
"""

from __future__ import annotations

import math

import numpy as np

from ..device.clock import SAMPLE_PERIOD
from ..device.commands import Observation, pulse_value
from ..device.plant import rollouts
from ..estimate.kalman import FD_EPS, OnlineEKF, encoder_update, likeliest_cart_mode, reading_update
from ..physics import dynamics, sensors
from ..physics.conventions import wrap_scalar
from ..physics.layout import N_STATE, S_I, S_TH, S_THD, S_X, S_XD
from ..physics.params import Params
from .base import Actuation

#: Physics step of the look-ahead and of the filter's prediction [s]: pulses are whole ms.
STEP = 1e-3
#: A sample this much later than the period brings it holds a pulse [s] ...
GAP_SLACK = 0.004


class PulseTracker:
    """The EKF on a pulse-driven rig's observations.

    Parameters
    ----------
    params : the twin's parameters (``motor.inductance`` 0, as the fit's).
    sample_period : the firmware's sampling period [s].
    expiry : a pulse asked for and seen in no gap this long after [s] is dropped.
    actuation : the firmware's (its command-reading delay: see ``latencies``).
    sigma_theta : the accelerometer's angle noise [rad] at rest (default its calibrated
        noise and the rounding to whole counts, ``sensors.accel_noise`` over
        ``accel_counts_per_g``: 0.003 rad on ``rig``, as the rig's own recordings at rest
        show).
    drive_error : the twin's relative error in the drive's force on this rig (its supply,
        its motor constant): a reading under the drive counts with this share of the tilt
        the drive gives it, and each pulse's effect on the state is that uncertain (a
        rig 10 % off moves 10 % more or less, its cart and rod together, so the
        encoder's count after a pulse corrects the rod too).
    brake_error : the same for the rest of the cart's acceleration (the shorted motor's
        brake, dry friction), which depends on fewer of the rig's parameters (a braking
        cart tilts the reading by some 0.8 rad; a rig 5 % off the twin reads within 1-2 %
        of that at its true state: ``python benchmarks/pulse_controller_choices.py``; but
        the course's rigs are 10 % off in the motor constant, the cart's friction and
        the rod, and the brake's deceleration with them: at 0.02 the swing-up + balance
        held 48 % of 40 such rigs, at 0.05 70 %, the reading after a pulse then trusted
        less than the prediction through it; issue 23).
    accel_noise_cart, accel_noise_rod : white acceleration noise on the cart [m/s^2/sqrt(Hz)]
        and the rod [rad/s^2/sqrt(Hz)] besides (:class:`~..estimate.kalman.OnlineEKF`).
        The rod's: a pivot vibration of twice its dry friction (0.0033 N m rms on ``rig``,
        band-limited at 3 Hz: the benchmarks') is 0.3 rad/s^2/sqrt(Hz) at low frequency,
        and a rig off the twin adds its rod's model error.  The cart's pulses are
        ``drive_error``'s, a cart held by friction has no velocity (exactly: see
        :meth:`observe`); the recordings' 2 would have the filter read a cart sliding
        at 0.3 m/s within a sample, and the model's friction kick the rod stopping it.

    Attributes
    ----------
    x : (4,) the estimate [x, x_dot, theta, theta_dot] [m, m/s, rad, rad/s] at :attr:`t`
        (None before the first observation).  t : its time [s].
    innovation : (x [m], angle [rad]) reading minus forecast at the last sample.
    forecast_travel : the cart's travel [m] the forecast of the last sample predicted
        from the one before.
    lost : pulses asked for that never showed.
    latencies : for each pulse that ran, the time [s] from the sample that asked for it
        to its start, less the firmware's reading of the command
        (:meth:`~.base.Actuation.reading_delay`): the link's latency, measured (for millis
        rounded up to whole 25 ms loops, as the firmware's loop takes it).
    """

    def __init__(self, params: Params, actuation: Actuation | None = None, sample_period: float = SAMPLE_PERIOD,
                 expiry: float = 0.6, sigma_theta: float | None = None, drive_error: float = 0.1,
                 brake_error: float = 0.05, accel_noise_cart: float = 0.1, accel_noise_rod: float = 0.5):
        self.params = params
        self.actuation = actuation or Actuation()
        self.T, self.expiry = sample_period, expiry
        self._p = self._p_now = params.to_array()  # (the second: the drive of the gap being read)
        self._sa = sensors.sensor_array(params)
        self._count = params.sensors.encoder_metres_per_count
        self._r_x = self._count ** 2 / 12.0
        sn = params.sensors
        # the noise and the whole counts' rounding, as an angle
        self.sigma_theta = (math.hypot(sn.accel_noise, math.sqrt(1 / 12)) / sn.accel_counts_per_g
                            if sigma_theta is None else float(sigma_theta))
        self.drive_error, self.brake_error = float(drive_error), float(brake_error)
        # its prediction; the update is this tracker's (:meth:`_update`)
        self.ekf = OnlineEKF(params, accel_noise_cart=accel_noise_cart, accel_noise_rod=accel_noise_rod)
        self.learner = None
        self.reset()

    def learn(self, learner) -> None:
        """Predict with what ``learner`` (:class:`~.adapt.RigLearner`) learns of the rig
        and hand it every sample: the drive of each pulse's direction, the cart's dry
        friction, the accelerometer's offset once read."""
        self.learner = learner

    def use_noise(self, accel_noise: float) -> None:
        """Weigh the readings by this noise [counts rms] (as measured at rest) where it is
        more than the calibrated: a noisier sensor than the twin's is trusted less."""
        sn = self.params.sensors
        self.sigma_theta = max(self.sigma_theta, math.hypot(accel_noise, math.sqrt(1 / 12)) / sn.accel_counts_per_g)

    def use_offset(self, accel_x_offset: float) -> None:
        """Read the accelerometer's angle with this x offset [counts] from now on."""
        self._sa = sensors.sensor_array(self.params.replace({"sensors.accel_x_offset": accel_x_offset}))

    def reset(self) -> None:
        self.x: np.ndarray | None = None
        self.t = 0.0
        self.innovation = (0.0, 0.0)
        self.forecast_travel = 0.0
        self.lost = 0
        self.latencies: list[float] = []
        self._encoder0: float | None = None
        self._pending: tuple[float, int] | None = None  # (time asked [s], signed ms)
        self._pulse_end = -math.inf
        self._late: tuple[float, int] | None = None  # the last pulse taken as lost

    # -- readings -----------------------------------------------------------------------
    def position(self, obs: Observation) -> float:
        """The encoder's cart position [m] from the run's first sample (counts grow towards -x)."""
        if self._encoder0 is None:
            self._encoder0 = obs.encoder
        return -(obs.encoder - self._encoder0) * self._count

    def angle(self, obs: Observation) -> float:
        """atan2 of the accelerometer's axes [rad]; NaN for a row of I2C garbage or an axis
        at its clip (+/-2 g: the angle is not read)."""
        lo, hi = sensors.COUNT_MIN, sensors.COUNT_MAX
        if not (lo < obs.accel_x < hi and lo < obs.accel_z < hi):  # NaN fails too
            return math.nan
        return float(sensors.reading_angle(obs.accel_x, obs.accel_z, self._sa))

    # -- the filter -----------------------------------------------------------------------
    def asked(self, ms: int, t: float) -> None:
        """A pulse of ``ms`` (signed) was asked for at the sample of time ``t`` [s]."""
        self._pending, self._late = (t, int(ms)), None

    def cancel(self) -> None:
        """The pulse asked for was not sent after all (the link's guard held it back)."""
        self._pending = None

    @property
    def pending(self) -> int:
        """The pulse asked for and not yet seen run [signed ms], 0 for none."""
        return self._pending[1] if self._pending else 0

    def observe(self, obs: Observation) -> int:
        """Take a sample; returns the pulse [signed ms] that ran since the previous one (0: none)."""
        x_meas, z_th = self.position(obs), self.angle(obs)
        if self.x is None:
            th0 = z_th if math.isfinite(z_th) else 0.0
            self.ekf.start([x_meas, 0.0, th0, 0.0])
            self.x, self.t = self.ekf.x.copy(), obs.t
            return 0
        gap = obs.t - self.t
        ran = 0
        n = max(0, int(round(gap / STEP)))
        u = np.zeros(n)
        if self._pending is None and self._late is not None and gap >= self.T + GAP_SLACK:
            # an unexplained gap: the pulse taken as lost ran after all (a slow link)
            self._pending, self._late = self._late, None
        if self._pending is not None:
            asked_t, ms = self._pending
            length = abs(ms) * 1e-3
            own = self.actuation.reading_delay(ms)
            usual = asked_t + float(np.median(self.latencies[-5:])) + own if self.latencies else None
            periods = gap / self.T
            # a gap of whole periods that the usual delay has the pulse end after: lost
            # lines (garbled), the pulse still to come
            lost_lines = (usual is not None and abs(periods - round(periods)) * self.T < GAP_SLACK
                          and usual + length > obs.t + 0.5 * self.T)
            if gap >= self.T + GAP_SLACK and gap >= length - GAP_SLACK and not lost_lines:
                # it ended at this sample, unless the sample that ended it was lost (a
                # garbled line): then it started the usual delay after it was asked for
                start = obs.t - length
                if usual is not None:
                    if abs(usual - start) > 0.5 * self.T:
                        start = min(max(usual, self.t), obs.t - length)
                    else:
                        self.latencies.append(start - asked_t - own)
                else:
                    self.latencies.append(start - asked_t - own)
                k0 = min(n, max(0, int(round((start - self.t) / STEP))))
                u[k0:min(n, k0 + int(round(length / STEP)))] = pulse_value(ms)
                ran, self._pending = ms, None
                self._pulse_end = start + length
            elif obs.t - asked_t > self.expiry + abs(ms) * 1e-3:
                self.lost += 1
                self._pending, self._late = None, self._pending
        p = self._p
        if self.learner is not None:  # the drive learnt for this gap's pulse's direction
            p = self.learner.arrays_for()[int(np.sign(ran))]
            self.ekf.use_arrays(p, self._sa)
        self._p_now = p
        x0 = self._full(self.ekf.x)
        self.ekf.predict(u, STEP)
        if ran and self.drive_error > 0:
            # the pulse's effect (with it less without it, over this gap) is known to
            # drive_error, in the cart's and the rod's motion together
            out, _ = rollouts(np.tile(p, (2, 1)), np.tile(x0, (2, 1)), np.stack([u, np.zeros(n)]), STEP,
                              num_threads=1)
            d = (out[0, -1, :4] - out[1, -1, :4]) * self.drive_error
            self.ekf.P = self.ekf.P + np.outer(d, d)
        forecast = self.ekf.x.copy()
        # the reading is accel_delay old: at the sample that ends a pulse it shows the motor
        # still driving
        u_read = (pulse_value(ran) if ran and abs(obs.t - self._pulse_end) < 1e-6
                  and self.params.sensors.accel_delay > 0 else 0.0)
        self.ekf.x, self.ekf.P = self._update(self.ekf.x, self.ekf.P, x_meas, z_th, u_read)
        self.innovation = (x_meas - forecast[S_X], wrap_scalar(z_th - forecast[S_TH]) if math.isfinite(z_th) else 0.0)
        self.forecast_travel = float(forecast[S_X] - self.x[S_X])
        self.x, self.t = self.ekf.x.copy(), obs.t
        if self.learner is not None:
            self.learner.sample(obs.t, x_meas, u, self.x, ran)
        return ran

    def _update(self, x: np.ndarray, P: np.ndarray, z_x: float, z_th: float, u: float):
        """The forecast x (4,), P (4, 4) corrected with the encoder's position z_x [m] and
        the accelerometer's angle z_th [rad] (NaN: none), read under command u [V]."""
        delay, hold = self.params.sensors.accel_delay, self.ekf.hold
        read = math.isfinite(z_th)
        if read:
            # the cart's stick or slip from the reading itself (sliding tilts it by 0.8 g)
            sx, sth = likeliest_cart_mode(x, z_th, u, self._p_now, self._sa, delay, hold, math.sqrt(P[S_XD, S_XD]))
        else:
            sx, sth = int(np.sign(x[S_XD])), 0  # the forecast's: the engine stops a held cart at 0
        if sx == 0 and u == 0.0:
            # a cart held by its dry friction stands still, exactly; said before the
            # encoder, a count more than forecast is where the cart went (and, through
            # the covariance, what the rod did meanwhile), not a cart still sliding, which
            # the model's friction would stop within ms, kicking the rod a second time
            x, P = _known(x, P, S_XD, 0.0)
        x, P = encoder_update(x, P, z_x, self._r_x)
        if not read:
            return x, P
        # the reading counts with the sensor's noise, drive_error of the tilt that the
        # drive gives it and brake_error of the rest of the cart's (brake, dry friction)
        g = self.params.world.g
        tilt = []
        for command in (u, 0.0):
            i = dynamics.motor_current(x[S_XD], 0.0, command, self._p_now)
            xdd, thdd = dynamics.accelerations(x[S_XD], x[S_TH], x[S_THD], i, self._p_now, sx, sth)
            tilted, _ = sensors.predicted_angle(x[S_TH], x[S_THD], thdd, xdd, g, self._sa)
            level, _ = sensors.predicted_angle(x[S_TH], x[S_THD], thdd, 0.0, g, self._sa)
            tilt.append(wrap_scalar(tilted - level))
        r_th = (self.sigma_theta ** 2 + (self.drive_error * (tilt[0] - tilt[1])) ** 2
                + (self.brake_error * tilt[1]) ** 2)
        return reading_update(x, P, z_th, r_th, u, self._p_now, self._sa, delay, sx, sth, FD_EPS)

    def _full(self, x: np.ndarray) -> np.ndarray:
        """x (4,) as a full model state (N_STATE,), the current algebraic (braking)."""
        s = np.zeros(N_STATE)
        s[:4] = x
        s[S_I] = dynamics.motor_current(x[S_XD], 0.0, 0.0, self._p)
        return s

    def state(self) -> np.ndarray:
        """The estimate as a full model state (N_STATE,), the current algebraic (braking)."""
        return self._full(self.x)


def _known(x: np.ndarray, P: np.ndarray, j: int, value: float, var: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """Scalar update (x (4,), P (4, 4)) with state j measured as ``value``, variance ``var``."""
    K = P[:, j] / (P[j, j] + var)
    x = x + K * (value - x[j])
    P = P - np.outer(K, P[j, :])
    return x, 0.5 * (P + P.T)


def predict_pulses(p: np.ndarray, s0: np.ndarray, delay_ms, pulses_ms, horizon_ms: int,
                   out: np.ndarray | None = None) -> np.ndarray:
    """The twin from s0 under each candidate: brake ``delay_ms[k]``, drive ``pulses_ms[k]``
    (signed; 0 none), brake to ``horizon_ms`` in all.  One compiled batch (the candidates
    are the rigs of :func:`~pendulum_twin.integrate.batch.rollout_batch`), on this thread.

    p (N_PARAMS,) or (K, N_PARAMS) (each candidate's: a learned drive per direction),
    s0 (N_STATE,), delay_ms and pulses_ms (K,) whole ms.
    Returns (K, horizon_ms + 1, N_STATE), the state every ms.
    """
    delay = np.asarray(delay_ms, dtype=np.int64)
    pulses = np.asarray(pulses_ms, dtype=np.int64)
    k = pulses.shape[0]
    if out is None:
        out = np.empty((k, horizon_ms + 1, N_STATE))
    grid = np.arange(horizon_ms)
    on = (grid >= delay[:, None]) & (grid < (delay + np.abs(pulses))[:, None]) & (pulses != 0)[:, None]
    u = np.where(on, pulse_value(pulses)[:, None], 0.0)
    # a copy, not broadcast_to's view: one candidate would pass a read-only array, which
    # numba compiles a second time (1.6 s in the middle of a live run)
    rows = np.array(np.broadcast_to(p, (k, p.shape[-1])))  # one per candidate, or its own
    rollouts(rows, np.tile(s0, (k, 1)), u, STEP, out=out, num_threads=1)
    return out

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
whose gap can hold it; one that shows in no gap within ``expiry`` is taken as lost (and
placed after all in the next gap that nothing else explains: a slow link).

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
from ..estimate.kalman import OnlineEKF
from ..physics import dynamics, sensors
from ..physics.conventions import wrap_scalar
from ..physics.layout import N_STATE, S_I, S_TH, S_X, S_XD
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
    quiet, quiet_weight : for this long after a pulse's end [s] the accelerometer's
        angle counts with ``quiet_weight`` times its standard deviation: the motor has
        just switched from driving to braking, the cart's acceleration jumps by some 3 g
        within the reading's 2 ms delay, and the reading says little of the angle (7 of 8
        rigs 5 % off the twin hold 8 s against 4 of 8 at full weight:
        benchmarks/pulse_controller_choices.py).  Not
        skipped: back-to-back pulses leave no other sample to read the angle at.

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
                 expiry: float = 0.6, quiet: float = 0.03, quiet_weight: float = 10.0):
        self.params = params
        self.actuation = actuation or Actuation()
        self.T, self.expiry, self.quiet, self.quiet_weight = sample_period, expiry, quiet, quiet_weight
        self._p = params.to_array()
        self._sa = sensors.sensor_array(params)
        self._count = params.sensors.encoder_metres_per_count
        self.ekf = OnlineEKF(params, pick_cart_mode=True)
        self.learner = None
        self.reset()

    def learn(self, learner) -> None:
        """Predict with what ``learner`` (:class:`~.adapt.RigLearner`) learns of the rig
        and hand it every sample: the drive of each pulse's direction, the cart's dry
        friction, the accelerometer's offset once read."""
        self.learner = learner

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
        """atan2 of the accelerometer's axes [rad]; NaN for a row of I2C garbage."""
        if not (math.isfinite(obs.accel_x) and math.isfinite(obs.accel_z)):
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
            if gap >= self.T + GAP_SLACK and gap >= length - GAP_SLACK:
                # it ended at this sample, unless the sample that ended it was lost (a
                # garbled line): then it started the usual delay after it was asked for
                start = obs.t - length
                own = self.actuation.reading_delay(ms)
                if self.latencies:
                    usual = asked_t + float(np.median(self.latencies[-5:])) + own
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
        if self.learner is not None:
            arrays = self.learner.arrays_for()
            self.ekf.use_arrays(arrays[int(np.sign(ran))], self._sa)
        self.ekf.predict(u, STEP)
        forecast = self.ekf.x.copy()
        # the reading is accel_delay old: at the sample that ends a pulse it shows the motor
        # still driving
        u_read = (pulse_value(ran) if ran and abs(obs.t - self._pulse_end) < 1e-6
                  and self.params.sensors.accel_delay > 0 else 0.0)
        weight = self.quiet_weight if obs.t - self._pulse_end < self.quiet else 1.0
        self.ekf.update(x_meas, z_th, u_read, angle_weight=weight)
        self.innovation = (x_meas - forecast[S_X], wrap_scalar(z_th - forecast[S_TH]) if math.isfinite(z_th) else 0.0)
        self.forecast_travel = float(forecast[S_X] - self.x[S_X])
        self.x, self.t = self.ekf.x.copy(), obs.t
        if self.learner is not None:
            self.learner.sample(obs.t, x_meas, u, self.x, ran)
        return ran

    def state(self) -> np.ndarray:
        """The estimate as a full model state (N_STATE,), the current algebraic (braking)."""
        s = np.zeros(N_STATE)
        s[:4] = self.x
        s[S_I] = dynamics.motor_current(self.x[S_XD], 0.0, 0.0, self._p)
        return s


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

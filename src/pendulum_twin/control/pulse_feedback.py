"""Balance with the rig's own actuator: a signed pulse at each 25 ms sample, sampling blocked.

The course firmware samples every 25 ms and, given a command, drives the motor at full
supply for N ms (any N), then brakes; it blocks while it drives, so no sample is taken
(and no new decision is possible) during a pulse.  :class:`PulseBalance` is that loop:

* at a sample time t_s it measures the state (optionally as the rig would: the encoder's
  quantised position, the accelerometer angle with noise, velocities by differencing the
  previous sample), and chooses a signed pulse length from a discrete-time LQR designed
  for the sampling period (average voltage over the frame as input);
* with ``sensing="estimator"`` the encoder and accelerometer counts go to the
  calibration's extended Kalman filter (:class:`~pendulum_twin.estimate.kalman.OnlineEKF`,
  with its dry-friction stick/slip handling), predicted through the exact commands the
  loop applied (pulse, then brake), and the pulse law acts on its estimate;
* after ``latency`` [s] (the link delay; 0 for a controller on the ESP32) it drives for
  the pulse, then brakes;
* the next sample is at ``max(t_s + sample_period, end of the pulse)``.

Mapping voltage to pulse: a frame of the next sample period with a pulse of length L
then braking has the average terminal voltage ``V L / max(T, L)``; the pulse is
``L = T |v| / V`` (capped at ``max_pulse``), rounded to whole milliseconds as the
firmware takes them.  Braking is 0 V, exactly as the model's brake.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import linalg

from ..checks import positive
from ..device.clock import SAMPLE_PERIOD
from ..errors import ParameterError
from ..estimate.kalman import OnlineEKF
from ..physics.conventions import wrap_angle
from ..physics.dynamics import derivatives, linearize
from ..physics.layout import S_TH, S_THD, S_X, S_XD
from ..physics.params import Params
from ..physics.sensors import accelerometer_counts, angle_from_counts
from ..sim.metrics import balanced
from .lqr import DEFAULT_SCALES

#: What a :class:`PulseBalance` controller may see (see its ``sensing``).
SENSING = ("true", "ideal", "accelerometer", "estimator")

#: Step [s] of the estimator's prediction: pulses are whole milliseconds.
EKF_STEP = 1e-3


def discretize(A: np.ndarray, B: np.ndarray, T: float):
    """Zero-order-hold discretisation (Ad, Bd) of ``dx/dt = A x + B u`` with period T [s]."""
    n, m = A.shape[0], B.shape[1]
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A * T, B * T
    E = linalg.expm(M)
    return E[:n, :n], E[:n, n:]


def discrete_lqr(params: Params, period: float, scales=DEFAULT_SCALES, u_scale: float | None = None):
    """Discrete LQR about upright for a sampling period [s]: (K (1, 4), poles (4,), residual).

    Uses the reduced model state [x, x_dot, theta, theta_dot] (with an inductive motor the
    current is left to settle within the period: its linearisation is dropped here).
    """
    A, B = linearize(params.replace({"motor.inductance": 0.0}), math.pi)
    Ad, Bd = discretize(A, B, period)
    Q = np.diag(1.0 / np.asarray(scales[:4], dtype=float) ** 2) * period
    R = np.array([[period / (u_scale or params.drive.supply_voltage) ** 2]])
    P = linalg.solve_discrete_are(Ad, Bd, Q, R)
    K = np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
    res = Ad.T @ P @ Ad - P - Ad.T @ P @ Bd @ K + Q
    residual = float(np.linalg.norm(res) / max(np.linalg.norm(Q), np.linalg.norm(Ad.T @ P @ Ad)))
    poles = np.linalg.eigvals(Ad - Bd @ K)
    return K, poles, residual


class PulseBalance:
    """The rig's sampled pulse loop as a controller ``f(t, state) -> command`` for
    :func:`~pendulum_twin.sim.rollout.simulate`; call it every physics step
    (``control_dt = dt``, 1 ms: pulses are whole milliseconds).

    Parameters
    ----------
    params : the model the gains are designed for.
    sample_period : firmware sampling period [s] (25 ms).
    max_pulse : longest pulse it sends [s].
    latency : delay from a sample to the start of its pulse [s].
    sensing : what the controller sees.  ``"true"``: the state.  ``"ideal"``: the
        encoder's quantised position and the true angle plus the accelerometer's noise
        level, velocities by differencing successive samples.  ``"accelerometer"``: as
        ``"ideal"`` but the angle is atan2 of the accelerometer counts from the measurement
        model (noise, 12 bits, and the bias of the cart's and rod's accelerations: near
        the centre of percussion the tangential axis hardly sees the angle at all).
        ``"estimator"``: the same encoder and accelerometer counts, fed to an
        :class:`~pendulum_twin.estimate.kalman.OnlineEKF` on ``params`` predicted through
        the commands applied; the state is its estimate (needs ``motor.inductance = 0``).
    seed : noise seed (sensing other than "true").
    scales : LQR Bryson scales (see :data:`~pendulum_twin.control.lqr.DEFAULT_SCALES`).
    compensate : predict the state over the latency with the linear model (braking).

    Attributes
    ----------
    pulses : list of (start [s], signed ms) it sent.  K : (1, 4) gains.  poles : discrete
    closed-loop poles (|z| < 1 is stable for the averaged linear model).
    """

    def __init__(self, params: Params, sample_period: float = SAMPLE_PERIOD, max_pulse: float = 0.025,
                 latency: float = 0.0, sensing: str = "true", seed: int = 0, scales=DEFAULT_SCALES,
                 compensate: bool = True):
        positive("sample_period", sample_period, unit="s")
        positive("max_pulse", max_pulse, unit="s")
        positive("latency", latency, unit="s", allow_zero=True)
        self.params = params
        if sensing not in SENSING:
            raise ParameterError(f"sensing '{sensing}' is not one of {', '.join(SENSING)}")
        self.T, self.max_pulse, self.latency, self.sensing = sample_period, max_pulse, latency, sensing
        # with a latency longer than the sampling period the loop waits for its pulse, so a
        # decision is taken every max(T, latency) at least: design for that period
        self.design_period = max(sample_period, latency)
        self.K, self.poles, self.residual = discrete_lqr(params, self.design_period, scales)
        # the motor brakes (0 V) between a sample and its pulse: predict the state at the
        # pulse start with the linear model, exp(A latency) (identity without latency)
        A, _ = linearize(params.replace({"motor.inductance": 0.0}), math.pi)
        self.predictor = linalg.expm(A * latency) if compensate else np.eye(4)
        self.v_drive = params.drive.supply_voltage - params.drive.bridge_drop
        self.rng = np.random.default_rng(seed)
        s = params.sensors
        self.count = s.encoder_metres_per_count
        self.pulses: list[tuple[float, int]] = []
        self._next_sample = 0.0
        self._pulse = (-math.inf, -math.inf, 0.0)  # start, end, sign of the last pulse
        self._last: tuple[float, float, float] | None = None  # t, x, theta measured
        self.ekf = OnlineEKF(params, pick_cart_mode=True) if sensing == "estimator" else None

    def _accelerometer_angle(self, state: np.ndarray) -> float:
        """The angle [rad, model convention] as atan2 of the accelerometer's tangential and
        axial counts (measurement model: noise, 12 bits, and the bias of the cart's and
        rod's accelerations), the axes' offsets known; the bridge brakes at a sample."""
        d = derivatives(state, 0.0, self.params)
        ax, az = accelerometer_counts(state[S_TH], state[S_THD], d[S_THD], d[S_XD], self.params, self.rng)
        return float(angle_from_counts(ax, az, self.params))

    def _estimate(self, t: float, x: float, state: np.ndarray) -> np.ndarray:
        """The EKF's [x, x_dot, theta - pi, theta_dot] after predicting from the last sample
        through the commands this loop applied (its pulse, then brake) and correcting with
        the encoder position x [m] and the accelerometer angle at t."""
        z_th = self._accelerometer_angle(state)
        ekf = self.ekf
        if self._last is None:
            ekf.start([x, 0.0, z_th, 0.0])
        else:
            t0 = self._last[0]
            n = int(round((t - t0) / EKF_STEP))
            grid = t0 + EKF_STEP * np.arange(n)
            start, end, sign = self._pulse
            u = np.where((grid >= start - 1e-9) & (grid < end - 1e-9), sign * math.inf, 0.0)
            ekf.predict(u, EKF_STEP)
        ekf.update(x, z_th, 0.0)
        self._last = (t, x, z_th)
        e = ekf.x
        return np.array([e[S_X], e[S_XD], float(wrap_angle(e[S_TH] - math.pi)), e[S_THD]])

    def _measure(self, t: float, state: np.ndarray) -> np.ndarray:
        x, th = float(state[S_X]), float(wrap_angle(state[S_TH] - math.pi))
        if self.sensing == "true":
            return np.array([x, state[S_XD], th, state[S_THD]])
        x = round(x / self.count) * self.count
        if self.ekf is not None:
            return self._estimate(t, x, state)
        sp = self.params.sensors
        if self.sensing == "ideal":
            # a perfect angle sensor with the accelerometer's noise level (counts -> rad)
            th += sp.accel_noise / sp.accel_counts_per_g * self.rng.standard_normal()
        else:
            th = float(wrap_angle(self._accelerometer_angle(state) - math.pi))
        if self._last is None:
            xd = thd = 0.0
        else:
            t0, x0, th0 = self._last
            xd, thd = (x - x0) / (t - t0), float(wrap_angle(th - th0)) / (t - t0)
        self._last = (t, x, th)
        return np.array([x, xd, th, thd])

    def pulse_for(self, deviation: np.ndarray) -> int:
        """Signed pulse length [ms] for a state deviation [x, x_dot, theta_err, theta_dot]."""
        v = -float(self.K[0] @ deviation)
        length = min(self.design_period * abs(v) / self.v_drive, self.max_pulse)
        return int(math.copysign(round(1000 * length), v))

    def __call__(self, t: float, state: np.ndarray) -> float:
        eps = 1e-9
        if t + eps >= self._next_sample and t + eps >= self._pulse[1]:
            ms = self.pulse_for(self.predictor @ self._measure(t, state))
            start = t + self.latency
            end = start + abs(ms) / 1000
            self._pulse = (start, end, math.copysign(1.0, ms))
            if ms:
                self.pulses.append((round(start, 6), ms))
            self._next_sample = max(t + self.T, end if ms else t)
        start, end, sign = self._pulse
        if start - eps <= t < end - eps:
            return sign * math.inf
        return 0.0


@dataclass(frozen=True)
class PulseBalanceTask:
    """The pulse balance on parameter sets as a chunked task of the sweep machinery
    (``control pulse-balance --robust``): ``task(start, stop) -> {"balanced": (n,) bool}``
    (:func:`pendulum_twin.sim.metrics.balanced`),
    run k on ``plants[k]`` with the noise seed ``seed + k``, the controller designed on
    ``model``; any chunking, in process or on a Dask cluster, gives the same rows."""

    model: Params
    plants: tuple
    x0: np.ndarray
    duration: float = 30.0
    sample_period: float = SAMPLE_PERIOD
    max_pulse: float = 0.025
    latency: float = 0.0
    sensing: str = "true"
    seed: int = 0

    @property
    def n_steps(self) -> int:
        return int(round(self.duration / 1e-3))

    def __call__(self, start: int, stop: int) -> dict:
        from ..errors import SimulationError
        from ..sim.rollout import simulate
        out = np.zeros(stop - start, dtype=bool)
        for j, k in enumerate(range(start, stop)):
            ctrl = PulseBalance(self.model, self.sample_period, self.max_pulse, self.latency, self.sensing,
                                self.seed + k)
            try:
                tr = simulate(self.plants[k], self.x0, ctrl, duration=self.duration, dt=1e-3, control_dt=1e-3)
            except SimulationError:
                continue
            out[j] = balanced(tr.t, tr.states, self.plants[k])
        return {"balanced": out}

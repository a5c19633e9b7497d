"""State estimation (Lab 2's ``process_data()``): an extended Kalman filter and
Rauch-Tung-Striebel smoother on the twin's own model.

The state is the twin's ``[x, x_dot, theta, theta_dot]`` (the motor current follows from
it with L = 0).  Between two samples the filter propagates the state with the compiled
core (:func:`pendulum_twin.integrate.fixed_step.step`, RK4, the recording's recovered pulses as
the motor command) and the transition Jacobian by finite differences of the same steps;
process noise stands for what the model leaves out (strap compliance, vibration),
as white acceleration noise on both velocities.  Measurements: the cart position from the
encoder (quantisation noise mpc / sqrt(12)) and the angle from the accelerometer
(atan2 of the calibrated axes minus the recording's zero offset, compared with the
reading the twin's measurement model, physics/sensors.py, gives for the state, with the
cart's and the rod's accelerations from the core and the sensor's latency; masked and
saturated samples are skipped).  The cart's stick/slip mode at a reading moves it by the
cart's dry friction, F_c / M_eq (0.8 rad on ``rig``); it is stuck where the core's
prediction held it at rest over the last two intervals, else the likeliest given both
the velocity estimate and the reading (:func:`probable_cart_mode`).  For :data:`QUIET`
after each pulse's end the angle counts with :data:`QUIET_WEIGHT` times its standard
deviation, as the pulse controller's tracker does: the reading there mostly shows the
drive's and the braking's accelerations, which a rig's drive off the twin's by a few per
cent misplaces most.  The smoother then runs backwards.  The whole loop is one numba
function, built on the per-sample compiled predict and update.  The filter's state has no
current: the reduced motor model (``motor.inductance = 0``, as the rig's fit) is assumed.

Why it diverged on balancing recordings (issue 23): the mode came from the velocity
estimate alone (a cart slower than F_c / M_eq times half a sample period taken for
stopped), but that estimate is some 0.2 m/s uncertain, and a balancing controller's
pulses leave the cart braking through that band at sample after sample: read as stopped,
its 0.8 rad of friction deceleration went on the angle, and near upright, where the rod's
own instability makes any error grow, the filter fell over to the other side (3.1 rad off
the truth on the balancing recordings of tests/test_kalman_balance.py).  Taking the mode
from the reading alone fixed that but let a slide explain away any angle error on the
real recordings (a cart at rest for seconds read as sliding); hence the prediction's
rest, then velocity and reading together.  The rest of the fix was upstream: on a cart
rolling fast from the last pulse, the pulses' directions read from the sampling gaps
(:func:`pendulum_twin.data.pulses.recover_pulses`) were sometimes reversed, and a
controller pulsing back to back made the time column's median step a pulse's
(data/cleaning.py).

:func:`process_data` returns calibrated, filtered signals with 1-sigma uncertainties.
:class:`OnlineEKF` runs the same compiled predict and update (:func:`ekf_predict`,
:func:`ekf_update`, which takes the cart's mode from the velocity estimate, or with
``pick_cart_mode`` the reading's :func:`likeliest_cart_mode`) one sample at a time: the
live twin's tracker (``live --track``) and the pulse controller's (``control/estimator.py``).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numba as nb
import numpy as np

from ..data.experiment import DT, prepare
from ..data.pulses import pulse_schedule
from ..data.recording import Recording, load_recording
from ..device.clock import SAMPLE_PERIOD
from ..device.commands import pulse_value
from ..errors import ParameterError
from ..integrate import fixed_step
from ..physics import dynamics, sensors
from ..physics.conventions import wrap_scalar
from ..physics.layout import P_G, S_TH, S_THD, S_X, S_XD
from ..physics.params import Params
from .calibration import rest_segments


@nb.njit(cache=True)
def _propagate(s, p, u, g0, g1, dt):
    x, xd, th, thd, i = s[S_X], s[S_XD], s[S_TH], s[S_THD], 0.0
    for k in range(g0, g1):
        x, xd, th, thd, i = fixed_step.step(x, xd, th, thd, i, u[k], p, dt, fixed_step.RK4)
    out = np.empty(4)
    out[S_X], out[S_XD], out[S_TH], out[S_THD] = x, xd, th, thd
    return out


@nb.njit(cache=True)
def _reading(s, uk, p, sa, delay, sx, sth):
    """The angle the accelerometer shows for state s under command uk, and whether an
    axis is clipped: the measurement model of :mod:`pendulum_twin.physics.sensors` on the
    core's accelerations.  The reading is ``delay`` [s] old, so the state is first taken
    back by one Euler step of that length.  Dry-friction modes sx, sth are given (held
    fixed while differentiating: the stick/slip switch is not a slope)."""
    xd, th, thd = s[S_XD], s[S_TH], s[S_THD]
    if delay > 0.0:
        xdd, thdd = dynamics.accelerations(xd, th, thd, dynamics.motor_current(xd, 0.0, uk, p), p, sx, sth)
        xd, th, thd = xd - delay * xdd, th - delay * thd, thd - delay * thdd
    xdd, thdd = dynamics.accelerations(xd, th, thd, dynamics.motor_current(xd, 0.0, uk, p), p, sx, sth)
    return sensors.predicted_angle(th, thd, thdd, xdd, p[P_G], sa)


@nb.njit(cache=True)
def _reading_modes(s, uk, p, hold):
    """Dry-friction modes for the reading at state s: a body slower than its dry friction
    stops within ``hold`` [s] counts as stopped.  The estimate's velocity is never exactly
    0; taken literally, a cart estimated at 1 mm/s would be read as decelerating at the
    full F_c / M_eq (about 0.5 g on the tangential axis), and the filter would chase that."""
    a_x = abs(dynamics.accelerations(0.0, 0.0, 0.0, 0.0, p, 1, 0)[0])   # F_c / M_eq
    a_th = abs(dynamics.accelerations(0.0, 0.0, 0.0, 0.0, p, 0, 1)[1])  # tau_c / J_p
    xd = 0.0 if abs(s[S_XD]) < a_x * hold else s[S_XD]
    thd = 0.0 if abs(s[S_THD]) < a_th * hold else s[S_THD]
    return dynamics.friction_modes(s[S_X], xd, s[S_TH], thd, dynamics.motor_current(xd, 0.0, uk, p), p)


#: Finite-difference steps of the Jacobians [m, m/s, rad, rad/s].
FD_EPS = np.array([1e-6, 1e-5, 1e-6, 1e-5])
#: Default angle measurement noise [rad] (vibration, sample-time jitter).
SIGMA_THETA = 0.03
#: Default process noise: white acceleration spectral density sqrt on the cart
#: [m/s^2/sqrt(Hz)] and on the rod [rad/s^2/sqrt(Hz)], for what the model leaves out.
ACCEL_NOISE_CART = 2.0
ACCEL_NOISE_ROD = 2.0
#: After a pulse's end the accelerometer's angle counts with QUIET_WEIGHT times its
#: standard deviation for this long [s] (the sample that ends the pulse, with the drive
#: still in the reading's 2 ms delay, and the next, in the hardest braking), whose
#: accelerations a drive off the twin's misplaces most.  The pulse controller's tracker
#: (control/estimator.py) uses the same 30 ms and 10.  Not skipped: a controller pulsing
#: back to back leaves no other reading of the angle.
QUIET = 0.03
QUIET_WEIGHT = 10.0


def initial_covariance(params: Params) -> np.ndarray:
    """Covariance (4, 4) of a start from rest at the first sample's encoder and reading."""
    return np.diag([params.sensors.encoder_metres_per_count ** 2, 0.05 ** 2, 0.1 ** 2, 1.0 ** 2])


@nb.njit(cache=True)
def ekf_predict(x, P, p, u, g0, g1, dt, q_xd, q_thd, eps):
    """The filter's prediction from one sample to the next: (x (4,), P (4, 4), F (4, 4)).

    x (4,) ``[x, x_dot, theta, theta_dot]`` and P (4, 4) at grid step g0; the state is
    advanced to step g1 by the compiled core (RK4, ``u[g0:g1]`` the commands, dt [s] the
    step), the transition Jacobian F by finite differences (steps eps (4,)) of the same
    steps; Q is white acceleration noise of densities q_xd [m^2/s^3], q_thd [rad^2/s^3]
    on the velocities over the interval.
    """
    h = (g1 - g0) * dt
    xn = _propagate(x, p, u, g0, g1, dt)
    F = np.zeros((4, 4))
    for j in range(4):
        # a velocity within its step of 0 (a body stuck by dry friction, or about to be) is
        # perturbed towards where it goes: a step across 0 switches the friction's sign for
        # the whole first engine step, a jump that the difference would take for a slope
        e = eps[j]
        if j % 2 == 1 and abs(x[j]) < e and xn[j] < x[j]:
            e = -e
        xp = x.copy()
        xp[j] += e
        F[:, j] = (_propagate(xp, p, u, g0, g1, dt) - xn) / e
    # white acceleration noise on each velocity over h
    Q = np.zeros((4, 4))
    Q[S_X, S_X], Q[S_X, S_XD] = q_xd * h ** 3 / 3, q_xd * h ** 2 / 2
    Q[S_XD, S_X], Q[S_XD, S_XD] = q_xd * h ** 2 / 2, q_xd * h
    Q[S_TH, S_TH], Q[S_TH, S_THD] = q_thd * h ** 3 / 3, q_thd * h ** 2 / 2
    Q[S_THD, S_TH], Q[S_THD, S_THD] = q_thd * h ** 2 / 2, q_thd * h
    return xn, F @ P @ F.T + Q, F


@nb.njit(cache=True)
def ekf_update(x, P, z_x, z_th, r_x, r_th, uk, p, sa, delay, hold, eps):
    """The filter's update with one sample: (x (4,), P (4, 4)).

    Sequential scalar updates: the encoder position z_x [m] (variance r_x [m^2]), then the
    accelerometer's angle z_th [rad] (variance r_th [rad^2]) against the reading the
    measurement model gives for the state (:func:`_reading`, command uk, packed sensors
    sa, latency delay [s], dry-friction hold [s]); a NaN measurement, or a reading
    with a clipped axis, is skipped.  H by finite differences (steps eps).
    """
    x, P = encoder_update(x, P, z_x, r_x)
    sx, sth = _reading_modes(x, uk, p, hold)
    return reading_update(x, P, z_th, r_th, uk, p, sa, delay, sx, sth, eps)


@nb.njit(cache=True)
def encoder_update(x, P, z_x, r_x):
    """Scalar update (x (4,), P (4, 4)) with the encoder position z_x [m] (variance r_x
    [m^2]; NaN: skipped)."""
    if np.isfinite(z_x):
        y = z_x - x[S_X]
        S = P[S_X, S_X] + r_x
        K = P[:, S_X] / S
        x = x + K * y
        P = P - np.outer(K, P[S_X, :])
    return x, P


@nb.njit(cache=True)
def _reading_slope(x, h0, uk, p, sa, delay, sx, sth, eps):
    """H (4,): the slope of :func:`_reading` at x (h0 its value there) by finite
    differences (steps eps), the dry-friction modes sx, sth held."""
    H = np.zeros(4)
    for j in range(4):
        xp = x.copy()
        xp[j] += eps[j]
        hj, _ = _reading(xp, uk, p, sa, delay, sx, sth)
        dh = wrap_scalar(hj - h0)
        H[j] = dh / eps[j]
    return H


@nb.njit(cache=True)
def reading_update(x, P, z_th, r_th, uk, p, sa, delay, sx, sth, eps):
    """Scalar update (x (4,), P (4, 4)) with the accelerometer's angle z_th [rad] for the
    dry-friction modes sx, sth of the reading (see :func:`ekf_update`)."""
    if np.isfinite(z_th):
        # the reading's own model (it sees the cart's and the rod's accelerations);
        # a saturated axis carries no angle: skip it
        h0, sat = _reading(x, uk, p, sa, delay, sx, sth)
        if not sat:
            H = _reading_slope(x, h0, uk, p, sa, delay, sx, sth, eps)
            y = z_th - h0
            y = wrap_scalar(y)
            PH = P @ H
            S = H @ PH + r_th
            K = PH / S
            x = x + K * y
            P = P - np.outer(K, PH)
    return x, 0.5 * (P + P.T)


@nb.njit(cache=True)
def likeliest_cart_mode(x, z_th, uk, p, sa, delay, hold, sd_xd=np.inf):
    """Dry-friction modes (sx, sth) of the reading z_th [rad] at state x: the cart's mode
    is whichever of stuck (0) and sliding with the estimate's velocity (its sign; either
    sign for a cart slower than its friction stops within ``hold`` [s]) gives the reading
    closer to z_th.  Sliding tilts the reading by F_c / M_eq (up to 0.8 g on ``rig``):
    the reading itself tells stick from slip better than a velocity estimate near 0.
    A candidate's reading is compared clipped, as the sensor gives it (one near the
    clip, braking at the bottom of a swing, is still the likeliest).  ``sd_xd`` [m/s],
    the velocity's standard deviation: a cart more than 3 of them (and ``hold``) from
    rest is not stuck (a reading that a wrong angle fits better with a stuck cart is
    not taken for one)."""
    sx, sth = _reading_modes(x, uk, p, hold)
    a_x = abs(dynamics.accelerations(0.0, 0.0, 0.0, 0.0, p, 1, 0)[0])
    slow = abs(x[S_XD]) < a_x * hold
    may_stop = abs(x[S_XD]) < a_x * hold + 3.0 * sd_xd
    best, best_err = sx, np.inf
    for cand in (0, 1, -1):
        if not slow and cand != 0 and (cand > 0) != (x[S_XD] > 0):
            continue
        if cand == 0 and not may_stop:
            continue
        h, _ = _reading(x, uk, p, sa, delay, cand, sth)
        err = abs(wrap_scalar(z_th - h))
        if err < best_err:
            best, best_err = cand, err
    return best, sth


@nb.njit(cache=True)
def _normal_cdf(z):
    return 0.5 * (1.0 + math.erf(z / math.sqrt(2.0)))


@nb.njit(cache=True)
def probable_cart_mode(x, P, z_th, r_th, uk, p, sa, delay, hold, eps):
    """Dry-friction modes (sx, sth) of the reading z_th [rad] (variance r_th [rad^2]) at
    the state x (4,) with covariance P (4, 4): the cart's the likeliest of stuck (0) and
    sliding either way (+1, -1), each weighed by how probable the velocity estimate makes
    it (N(x_dot, P_vv) inside the hold band ``F_c / M_eq * hold`` [m/s] of 0, or beyond it
    that way) times how well its reading explains z_th (N(y; 0, H P H' + r_th)).  A
    clipped reading competes with its clipped angle (the update then skips it); the rod's
    mode is the hold rule's (:func:`_reading_modes`); a NaN reading keeps the hold rule.

    Neither alone will do: the velocity estimate is some 0.2 m/s uncertain, so near the
    stop the hold rule takes a cart still braking for stopped (its 0.8 rad of friction
    deceleration then goes on the angle: the divergence at upright), and the reading alone
    (:func:`likeliest_cart_mode`) lets a slide explain any angle error of 0.3-0.8 rad (on
    a real recording's swing, a cart at rest taken for sliding for seconds on end)."""
    sx, sth = _reading_modes(x, uk, p, hold)
    if not np.isfinite(z_th):
        return sx, sth
    band = abs(dynamics.accelerations(0.0, 0.0, 0.0, 0.0, p, 1, 0)[0]) * hold
    sv = np.sqrt(max(P[S_XD, S_XD], 1e-18))
    below = _normal_cdf((-band - x[S_XD]) / sv)
    above = 1.0 - _normal_cdf((band - x[S_XD]) / sv)
    best, best_score = sx, -np.inf
    for cand in (0, 1, -1):
        prior = above if cand > 0 else (below if cand < 0 else 1.0 - above - below)
        if prior <= 0.0:
            continue
        h, _ = _reading(x, uk, p, sa, delay, cand, sth)
        H = _reading_slope(x, h, uk, p, sa, delay, cand, sth, eps)
        S = H @ P @ H + r_th
        y = wrap_scalar(z_th - h)
        score = np.log(prior) - 0.5 * (y * y / S + np.log(S))
        if score > best_score:
            best, best_score = cand, score
    return best, sth


@nb.njit(cache=True)
def _ekf_rts(p, u, grid, u_read, dt, z_x, z_th, r_x, r_th, q_xd, q_thd, s0, P0, sa, delay, hold):
    # r_th (n,): each reading's angle variance [rad^2]
    n = grid.shape[0]
    xs_f = np.zeros((n, 4))
    Ps_f = np.zeros((n, 4, 4))
    xs_p = np.zeros((n, 4))
    Ps_p = np.zeros((n, 4, 4))
    Fs = np.zeros((n, 4, 4))
    x = s0.copy()
    P = P0.copy()
    eye = np.eye(4)
    held = True  # the prediction ended the last interval with the cart stuck (s0: at rest)
    for k in range(n):
        was_held = held
        if k > 0:
            x, P, Fs[k] = ekf_predict(x, P, p, u, grid[k - 1], grid[k], dt, q_xd, q_thd, FD_EPS)
        # the core sets a stuck cart's velocity to exactly 0
        held = x[S_XD] == 0.0
        xs_p[k] = x
        Ps_p[k] = P
        x, P = encoder_update(x, P, z_x[k], r_x)
        if held and was_held:
            # stuck at the end of this interval and of the last: only the motor moves
            # it against its dry friction, and no reading may (a slide taken from the
            # reading would explain away an angle error)
            sx, sth = 0, _reading_modes(x, u_read[k], p, hold)[1]
        else:
            sx, sth = probable_cart_mode(x, P, z_th[k], r_th[k], u_read[k], p, sa, delay, hold, FD_EPS)
        x, P = reading_update(x, P, z_th[k], r_th[k], u_read[k], p, sa, delay, sx, sth, FD_EPS)
        xs_f[k] = x
        Ps_f[k] = P
    # Rauch-Tung-Striebel smoother
    xs_s = xs_f.copy()
    Ps_s = Ps_f.copy()
    for k in range(n - 2, -1, -1):
        Pp = Ps_p[k + 1]
        C = Ps_f[k] @ Fs[k + 1].T @ np.linalg.inv(Pp + 1e-18 * eye)
        d = xs_s[k + 1] - xs_p[k + 1]
        xs_s[k] = xs_f[k] + C @ d
        Ps_s[k] = Ps_f[k] + C @ (Ps_s[k + 1] - Pp) @ C.T
    return xs_f, Ps_f, xs_s, Ps_s


class OnlineEKF:
    """The batch filter, one sample at a time: the estimator of ``live --track``.

    The same compiled :func:`ekf_predict` and :func:`ekf_update` as :func:`process_data`
    (forward pass only: a live twin cannot wait for the smoother).  The caller gives the
    commands between two samples (the twin's pulse placement) and each sample's encoder
    position and accelerometer angle.

    Parameters
    ----------
    params : the twin's parameters (``motor.inductance`` must be 0: the filter's state
        has no current).
    sigma_theta, accel_noise_cart, accel_noise_rod : as :func:`process_data`.
    hold : dry-friction hold [s] of the reading's model (:func:`ekf_update`; default half
        the rig's sampling period, for a recording's uncertain sample times).
    pick_cart_mode : take the cart's stick/slip mode at a reading from the reading
        itself (:func:`likeliest_cart_mode`) rather than from the hold rule.

    Attributes: ``x`` (4,) the estimate ``[x, x_dot, theta, theta_dot]`` [m, m/s, rad,
    rad/s] and ``P`` (4, 4) its covariance, None before :meth:`start`.
    """

    def __init__(self, params: Params, sigma_theta: float = SIGMA_THETA,
                 accel_noise_cart: float = ACCEL_NOISE_CART, accel_noise_rod: float = ACCEL_NOISE_ROD,
                 hold: float = 0.5 * SAMPLE_PERIOD, pick_cart_mode: bool = False):
        if params.motor.inductance != 0.0:
            raise ParameterError(f"motor.inductance = {params.motor.inductance} H: the estimator needs the "
                                 "reduced motor model (motor.inductance = 0), as the rig's fit")
        self.params = params
        self._p = params.to_array()
        self._sa = sensors.sensor_array(params)
        self._r_x = params.sensors.encoder_metres_per_count ** 2 / 12.0
        self._r_th = sigma_theta ** 2
        self._q = (accel_noise_cart ** 2, accel_noise_rod ** 2)
        self.hold, self.pick_cart_mode = hold, pick_cart_mode
        self.x: np.ndarray | None = None
        self.P: np.ndarray | None = None

    def start(self, x0) -> None:
        """Start at x0 (4,) with :func:`initial_covariance`."""
        self.x = np.array(x0[:4], dtype=np.float64)
        self.P = initial_covariance(self.params)

    def use_arrays(self, p: np.ndarray, sa: np.ndarray | None = None) -> None:
        """Go on with other packed parameters p (N_PARAMS,) (and sensor constants sa): a
        controller's learned drive (control/adapt.py), the pulse's direction's."""
        self._p = p
        if sa is not None:
            self._sa = sa

    def predict(self, u: np.ndarray, dt: float) -> None:
        """Advance by ``len(u)`` steps of dt [s] under the commands u (n,) [V]."""
        u = np.ascontiguousarray(u, dtype=np.float64)
        if u.shape[0] > 0:
            self.x, self.P, _ = ekf_predict(self.x, self.P, self._p, u, 0, u.shape[0], dt, self._q[0],
                                            self._q[1], FD_EPS)

    def update(self, z_x: float, z_th: float, u: float = 0.0, angle_weight: float = 1.0) -> None:
        """Correct with the encoder position z_x [m] and the accelerometer angle z_th [rad]
        (NaN: not measured, e.g. an I2C garbage row); u [V] the command the reading shows;
        ``angle_weight`` scales the angle's standard deviation (a reading worth less)."""
        delay = self.params.sensors.accel_delay
        r_th = self._r_th * angle_weight ** 2
        if not self.pick_cart_mode:
            self.x, self.P = ekf_update(self.x, self.P, z_x, z_th, self._r_x, r_th, u, self._p, self._sa,
                                        delay, self.hold, FD_EPS)
            return
        x, P = encoder_update(self.x, self.P, z_x, self._r_x)
        sx, sth = likeliest_cart_mode(x, z_th, u, self._p, self._sa, delay, self.hold) if np.isfinite(z_th) \
            else (0, 0)
        self.x, self.P = reading_update(x, P, z_th, r_th, u, self._p, self._sa, delay, sx, sth, FD_EPS)

    @property
    def sd(self) -> np.ndarray:
        """1-sigma uncertainties (4,) of ``x``."""
        return np.sqrt(np.clip(np.diag(self.P), 0.0, None))


@dataclass
class Estimate:
    """Filtered / smoothed states at the samples, with 1-sigma uncertainties.

    t (n,) [s]; x, x_dot, theta, theta_dot (n,) smoothed [m, m/s, rad, rad/s]; sd (n, 4) their
    standard deviations; filtered (n, 4) the forward (causal) estimate; zero [rad] the
    sensor zero offset used; time_us the recording's time stamps.
    """

    t: np.ndarray
    time_us: np.ndarray
    x: np.ndarray
    x_dot: np.ndarray
    theta: np.ndarray
    theta_dot: np.ndarray
    sd: np.ndarray
    filtered: np.ndarray
    zero: float

    def to_dataframe(self):
        """The smoothed states and their standard deviations as a ``pandas.DataFrame``
        (the columns of :meth:`to_csv`; ``df.attrs``: the units and the sensor ``zero``)."""
        from ..outputs import dataframe
        cols = {"time_us": self.time_us, "t": self.t, "x": self.x, "x_dot": self.x_dot, "theta": self.theta,
                "theta_dot": self.theta_dot}
        cols.update({f"sd_{n}": self.sd[:, k] for k, n in enumerate(("x", "x_dot", "theta", "theta_dot"))})
        units = {"time_us": "us", "t": "s", "x": "m", "x_dot": "m/s", "theta": "rad", "theta_dot": "rad/s"}
        units.update({f"sd_{n}": u for n, u in list(units.items())[2:]})
        return dataframe(cols, units, zero=self.zero)

    def to_csv(self, path: str | Path) -> None:
        cols = ["time_us", "t", "x", "x_dot", "theta", "theta_dot", "sd_x", "sd_x_dot", "sd_theta", "sd_theta_dot"]
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(cols)
            for k in range(len(self.t)):
                w.writerow([int(self.time_us[k])] + [f"{v:.6g}" for v in
                           (self.t[k], self.x[k], self.x_dot[k], self.theta[k], self.theta_dot[k], *self.sd[k])])


def process_data(recording: Recording | str | Path, params: Params, sigma_theta: float = SIGMA_THETA,
                 accel_noise_cart: float = ACCEL_NOISE_CART, accel_noise_rod: float = ACCEL_NOISE_ROD,
                 zero: float | None = None, quiet: float = QUIET, quiet_weight: float = QUIET_WEIGHT) -> Estimate:
    """Calibrated and filtered signals of a recording (Lab 2's process_data).

    Parameters
    ----------
    recording : a Recording or a path (ESP32 format).
    params : the twin's parameters (``rig`` preset or a fit), sensors calibrated.
    sigma_theta : angle measurement noise [rad] (vibration, sample-time jitter).
    accel_noise_cart, accel_noise_rod : process noise, white acceleration spectral density
        sqrt [m/s^2/sqrt(Hz), rad/s^2/sqrt(Hz)] for what the model leaves out.
    zero : the sensor's zero offset [rad]; default the median reading of the last rest
        segment with the rod hanging (0 if there is none, or if that median is more than
        0.1 rad off 0).
    quiet, quiet_weight : for ``quiet`` [s] after each pulse's end the angle's standard
        deviation is ``quiet_weight`` times sigma_theta (:data:`QUIET`; 0: no window).

    Returns an :class:`Estimate` (smoothed, filtered, uncertainties).
    """
    rec = recording if isinstance(recording, Recording) else load_recording(recording)
    exp = prepare(rec, params, max_after_last_pulse=np.inf)
    # the filter runs over every sample from the recording's start
    t = rec.t
    n_steps = int(np.ceil(t[-1] / DT)) + 1
    u = np.ascontiguousarray(pulse_schedule(rec).commands(n_steps, DT, t0=0.0))
    grid = np.minimum(np.round(t / DT).astype(np.int64), n_steps)
    # the command in force when each reading was taken (accel_delay before its stamp):
    # a pulse's only inside it, so the sample the board takes just before it drives (in
    # the same millisecond) and the one it takes as the drive ends read the idle driver
    delay = params.sensors.accel_delay
    u_read = np.zeros(len(t))
    for pulse in rec.pulses:
        inside = (t - delay > pulse.start + 1e-9) & (t - delay < pulse.end - 1e-9)
        u_read[inside] = pulse_value(pulse.ms)
    # each reading's angle variance: worth less just after a pulse (QUIET)
    since = np.full(len(t), np.inf)  # time since the last pulse's end [s]
    for pulse in rec.pulses:
        after = t >= pulse.end - 1e-9
        since[after] = np.minimum(since[after], t[after] - pulse.end)
    r_th = np.where(since < quiet, (sigma_theta * quiet_weight) ** 2, sigma_theta ** 2)
    theta_r = sensors.angle_from_counts(rec.ax, rec.az, params)
    if zero is None:
        # the rod settles at the end of most recordings; its reading there is the zero
        # up to the pivot's stiction (a few hundredths of a radian at most).  A rod held
        # upright by that stiction is still too (a balancing recording), and its
        # readings straddle +/-pi, whose median can be ~0: hanging segments only
        segs = [(a, b) for a, b in rest_segments(rec) if np.nanmax(np.abs(theta_r[a:b])) < 0.5 * np.pi]
        zero = float(np.nanmedian(theta_r[segs[-1][0]:segs[-1][1]])) if segs else 0.0
        if abs(zero) > 0.1:
            zero = 0.0
    mpc = params.sensors.encoder_metres_per_count
    z_x = -(rec.encoder - rec.encoder[0]) * mpc
    z_th = theta_r - zero
    s0 = np.zeros(4)
    s0[S_X], s0[S_TH] = z_x[0], (z_th[0] if np.isfinite(z_th[0]) else 0.0)
    P0 = initial_covariance(params)
    p = params.to_array()
    xs_f, Ps_f, xs_s, Ps_s = _ekf_rts(p, u, grid, u_read, DT, np.ascontiguousarray(z_x), np.ascontiguousarray(z_th),
                                      mpc ** 2 / 12.0, r_th, accel_noise_cart ** 2,
                                      accel_noise_rod ** 2, s0, P0, sensors.sensor_array(params), delay,
                                      0.5 * SAMPLE_PERIOD)
    sd = np.sqrt(np.clip(np.einsum("nii->ni", Ps_s), 0, None))
    del exp
    return Estimate(t, rec.time_us, xs_s[:, S_X], xs_s[:, S_XD], xs_s[:, S_TH], xs_s[:, S_THD], sd, xs_f, zero)

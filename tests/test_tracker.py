"""The pulse controller's tracker (control/estimator.py PulseTracker) against the virtual
rig's true state: as good as its sensor allows while balancing, and the readings and gaps
that once threw it off (a reading near the accelerometer's clip, a garbled line)."""

from __future__ import annotations

import math

import numpy as np
from scipy import linalg

from pendulum_twin.control.base import Actuation
from pendulum_twin.control.estimator import PulseTracker
from pendulum_twin.control.pulse_mpc import PulseSwingUp
from pendulum_twin.device.clock import SAMPLE_PERIOD
from pendulum_twin.device.commands import Observation
from pendulum_twin.device.firmware import Firmware
from pendulum_twin.device.rig import PivotDisturbance, RigModel
from pendulum_twin.device.wire import Sample, format_pulse, parse_line
from pendulum_twin.estimate.kalman import _reading, likeliest_cart_mode
from pendulum_twin.physics import dynamics, sensors
from pendulum_twin.physics.conventions import wrap_scalar
from pendulum_twin.physics.layout import N_STATE, S_I, S_TH, S_THD, S_X, S_XD
from pendulum_twin.physics.param_files import preset
from pendulum_twin.rig.closed_loop import SampleClock, run_in_process

RIG = preset("rig")
#: one reading's angle noise [rad]: the accelerometer's counts over its counts per g
SIGMA_READING = RIG.sensors.accel_noise / RIG.sensors.accel_counts_per_g


def _best_rate_error(params, torque, corner, sigma, period):
    """The steady-state standard deviation [rad/s] of theta_dot that the Kalman filter of
    the linearised rod (cart held) reaches from angle readings of noise ``sigma`` [rad]
    every ``period`` [s], the rod driven by a pivot torque of rms ``torque`` [N m] through
    :class:`PivotDisturbance`'s low-pass (``corner`` [Hz]): no filter does better."""
    pend = params.pendulum
    jp = pend.inertia + pend.mass * pend.length ** 2
    a = pend.mass * params.world.g * pend.length / jp
    w, z = 2 * math.pi * corner, PivotDisturbance.DAMPING
    # [phi, phi_dot, tau, tau_dot]; white noise of density q on tau_ddot gives tau's rms
    A = np.array([[0, 1, 0, 0], [a, 0, 1 / jp, 0], [0, 0, 0, 1], [0, 0, -w * w, -2 * z * w]])
    q = 4 * z * w ** 3 * torque ** 2
    n = 4
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n], M[n:, n:] = -A, A.T
    M[3, n + 3] = q  # Van Loan: the noise enters tau_dot
    E = linalg.expm(M * period)
    phi = E[n:, n:].T
    Q = phi @ E[:n, n:]
    H = np.array([[1.0, 0, 0, 0]])
    P = linalg.solve_discrete_are(phi.T, H.T, Q, np.array([[sigma ** 2]]))
    P = P - P @ H.T @ H @ P / (P[0, 0] + sigma ** 2)  # after the reading
    return math.sqrt(P[1, 1])


class Recorder:
    """The controller as it is, with the tracker's estimate and the rig's true state kept
    at each sample."""

    def __init__(self, controller, model):
        self.c, self.model = controller, model
        self.actuation, self.name = controller.actuation, controller.name
        self.rows = []

    def reset(self):
        self.c.reset()

    def __call__(self, obs):
        cmd = self.c(obs)
        self.rows.append((self.c.tracker.x.copy(), self.model.s[:4].copy()))
        return cmd


def test_while_balancing_the_estimate_is_as_good_as_the_sensor_allows():
    """Balancing on its own estimate (letters firmware, the twin's rig with a pivot
    disturbance of twice its dry friction): wherever the cart stands still (held at this
    sample and the one before, so the reading carries no cart acceleration) the angle is
    better than one reading, the rate within 1.5 times the best any filter of these
    readings reaches against this disturbance; and a cart held at a sample is read as held
    (at 0.05 m/s it would move a count a sample, which the encoder shows)."""
    torque = 2 * RIG.pendulum.dry
    up = np.zeros(N_STATE)
    up[S_TH] = math.pi + 0.03
    model = RigModel(RIG, firmware="letters", seed=4, disturbance=torque, state=up)
    rec = Recorder(PulseSwingUp(RIG, Actuation("letters"), mode="balance"), model)
    run_in_process(rec, model, RIG, 10.0)
    est, true = (np.array(a) for a in zip(*rec.rows))
    held = true[:, S_XD] == 0.0
    still = held & np.roll(held, 1)
    upright = np.abs([wrap_scalar(th - math.pi) for th in true[:, S_TH]]) < 0.3
    assert upright.all()  # it balanced throughout
    assert still.sum() > 100 and (~held).sum() > 50  # at rest and pulsing
    err_th = np.array([wrap_scalar(v) for v in est[still, S_TH] - true[still, S_TH]])
    err_thd = est[still, S_THD] - true[still, S_THD]
    assert np.sqrt(np.mean(err_th ** 2)) < SIGMA_READING
    best = _best_rate_error(RIG, torque, model.disturbance_corner, SIGMA_READING, SAMPLE_PERIOD)
    assert np.sqrt(np.mean(err_thd ** 2)) < 1.5 * best
    # no cart read as sliding where it is held: at a count a sample the encoder would show
    # it (the EKF alone read 0.085 m/s here: its white noise on a cart its friction holds)
    assert np.max(np.abs(est[held, S_XD])) < RIG.sensors.encoder_metres_per_count / SAMPLE_PERIOD


def test_a_braking_cart_near_the_clip_is_read_as_sliding():
    """At the bottom of a swing a braking cart tilts the reading to near +2 g.  A forecast
    slightly off has its sliding reading clipped; it is still the likeliest mode (the
    stuck cart's reading is 1 rad off), as the rig's own mode says."""
    quiet = RIG.replace({"sensors.accel_noise": 0.0})
    p, sa = RIG.to_array(), sensors.sensor_array(RIG)
    s = np.zeros(N_STATE)
    s[S_X], s[S_XD], s[S_TH], s[S_THD] = 0.0, -0.6, 0.65, 0.36
    s[S_I] = dynamics.motor_current(s[S_XD], 0.0, 0.0, p)
    reading = RigModel(quiet, state=s.copy()).read()  # no history: it shows this state
    assert max(reading.ax, reading.az) < sensors.COUNT_MAX  # the reading itself is not clipped
    z = float(sensors.reading_angle(reading.ax, reading.az, sa))
    sx_true, sth = dynamics.friction_modes(*s[:4], s[S_I], p)
    forecast = s[:4].copy()
    forecast[S_TH] -= 0.05
    _, clipped = _reading(forecast, 0.0, p, sa, 0.0, sx_true, sth)
    assert sx_true == -1 and clipped  # the case: sliding, and the forecast's reading clipped
    assert likeliest_cart_mode(forecast, z, 0.0, p, sa, 0.0, 0.0125)[0] == sx_true


def test_a_garbled_line_is_not_taken_for_the_pulse_asked_for():
    """letters over a 60 ms link: a pulse asked for at a sample starts 60 ms later; the
    line after the asking sample is lost (garbled), so the next comes two periods later,
    a gap a 50 ms pulse would fit.  The tracker places the pulse where it ran (the gap
    that ends at the rig's pulse end), not in the lost line's gap."""
    model = RigModel(RIG, firmware="letters", seed=1)
    fw = Firmware(model, latency_ms=60)
    tr = PulseTracker(RIG, Actuation("letters"))
    ran_at, asks, lost = {}, {8: 50, 40: -50}, 41  # sample index: pulse asked; the line lost
    k = 0
    while k < 60:
        tick, line, _ = fw.emit()
        k += 1
        if k - 1 == lost:
            continue
        sample = parse_line(line, "letters")
        ran = tr.observe(Observation(tick / 1000.0, float(sample.encoder), float(sample.ax), float(sample.az)))
        if ran:
            ran_at[ran] = tick
        if k - 1 in asks:
            tr.asked(asks[k - 1], tick / 1000.0)
            fw.receive(format_pulse(asks[k - 1], "letters"), tick)
    ends = {ms: start + abs(ms) for start, ms in model.pulses}
    assert ran_at == ends  # each placed at the sample that ends it
    assert abs(tr.latencies[-1] - 0.060) < 0.0015


def test_the_millis_clock_tells_a_lost_line_from_a_short_pulse():
    """millis gives no time: a gap of 50 ms with a 40 ms pulse in flight is a lost line
    (two 25 ms loops), not the pulse (whose gap is a loop and its length, 65 ms)."""
    s = Sample(0, 0, -1000, 0, None)
    for gap, pending, expected in ((0.050, 40, 0.050), (0.065, 40, 0.065), (0.050, 0, 0.050), (0.030, 5, 0.030)):
        clock = SampleClock()
        clock.time(s, 0.0)
        assert abs(clock.time(s, gap, pending) - expected) < 1e-9, (gap, pending)

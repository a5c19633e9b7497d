"""Contact mechanics written once: the end stops in every wrapper, and static friction.

The step (:mod:`pendulum_twin.integrate.fixed_step`), the derivatives
(:func:`pendulum_twin.physics.dynamics.derivatives`), the environments' sensor model and
the estimator all take their contact modes from :mod:`pendulum_twin.physics.contact`;
these tests check that they agree where it matters (a cart on an end stop) and that the
static friction (break-away above the kinetic level) does what its law says.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pendulum_twin import preset, simulate
from pendulum_twin.integrate import fixed_step
from pendulum_twin.physics import dynamics, layout
from pendulum_twin.physics.dynamics import derivatives


@pytest.fixture(scope="module")
def lab1():
    return preset("lab1")


def _on_stop(p, side=+1):
    return np.array([side * p.track.half_length, 0.0, 0.2, 0.0, 0.0])


@pytest.mark.parametrize("side", [+1, -1])
def test_derivatives_equal_the_steps_acceleration_on_an_end_stop(lab1, side):
    """A cart at rest on a stop, driven into it at full voltage: the step keeps it there,
    and the derivatives say x_ddot = 0 (they said 0.97 m/s^2 when the modes ignored the stops)."""
    p = lab1
    s = _on_stop(p, side)
    u = side * 12.0
    d = derivatives(s, u, p)
    assert d[1] == 0.0 and d[0] == 0.0
    nxt = fixed_step.step(*s, u, p.to_array(), 1e-3, fixed_step.RK4)
    assert nxt[0] == s[0] and nxt[1] == 0.0
    # the rod still swings under gravity (theta = 0.2 rad): its acceleration is the held-cart one
    assert d[3] == pytest.approx(-p.pendulum.mass * p.world.g * p.pendulum.length * math.sin(0.2)
                                 / p.J_p, rel=1e-12)
    # pulled away from the stop, the cart leaves it
    assert derivatives(s, -u, p)[1] * side < 0


def test_sensor_reading_on_a_stop_equals_the_reading_at_rest_mid_track():
    """The environments' accelerometer model reads no cart acceleration for a cart at rest
    on a stop while the motor pushes it there (it read 36 counts of accel_x before)."""
    gym = pytest.importorskip("gymnasium")  # noqa: F841
    from pendulum_twin.envs import _kernels as K
    from pendulum_twin.envs.config import build

    cfg = build("rig", obs_mode="sensors", sensor_noise=False)
    p, sa, vec = cfg.pnom.copy(), cfg.sa, cfg.cfg
    rk = np.zeros(3, dtype=np.uint64)
    xmax = p[layout.P_XMAX]
    on_stop, mid = np.zeros(3, dtype=np.float32), np.zeros(3, dtype=np.float32)

    def observe(s, u, obs):
        tt = np.zeros(K.N_TT)
        tt[K.TT_SHOWN:K.TT_SHOWN + 5] = s  # the state the accelerometer shows: this one
        K._observe(p, s, sa, vec, rk, tt, u, obs)

    observe(np.array([xmax, 0.0, 0.0, 0.0, 0.0]), math.inf, on_stop)
    observe(np.array([0.0, 0.0, 0.0, 0.0, 0.0]), 0.0, mid)
    assert on_stop[0] == mid[0] and on_stop[1] == mid[1]
    # and mid-track the same push does accelerate the cart (the test can fail)
    pushed = np.zeros(3, dtype=np.float32)
    observe(np.array([0.0, 0.0, 0.0, 0.0, 0.0]), math.inf, pushed)
    assert abs(pushed[0] - mid[0]) > 20


def _static(p, ratio):
    return p.replace({"cart.static_ratio": ratio})


def test_break_away_needs_the_static_force(lab1):
    """A held cart breaks away only when the force to hold it exceeds F_s = ratio * F_c."""
    p0 = lab1.replace({"cart.dry": 0.3, "pendulum.dry": 0.0})
    pa = p0.to_array()
    stall = p0.motor.k / p0.drive.pulley_radius * 12.0 / p0.motor.resistance  # N at rest, full drive
    assert 0.3 < stall < 0.6
    ratio = 2.0  # static limit 0.6 N, above the stall force
    ps = _static(p0, ratio).to_array()
    for arr, moves in ((pa, True), (ps, False)):
        i = dynamics.motor_current(0.0, 0.0, 12.0, arr)
        sx, _ = dynamics.friction_modes(0.0, 0.0, 0.0, 0.0, i, arr)
        assert (sx != 0) == moves


def test_once_sliding_the_dry_force_is_the_kinetic_one(lab1):
    """A cart that broke away against F_s = 2 F_c slides against F_c: its deceleration
    while coasting is F_c / M_eq (the rod left out of the balance, m ~ 0)."""
    p = _static(lab1.replace({"cart.dry": 1.0, "pendulum.mass": 1e-9, "cart.viscous": 0.0,
                              "motor.viscous": 0.0}), 2.0)
    pa = p.to_array()
    m_eq = p.cart.mass + p.pendulum.mass + p.motor.inertia / p.drive.pulley_radius ** 2
    for v in (0.01, 0.5):
        xdd, _ = dynamics.accelerations(v, 0.0, 0.0, 0.0, pa, 1, 1)  # coasting: i = 0
        assert -xdd * m_eq == pytest.approx(1.0, rel=1e-6)


def test_static_friction_only_removes_energy_and_rk4_keeps_its_order(lab1):
    """A pushed cart with static friction 1.8 x the kinetic slides to rest and, with the
    rod swinging on it, is held or breaks away against the static level: the mechanical
    energy never rises while coasting, and RK4 still converges at order 4."""
    p = _static(lab1.replace({"drive.pulley_radius": 0.01, "cart.dry": 2.0, "pendulum.dry": 0.004,
                              "track.half_length": 10.0}), 1.8)
    x0 = [0.0, 0.6, 1.0, 0.0, 0.0]
    tr = simulate(p, x0, None, duration=1.5, dt=5e-4, idle="coast")
    assert tr.x_dot[-1] == 0.0
    assert np.all(np.diff(tr.energy) <= 1e-9)
    ref = simulate(p, x0, None, duration=1.5, dt=2.5e-5, idle="coast")
    dts = (0.004, 0.002, 0.001, 0.0005)
    errs = []
    for dt in dts:
        tr = simulate(p, x0, None, duration=1.5, dt=dt, idle="coast")
        errs.append(np.max(np.abs(tr.states[-1, :4] - ref.states[-1, :4])))
    slope = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    assert slope > 3.5, (errs, slope)


def test_the_static_level_changes_the_break_away_only(lab1):
    """While both bodies slide, a static ratio changes nothing, bit for bit; once a body
    has stopped, the higher static level holds it where plain Coulomb lets it go."""
    p = lab1.replace({"drive.pulley_radius": 0.01, "cart.dry": 0.6, "pendulum.dry": 0.0,
                      "track.half_length": 10.0})
    x0 = [0.0, 0.3, 1.5, 0.0, 0.0]
    a = simulate(p, x0, None, duration=1.5, idle="coast")
    b = simulate(_static(p, 3.0), x0, None, duration=1.5, idle="coast")
    first_stop = int(np.flatnonzero(a.x_dot <= 0.0)[0])  # the step in which the cart first stops
    assert first_stop > 50 and np.array_equal(a.states[:first_stop], b.states[:first_stop])
    held_a, held_b = np.count_nonzero(a.x_dot == 0.0), np.count_nonzero(b.x_dot == 0.0)
    assert held_b > held_a  # the swinging rod breaks a Coulomb cart loose more often

"""The Lab-1 DigitalTwin: Lab-1 code runs unchanged, on the core, without the skeleton's bugs."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest

from pendulum_twin import preset, simulate
from pendulum_twin.errors import MissingExtraError, ParameterError, ScheduleError
from pendulum_twin.lab import DigitalTwin
from pendulum_twin.physics import dynamics
from pendulum_twin.sim.schedule import from_pulses

pygame = pytest.importorskip("pygame")


def drive_like_lab_script(twin: DigitalTwin, presses: dict[int, int], n_steps: int):
    """What Lab_1_model_simulation.py does: step() in a loop, perform_action on KEYDOWN."""
    rows = []
    for k in range(n_steps):
        theta, theta_dot, x_pivot, acc = twin.step()
        rows.append((theta, theta_dot, x_pivot, acc))
        if k in presses:  # a KEYDOWN event handled after the step, as in the script
            direction, duration = twin.actions[presses[k]]
            twin.perform_action(direction, duration)
    return np.array(rows)


def test_lab_script_loop_matches_the_core():
    twin = DigitalTwin()
    # 'k' (right 100 ms) after step 20, then 'a' (left 200 ms) while it still drives, then 'j'
    presses = {19: pygame.K_k, 29: pygame.K_a, 200: pygame.K_j}
    rows = drive_like_lab_script(twin, presses, 600)
    dt = twin.delta_t
    # the same presses through the core's simulate: press times are step ends; the
    # firmware queue starts 'a' when 'k' has finished
    pulses = [((k + 1) * dt, int(math.copysign(twin.actions[key][1], 1 if twin.actions[key][0] == "right" else -1)))
              for k, key in presses.items()]
    tr = simulate(twin.params, None, from_pulses(pulses), duration=600 * dt, dt=1e-3)  # the default preset
    np.testing.assert_allclose(rows[:, 2], tr.x[5::5], rtol=0, atol=1e-12)
    np.testing.assert_allclose(rows[:, 0], tr.theta[5::5], rtol=0, atol=1e-12)
    # and it is physical: the right press moves the cart right and the bob lags behind (theta < 0)
    k_end = 20 + 100 // 5  # the 'k' pulse is over, the queued 'a' begins
    assert rows[k_end, 2] > 0.0 and rows[k_end, 0] < 0.0
    assert rows[-1, 2] < 0.0  # 200 ms left beats 100 + 50 ms right
    assert 0.01 < np.max(np.abs(rows[:, 0])) < 0.5 * math.pi  # a swing, not over the top (rig: 0.54 rad)


def test_get_theta_double_dot_is_the_second_equation_of_motion():
    p = preset("lab1").replace({"pendulum.viscous": 3e-3})
    twin = DigitalTwin(p)
    twin.theta, twin.theta_dot = 0.4, -0.7
    twin.perform_action("right", 100)
    for _ in range(5):
        twin.step()
    xdd = twin.cart_acceleration
    th, thd = twin.theta, twin.theta_dot
    m, l, g = p.pendulum.mass, p.pendulum.length, p.world.g
    expected = -(m * l * math.cos(th) * xdd + m * g * l * math.sin(th) + 3e-3 * thd) / (p.pendulum.inertia + m * l * l)
    assert twin.get_theta_double_dot(th, thd) == pytest.approx(expected, rel=1e-12)
    # and it is the coupled core's theta_ddot at the present state
    assert twin.get_theta_double_dot(th, thd) == pytest.approx(twin.theta_double_dot, rel=1e-12)
    assert xdd > 0.0  # driving right


def test_lab1_mode_cart_term_and_dry_friction():
    p = preset("lab1").replace({"pendulum.dry": 0.01})
    twin = DigitalTwin(p, mode="lab1")
    twin.currentmotor_acceleration = 200.0  # rad/s^2 -> x_ddot = r alpha = 10 m/s^2
    m, l, g, jp = p.pendulum.mass, p.pendulum.length, p.world.g, p.J_p
    th, thd = 0.3, 0.5
    expected = -(m * l * math.cos(th) * 10.0 + m * g * l * math.sin(th) + 1e-3 * thd + 0.01) / jp
    assert twin.get_theta_double_dot(th, thd) == pytest.approx(expected, rel=1e-12)
    # at rest inside the stiction band (no cart acceleration) the rod stays put
    twin.currentmotor_acceleration = 0.0
    small = 0.5 * math.asin(0.01 / (m * g * l))
    assert twin.get_theta_double_dot(small, 0.0) == 0.0
    assert twin.get_theta_double_dot(3 * small, 0.0) < 0.0


def test_predefined_profile_is_eq6_with_the_listings_deceleration():
    twin = DigitalTwin(mode="lab1", profile="predefined", delta_t=0.001, a_m=2.0)
    prof = twin.update_motor_accelerations("right", 0.2)
    tf, t1 = 0.2, 0.05
    assert prof.t[-1] == pytest.approx(tf)
    assert prof.alpha[0] == 0.0 and abs(prof.alpha[-1]) < 1e-12  # zero at t_f: (t - t2)(t - t_f)
    assert prof.alpha[25] == pytest.approx(2.0)  # the peak a_m at t1 / 2
    assert np.all(prof.alpha[60:140] == 0.0)
    assert prof.alpha[175] == pytest.approx(-2.0)  # mirrored
    # integrated with dx = delta_t: omega(t1) = 2 a_m t1 / 3 and back to 0 at t_f
    assert prof.omega[50] == pytest.approx(2 * 2.0 * t1 / 3, rel=1e-3)
    assert abs(prof.omega[-1]) < 1e-12
    # the motor angle: the cruise phase alone turns omega_max * (t2 - t1)
    assert prof.phi[-1] == pytest.approx(2 * 2.0 * t1 / 3 * (0.15 - 0.05) + 2 * 2.0 * t1 / 3 * t1, rel=2e-3)


def test_lab1_overlapping_presses_queue_and_the_position_is_not_accumulated():
    twin = DigitalTwin(mode="lab1", profile="real")
    r = twin.R_pulley
    single = DigitalTwin(mode="lab1", profile="real").update_motor_accelerations_real("right", 0.1)
    twin.perform_action("right", 100)
    for _ in range(5):
        twin.step()
    twin.perform_action("right", 100)  # while the first still runs
    n = len(twin.future_motor_accelerations)
    assert n == len(twin.future_motor_velocities) == len(twin.future_motor_positions) == 15 + 20
    for _ in range(60):
        twin.step()
    # each profile is a full one: the travel is r (phi_1 + phi_2), not the sum over steps
    assert twin.x_pivot == pytest.approx(2 * r * single.phi[-1], rel=1e-12)
    assert twin.x_pivot < 0.2 * r * np.sum(single.phi)


def test_real_profile_left_mirrors_right():
    twin = DigitalTwin(mode="lab1")
    right = twin.update_motor_accelerations_real("right", 0.15)
    left = DigitalTwin(mode="lab1").update_motor_accelerations_real("left", 0.15)
    np.testing.assert_array_equal(left.alpha, -right.alpha)


def test_physical_mode_profiles_only_report_and_the_future_lists_are_the_prediction():
    twin = DigitalTwin()
    prof = twin.update_motor_accelerations_real("right", 0.1)
    assert np.max(prof.alpha) > 0 and twin.future_motor_accelerations == []
    twin.step()
    assert twin.x_pivot == 0.0  # nothing moved
    twin.perform_action("left", 50)
    predicted = list(twin.future_motor_positions)
    assert len(predicted) == 10
    got = []
    for _ in range(10):
        twin.step()
        got.append(twin.x_pivot / twin.R_pulley)
    np.testing.assert_allclose(got, predicted, rtol=0, atol=1e-15)
    assert got[-1] < 0.0


def test_attribute_parameters_are_validated_by_the_core():
    twin = DigitalTwin()
    with pytest.raises(ParameterError, match=r"DigitalTwin\.l: parameter pendulum\.length = -0\.2 .*allowed range"):
        twin.l = -0.2
    l0 = twin.params.pendulum.length
    assert twin.l == l0  # unchanged
    twin.mp = 0.2
    assert twin.params.pendulum.mass == 0.2 and twin.params.J_p == pytest.approx(
        twin.I + 0.2 * l0 ** 2)
    with pytest.raises(ParameterError, match="delta_t"):
        DigitalTwin(delta_t=0.0)
    with pytest.raises(ParameterError, match="mode 'lab2'"):
        DigitalTwin(mode="lab2")
    with pytest.raises(ScheduleError, match="direction 'up'"):
        twin.perform_action("up", 100)
    with pytest.raises(ScheduleError, match="duration"):
        twin.perform_action("left", -5)


def test_no_window_and_no_pygame_unless_render():
    code = ("import sys; from pendulum_twin.lab import DigitalTwin; t = DigitalTwin(); "
            "t.perform_action('right', 100); [t.step() for _ in range(50)]; "
            "print('pygame' in sys.modules)")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.strip() == "False"


def test_render_draws_in_a_real_pygame_window(monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    twin = DigitalTwin()
    twin.theta = 0.5
    try:
        surface = twin.render(twin.theta, twin.x_pivot)
        assert surface.get_size() == (1000, 600)
        # the bob is drawn where theta puts it (red circle right of the pivot for theta > 0)
        scale, rod = 400.0, 2 * twin.l
        bx, by = 500 + scale * rod * math.sin(0.5), 330 + scale * rod * math.cos(0.5)
        assert tuple(surface.get_at((int(bx), int(by))))[:3] == (160, 40, 40)
    finally:
        twin.close()


def test_render_without_pygame_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "pygame", None)
    with pytest.raises(MissingExtraError, match=r"pendulum-twin\[viewer\]"):
        DigitalTwin().render()


def test_pendulum_acceleration_matches_the_coupled_solution():
    p = preset("lab1").to_array()
    xd, th, thd, i = 0.3, 1.1, -0.4, 0.5
    xdd, thdd = dynamics.accelerations(xd, th, thd, i, p, 1, 1)
    assert dynamics.pendulum_acceleration(xdd, th, thd, p) == pytest.approx(thdd, rel=1e-13)


def test_lab1_integrators_forward_euler_pumps_energy_as_theory_says():
    """Free small swing, cart still: forward Euler multiplies the energy of a linear
    oscillator by (1 + (w dt)^2) every step; semi-implicit Euler keeps it bounded."""
    p = preset("lab1").replace({"pendulum.viscous": 0.0})
    w2 = p.pendulum.mass * p.world.g * p.pendulum.length / p.J_p
    n, dt = 400, 0.005

    def energy_ratio(integrator: str) -> float:
        twin = DigitalTwin(p, mode="lab1", integrator=integrator, delta_t=dt)
        twin.theta = 1e-3
        e = lambda: 0.5 * p.J_p * twin.theta_dot ** 2 + 0.5 * p.J_p * w2 * twin.theta ** 2
        e0 = e()
        for _ in range(n):
            twin.step()
        return e() / e0

    assert energy_ratio("forward") == pytest.approx((1 + w2 * dt * dt) ** n, rel=1e-4)
    assert abs(energy_ratio("semi-implicit") - 1.0) < 2 * math.sqrt(w2) * dt

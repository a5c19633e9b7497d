"""Control in the twin: pulse-sequence search, LQR balance, energy swing-up, pulse balance.

The parameter set is the calibrated ``rig`` preset (the CLI default).  The provisional
rig-like set used before it was shipped (lab1 with a 10 mm pulley and friction fitted to
the rig's pulse travels) is kept for docs/control.md's secondary numbers and checked here.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import linalg

from pendulum_twin.cli import main
from pendulum_twin.control import search as S
from pendulum_twin.control.lqr import LQRBalance, SwingUpBalance, design_lqr, lqr, riccati_residual
from pendulum_twin.control.pulse_feedback import PulseBalance, discrete_lqr
from pendulum_twin.errors import ParameterError, ScheduleError
from pendulum_twin.physics.conventions import wrap_angle
from pendulum_twin.physics.dynamics import linearize
from pendulum_twin.physics.param_files import preset
from pendulum_twin.sim.metrics import balanced, first_upright, track_clearance, upright_for_good
from pendulum_twin.sim.rollout import simulate
from pendulum_twin.sim.schedule import from_pulses, load_sequence
from pendulum_twin.sim.trajectory import read_csv

PROVISIONAL = {"pendulum.length": 0.19, "pendulum.inertia": 0.1 * 0.4 ** 2 / 12, "drive.pulley_radius": 0.01,
               "motor.k": 0.0313, "cart.viscous": 1.29, "cart.dry": 0.90}


@pytest.fixture(scope="module")
def rig():
    return preset("rig")


def _param_args():
    return ["--preset", "rig"]


@pytest.mark.slow
def test_provisional_set_moves_like_the_rig():
    # the tape-measured travel of a 200 ms pulse on the rig is 17.7 cm (pulse_L200_17.7cm.csv)
    p = preset("lab1").replace(PROVISIONAL)
    tr = simulate(p, None, from_pulses([(0.0, -200)]), duration=1.5)
    assert -0.20 < tr.x[-1] < -0.15


# -- the search problem ---------------------------------------------------------------

def test_commands_match_the_core_schedule(rig):
    """Decoded commands are exactly the core's Schedule of the decoded pulses (queueing too)."""
    prob = S.PulseProblem(rig, max_presses=4, horizon=1.5)
    # presses at 0.1 (200 ms right), 0.15 (queued behind it: starts at 0.3), 0.7 none, 0.9 left 100 ms
    genome = np.array([0.1, 4, 0.05, -2, 0.55, 0, 0.2, -2])
    pulses = prob.pulses(genome)
    assert pulses == [(0.1, 200), (0.3, -100), (0.9, -100)]
    expected = from_pulses(pulses).commands(prob.n_cmd, prob.grid)
    np.testing.assert_array_equal(prob.commands(genome)[0], expected)


def test_actions_encoding_maps_to_lab_indices(rig):
    prob = S.PulseProblem(rig, encoding="actions", horizon=1.0)
    genome = np.array([0, -1, 4, -4, 2])
    assert S.action_indices(prob, genome) == [0, 1, 8, 4, 6]
    assert prob.pulses(genome) == [(0.2, -50), (0.4, 200), (0.6, -200), (0.8, 100)]


def test_assess_scores_upright_box_and_stops(rig):
    prob = S.PulseProblem(rig, horizon=0.02, grid=0.005)
    n = prob.n_cmd + 1
    states = np.zeros((3, n, 5))
    states[:, :, 2] = math.pi + 0.5  # far from upright ...
    states[0, 2:, 2] = 3 * math.pi + 0.05  # ... rig 0 enters the box (a full turn later) at k = 2
    states[1, 3:, 2] = math.pi
    states[1, :, 3] = 1.5  # rig 1 at the right angle, too fast
    states[2, 1:, 2] = math.pi
    states[2, 1, 0] = rig.track.half_length  # rig 2 upright, but the cart touched the stop
    cost, success, t_up, _ = prob.assess(states)
    assert success.tolist() == [True, False, False]
    assert t_up[0] == pytest.approx(2 * prob.grid)
    assert cost[1] == pytest.approx(prob.horizon + 1.5)  # d = max(0 / 0.1, 1.5 / 1)
    assert cost[2] > prob.horizon + 1.0


def test_bad_problem_input_is_named(rig):
    with pytest.raises(ScheduleError, match="encoding 'keys'"):
        S.PulseProblem(rig, encoding="keys")
    with pytest.raises(ScheduleError, match="max_presses"):
        S.PulseProblem(rig, max_presses=0)
    with pytest.raises(ScheduleError, match="dt = 0.003"):
        S.PulseProblem(rig, dt=0.003)
    with pytest.raises(ParameterError, match="spread"):
        S.sample_params(rig, 3, spread=-0.1)


# -- the search ------------------------------------------------------------------------

@pytest.mark.parametrize("method", ["ga", "cem", "de"])
def test_search_is_deterministic_for_a_seed(rig, method):
    runs = [S.search(S.PulseProblem(rig, horizon=2.0), method, seed=3, evaluations=400, pop_size=40)
            for _ in range(2)]
    np.testing.assert_array_equal(runs[0].genome, runs[1].genome)
    np.testing.assert_array_equal(runs[0].history[:, :2], runs[1].history[:, :2])
    other = S.search(S.PulseProblem(rig, horizon=2.0), method, seed=4, evaluations=400, pop_size=40)
    assert not np.array_equal(other.genome, runs[0].genome)


def test_search_improves_on_random_sequences(rig):
    prob = S.PulseProblem(rig, horizon=3.0)
    rng = np.random.default_rng(0)
    random_best = prob.evaluate(rng.uniform(prob.lower, prob.upper, (400, prob.dim))).min()
    res = S.search(prob, "cem", seed=0, evaluations=2000)
    assert res.cost < random_best
    assert np.all(np.diff(res.history[:, 1]) <= 0)  # best so far never worsens


def test_lab_ga_stops_at_pi(rig):
    res = S.search(S.PulseProblem(rig, horizon=3.0), "lab-ga", seed=0, evaluations=4000, pop_size=100)
    assert res.cost == pytest.approx(-math.pi)  # max |theta| capped at pi: the Lab's stop
    assert res.history[-1, 0] < 4000


@pytest.mark.slow
def test_found_sequence_replays_through_simulate_cli(rig, tmp_path):
    seq = tmp_path / "seq.json"
    code = main(["control", "swingup", *_param_args(), "--evaluations", "3000", "--pop-size", "50",
                 "--test-sets", "20",
                 "--seed", "0", "--out", str(seq)])
    assert code == 0
    data = json.loads(seq.read_text())
    assert data["time_to_upright"] is not None and data["time_to_upright"] <= 4.0
    assert 1 <= len(data["keys"]) <= 10
    assert all(k in "asdf;lkj" for _, k in data["keys"])
    out = tmp_path / "run.csv"
    assert main(["simulate", *_param_args(), "--sequence", str(seq), "--init", "", "--duration", "4",
                 "--out", str(out), "--plot", "none"]) == 0
    tr = read_csv(out)
    t_up = first_upright(tr.t, tr.states)
    assert t_up == pytest.approx(data["time_to_upright"], abs=0.006)  # states checked every 5 ms in the search
    # and the same through the library, from the file
    tr2 = simulate(rig, None, load_sequence(seq), duration=4.0)
    assert first_upright(tr2.t, tr2.states) == pytest.approx(t_up, abs=1e-9)


def test_replay_on_sampled_sets(rig):
    prob = S.PulseProblem(rig, horizon=3.0)
    res = S.search(prob, "cem", seed=0, evaluations=1500)
    sets = S.sample_params(rig, 10, 0.0, seed=1)  # zero spread: all nominal
    rep = S.replay(prob, res.genome, sets)
    assert len(set(rep.time_to_upright.tolist())) == 1
    spread = S.sample_params(rig, 10, 0.03, seed=1)
    assert len({q.pendulum.length for q in spread}) == 10
    assert all(abs(q.pendulum.length / rig.pendulum.length - 1) <= 0.06 + 1e-12 for q in spread)


# -- LQR ---------------------------------------------------------------------------------

def test_lqr_double_integrator_analytic():
    # x'' = u, Q = I, R = 1: K = [1, sqrt(3)] (textbook closed form)
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    K, P = lqr(A, B, np.eye(2), np.eye(1))
    np.testing.assert_allclose(K, [[1.0, math.sqrt(3.0)]], rtol=1e-10)
    np.testing.assert_allclose(P, [[math.sqrt(3.0), 1.0], [1.0, math.sqrt(3.0)]], rtol=1e-10)


def test_lqr_gains_match_scipy_riccati(rig):
    d = design_lqr(rig)
    A, B = linearize(rig)
    P = linalg.solve_continuous_are(A, B, d.Q, d.R)
    np.testing.assert_allclose(d.K, np.linalg.solve(d.R, B.T @ P), rtol=1e-9)
    assert d.residual < 1e-10
    assert riccati_residual(A, B, d.Q, d.R, P + 1e-3 * np.eye(4)) > 1e-6  # the residual can fail
    assert np.max(d.open_poles.real) > 0  # upright is unstable ...
    assert d.stable and np.max(d.poles.real) < 0  # ... and the LQR closed loop is not


@pytest.mark.parametrize("x0", [[0.0, 0.0, math.pi + 0.1, 0.0], [0.05, 0.0, math.pi - 0.08, 0.3],
                                [-0.05, 0.1, math.pi, -0.5]])
def test_lqr_stabilises_the_nonlinear_twin(rig, x0):
    tr = simulate(rig, x0, LQRBalance(rig), duration=6.0, control_dt=0.005)
    t_in, held = upright_for_good(tr.t, tr.states)
    assert t_in < 2.0 and held > 4.0
    err = np.abs(wrap_angle(tr.theta - math.pi))
    assert err[tr.t > 4].max() < 0.02  # settles close to upright (dry friction leaves a little)
    assert track_clearance(tr.states, rig) > 0.05


@pytest.mark.parametrize("x0", [[0.0, 0.0, math.pi + 0.03, 0.0], [0.02, 0.0, math.pi - 0.02, 0.1]])
def test_lqr_stabilises_lab1_from_small_offsets(x0):
    # lab1's drive (50 mm pulley) gives about a ninth of the rig's force: only small offsets are
    # caught within 12 V, but the design is the same code on the other parameter set
    p = preset("lab1")
    tr = simulate(p, x0, LQRBalance(p), duration=6.0, control_dt=0.005)
    t_in, held = upright_for_good(tr.t, tr.states)
    assert t_in < 2.0 and held > 4.0
    assert np.abs(wrap_angle(tr.theta - math.pi))[tr.t > 4].max() < 0.02


def test_no_control_falls(rig):
    # the test above could not pass for a rig that balances by itself
    tr = simulate(rig, [0.0, 0.0, math.pi + 0.1, 0.0], None, duration=3.0)
    assert np.abs(wrap_angle(tr.theta - math.pi)).max() > 1.0


def test_energy_swing_up_then_lqr_from_rest(rig):
    ctrl = SwingUpBalance(rig)
    tr = simulate(rig, None, ctrl, duration=35.0, control_dt=0.005)
    t_in, held = upright_for_good(tr.t, tr.states)
    assert t_in < 5.0 and held >= 30.0
    assert track_clearance(tr.states, rig) > 0.02
    assert np.abs(tr.commands).max() <= rig.drive.supply_voltage + 1e-9
    assert ctrl.switches[0][1] == "balance"


# -- pulse balance -------------------------------------------------------------------------

def test_discrete_lqr_is_stable_for_the_sampled_model(rig):
    K, poles, residual = discrete_lqr(rig, 0.025)
    assert residual < 1e-9
    assert np.abs(poles).max() < 1.0


def test_pulse_balance_holds_with_blocked_sampling(rig):
    ctrl = PulseBalance(rig, sensing="ideal", seed=0)
    tr = simulate(rig, [0.0, 0.0, math.pi + 0.05, 0.0], ctrl, duration=10.0, control_dt=1e-3)
    assert balanced(tr.t, tr.states, rig)  # never 0.2 rad off after 2 s, cart off the stops
    assert np.abs(wrap_angle(tr.theta - math.pi))[tr.t > 2].max() < 0.1
    assert track_clearance(tr.states, rig) > 0.05
    # pulses are whole milliseconds, at most 25 ms, never overlapping a sample
    starts = np.array([t for t, _ in ctrl.pulses])
    lengths = np.array([abs(ms) for _, ms in ctrl.pulses]) / 1000
    assert lengths.max() <= 0.025 + 1e-12
    assert np.all(np.diff(starts) >= np.maximum(lengths[:-1], 0.025) - 1e-9)


@pytest.mark.slow
def test_pulse_balance_with_the_estimator_holds_where_the_raw_accelerometer_falls(rig):
    # the raw atan2 of the counts carries the cart's dry-friction deceleration (up to 0.8 g
    # on rig): the loop falls; the EKF on the same counts, predicted through the pulses
    # the loop applied, keeps it up
    x0 = [0.0, 0.0, math.pi + 0.05, 0.0]
    runs = {}
    for sensing in ("accelerometer", "estimator"):
        ctrl = PulseBalance(rig, sensing=sensing, seed=0)
        runs[sensing] = ctrl, simulate(rig, x0, ctrl, duration=10.0, control_dt=1e-3)
    assert not balanced(runs["accelerometer"][1].t, runs["accelerometer"][1].states, rig)
    ctrl, tr = runs["estimator"]
    assert balanced(tr.t, tr.states, rig) and track_clearance(tr.states, rig) > 0.05
    # the estimate it acted on is the state's: the EKF's final angle within 0.05 rad
    assert abs(wrap_angle(ctrl.ekf.x[2] - tr.theta[-1])) < 0.05


def test_ekf_prediction_from_a_stuck_cart_keeps_a_bounded_covariance(rig):
    # the cart stuck (x_dot exactly 0), the rod moving; a velocity step across 0 flips the
    # dry friction for a whole engine step, which a finite difference would read as a
    # slope of ~1/eps: the predicted spread must stay of the order of the pulse's effect
    from pendulum_twin.estimate.kalman import OnlineEKF
    ekf = OnlineEKF(rig)
    ekf.start([0.0, 0.0, math.pi + 0.05, 0.01])
    ekf.predict(np.r_[np.full(13, -np.inf), np.zeros(12)], 1e-3)
    assert ekf.sd[1] < 0.5 and ekf.sd[3] < 2.0


def test_pulse_balance_without_feedback_falls(rig):
    ctrl = PulseBalance(rig, max_pulse=1e-9)  # every pulse rounds to 0 ms: no control at all
    tr = simulate(rig, [0.0, 0.0, math.pi + 0.05, 0.0], ctrl, duration=4.0, control_dt=1e-3)
    assert not ctrl.pulses and not balanced(tr.t, tr.states, rig)


def test_cli_errors_are_one_line(capsys):
    assert main(["control", "swingup", "--horizon", "-1", "--out", "/dev/null"]) == 2
    err = capsys.readouterr().err
    assert "--horizon -1" in err and err.count("\n") == 1


def test_pulse_balance_robustness_through_the_sweep_machinery_is_the_plain_loop(capsys):
    """``control pulse-balance --robust`` runs its sets as a chunked task of the sweep
    machinery: the same verdicts as the plain loop over the sets, in any chunking."""
    from pendulum_twin.control.pulse_feedback import PulseBalance, PulseBalanceTask
    from pendulum_twin.physics.param_files import preset
    from pendulum_twin.sim.rollout import simulate
    from pendulum_twin.sweep.execute import executor
    rig = preset("rig")
    sets = S.sample_params(rig, 4, 0.05, seed=3)
    x0 = np.array([0.0, 0.0, math.pi + 0.05, 0.0, 0.0])
    task = PulseBalanceTask(rig, tuple(sets), x0, duration=3.0, seed=5)
    plain = []
    for k, q in enumerate(sets):
        tr = simulate(q, x0, PulseBalance(rig, seed=5 + k), duration=3.0, dt=1e-3, control_dt=1e-3)
        plain.append(balanced(tr.t, tr.states, q))
    for size in (1, 3):
        np.testing.assert_array_equal(executor(None, chunk_size=size)(task, 4)["balanced"], plain)
    assert main(["control", "pulse-balance", "--duration", "3", "--robust", "2"]) in (0, 1)
    assert "robust: balanced on" in capsys.readouterr().out

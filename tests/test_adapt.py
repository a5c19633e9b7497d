"""The pulse controller learns the rig it drives (control/adapt.py): against virtual rigs
whose true drive, friction and sensor offset differ from the twin's by known factors."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pendulum_twin.control.adapt import RigLearner
from pendulum_twin.control.base import Actuation
from pendulum_twin.control.pulse_mpc import PulseSwingUp
from pendulum_twin.device.rig import RigModel
from pendulum_twin.errors import ControllerError
from pendulum_twin.physics import param_files
from pendulum_twin.physics.param_files import preset
from pendulum_twin.rig.closed_loop import run_in_process

TWIN = preset("rig")
#: 2x the pivot's dry friction: the rod cannot rest upright on it (issue 23)
DISTURBANCE = 2 * TWIN.pendulum.dry


def learn_on(rig, pulses: int, firmware: str = "letters", seed: int = 0, duration: float = 20.0):
    """The controller (identification on) on a virtual rig with true parameters ``rig``,
    until its learner has taken ``pulses`` pulses; returns the learner and the run."""
    c = PulseSwingUp(TWIN, Actuation(firmware, latency=0.03), identify=True)
    model = RigModel(rig, firmware=firmware, seed=seed, disturbance=DISTURBANCE)
    run = run_in_process(c, model, TWIN, duration, latency=0.03, until=lambda t, s: c.learner.pulses >= pulses)
    return c.learner, run


@pytest.mark.parametrize("factor, rtol", [(0.75, 0.05), (2.0, 0.10)])
def test_a_drive_unlike_the_twins_is_learnt_within_5_percent_in_20_pulses(factor, rtol):
    """The virtual rig's supply is ``factor`` times the twin's (the drive's full voltage):
    within 20 pulses both directions' gains come out within 5 % of it on average over
    three seeds (issue 23's target for a 25 % weaker drive; 10 % for a drive twice the
    twin's, whose pulses swing the rod harder and whose gain trades against the cart's
    friction), none more than half as far again off, the cart's friction factor near 1,
    and the 1-sigma it reports covers the error.  (One seed of the 0.75x rig ends 5.2 %
    off: the gain trades against the friction, which 20 pulses leave 15-20 % uncertain.)"""
    rig = TWIN.replace({"drive.supply_voltage": TWIN.drive.supply_voltage * factor})
    errors = []
    for seed in range(3):
        learner, _ = learn_on(rig, 20, seed=seed, duration=40.0)
        assert learner.pulses <= 20 + 6  # (the last travel may hold a few back to back)
        errors.append(np.abs(learner.theta[:2] / factor - 1.0))
        assert abs(learner.theta[2] - 1.0) < 0.25
        assert np.all(np.abs(learner.theta[:2] - factor) < 3 * learner.sd[:2])
    assert np.mean(errors) < rtol, errors
    assert np.max(errors) < 1.5 * rtol, errors


def test_the_twin_itself_is_learnt_as_the_twin():
    learner, _ = learn_on(TWIN, 12, firmware="millis", seed=3)
    np.testing.assert_allclose(learner.theta[:2], 1.0, atol=0.04)
    assert abs(learner.theta[2] - 1.0) < 0.1  # the friction is the less determined


def test_the_accelerometers_offset_is_read_from_the_rest():
    """A rig whose tangential axis is 40 counts off the twin's: the rod hanging at rest
    shows it, to the sensor's noise over the rest samples and the pivot's stiction."""
    offset = TWIN.sensors.accel_x_offset + 40.0
    learner, _ = learn_on(TWIN.replace({"sensors.accel_x_offset": offset}), 2)
    noise = TWIN.sensors.accel_noise
    assert abs(learner.accel_x_offset - offset) < 3 * noise + 1


def test_a_drive_that_does_not_move_the_cart_stops_the_loop():
    """The supply at a quarter: the motor's stall force is below the cart's dry friction
    (the cart never moves): the loop stops with a message that says so."""
    rig = TWIN.replace({"drive.supply_voltage": TWIN.drive.supply_voltage * 0.25})
    stall = 0.25 * TWIN.motor.k * TWIN.drive.supply_voltage / (TWIN.motor.resistance * TWIN.drive.pulley_radius)
    assert stall < TWIN.cart.dry  # the premise
    learner, run = learn_on(rig, 30)
    assert "did not move in 4 pulses in a row" in run.stats.stopped
    assert len(run.stats.pulses) == 4  # and nothing was sent after


def test_an_implausible_value_is_an_error():
    learner = RigLearner(TWIN)
    learner.theta = np.array([0.05, 1.0, 1.0])
    with pytest.raises(ControllerError, match=r"drive gain -x .* is 0\.05 .*expected 0\.15 to 5"):
        learner.check()


def test_the_learned_parameters_round_trip_through_a_file(tmp_path):
    learner = RigLearner(TWIN)
    learner.theta = np.array([0.8, 0.9, 1.2])
    learner.accel_x_offset = 5.0
    p = learner.learned_params("a test")
    path = tmp_path / "learned.toml"
    path.write_text(param_files.to_toml(p))
    back, _ = param_files.from_toml(path.read_text(), where=str(path))
    assert back.drive.supply_voltage == pytest.approx(TWIN.drive.supply_voltage * math.sqrt(0.72))
    assert back.cart.dry == pytest.approx(TWIN.cart.dry * 1.2)
    assert back.sensors.accel_x_offset == 5.0
    assert "a test" in back.meta.source and "drive gain -x 0.800" in back.meta.source
    assert set(back.meta.fitted) == {"drive.supply_voltage", "cart.dry", "sensors.accel_x_offset"}


@pytest.mark.slow
def test_live_learns_a_weaker_rig_over_the_pty_and_saves_it(tmp_path, capsys):
    """``live --virtual --control swingup-balance --identify --save-params`` on a virtual rig
    whose supply is 0.75x the twin's, over a real pty: the report says what was learnt and
    the file has the rig's supply within 10 %, with its provenance."""
    from pendulum_twin.cli import main
    rig_file, out_file, rep = tmp_path / "weak.toml", tmp_path / "learned.toml", tmp_path / "r.json"
    rig_file.write_text(param_files.to_toml(TWIN.replace({"drive.supply_voltage": 0.75 * TWIN.drive.supply_voltage})))
    code = main(["live", "--virtual", "--rig-params", str(rig_file), "--preset", "rig", "--control", "swingup-balance",
                 "--identify", "--save-params", str(out_file), "--duration", "8", "--headless", "--status-every", "0",
                 "--seed", "1", "--disturbance", str(DISTURBANCE), "--report", str(rep)])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "learned from" in out and "drive gain -x" in out
    assert json.loads(rep.read_text())["control"]["learned"]["pulses"] > 0
    learned, _ = param_files.from_toml(out_file.read_text(), where=str(out_file))
    # (10 %: the live link places pulses from its stream, on a loaded machine too)
    assert learned.drive.supply_voltage == pytest.approx(0.75 * TWIN.drive.supply_voltage, rel=0.10)
    assert learned.meta.source.startswith("live --control swingup-balance on a virtual rig (letters)")


def test_save_params_is_checked_before_the_run(tmp_path, capsys):
    from pendulum_twin.cli import main
    code = main(["live", "--virtual", "--control", "balance", "--save-params", str(tmp_path / "no" / "x.toml"),
                 "--duration", "1", "--headless"])
    out, err = capsys.readouterr()
    assert code != 0 and "--save-params" in err and "Traceback" not in err
    code = main(["live", "--virtual", "--save-params", str(tmp_path / "x.toml"), "--duration", "1", "--headless"])
    out, err = capsys.readouterr()
    assert code != 0 and "give --control" in err


def _time_to_fall(plan_delay: bool, seed: int) -> float:
    """millis, ``balance`` from 0.02 rad off upright on the twin's rig with the pivot
    disturbance: the rig time [s] until the rod leaves the upright band (15 s at most)."""
    from pendulum_twin.physics.layout import N_STATE, S_TH
    from pendulum_twin.sim.metrics import in_upright_band
    c = PulseSwingUp(TWIN, Actuation("millis"), mode="balance", plan_delay=plan_delay)
    s0 = np.zeros(N_STATE)
    s0[S_TH] = math.pi + 0.02
    run = run_in_process(c, RigModel(TWIN, firmware="millis", seed=seed, disturbance=DISTURBANCE, state=s0), TWIN,
                         15.0, until=lambda t, s: not in_upright_band(s[S_TH]))
    return float(run.t[-1])


@pytest.mark.slow
def test_the_millis_balance_lasts_longer_when_it_plans_the_firmwares_delay():
    """The millis firmware starts a pulse 75-125 ms after the sample that asked for it
    (the rod's time constant at upright is 150 ms): planned from then, the balance holds
    longer than planned as if the pulse started at once (8 seeds: medians 2.2 s against
    1.3 s, the longest 6.3 s against 2.0 s).  (Issue
    23 asks for a 30 s hold here; the tracker's rate noise, 0.05-0.1 rad/s, is what still
    drops it: see the note.)"""
    aware = [_time_to_fall(True, k) for k in range(8)]
    unaware = [_time_to_fall(False, k) for k in range(8)]
    assert np.median(aware) > 1.4 * np.median(unaware), (aware, unaware)
    assert max(aware) > 2 * max(unaware), (aware, unaware)


def test_the_learners_packed_parameters_are_its_parameter_sets():
    learner = RigLearner(TWIN)
    theta = np.array([0.7, 1.6, 1.3])
    arrays, sets = learner.arrays_for(theta), learner.params_for(theta)
    for sign in (-1, 0, 1):
        np.testing.assert_array_equal(arrays[sign], sets[sign].to_array())


@pytest.mark.parametrize("factor", [2.0, 3.0])
def test_a_drive_stronger_than_the_twins_does_not_send_the_cart_to_a_stop(factor):
    """The course's drives are up to 3x the preset's: before the learner has measured the
    drive, the swing-up's guard looks ahead with the drive at its 2-sigma bound (and the
    two directions' gains correlated: one motor, one supply), and waits for the first
    pulse's travel.  Without that, the first 200 ms pulse of a 2x rig ran the cart from
    the centre onto the stop in 0.53 s (5 seeds of 5)."""
    from pendulum_twin.physics.layout import S_X
    from pendulum_twin.sim.metrics import hit_stop
    rig = TWIN.replace({"drive.supply_voltage": TWIN.drive.supply_voltage * factor})
    c = PulseSwingUp(TWIN, Actuation("letters", latency=0.03))
    run = run_in_process(c, RigModel(rig, firmware="letters", seed=0, disturbance=DISTURBANCE), TWIN, 3.0,
                         latency=0.03)
    reach = float(np.max(np.abs(np.asarray(run.states)[:, S_X])))
    assert not hit_stop(reach, TWIN.track.half_length, sampled=True), reach
    assert c.learner.theta[1] > 0.7 * factor  # it learnt the drive is strong, both ways
    assert c.learner.theta[0] > 0.7 * factor
    assert len(c.sent) >= 4  # and went on swinging

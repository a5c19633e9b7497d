"""The Controller protocol: the same object on the twin's samples, commands checked."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pendulum_twin import preset, simulate
from pendulum_twin.control.base import StateFeedback, run
from pendulum_twin.control.lqr import LQRBalance
from pendulum_twin.control.pump import EnergyPump
from pendulum_twin.device.commands import Observation, Pulse, Voltage
from pendulum_twin.errors import ControllerError


@pytest.fixture(scope="module")
def rig():
    return preset("rig")


class Scripted:
    """Returns the given commands in turn, then None; records what it saw."""

    name = "scripted"

    def __init__(self, commands):
        self.commands = list(commands)

    def reset(self):
        self.seen: list[Observation] = []
        self._k = 0

    def __call__(self, obs):
        self.seen.append(obs)
        self._k += 1
        return self.commands[self._k - 1] if self._k <= len(self.commands) else None


def test_a_pulse_drives_for_its_length_and_blocks_the_samples(rig):
    c = Scripted([Pulse(200), None, Pulse(-50)])
    tr = run(c, rig, duration=0.5)
    u = tr.commands[:-1]
    assert np.all(u[:200] == math.inf) and np.all(u[200:225] == 0.0)
    assert np.all(u[225:275] == -math.inf) and np.all(u[275:] == 0.0)
    times = [o.t for o in c.seen]
    # no sample during the 200 ms pulse; the 50 ms pulse also blocks the 25 ms sample
    assert times[:4] == pytest.approx([0.0, 0.2, 0.225, 0.275])
    assert c.seen[1].last_command == Pulse(200) and tr.x[200] > 0.01


def test_state_feedback_equals_simulate_with_the_same_law(rig):
    x0 = [0.02, 0.0, math.pi - 0.1, 0.0, 0.0]
    law = LQRBalance(rig)
    a = run(StateFeedback(law), rig, x0, duration=2.0, sample_period=0.005)
    b = simulate(rig, x0, LQRBalance(rig), duration=2.0, control_dt=0.005)
    assert np.array_equal(a.states, b.states)


@pytest.mark.slow
def test_energy_pump_swings_up_from_the_readings(rig):
    """From a 17 degree swing, pulses chosen from the noisy counts alone pump the swing
    past 40 degrees within 8 s, and the cart stays off the stops."""
    c = EnergyPump(rig, math.radians(60))
    tr = run(c, rig, [0, 0, 0.3, 0, 0], duration=12, noise_seed=1)
    late = np.degrees(np.abs(tr.theta[tr.t > 8])).max()
    assert 40 < late < 120
    assert np.abs(tr.x).max() < rig.track.half_length


@pytest.mark.slow
def test_the_pump_with_its_sign_reversed_damps_the_swing(rig):
    class Reversed(EnergyPump):
        def __call__(self, obs):
            cmd = super().__call__(obs)
            return Pulse(-cmd.ms) if cmd else None

    tr = run(Reversed(rig, math.radians(60)), rig, [0, 0, 0.3, 0, 0], duration=12, noise_seed=1)
    assert np.degrees(np.abs(tr.theta[tr.t > 8])).max() < 17


@pytest.mark.parametrize("bad, match", [(3.7, r"returned 3\.7 at the sample t = 0\.000 s"),
                                        ("3", "returned '3'"),
                                        (Voltage, None)])
def test_a_bad_command_names_the_sample(rig, bad, match):
    if bad is Voltage:
        with pytest.raises(ControllerError, match="coasting is not a command"):
            Voltage(math.nan)
        with pytest.raises(ControllerError, match="whole number of milliseconds"):
            Pulse(1.5)
        return
    with pytest.raises(ControllerError, match=match):
        run(Scripted([bad]), rig, duration=0.1)


def test_a_controller_that_raises_stops_the_run_naming_the_sample(rig):
    class Boom(Scripted):
        def __call__(self, obs):
            if obs.t > 0.04:
                raise ValueError("no idea")
            return None

    with pytest.raises(ControllerError, match=r"raised at the sample t = 0\.050 s: ValueError"):
        run(Boom([]), rig, duration=0.2)


def test_too_long_a_pulse_is_refused(rig):
    with pytest.raises(ControllerError, match="2000 ms pulse.*longest allowed is 1000 ms"):
        run(Scripted([Pulse(2000)]), rig, duration=0.1)


def test_state_feedback_refuses_the_real_rig(rig):
    obs = Observation(0.0, 0.0, 0.0, 1024.0)
    with pytest.raises(ControllerError, match="true state"):
        StateFeedback(LQRBalance(rig))(obs)


def test_a_feedback_law_returning_nan_is_an_error_not_a_coast(rig):
    with pytest.raises(ControllerError, match=r"returned nan at t = 0\.01 s"):
        simulate(rig, None, lambda t, s: math.nan if t > 0.005 else 0.0, duration=0.1, control_dt=0.01)


def test_simulate_cli_runs_a_controller_by_name(tmp_path, capsys):
    from pendulum_twin.cli import main
    from pendulum_twin.sim.trajectory import read_csv

    out = tmp_path / "pump.csv"
    assert main(["simulate", "--controller", "energy-pump", "--init", "theta=0.3", "--duration", "10",
                 "--out", str(out), "--plot", "none"]) == 0
    tr = read_csv(out)
    assert np.degrees(np.abs(tr.theta[tr.t > 7])).max() > 40  # pumped from 17 degrees
    assert main(["simulate", "--controller", "energy-pmp", "--out", str(out), "--plot", "none"]) == 2
    err = capsys.readouterr().err
    assert "--controller 'energy-pmp': unknown; did you mean energy-pump?" in err

"""Issue 22, "one closed loop": every entry point that lets a controller drive something
(``control.base.run``, ``control.autopilot.Autopilot``, ``rig.closed_loop.run_in_process``
and the rig's ``ClosedLoop`` of ``live --control``) is ``control.loop.ClosedLoop`` on a
device: the same checks, the same messages, and the arithmetic of before."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from pendulum_twin.control import loop as loop_module
from pendulum_twin.control.autopilot import Autopilot
from pendulum_twin.control.base import Actuation, run
from pendulum_twin.control.loop import ClosedLoop
from pendulum_twin.device.commands import Pulse, Voltage
from pendulum_twin.device.firmware import Firmware
from pendulum_twin.device.rig import RigModel
from pendulum_twin.device.wire import parse_line
from pendulum_twin.errors import ControllerError
from pendulum_twin.physics.param_files import preset
from pendulum_twin.rig import closed_loop as rig_loop
from pendulum_twin.sim.live import LiveTwin

sys.path.insert(0, str(Path(__file__).resolve().parent))
from golden.loops import HERE, loop_runs  # noqa: E402

RIG = preset("rig")


class Answer:
    """Answers ``command`` at the samples from ``after`` s on (None before); ``raises``: an
    exception instead."""

    name = "answer"

    def __init__(self, command=None, raises=None, after=0.04):
        self.command, self.raises, self.after = command, raises, after

    def reset(self):
        self.calls = 0

    def __call__(self, obs):
        self.calls += 1
        if obs.t < self.after:
            return None
        if self.raises is not None:
            raise self.raises
        return self.command


def _twin(c):
    run(c, RIG, duration=0.3)


def _in_process(c):
    r = rig_loop.run_in_process(c, RigModel(RIG, firmware="letters"), RIG, 0.3, actuation=Actuation("letters"))
    # the run goes on braked; the error is what stopped the loop
    raise ControllerError(r.stats.stopped)


def _rig_stream(c):
    loop = rig_loop.ClosedLoop(c, RIG, Actuation("letters"), lambda ms: True)
    fw = Firmware(RigModel(RIG, firmware="letters"))
    for _ in range(12):
        tick, line, _ = fw.emit()
        loop.on_sample(parse_line(line, "letters"), tick / 1000)


def _autopilot(c):
    Autopilot(LiveTwin(RIG, dt=1e-3), c).advance(300)


ENTRY_POINTS = {"run": _twin, "run_in_process": _in_process, "live --control": _rig_stream,
                "autopilot": _autopilot}


@pytest.fixture
def counted(monkeypatch):
    """Counts the samples that went through the one loop's decide."""
    calls = []
    decide = loop_module.ClosedLoop.decide

    def spy(self, obs):
        calls.append(obs.t)
        return decide(self, obs)

    monkeypatch.setattr(loop_module.ClosedLoop, "decide", spy)
    return calls


@pytest.mark.parametrize("entry", ENTRY_POINTS)
def test_every_entry_point_decides_through_the_one_loop(entry, counted):
    c = Answer(raises=ValueError("no idea"))
    with pytest.raises(ControllerError) as err:
        ENTRY_POINTS[entry](c)
    assert counted and len(counted) == c.calls  # every sample the controller saw went through it
    assert err.match(r"^answer raised at the sample t = 0\.050 s: ValueError\('no idea'\)")


@pytest.mark.parametrize("entry", ENTRY_POINTS)
def test_a_command_of_the_wrong_type_is_refused_alike(entry):
    with pytest.raises(ControllerError, match=r"^answer returned 'left' at the sample t = 0\.050 s; "
                                              "expected a Pulse, a Voltage, BRAKE, COAST or None"):
        ENTRY_POINTS[entry](Answer("left"))


@pytest.mark.parametrize("entry, message", [
    ("run", "the longest allowed is 1000 ms"),
    ("run_in_process", "the letters firmware gives pulses of 50, 100, 150, 200 ms"),
    ("live --control", "the letters firmware gives pulses of 50, 100, 150, 200 ms"),
    ("autopilot", "the letters firmware gives pulses of 50, 100, 150, 200 ms")])
def test_a_pulse_the_device_cannot_give_is_refused_alike(entry, message):
    ms = 2000 if entry == "run" else 30
    with pytest.raises(ControllerError, match=rf"^answer asked for a {ms} ms pulse at the sample "
                                              rf"t = 0\.050 s; {message}"):
        ENTRY_POINTS[entry](Answer(Pulse(ms)))


@pytest.mark.parametrize("entry", ["run_in_process", "live --control", "autopilot"])
def test_a_voltage_is_refused_where_only_pulses_go(entry):
    with pytest.raises(ControllerError, match=r"^answer returned Voltage\(volts=3\.0\) at the sample "
                                              r"t = 0\.050 s: .*pulses only"):
        ENTRY_POINTS[entry](Answer(Voltage(3.0)))


def test_a_stopped_loop_decides_nothing_more():
    class Stream:
        def __init__(self):
            self.k, self.acted, self.halted = 0, [], []

        def read(self):
            self.k += 1
            return None if self.k > 5 else loop_module_obs(self.k * 0.025)

        def act(self, command):
            self.acted.append(command)
            return command

        def halt(self, why):
            self.halted.append(why)

    dev = Stream()
    c = Answer(raises=KeyError("x"), after=0.07)
    loop = ClosedLoop(c, dev).run(keep_going=True)
    assert dev.acted == [None, None] and c.calls == 3  # decided at 0.025, 0.05; raised at 0.075
    assert loop.t == pytest.approx([0.025, 0.05, 0.075, 0.1, 0.125])
    assert dev.halted == [loop.stopped] and "t = 0.075 s" in loop.stopped
    with pytest.raises(ControllerError, match="0.025 s"):
        ClosedLoop(Answer(raises=KeyError("x"), after=0.0), Stream()).run()


def loop_module_obs(t):
    from pendulum_twin.device.commands import Observation
    return Observation(t, 0.0, 0.0, 1024.0)


@pytest.mark.slow
def test_the_loops_compute_what_they_did_before_they_were_one():
    """``tests/golden/loops.npz`` was written by the three separate loops (commit 23ca4c3):
    the twin's run, the in-process firmware (both loops, latency and faults) and the
    autopilot give the same numbers bit for bit."""
    before = np.load(HERE / "loops.npz")
    after = loop_runs()
    assert sorted(after) == sorted(before.files)
    for key in before.files:
        if key.startswith(CHANGED_ON_PURPOSE):
            assert after[key].size and not np.all(np.isnan(after[key])), key
            continue
        np.testing.assert_array_equal(after[key], before[key], err_msg=key)


#: Runs a later fix changed on purpose (the rest must still be bit for bit).  Issue 23:
#: the rig's loop held a command back at the sample that ends a pulse (its busy window
#: ran to that sample, and on millis a loop past it), 25-50 ms of every pulse cycle; the
#: in-process runs now send it then, so their pulses and states move.  And the pulse
#: swing-up (the autopilot's too) learns the rig's drive (control/adapt.py) and waits out the rest samples that
#: read the accelerometer's offset: its runs move too.
CHANGED_ON_PURPOSE = ("in_process_letters_", "in_process_millis_", "run_swingup_", "autopilot_")

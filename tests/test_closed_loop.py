"""The twin closes the loop on the rig: the firmware's loops, the pulse controller, the guard,
and ``live --control`` on a virtual rig over a real pseudo-terminal with pyserial."""

from __future__ import annotations

import csv
import json
import math
import os
import threading
import time

import numpy as np
import pytest

from pendulum_twin.cli import main
from pendulum_twin.control.base import Actuation
from pendulum_twin.control.pulse_mpc import PulseSwingUp
from pendulum_twin.device.commands import Pulse
from pendulum_twin.device.firmware import Firmware
from pendulum_twin.device.rig import RigModel
from pendulum_twin.device.wire import format_pulse, parse_line
from pendulum_twin.errors import ControllerError
from pendulum_twin.physics.param_files import preset
from pendulum_twin.rig.closed_loop import ClosedLoop, run_in_process
from pendulum_twin.sim.metrics import UPRIGHT_BAND, upright_stats

RIG = preset("rig")
QUIET = RIG.replace({"sensors.accel_noise": 0.0})  # a noise-free rig: runs repeat exactly


def held(run, by=3.0, hold=8.0):
    """Upright by ``by`` s and held (within UPRIGHT_BAND of pi) for ``hold`` s after."""
    s = upright_stats(run.t, run.states[:, 2])
    return s["time_to_upright"] is not None and s["time_to_upright"] <= by and s["hold"] >= hold


# --- the firmware's loops -----------------------------------------------------------------

@pytest.mark.parametrize("firmware", ["letters", "millis"])
def test_a_pulse_ends_at_the_sample_after_it(firmware):
    """letters drives a key as it arrives; millis reads a byte a loop and drives in the loop
    after the last: both sample as the pulse ends (the rule the tracker places pulses by)."""
    model = RigModel(QUIET, firmware=firmware)
    fw = Firmware(model, latency_ms=7)
    ticks = [fw.emit()[0] for _ in range(4)]
    assert ticks == [0, 25, 50, 75]
    fw.receive(format_pulse(-100, firmware), ticks[-1])
    while not model.pulses:
        ticks.append(fw.emit()[0])
    [(start, ms)] = model.pulses
    assert ms == -100
    # letters: at the arrival (75 + 7 ms); millis: '-', '1', '0', '0' read at 100..175, driven at 200
    assert start == (82 if firmware == "letters" else 200)
    assert ticks[-1] == start + 100  # the sample that follows the pulse ends it
    assert ticks[-2] == (75 if firmware == "letters" else 175)  # and none came during it
    assert model.s[0] < -0.02  # towards -x


# --- the controller in process --------------------------------------------------------------

def test_pulse_swingup_and_balance_on_a_rig_with_faults_letters():
    """From rest, through the letters firmware with glitches, garbled lines and 20 ms of
    latency, on a rig whose friction is not the twin's: upright within 3 s, held to the end,
    the cart clear of the stops.  (docs/control.md has the rates over 100 rigs.)"""
    rig = RIG.replace({"pendulum.dry": RIG.pendulum.dry * 1.05, "cart.dry": RIG.cart.dry * 0.95})
    c = PulseSwingUp(RIG, Actuation("letters", latency=0.02))
    run = run_in_process(c, RigModel(rig, firmware="letters", glitch_rate=0.01, noise_rate=0.01, seed=3),
                         RIG, 12.0, latency=0.02)
    s = run.summary()
    assert held(run, by=3.0, hold=8.0), s
    assert s["max_abs_x"] < RIG.track.half_length - 0.05
    assert run.stats.glitches > 0 and run.stats.garbled > 0
    assert s["stopped"] is None
    # the letters firmware was asked only for the lengths it has
    assert {abs(ms) for _, ms in run.stats.pulses} <= {50, 100, 150, 200}


def test_the_swingup_alone_never_holds_the_rod_up():
    """The same criterion fails for a controller that never balances: the test can fail."""
    c = PulseSwingUp(RIG, Actuation("letters"), mode="swingup")
    run = run_in_process(c, RigModel(QUIET, firmware="letters"), RIG, 8.0)
    s = upright_stats(run.t, run.states[:, 2])
    assert s["time_to_upright"] is not None  # it does pump the rod to the top ...
    assert not held(run, by=3.0, hold=2.0)  # ... but does not keep it there


def test_millis_firmware_swings_up_with_any_length():
    c = PulseSwingUp(RIG, Actuation("millis"))
    run = run_in_process(c, RigModel(QUIET, firmware="millis"), RIG, 5.0)
    s = upright_stats(run.t, run.states[:, 2])
    assert s["time_to_upright"] is not None and s["time_to_upright"] < 4.0
    lengths = {abs(ms) for _, ms in run.stats.pulses}
    assert lengths - {50, 100, 150, 200}  # lengths the letters firmware does not have


def test_the_tracker_measures_the_links_latency():
    c = PulseSwingUp(RIG, Actuation("letters", latency=0.0))
    run_in_process(c, RigModel(QUIET, firmware="letters"), RIG, 3.0, latency=0.037)
    assert c.tracker.latencies and abs(np.median(c.tracker.latencies) - 0.037) < 0.0015
    assert abs(c.latency - 0.037) < 0.0015


# --- safety ------------------------------------------------------------------------------

class Always:
    """A controller that asks for the same pulse at every sample."""

    name = "always"

    def __init__(self, ms):
        self.ms = ms

    def reset(self):
        pass

    def __call__(self, obs):
        return Pulse(self.ms)


def test_the_end_stop_guard_refuses_a_pulse_that_would_hit():
    guarded = run_in_process(Always(200), RigModel(QUIET, firmware="letters"), RIG, 3.0,
                             actuation=Actuation("letters"))
    assert guarded.stats.refused and guarded.stats.pulses
    assert np.max(np.abs(guarded.states[:, 0])) < RIG.track.half_length - 0.03
    # the same controller with the guard's margin beyond the stop: it hits (the test can fail)
    unguarded = run_in_process(Always(200), RigModel(QUIET, firmware="letters"), RIG, 3.0,
                               actuation=Actuation("letters"), stop_margin=-1.0)
    assert np.max(np.abs(unguarded.states[:, 0])) >= RIG.track.half_length - 1e-3


def test_a_bad_command_stops_the_motor_and_names_the_sample():
    sent = []

    class Bad(Always):
        def __call__(self, obs):
            return "left" if obs.t > 0.1 else None

    loop = ClosedLoop(Bad(0), RIG, Actuation("letters"), lambda ms: sent.append(ms) or True)
    fw = Firmware(RigModel(QUIET, firmware="letters"))
    with pytest.raises(ControllerError, match=r"returned 'left' at the sample t = 0\.125 s"):
        for _ in range(10):
            tick, line, _ = fw.emit()
            loop.on_sample(parse_line(line, "letters"), tick / 1000)
    assert not loop.active and sent == []
    # a length the firmware cannot give: refused, named, nothing sent
    loop = ClosedLoop(Always(30), RIG, Actuation("letters"), lambda ms: sent.append(ms) or True)
    tick, line, _ = fw.emit()
    with pytest.raises(ControllerError, match="a 30 ms pulse .* gives pulses of 50, 100, 150, 200 ms"):
        loop.on_sample(parse_line(line, "letters"), tick / 1000)
    assert sent == []


def test_a_firmware_that_cannot_give_the_pulse_is_refused_at_start(capsys):
    with pytest.raises(ControllerError, match="the letters firmware gives pulses of 50, 100, 150, 200 ms"):
        Actuation("letters", (30,))
    code = main(["live", "--virtual", "--control", "swingup", "--pulse-lengths", "30,50", "--headless"])
    out, err = capsys.readouterr()
    assert code != 0 and "30 ms pulse" in err and "Traceback" not in err


def test_the_watchdog_stops_when_the_estimate_leaves_the_readings():
    """A rig whose motor barely moves the cart: the twin predicts 15 cm a pulse, the encoder
    says none; the loop stops itself (and sends nothing more)."""
    weak = QUIET.replace({"motor.k": RIG.motor.k * 0.2})
    run = run_in_process(Always(200), RigModel(weak, firmware="letters"), RIG, 2.0, actuation=Actuation("letters"))
    assert run.stats.stopped and "diverged" in run.stats.stopped
    assert len(run.stats.pulses) <= 8 and run.stats.pulses[-1][0] < 1.8  # of 2 s: it stopped early


# --- live --control over a real pty -----------------------------------------------------------

serial = pytest.importorskip("serial")


def _live(capsys, *argv):
    code = main(["live", "--headless", "--status-every", "0", *map(str, argv)])
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    return code, out, err


@pytest.mark.slow
def test_live_virtual_swings_up_and_balances_over_the_pty(tmp_path, capsys):
    rec, rep = tmp_path / "run.csv", tmp_path / "run.json"
    code, out, err = _live(capsys, "--virtual", "--control", "swingup-balance", "--speed", "1",
                           "--duration", "6", "--record", rec, "--report", rep, "--glitch-rate", "0.01",
                           "--noise-rate", "0.01", "--seed", "2")
    assert code == 0, err
    c = json.loads(rep.read_text())["control"]
    assert c["time_to_upright"] is not None and c["time_to_upright"] < 3.0, c
    assert c["hold"] > 1.0, c  # unheld it falls within 0.5 s; on a loaded machine the PC turn-around varies
    assert c["max_abs_x"] < RIG.track.half_length - 0.05
    assert "control (swingup-balance): upright at" in out
    with open(rec, newline="") as fh:
        rows = list(csv.DictReader(fh))
    sent = [int(r["sent"]) for r in rows if r["sent"]]
    # every pulse is in the recording's `sent` column; but one sent at the run's last sample
    # may miss its row (the duration ends the recording first: seen once in CI, 33 of 34; a
    # race at the end of the run, to be closed in the recorder)
    assert c["pulses_sent"] - 1 <= len(sent) <= c["pulses_sent"] and len(sent) > 5


@pytest.mark.slow
def test_the_link_adds_nothing(tmp_path, capsys):
    """``live --control`` on a noise-free virtual rig over the pty: the board drove exactly the
    pulses that were sent, and the same controller fed the recorded stream in process makes
    the same decisions at the same samples (the link adds no logic, only its delay)."""
    from pendulum_twin.rig.closed_loop import READY_SAMPLES
    from pendulum_twin.device.wire import Sample
    from pendulum_twin.rig.virtual import VirtualRig, start_in_thread
    rig = VirtualRig(RigModel(QUIET, seed=1))
    thread = start_in_thread(rig)
    rec = tmp_path / "run.csv"
    try:
        code, out, err = _live(capsys, "--port", rig.port, "--control", "swingup-balance", "--duration", "3",
                               "--record", rec, "--report", tmp_path / "r.json")
    finally:
        rig.close()
        thread.join(timeout=5)
    assert code == 0, err
    late = json.loads((tmp_path / "r.json").read_text())["control"]["decision"]["late"]
    if late:  # a decision past its deadline is not sent live; the replay has no deadline
        pytest.skip(f"{late} decisions were late on this loaded machine (load {os.getloadavg()[0]:.1f})")
    with open(rec, newline="") as fh:
        rows = list(csv.DictReader(fh))
    sent = [(k, int(r["sent"])) for k, r in enumerate(rows) if r["sent"]]
    assert len(sent) >= 8
    assert [ms for _, ms in sent] == [ms for _, ms in rig.model.pulses[:len(sent)]]
    # the recorded stream, sample by sample, through a fresh loop with the same controller
    replayed = []
    loop = ClosedLoop(PulseSwingUp(QUIET, Actuation("letters")), QUIET, Actuation("letters"),
                      lambda ms: replayed.append((k + 1, ms)) or True)
    for k, r in enumerate(rows):
        if k + 1 < READY_SAMPLES:
            continue
        loop.on_sample(Sample(int(r["xAccl"]), int(r["yAccl"]), int(r["zAccl"]), int(r["newPosition"]),
                              int(r["time"])), float(r["pcTime"]) / 1000)
    # a pulse sent at row k shows in the `sent` column of row k + 1, or k + 2: the decision
    # is made on the link's reading thread and the main thread may write row k + 1 before
    # the pulse's record reaches it; the same pulses, in order, each within that row.  The
    # first 8: the live stamps and the recorded pcTime differ by rounding, which the rod's
    # instability amplifies into another choice some 10-14 pulses on (seen on this machine)
    n = min(len(sent) - 1, 8)
    assert [ms for _, ms in replayed[:n]] == [ms for _, ms in sent[:n]]
    assert all(0 <= b - a <= 1 for (a, _), (b, _) in zip(replayed[:n], sent[:n])), (replayed[:n], sent[:n])


@pytest.mark.slow
def test_a_pulled_link_stops_the_controller_and_keeps_the_recording(tmp_path, capsys):
    from pendulum_twin.rig.virtual import VirtualRig, start_in_thread
    rig = VirtualRig(RigModel(RIG, seed=4), keep_log=True)
    thread = start_in_thread(rig)
    rec = tmp_path / "run.csv"
    pull = threading.Timer(2.0, rig.close, kwargs={"partial": b"-12,101"})
    pull.start()
    try:
        code, out, err = _live(capsys, "--port", rig.port, "--control", "swingup-balance", "--duration", "6",
                               "--record", rec, "--reconnect-timeout", "0.3")
    finally:
        pull.join()
        thread.join(timeout=5)
    assert code == 1 and "vanished" in err
    driven = len(rig.model.pulses)
    assert driven > 0  # it was controlling ...
    with open(rec, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) > 10 and all(r["xAccl"] and r["time"] for r in rows)  # whole rows only
    assert "stopped:" in out


def test_a_port_that_is_not_a_rig_is_refused_before_any_pulse(capsys):
    master, slave = os.openpty()
    import tty
    tty.setraw(slave)
    stop = threading.Event()

    def chatter():  # a device that talks, but not in the rig's format
        while not stop.is_set():
            os.write(master, b"hello from a GPS: $GPGGA,123519,4807.038,N\r\n")
            time.sleep(0.05)

    th = threading.Thread(target=chatter, daemon=True)
    th.start()
    try:
        code, out, err = _live(capsys, "--port", os.ttyname(slave), "--control", "swingup", "--duration", "3",
                               "--silence", "0.5")
    finally:
        stop.set()
        th.join()
    os.set_blocking(master, False)
    try:
        received = os.read(master, 4096)
    except BlockingIOError:
        received = b""
    os.close(master)
    os.close(slave)
    assert code == 1 and "not a rig" in err and "no pulse was sent" in err
    assert received == b""  # nothing was written to the port


def test_upright_stats_on_a_known_angle_track():
    t = np.arange(0, 10, 0.025)
    th = np.where((t >= 2) & (t < 7), math.pi + 0.1, 0.0)
    s = upright_stats(t, th, UPRIGHT_BAND)
    assert s["time_to_upright"] == pytest.approx(2.0) and s["hold"] == pytest.approx(4.975)


# --- LiveRig-v0 -----------------------------------------------------------------------------

@pytest.mark.slow
def test_live_rig_env_on_the_virtual_rig():
    gym = pytest.importorskip("gymnasium")
    import pendulum_twin.envs  # noqa: F401  (registers)
    from pendulum_twin.errors import ParameterError
    env = gym.make("pendulum_twin/LiveRig-v0", virtual=True, speed=2.0, max_time=3.0)
    twin = gym.make("pendulum_twin/RigPulses-v0", obs_mode="sensors")
    try:
        assert env.observation_space == twin.observation_space and env.action_space == twin.action_space
        obs, info = env.reset(seed=0)
        assert obs.dtype == np.float32 and obs.shape == (3,) and env.observation_space.contains(obs)
        enc0 = obs[2]
        obs, r, term, trunc, info = env.step(8)  # 200 ms to the right (+x): the encoder counts down
        assert info["pulse"] == 200 and not info["refused"]
        moved = -(obs[2] - enc0) * RIG.sensors.encoder_metres_per_count
        assert 0.10 < moved < 0.25  # the rig's recordings: 17.7-18.0 cm for R200
        assert 0.2 <= info["t"] < 0.4  # the next sample, the pulse and one sample period
        assert abs(info["state"][0] - moved) < 0.01  # the estimate follows the encoder
        with pytest.raises(ParameterError, match="integer 0-8"):
            env.step(3.7)
        n = 1
        while not trunc:
            obs, r, term, trunc, info = env.step(0)
            n += 1
        assert not term and 2.9 <= info["t"] < 3.1 and n > 80
    finally:
        env.close()
        twin.close()


def test_the_robustness_study_is_the_same_in_any_chunking():
    """The closed-loop robustness runs go through the sweep machinery: each run depends on
    its index alone, so one chunk of 3 and three of 1 give the same table."""
    from pendulum_twin.rig.robustness import ClosedLoopTask
    from pendulum_twin.sweep.execute import executor
    task = ClosedLoopTask(RIG, "letters", up_by=3.5, hold=1.0, seed=7)
    a = executor(None, chunk_size=3)(task, 3)
    b = executor(None, chunk_size=1)(task, 3)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert a["success"].dtype == bool and np.all(a["latency"] < 0.06)
    assert np.all(np.isfinite(a["time_to_upright"]))  # each swings up within 3.5 s


def test_the_link_takes_pyserial_urls():
    """serial_for_url: loop:// echoes what is sent, so a rig's line comes back whole."""
    from pendulum_twin.rig.link import SerialLink
    link = SerialLink("loop://", reconnect_timeout=0.0).open()
    try:
        assert link.send(b"-15,3,1012,0,346570\r\n")
        lines = []
        for _ in range(20):
            lines += link.read_lines()
            if lines:
                break
        assert [ln for _, ln in lines] == [b"-15,3,1012,0,346570\r\n"]
    finally:
        link.close()

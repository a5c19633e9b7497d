"""The rig as one device: one clock, one firmware rule, one plant, typed commands."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from pendulum_twin.data.synthetic import board_run, synthetic_recording
from pendulum_twin.device.clock import SAMPLE_PERIOD, SAMPLE_PERIOD_MS
from pendulum_twin.device.commands import (
    BRAKE,
    COAST,
    Pulse,
    Voltage,
    from_kernel,
    kernel_value,
)
from pendulum_twin.device.firmware import Firmware, run_offline
from pendulum_twin.device.plant import Plant
from pendulum_twin.device.rig import RigModel
from pendulum_twin.device.wire import format_pulse, parse_line
from pendulum_twin.errors import ControllerError, ParameterError, SimulationError
from pendulum_twin.physics.param_files import preset
from pendulum_twin.sim.rollout import simulate
from pendulum_twin.sim.schedule import from_pulses


@pytest.fixture(scope="module")
def rig():
    return preset("rig")


def test_the_sample_period_is_one_number():
    assert SAMPLE_PERIOD == SAMPLE_PERIOD_MS * 1e-3 == 0.025


def test_typed_commands_become_the_engines_floats_in_one_place():
    assert kernel_value(Pulse(-50)) == -math.inf and kernel_value(Pulse(200)) == math.inf
    assert kernel_value(Voltage(3.5)) == 3.5
    assert kernel_value(BRAKE) == 0.0 and math.isnan(kernel_value(COAST))
    assert math.isnan(kernel_value(None, idle="coast")) and kernel_value(None) == 0.0
    assert from_kernel(0.0) == BRAKE and from_kernel(math.nan) == COAST and from_kernel(2.0) == Voltage(2.0)
    with pytest.raises(ControllerError, match="whole number of milliseconds"):
        Pulse(1.5)
    with pytest.raises(ControllerError, match="expected a Pulse"):
        kernel_value("a")


def test_the_plant_is_the_engine_and_raises_its_status(rig):
    """A plant advanced by the commands of a schedule is simulate() bit for bit; a run that
    turns non-finite is one SimulationError naming the time, and the plant keeps its last
    finite state."""
    sched = from_pulses([(0.1, -100), (0.4, 150)])
    tr = simulate(rig, [0, 0, 0.2, 0, 0], sched, duration=1.0, dt=1e-3)
    plant = Plant(rig, [0, 0, 0.2, 0, 0], dt=1e-3)
    out = plant.advance(tr.commands[:-1])
    np.testing.assert_array_equal(out, tr.states)
    np.testing.assert_array_equal(plant.state, tr.states[-1])
    assert plant.t == pytest.approx(1.0)
    bad = Plant(rig, [0, 0, 0.2, 0, 0], dt=1e-3)
    u = np.zeros(10)
    bad.state[3] = 1e308  # theta_dot: the first step overflows
    with pytest.raises(SimulationError, match=r"non-finite after t = 0 s"):
        bad.advance(u)
    assert bad.state[3] == 1e308 and bad.steps == 0
    with pytest.raises(ParameterError, match="dt"):
        Plant(rig, dt=0.0)


def test_plant_reading_is_the_virtual_rigs(rig):
    """The rig model reads its sensors through the plant: with no noise, the counts are the
    measurement model's of the state the accelerometer shows."""
    p = rig.replace({"sensors.accel_noise": 0.0, "sensors.accel_delay": 0.0})
    model = RigModel(p, state=np.array([0.01, 0.0, 0.4, 0.0, 0.0]), seed=0)
    sample = model.read()
    ax, az, enc = model.plant.read(model.s, 0.0)
    assert (sample.ax, sample.az, sample.encoder) == (int(ax), int(az), int(enc))


def test_synthetic_recordings_are_the_virtual_rig_run_offline(rig):
    """The same presses and seed give the same sample stream offline and on a port: a
    synthetic recording is the virtual rig's stream (here served on a real pty, 20x real
    time, with no press: the wall clock then cannot change what is sent)."""
    pytest.importorskip("serial")
    from pendulum_twin.rig.virtual import HAS_PTY, VirtualRig

    if not HAS_PTY:
        pytest.skip("no pseudo-terminals here")
    x0 = [0.0, 0.0, 0.5, 0.0, 0.0]
    text, truth = synthetic_recording(rig, 1.5, x0=x0, rng=np.random.default_rng(7))
    model = RigModel(rig, state=np.array(x0), seed=7, accel_y_offset=90.0)
    vr = VirtualRig(model, speed=20.0, keep_log=True, transport="pty")
    try:
        t = threading.Thread(target=vr.serve, daemon=True)
        t.start()
        t.join(timeout=30)
        n = len(truth["t"])
        while len(vr.sent) < n and t.is_alive():
            t.join(0.05)
    finally:
        vr.stop()
        vr.close()
    served = [line.decode().strip() for kind, line in vr.sent if kind == "sample"][:n]
    offline = text.strip().splitlines()[1:]
    assert len(served) == n and served == offline


def test_presses_are_served_by_the_firmwares_rule(rig):
    """letters: a key that reaches the board before the sample due is driven at once to its
    end, and the next sample is taken as it ends; none is taken while it drives."""
    samples, t, states, served = board_run(rig, 1.0, [(0.3101, -100)])
    assert served == [(pytest.approx(0.310), -100)]
    gaps = np.diff(t)
    k = int(np.argmax(gaps))
    assert t[k] == pytest.approx(0.300) and t[k + 1] == pytest.approx(0.410)
    assert np.allclose(np.delete(gaps, k), SAMPLE_PERIOD)
    assert states[k + 1][0] < states[k][0] - 1e-3  # the cart went left


def test_the_millis_firmware_offline_starts_a_command_one_loop_a_character_later(rig):
    model = RigModel(rig, firmware="millis", seed=0)
    lines = run_offline(Firmware(model), 600.0, [(100.0, format_pulse(-50, "millis"))])
    assert model.pulses and model.pulses[0][1] == -50
    # b"-50" arrives at 100 ms: the loops at 100, 125, 150 read its 3 bytes, 175 drives it
    assert model.pulses[0][0] == 175
    # every line is the millis firmware's (no time stamp), none while it drives
    assert all(parse_line(line, "millis").micros is None for _, line, _, _ in lines)
    ticks = [tick for tick, _, _, _ in lines]
    assert not any(175 < t < 225 for t in ticks) and 225 in ticks


@pytest.mark.parametrize("env_id, action, dt", [("pendulum_twin/RigPulses-v0", 4, None),
                                                ("pendulum_twin/RigPulses-v0", 7, 0.001),
                                                ("pendulum_twin/Voltage-v0", np.array([0.8], np.float32), None)])
def test_the_environments_sensors_read_as_the_device(rig, env_id, action, dt):
    """The "sensors" observation is the device's reading: the accelerometer shows the
    state accel_delay before the sample (between sub-steps: linear in time), the encoder
    the state at the sample."""
    gym = pytest.importorskip("gymnasium")
    import pendulum_twin.envs  # noqa: F401

    kw = {"dt": dt} if dt else {}
    env = gym.make(env_id, params=rig, obs_mode="sensors", sensor_noise=False, randomize=0.0, **kw).unwrapped
    env.reset(seed=1)
    s0 = env.state
    cfg_dt = float(env._cfg[0])
    obs, *_ = env.step(action)
    if "Rig" in env_id:
        ms = (0, -50, -100, -150, -200, 50, 100, 150, 200)[action]
        u = np.r_[np.full(round(abs(ms) * 1e-3 / cfg_dt), math.copysign(math.inf, ms)),
                  np.zeros(round(SAMPLE_PERIOD / cfg_dt))]
    else:
        u = np.full(round(0.010 / cfg_dt), float(action[0]) * rig.drive.supply_voltage)
    plant = Plant(rig, s0, dt=cfg_dt)
    states = plant.advance(u)
    np.testing.assert_array_equal(states[-1], env.state)  # the same engine, bit for bit
    back = rig.sensors.accel_delay / cfg_dt  # sub-steps before the end
    k = len(u) - back
    ka = math.floor(k)
    shown = states[ka] + (k - ka) * (states[min(ka + 1, len(u))] - states[ka])
    ax, az, enc = plant.read(shown, u[-1])
    np.testing.assert_allclose(obs, np.float32([ax, az, enc]), atol=1.0)  # +/- a count of rounding
    # and not the undelayed reading, where the rod moves (a test that can fail)
    ax0, az0, _ = plant.read(states[-1], u[-1])
    if "Rig" in env_id:
        assert abs(ax0 - ax) + abs(az0 - az) > 2

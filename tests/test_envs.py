"""The Gymnasium environments: API conformance, determinism, agreement with the core."""

from __future__ import annotations

import math
import os
import warnings

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402
from gymnasium.vector import AutoresetMode  # noqa: E402

import pendulum_twin.envs as envs  # noqa: E402
from pendulum_twin.envs import _kernels as K  # noqa: E402
from pendulum_twin.errors import ParameterError  # noqa: E402
from pendulum_twin.physics import dynamics, sensors  # noqa: E402
from pendulum_twin.physics.param_files import preset, save  # noqa: E402
from pendulum_twin.sim import schedule  # noqa: E402
from pendulum_twin.sim.rollout import simulate  # noqa: E402

RIG, VOLT = envs.ENV_IDS

CONFIGS = [
    (RIG, {}),
    (RIG, {"obs_mode": "sensors"}),
    (RIG, {"task": "balance", "angle": "wrapped"}),
    (VOLT, {}),
    (VOLT, {"obs_mode": "sensors", "task": "balance"}),
]


def _check_without_warnings(env) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any warning of the checker fails the test
        check_env(env)


@pytest.mark.parametrize("env_id,kwargs", CONFIGS)
def test_check_env_passes_without_warnings(env_id, kwargs):
    env = gym.make(env_id, **kwargs)
    _check_without_warnings(env.unwrapped)  # the checker itself warns about any wrapper
    env.close()


@pytest.mark.slow
def test_check_env_passes_without_warnings_on_the_live_rig():
    """The third id, on a virtual rig (check_env resets it several times: slow)."""
    env = gym.make(envs.LIVE_ENV_ID, virtual=True, speed=20.0, max_time=3.0)
    _check_without_warnings(env.unwrapped)
    env.close()


def test_voltage_action_is_normalised_by_default_and_volts_on_request():
    """The duty cycle in [-1, 1] by default (no checker warning, above); in volts
    ([-12, 12]) Gymnasium's one recommendation is the only warning, and a command of
    d V_s in volts is the same step as the duty cycle d."""
    env = gym.make(VOLT)
    assert (env.action_space.low[0], env.action_space.high[0]) == (-1, 1)
    volts = gym.make(VOLT, normalized_action=False)
    assert (volts.action_space.low[0], volts.action_space.high[0]) == (-12, 12)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(volts.unwrapped)
    messages = [str(w.message) for w in caught]
    assert len(messages) == 1 and "symmetric and normalized" in messages[0], messages
    a, b = envs.VoltageEnv(), envs.VoltageEnv(normalized_action=False)
    a.reset(seed=2)
    b.reset(seed=2)
    for d in (0.25, -1.0, 0.5):
        oa, ra, *_ = a.step(np.array([d]))
        ob, rb, *_ = b.step(np.array([12.0 * d]))
        assert np.array_equal(oa, ob) and ra == rb


def test_registration_and_module_syntax():
    for env_id in envs.ENV_IDS:
        assert env_id in gym.registry
        spec = gym.spec(env_id)
        assert spec.vector_entry_point is not None
    for syntax in ("pendulum_twin.envs:pendulum_twin/Voltage-v0", "pendulum_twin:pendulum_twin/Voltage-v0"):
        env = gym.make(syntax)
        assert isinstance(env.unwrapped, envs.VoltageEnv)
    vec = gym.make_vec(RIG, num_envs=3)
    assert isinstance(vec.unwrapped, envs.RigPulsesVectorEnv)
    assert vec.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    envs.register_envs()  # idempotent: no "overriding" warning, no error


def _run(env, actions, seed):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    rewards = []
    for a in actions:
        obs, r, term, trunc, _ = env.step(a)
        out.append(obs)
        rewards.append(r)
        if term or trunc:
            out.append(env.reset()[0])
    return np.array(out), np.array(rewards)


@pytest.mark.parametrize("env_id,kwargs", [(RIG, {"obs_mode": "sensors", "max_time": 1.0}),
                                           (VOLT, {"task": "balance", "max_time": 0.5})])
def test_same_seed_same_rollout(env_id, kwargs):
    probe = gym.make(env_id, **kwargs)
    probe.action_space.seed(1)
    actions = [probe.action_space.sample() for _ in range(120)]
    o1, r1 = _run(gym.make(env_id, **kwargs), actions, seed=7)
    o2, r2 = _run(gym.make(env_id, **kwargs), actions, seed=7)
    o3, _ = _run(gym.make(env_id, **kwargs), actions, seed=8)
    assert np.array_equal(o1, o2) and np.array_equal(r1, r2)
    assert not np.array_equal(o1[: len(o3)], o3[: len(o1)])  # another seed, another rollout


def test_domain_randomisation_follows_the_seed():
    env = envs.VoltageEnv(randomize=0.05)
    env.reset(seed=1)
    p1 = env.episode_params
    env.reset(seed=1)
    assert env.episode_params == p1
    env.reset()
    p2 = env.episode_params
    nominal = env.config.params
    for name, spread in K.RANDOMIZED.items():
        rel = p1.get(name) / nominal.get(name) - 1.0 if nominal.get(name) else 0.0
        assert abs(rel) <= 0.05 * spread + 1e-12
    assert p1.get("pendulum.length") != p2.get("pendulum.length")  # a new episode, new rig
    assert p1.get("cart.mass") == nominal.get("cart.mass")  # not randomised
    env0 = envs.VoltageEnv(randomize=0.0)
    env0.reset(seed=1)
    assert env0.episode_params == env0.config.params


def test_voltage_trajectory_equals_simulate():
    env = envs.VoltageEnv(randomize=0.05, init_spread=0.3, normalized_action=False)
    env.reset(seed=11)
    p_ep, s0 = env.episode_params, env.state
    rng = np.random.default_rng(0)
    actions = rng.uniform(-14, 14, size=(200, 1)).astype(np.float32)  # some beyond the Box: clipped
    states = [s0]
    for a in actions:
        env.step(a)
        states.append(env.state)
    sub = round(0.01 / env.config.dt)
    u = np.repeat(np.clip(actions[:, 0].astype(np.float64), -12, 12), sub)
    traj = simulate(p_ep, s0, u, duration=len(actions) * 0.01, dt=env.config.dt)
    assert np.abs(np.array(states) - traj.states[::sub]).max() <= 1e-12


def test_rig_pulses_trajectory_and_sensors_equal_simulate():
    env = envs.RigPulsesEnv(obs_mode="sensors", sensor_noise=False, randomize=0.05, init_spread=0.2)
    obs0, _ = env.reset(seed=3)
    p_ep, s0 = env.episode_params, env.state
    actions = [8, 0, 1, 4, 0, 0, 6, 2, 7, 3, 5, 0, 8, 4]
    states, obs, times = [s0], [obs0], [0.0]
    t, pulses = 0.0, []
    for a in actions:
        ms = schedule.ACTION_PULSES[a]
        pulses.append((t, ms))
        t += abs(ms) / 1000 + 0.025  # a step: the pulse, then one 25 ms sample period
        o, *_ = env.step(a)
        assert env.time == pytest.approx(t, abs=1e-12)
        states.append(env.state)
        obs.append(o)
        times.append(t)
    dt = env.config.dt
    traj = simulate(p_ep, s0, schedule.from_pulses(pulses), duration=t, dt=dt)
    rows = np.round(np.array(times) / dt).astype(int)
    assert np.abs(np.array(states) - traj.states[rows]).max() <= 1e-12
    # the sensor reading at each sample: the accelerometer shows the state accel_delay
    # before the sample (between grid rows: linear in time; at the reset, the state
    # itself), with the core's accelerations under the idle (brake) driver, since the
    # last sub-period of a step is idle; the encoder reads the state at the sample
    delay = p_ep.sensors.accel_delay
    assert 0 < delay < dt  # the shown state lies between two grid rows: interpolated
    back = np.array(times) / dt - delay / dt
    lo = np.floor(back).astype(int)
    w = (back - lo)[:, None]
    shown = traj.states[lo] + w * (traj.states[lo + 1] - traj.states[lo])
    shown[0] = s0
    st = np.ascontiguousarray(shown)
    der = np.empty((len(rows), 6))
    dynamics.outputs(st, np.zeros(len(rows)), p_ep.to_array(), der)
    ax, az = sensors.accelerometer_counts(st[:, 2], st[:, 3], der[:, 3], der[:, 2], p_ep)
    enc = sensors.encoder_counts(traj.states[rows, 0], p_ep)
    assert np.array_equal(np.array(obs), np.stack([ax, az, enc], axis=1).astype(np.float32))


def test_compiled_sensor_reading_equals_numpy_model():
    p = preset().replace({"sensors.accel_x_offset": 7.3, "sensors.accel_z_offset": -4.1})
    sa = sensors.sensor_array(p)
    rng = np.random.default_rng(2)
    for th, thd, thdd, xdd in rng.normal(0, 3, size=(50, 4)):
        got = sensors.accelerometer_reading(th, thd, thdd, xdd, p.world.g, sa, 0.0, 0.0, True)
        ref = sensors.accelerometer_counts(th, thd, thdd, xdd, p)
        assert got == (float(ref[0]), float(ref[1]))
        assert sensors.encoder_reading(xdd / 10, sa) == float(sensors.encoder_counts(xdd / 10, p))


def test_rest_is_an_equilibrium_with_zero_reward():
    """Hanging at rest, no pulse: the twin stays exactly at rest, the swingup rate is 0."""
    env = envs.RigPulsesEnv(init_spread=0.0)
    obs0, _ = env.reset(seed=0)
    for _ in range(20):
        obs, r, term, trunc, _ = env.step(0)
        assert r == 0.0 and not term and not trunc
    assert np.array_equal(obs, obs0) and np.array_equal(obs0, np.array([0, 0, 1, 0, 0], np.float32))


def test_rewards_and_termination():
    # balance: 1 per 25 ms base period; a 200 ms pulse step lasts 9 of them
    env = envs.RigPulsesEnv(task="balance", init_spread=0.0, randomize=0.0)
    env.reset(seed=0)
    _, r, term, _, _ = env.step(0)
    assert r == 1.0 and not term
    _, r, term, _, _ = env.step(8)
    assert r == 9.0
    while not term:  # a hard push topples it: the episode terminates past theta_limit
        _, _, term, trunc, _ = env.step(8)
        assert not trunc
    assert abs(K.wrap_scalar(env.state[2] - np.pi)) > 0.2
    # truncation by simulated time
    env = envs.VoltageEnv(max_time=0.1)
    env.reset(seed=0)
    flags = [env.step(np.zeros(1, np.float32))[3] for _ in range(10)]
    assert flags == [False] * 9 + [True]


def test_observations_stay_inside_their_spaces():
    for kwargs in ({}, {"obs_mode": "sensors"}, {"angle": "wrapped"}):
        env = envs.VoltageEnv(randomize=0.1, max_time=4.0, **kwargs)
        env.reset(seed=4)
        for k in range(800):
            # bang-bang with the cart velocity: slams the end stops and spins the rod
            u = 1.0 if (k // 60) % 2 == 0 else -1.0
            obs, *_, trunc, _ = env.step(np.array([u], np.float32))
            assert env.observation_space.contains(obs), (kwargs, k, obs)
            if trunc:
                env.reset()
        env = envs.RigPulsesEnv(randomize=0.1, max_time=5.0, **kwargs)
        env.reset(seed=4)
        env.action_space.seed(0)
        for _ in range(300):
            obs, _, term, trunc, _ = env.step(env.action_space.sample())
            assert env.observation_space.contains(obs), (kwargs, obs)
            if term or trunc:
                env.reset()


@pytest.mark.parametrize("cls,single,kwargs", [
    (envs.VoltageVectorEnv, envs.VoltageEnv, {"task": "balance", "max_time": 0.4}),
    (envs.RigPulsesVectorEnv, envs.RigPulsesEnv, {"obs_mode": "sensors", "max_time": 0.6}),
])
def test_vector_env_equals_single_env_run_n_times(cls, single, kwargs):
    n, seed, steps = 5, 21, 90
    vec = cls(n, **kwargs)
    vec.action_space.seed(3)
    actions = [vec.action_space.sample() for _ in range(steps)]
    vobs, _ = vec.reset(seed=seed)
    v = [(vobs, None, None, None)]
    for a in actions:
        o, r, te, tr, _ = vec.step(a)
        v.append((o, r, te, tr))
    assert any(te.any() or tr.any() for _, _, te, tr in v[1:])  # episodes ended on the way
    for i in range(n):
        env = single(**kwargs)
        obs, _ = env.reset(seed=seed + i)
        assert np.array_equal(obs, v[0][0][i])
        pending = False
        for k, a in enumerate(actions):
            vo, vr, vte, vtr = v[k + 1]
            if pending:  # NEXT_STEP autoreset: this step resets, reward 0, flags False
                obs, _ = env.reset()
                r, te, tr = 0.0, False, False
            else:
                obs, r, te, tr, _ = env.step(a[i])
            assert np.array_equal(obs, vo[i]) and r == vr[i] and te == vte[i] and tr == vtr[i], (i, k)
            pending = te or tr


def test_vector_reset_mask_and_seed_list():
    vec = envs.VoltageVectorEnv(4)
    o_all, _ = vec.reset(seed=[5, 6, 7, 8])
    o_int, _ = vec.reset(seed=5)
    assert np.array_equal(o_all, o_int)
    vec.step(np.full((4, 1), 0.5, np.float32))
    before = vec.states
    mask = np.array([True, False, True, False])
    o, _ = vec.reset(options={"reset_mask": mask})
    after = vec.states
    assert np.array_equal(before[~mask], after[~mask])
    assert not np.array_equal(before[mask], after[mask])
    with pytest.raises(ParameterError):
        vec.step(np.full((4, 1), np.nan))
    one = envs.RigPulsesVectorEnv(1)  # a batch of one is a batch too
    o, _ = one.reset(seed=0)
    assert o.shape == (1, 5) and one.step(np.array([8]))[0].shape == (1, 5)


def test_bad_arguments_name_the_value():
    with pytest.raises(ParameterError, match="task='upright'"):
        envs.VoltageEnv(task="upright")
    with pytest.raises(ParameterError, match="obs_mode"):
        envs.RigPulsesEnv(obs_mode="pixels")
    with pytest.raises(ParameterError, match="nosuchpreset"):
        envs.RigPulsesEnv(params="nosuchpreset")
    with pytest.raises(ParameterError, match="dt=0.003"):
        envs.VoltageEnv(dt=0.003)
    env = envs.RigPulsesEnv()
    env.reset(seed=0)
    with pytest.raises(ParameterError, match="action 9"):
        env.step(9)
    venv = envs.VoltageEnv()
    venv.reset(seed=0)
    with pytest.raises(ParameterError, match="not a finite number"):
        venv.step(np.array([np.nan], np.float32))


def test_params_from_a_file(tmp_path):
    path = tmp_path / "long.toml"
    save(preset().replace({"pendulum.length": 0.5}), path)
    env = envs.VoltageEnv(params=str(path), randomize=0.0)
    env.reset(seed=0)
    assert env.episode_params.get("pendulum.length") == 0.5


def test_render_rgb_array_and_human_headless():
    env = gym.make(RIG, render_mode="rgb_array")
    env.reset(seed=0)
    f0 = env.render()
    assert f0.dtype == np.uint8 and f0.ndim == 3 and f0.shape[2] == 3
    env.step(8)
    env.step(8)
    assert not np.array_equal(f0, env.render())  # the cart moved
    env.close()
    human = gym.make(VOLT, render_mode="human", max_time=0.05)
    human.reset(seed=0)
    for _ in range(3):
        human.step(np.array([0.4], np.float32))
    human.close()
    vec = gym.make_vec(VOLT, num_envs=6, render_mode="rgb_array", render_envs=3)
    vec.reset(seed=0)
    frames = vec.render()
    assert isinstance(frames, tuple) and len(frames) == 3 and frames[0].shape == f0.shape
    vec.close()
    vh = gym.make_vec(RIG, num_envs=6, render_mode="human", render_envs=4)  # a 4-up window
    vh.reset(seed=0)
    vh.step(np.zeros(6, dtype=np.int64))
    vh.close()


def test_sensor_observation_at_rest_and_pulse_signs():
    """Hanging at rest the z axis reads +1 g (1024 counts per g) plus its offset, x only its
    offset; a right pulse moves the cart to +x, where the encoder counts down (they grow
    towards the rig's left)."""
    env = envs.RigPulsesEnv(obs_mode="sensors", init_spread=0.0, sensor_noise=False, randomize=0.0)
    obs, _ = env.reset(seed=0)
    sp, g = env.config.params.sensors, env.config.params.world.g
    expected = [round(sp.accel_x_offset), round(sp.accel_counts_per_g * g / sensors.STANDARD_G + sp.accel_z_offset), 0]
    assert np.array_equal(obs, np.array(expected, np.float32))
    obs, *_ = env.step(8)  # 200 ms right
    assert env.state[0] > 0 and obs[2] < 0
    noisy = envs.RigPulsesEnv(obs_mode="sensors", init_spread=0.0, randomize=0.0)
    readings = np.array([noisy.reset(seed=s)[0] for s in range(200)])
    assert 1.5 < readings[:, 1].std() < 4.5  # accel_noise = 3 counts, rounded
    assert np.all(readings[:, 2] == 0)  # the encoder has no noise


def test_missing_gymnasium_names_the_extra():
    import subprocess
    import sys
    code = ("import sys; sys.modules['gymnasium'] = None\n"
            "from pendulum_twin.errors import MissingExtraError\n"
            "try:\n    import pendulum_twin.envs\nexcept MissingExtraError as e:\n    print(e)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env=dict(os.environ))
    assert "pendulum-twin[rl]" in out.stdout, out.stderr


def test_counter_based_normals_are_standard():
    key = K.key_of_seed(123)
    z = np.array([K._normal(key, np.uint64(0), 3, np.uint64(k)) for k in range(20000)])
    assert abs(z.mean()) < 0.03 and abs(z.std() - 1.0) < 0.03
    assert abs(np.mean(np.abs(z) < 1.0) - 0.6827) < 0.015  # the normal's one-sigma mass
    u = np.array([K._uniform(key, np.uint64(1), 2, np.uint64(k)) for k in range(20000)])
    assert u.min() >= 0.0 and u.max() < 1.0 and abs(u.mean() - 0.5) < 0.01


def test_idle_coast_rolls_further_than_brake():
    """Braking shorts the motor (back-EMF damping k^2 / (R r^2)); coasting opens it."""
    travel = {}
    for idle in ("brake", "coast"):
        env = envs.RigPulsesEnv(idle=idle, init_spread=0.0, randomize=0.0)
        env.reset(seed=0)
        env.step(8)
        x_end_pulse = env.state[0]
        for _ in range(10):
            env.step(0)
        travel[idle] = env.state[0] - x_end_pulse
    assert travel["coast"] > travel["brake"] > 0
    with pytest.raises(ParameterError, match="idle='open'"):
        envs.RigPulsesEnv(idle="open")


@pytest.mark.parametrize("env_id", [RIG, VOLT])
def test_damp_task_starts_swinging_and_rewards_rest(env_id):
    """The task added as docs/architecture.md's worked example: a released 0.5 rad swing
    to bring to rest; the reward is minus the height, so a swing costs and rest is 0."""
    env = gym.make(env_id, task="damp", randomize=0.0, sensor_noise=False)
    _check_without_warnings(env.unwrapped)
    env.reset(seed=0)
    assert abs(env.unwrapped.state[2] - 0.5) <= 0.05
    zero = 0 if env_id == RIG else np.zeros(1, dtype=np.float32)
    rewards = []
    for _ in range(200):
        _, r, term, trunc, _ = env.step(zero)
        assert not term
        rewards.append(r)
    # a released swing is penalised by its height; it decays, so does the penalty
    h = 0.5 * (1 - math.cos(0.5))
    assert -1.2 * h * 10 < np.sum(rewards[:10]) < -0.3 * h * 10
    assert np.mean(rewards[-10:]) > np.mean(rewards[:10])
    env.close()


# --- issue 17: actions as Gymnasium's spaces define them; issue 14: num_threads -----------
@pytest.mark.parametrize("bad", [3.7, "3", True, np.bool_(True), None, np.nan, 9, -1, np.float64(2.0),
                                 np.array([2]), np.array(2.0)])
def test_rig_pulses_refuses_what_discrete_refuses(bad):
    env = envs.RigPulsesEnv()
    env.reset(seed=0)
    with pytest.raises(ParameterError, match=r"action .*expected a Lab action index") as info:
        env.step(bad)
    assert repr(bad) in str(info.value)
    assert not env.action_space.contains(bad) or isinstance(bad, (bool, np.bool_))
    for good in (3, np.int64(3), np.array(3)):  # what Discrete(9).contains accepts
        assert env.action_space.contains(good)
        env.step(good)


@pytest.mark.parametrize("bad,what", [
    (np.array([1.0, 2.0]), "shape"), (np.zeros((1, 1)), "shape"), (3.0, "shape"), ([], "shape"),
    (None, "dtype"), ("3", "dtype"), (np.array([True]), "dtype"),
    (np.array([np.nan]), "not a finite number"), ([np.inf], "not a finite number"),
])
def test_voltage_refuses_wrong_shapes_and_non_numbers(bad, what):
    env = envs.VoltageEnv()
    env.reset(seed=0)
    before = env.state
    with pytest.raises(ParameterError, match=what) as info:
        env.step(bad)
    assert "action" in str(info.value) and np.array_equal(env.state, before)
    env.step(np.array([20.0], np.float32))  # the Box's shape: outside the bounds it is clipped
    env.step([1.5])


def test_vector_envs_refuse_bad_actions_and_stepping_before_reset():
    vec = envs.VoltageVectorEnv(3)
    with pytest.raises(ParameterError, match=r"before reset\(\)"):
        vec.step(np.zeros((3, 1)))
    vec.reset(seed=0)
    for bad, what in ((np.zeros((3, 2)), "shape"), (np.zeros(4), "shape"), (np.array(["1"] * 3), "dtype"),
                      (np.array([0.0, np.nan, 1.0]), "environment 1 is not a finite number")):
        with pytest.raises(ParameterError, match=what):
            vec.step(bad)
    rig = envs.RigPulsesVectorEnv(3)
    with pytest.raises(ParameterError, match=r"before reset\(\)"):
        rig.step(np.zeros(3, dtype=np.int64))
    rig.reset(seed=0)
    for bad, what in ((np.array([1, 2, 9]), "action 9 of environment 2"), (np.array([1.0, 3.7, 2.0]), "3.7"),
                      (np.array([True, False, True]), "True"), (np.zeros((3, 1), dtype=np.int64), "shape")):
        with pytest.raises(ParameterError, match=what):
            rig.step(bad)
    rig.step([0, 1, 8])


@pytest.mark.parametrize("make", [lambda **kw: envs.VoltageEnv(**kw), lambda **kw: envs.RigPulsesEnv(**kw),
                                  lambda **kw: envs.VoltageVectorEnv(2, **kw),
                                  lambda **kw: gym.make(RIG, **kw)])
def test_an_unknown_keyword_names_itself_and_the_valid_options(make):
    with pytest.raises(ParameterError, match=r"unknown option 'tsak'.*valid options: .*task.*obs_mode"):
        make(tsak="balance")


def test_rig_pulses_has_no_normalized_action():
    with pytest.raises(ParameterError, match="normalized_action"):
        envs.RigPulsesEnv(normalized_action=True)


@pytest.mark.parametrize("bad", [0, 3, 1.5, True, "2"])
def test_vector_num_threads_outside_the_cores_names_the_range(bad, monkeypatch):
    from pendulum_twin.integrate import parallel

    monkeypatch.setattr(parallel, "cores", lambda: 2)
    with pytest.raises(ParameterError, match=r"num_threads=.*from 1 to 2"):
        envs.VoltageVectorEnv(4, num_threads=bad)


@pytest.mark.parametrize("cls", [envs.VoltageVectorEnv, envs.RigPulsesVectorEnv])
def test_vector_env_results_do_not_depend_on_the_thread_count(cls, monkeypatch):
    """Threaded (forced even for a small batch) and one-thread runs are bit-identical."""
    from pendulum_twin.integrate import parallel

    if parallel.cores() < 2:
        pytest.skip("one core")
    monkeypatch.setattr(K, "SERIAL_BELOW_STEPS", 0)
    n = 67  # not a multiple of the block: a partial last block
    runs = []
    for threads in (1, 2):
        vec = cls(n, num_threads=threads, task="balance", max_time=0.3)
        vec.action_space.seed(5)
        obs = [vec.reset(seed=3)[0]]
        for _ in range(40):
            o, r, te, tr, _ = vec.step(vec.action_space.sample())
            obs += [o, r, te, tr]
        runs.append(obs)
    assert all(np.array_equal(a, b) for a, b in zip(*runs))


# --- issue 15: registration on import, the specs, the reward's terms ----------------------
def test_import_pendulum_twin_registers_the_ids_without_importing_gymnasium():
    """A fresh interpreter: ``import pendulum_twin`` imports neither gymnasium nor numba,
    and the ids are there once gymnasium is imported, after it or before it."""
    import subprocess
    import sys

    code = ("import sys\n{first}\n"
            "print('gymnasium' in sys.modules, 'numba' in sys.modules)\n"
            "import gymnasium\n"
            "print(sorted(i for i in gymnasium.registry if i.startswith('pendulum_twin/')))\n"
            "print(type(gymnasium.make('pendulum_twin/Voltage-v0').unwrapped).__name__)\n")
    ids = str(sorted(envs.ENV_IDS + (envs.LIVE_ENV_ID,)))
    for first, loaded in (("import pendulum_twin", "False False"), ("import gymnasium, pendulum_twin", "True False")):
        out = subprocess.run([sys.executable, "-c", code.format(first=first)], capture_output=True, text=True,
                             timeout=300, env=dict(os.environ))
        assert out.stdout.splitlines() == [loaded, ids, "VoltageEnv"], (first, out.stderr)


@pytest.mark.parametrize("env_id,action", [(VOLT, np.zeros(1, np.float32)), (RIG, 0)])
def test_the_spec_step_limit_ends_the_longest_default_episode_with_the_env(env_id, action):
    """The spec's max_episode_steps is the step count of the longest default episode (30 s
    of swingup): the env's own truncation by simulated time comes on that very step
    (RigPulses: when every step is 25 ms, its shortest), so make()'s TimeLimit never
    cuts a default episode short.  Its reward threshold is the swingup one."""
    spec = gym.spec(env_id)
    kind = "voltage" if env_id == VOLT else "rig"
    assert spec.max_episode_steps == round(30.0 / {"voltage": 0.01, "rig": 0.025}[kind])
    assert spec.reward_threshold == envs.specs.reward_threshold(kind, "swingup")
    for task in ("swingup", "balance", "damp"):
        env = gym.make(env_id, task=task, max_episode_steps=-1)  # no TimeLimit: the env's own end
        env.reset(seed=0)
        steps, term, trunc = 0, False, False
        while not (term or trunc):
            _, _, term, trunc, _ = env.step(action)
            steps += 1
        # swingup: truncated on the limit's step; balance (falls) and damp (10 s): before it
        assert (trunc and steps == spec.max_episode_steps) if task == "swingup" else steps < spec.max_episode_steps
    wrapped = gym.make(env_id)
    wrapped.reset(seed=0)
    for _ in range(spec.max_episode_steps - 1):
        assert not wrapped.step(action)[3]
    assert wrapped.step(action)[3] and wrapped.unwrapped.time == pytest.approx(30.0)


@pytest.mark.parametrize("env_id", [RIG, VOLT])
def test_a_step_limit_truncates_single_and_vector_alike(env_id):
    """make_vec hands the step limit to the compiled vector env (make: a TimeLimit): the
    same episodes, cut after 40 steps; None / -1 mean none."""
    kw = {"max_time": 30.0, "max_episode_steps": 40}  # 40 steps are at most 9 s: the limit ends it
    vec = gym.make_vec(env_id, num_envs=2, **kw)
    assert vec.unwrapped.config.max_episode_steps == 40
    assert gym.make_vec(env_id, num_envs=2).unwrapped.config.max_episode_steps == gym.spec(env_id).max_episode_steps
    single = gym.make(env_id, **kw)
    vec.action_space.seed(0)
    actions = [vec.action_space.sample() for _ in range(41)]
    vec.reset(seed=3)
    single.reset(seed=3)
    for k, a in enumerate(actions[:40]):
        _, r, _, tr, _ = vec.step(a)
        _, r1, _, tr1, _ = single.step(a[0])
        assert r[0] == r1 and tr[0] == tr1 == (k == 39)
    assert not vec.step(actions[40])[3].any()  # the autoreset step
    for none in (None, -1):
        assert envs.VoltageEnv(max_episode_steps=none).config.max_episode_steps is None
    for bad in (0, 2.5, True, "40"):
        with pytest.raises(ParameterError, match="max_episode_steps"):
            envs.RigPulsesEnv(max_episode_steps=bad)


def test_balance_threshold_is_a_held_episode():
    """The balance reward threshold is the return of an episode held for its whole 10 s
    (1 per base period), reached exactly by an LQR of the linearised twin."""
    import scipy.linalg

    from pendulum_twin.physics.dynamics import linearize

    env = gym.make(VOLT, task="balance")
    p = env.unwrapped.config.params
    a, b = linearize(p)
    r_u = np.array([[0.1]])
    gain = np.linalg.solve(r_u, b.T @ scipy.linalg.solve_continuous_are(a, b, np.diag([10, 1, 100, 1.0]), r_u))[0]
    env.reset(seed=0)
    ret, term, trunc = 0.0, False, False
    while not (term or trunc):
        x, xd, th, thd = env.unwrapped.state[:4]
        volts = -(gain @ [x, xd, K.wrap_scalar(th - np.pi), thd])
        _, r, term, trunc, _ = env.step(np.array([volts / p.drive.supply_voltage], np.float32))
        ret += r
    assert trunc and not term
    assert ret == envs.specs.reward_threshold("voltage", "balance") == 1000


@pytest.mark.parametrize("task", ["swingup", "balance", "damp"])
@pytest.mark.parametrize("env_id", [RIG, VOLT])
def test_info_reward_terms_sum_to_the_reward(env_id, task):
    """Each step's info names the task's reward terms; they sum to the reward (exactly
    for Voltage's one base period, to rounding over a RigPulses step's several), and each
    is its formula at the step's end (Voltage: one evaluation)."""
    from pendulum_twin.envs.tasks import REWARD_TERMS

    env = gym.make(env_id, task=task, max_time=3.0)
    env.action_space.seed(0)
    env.reset(seed=1)
    x_max, w_x = env.unwrapped.config.params.track.half_length, 0.1
    seen = {name: 0.0 for name in REWARD_TERMS[task]}
    for _ in range(150):
        _, r, term, trunc, info = env.step(env.action_space.sample())
        terms = info["reward_terms"]
        assert tuple(terms) == REWARD_TERMS[task]
        if env_id == VOLT:
            assert sum(terms.values()) == r
        else:
            assert sum(terms.values()) == pytest.approx(r, rel=1e-12, abs=1e-12)
        if env_id == VOLT and task != "balance":
            x, _, th = env.unwrapped.state[:3]
            sign = -1.0 if task == "damp" else 1.0
            assert terms["height"] == sign * 0.5 * (1 - math.cos(th))
            xn = x / x_max
            assert terms["cart"] == -(w_x * xn * xn)
        for name, value in terms.items():
            seen[name] = max(seen[name], abs(value))
        if term or trunc:
            env.reset()
    assert all(v > 0 for v in seen.values()), seen  # every term took part


def _same_info(a: dict, b: dict, where=""):
    assert a.keys() == b.keys(), (where, a.keys(), b.keys())
    for k, v in a.items():
        if isinstance(v, dict):
            _same_info(v, b[k], where + "/" + k)
        else:
            assert v.dtype == b[k].dtype and np.array_equal(v, b[k]), (where, k, v, b[k])


@pytest.mark.parametrize("env_id,task", [(RIG, "swingup"), (VOLT, "swingup"), (VOLT, "balance")])
def test_vector_info_is_what_sync_vector_env_makes_of_the_single_ones(env_id, task):
    """Gymnasium's vector info convention, checked against Gymnasium itself: the compiled
    vector env's info equals SyncVectorEnv's over the single envs, masks and autoreset
    steps (no terms: all of them on Voltage swingup's common truncation) included."""
    kw = {"task": task, "max_time": 0.3}
    vec = gym.make_vec(env_id, num_envs=3, **kw)
    sync = gym.make_vec(env_id, num_envs=3, vectorization_mode="sync", **kw)
    vec.action_space.seed(4)
    vec.reset(seed=5)
    sync.reset(seed=5)
    resets = False
    for _ in range(60):
        a = vec.action_space.sample()
        _, r, _, _, info = vec.step(a)
        _, r2, _, _, info2 = sync.step(a)
        assert np.array_equal(r, r2)
        _same_info(info, info2)
        resets |= not info or not info["_reward_terms"].all()
    assert resets  # some steps reset environments


def test_an_unknown_keyword_of_make_vec_is_a_parameter_error():
    with pytest.raises(ParameterError, match=r"unknown option 'tsak'.*valid options: .*task"):
        gym.make_vec(VOLT, num_envs=2, tsak="balance")
    with pytest.raises(ParameterError, match=r"unknown option 'normalized_action'"):
        gym.make_vec(RIG, num_envs=2, normalized_action=True)  # a Voltage option

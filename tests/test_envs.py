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
from pendulum_twin.physics.params import preset  # noqa: E402
from pendulum_twin.sim import schedule  # noqa: E402
from pendulum_twin.sim.rollout import simulate  # noqa: E402

RIG, VOLT = envs.ENV_IDS

CONFIGS = [
    (RIG, {}),
    (RIG, {"obs_mode": "sensors"}),
    (RIG, {"task": "balance", "angle": "wrapped"}),
    (VOLT, {"normalized_action": True}),
    (VOLT, {"normalized_action": True, "obs_mode": "sensors", "task": "balance"}),
]


@pytest.mark.parametrize("env_id,kwargs", CONFIGS)
def test_check_env_passes_without_warnings(env_id, kwargs):
    env = gym.make(env_id, **kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any warning of the checker fails the test
        check_env(env.unwrapped)
    env.close()


def test_check_env_voltage_in_volts_only_warns_about_normalisation():
    """Voltage-v0's default action is in volts ([-12, 12], the issue's spec).

    Gymnasium's checker recommends a [-1, 1] Box for that (it warns for its own
    Pendulum-v1 too); that recommendation must be the only warning.
    """
    env = gym.make(VOLT)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    messages = [str(w.message) for w in caught]
    assert len(messages) == 1 and "symmetric and normalized" in messages[0], messages
    assert env.action_space.low[0] == -12 and env.action_space.high[0] == 12


def test_registration_and_module_syntax():
    for env_id in envs.ENV_IDS:
        assert env_id in gym.registry
        spec = gym.spec(env_id)
        assert spec.vector_entry_point is not None
    env = gym.make("pendulum_twin.envs:pendulum_twin/Voltage-v0")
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
    env = envs.VoltageEnv(randomize=0.05, init_spread=0.3)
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
    # the sensor reading at each sample: the core's accelerations under the idle (brake)
    # driver, because the sample is taken before the next pulse starts
    st = np.ascontiguousarray(traj.states[rows])
    der = np.empty((len(rows), 6))
    dynamics.outputs(st, np.zeros(len(rows)), p_ep.to_array(), der)
    ax, az = sensors.accelerometer_counts(st[:, 2], st[:, 3], der[:, 3], der[:, 2], p_ep)
    enc = sensors.encoder_counts(st[:, 0], p_ep)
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
            u = 12.0 if (k // 60) % 2 == 0 else -12.0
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
    vec.step(np.full((4, 1), 6.0, np.float32))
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
    preset().replace({"pendulum.length": 0.5}).save(path)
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
        human.step(np.array([5.0], np.float32))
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
    kwargs = {"normalized_action": True} if env_id == VOLT else {}
    env = gym.make(env_id, task="damp", randomize=0.0, sensor_noise=False, **kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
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

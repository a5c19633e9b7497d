"""The single environments: ``pendulum_twin/RigPulses-v0`` and ``pendulum_twin/Voltage-v0``.

Each ``step`` is one call of a compiled kernel (:mod:`._kernels`) that integrates the full
model of MODEL.md with RK4 sub-steps of the core engine, integrates the reward and writes
the observation; the Python side only checks the action and packs the return values.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

from ..errors import ParameterError, SimulationError
from ..physics import layout
from ..physics.layout import P_L, P_XMAX, PARAM_NAMES
from ..physics.params import Params
from . import _kernels as K
from .config import EnvConfig, build, check_render_mode
from .render import Renderer, RenderMixin
from .tasks import REWARD_TERMS

_COMMON_DOC = """
    Parameters
    ----------
    task : ``"swingup"`` (start hanging near rest, bring the rod up and keep it there),
        ``"balance"`` (start within ``init_spread`` of upright, keep it there) or
        ``"damp"`` (start from a 0.5 rad swing, bring the rod to rest hanging); see
        :mod:`pendulum_twin.envs.tasks`.
    obs_mode : ``"state"`` or ``"sensors"`` (see Observations).
    params : a preset name, a parameter TOML file or a :class:`Params`; default the
        preset ``"rig"`` if it ships, else ``"lab1"``.
    randomize : domain randomisation fraction ``a`` (default 0.03): at every reset each
        parameter of :data:`~pendulum_twin.envs._kernels.RANDOMIZED` is multiplied by
        ``1 + a * spread * U(-1, 1)`` (spread 1 for pendulum.length, motor.k and
        drive.supply_voltage, 2 for the friction terms), drawn from the seed.
        ``env.unwrapped.episode_params`` is the episode's set.  0 disables it.
    dt : RK4 step [s] (default 5 ms for RigPulses, 2 ms for Voltage; halved while an
        inductive motor's L/R is shorter than 2 dt).
    max_time : episode length [s] after which the episode is truncated (default 30 s for
        swingup: the lab1 motor needs about 13 s of full pumping; 10 s for balance).
        Truncation is by simulated time, inside the env.
    max_episode_steps : truncate after this many steps too (default None: no step limit).
        ``gymnasium.make`` applies the spec's step limit as a ``TimeLimit`` wrapper instead
        (see :mod:`pendulum_twin.envs.specs`); ``make_vec`` passes it here.
    angle : ``"cos_sin"`` (default) or ``"wrapped"`` (theta wrapped to [-pi, pi), 0 down).
    init_spread : half-width of the uniform initial state around the task's start
        (x [m], x_dot [m/s], theta [rad], theta_dot [rad/s]; default 0.05).
    theta_limit : balance only: the episode terminates once |theta - pi| (wrapped)
        exceeds it [rad] (default 0.2).
    w_x, w_u : swingup reward weights of the cart offset and the voltage (0.1, 0.01).
    sensor_noise : add the accelerometer's Gaussian noise (``sensors.accel_noise``).
    render_mode : ``"human"`` (a pygame window paced to real time) or ``"rgb_array"``.

    Observations
    ------------
    ``"state"``: float32 ``[x, x_dot, cos theta, sin theta, theta_dot]`` (or
    ``[x, x_dot, theta, theta_dot]`` with ``angle="wrapped"``), SI units; the velocities
    are clipped to +/- 5 m/s and +/- 40 rad/s (the bounds of the Box).
    ``"sensors"``: float32 ``[accel_x, accel_z, encoder]`` counts as the ESP32 streams
    them: the MMA8452Q model of :mod:`pendulum_twin.physics.sensors` at the sample
    instant, with the accelerations the core computes there, Gaussian noise, rounded and
    clipped to the 12-bit range; the encoder count (growing towards -x) rounded.

    Rewards
    -------
    A reward rate is evaluated at the end of every base period (25 ms for RigPulses,
    10 ms for Voltage) and summed over the step, so a step that lasts k base periods
    earns k times the rate (the return is a time integral whatever the step lengths).
    swingup: rate ``(1 - cos theta) / 2 - w_x (x / x_max)^2 - w_u (v / V_s)^2`` with v the
    motor terminal voltage: 1 upright and centred, 0 hanging at rest, lower when the cart
    is off centre or the motor drives.  balance: rate 1 while the episode runs.
    ``info["reward_terms"]`` of a step names each term of the rate summed over the step
    (swingup and damp: ``height``, ``cart``, ``voltage``; balance: ``alive``); they sum to
    the reward (to rounding over a RigPulses step's several base periods).

    Termination and truncation
    --------------------------
    The end stops are physical (the cart hits them, the core models the impact): they do
    not end an episode.  balance terminates when the rod falls past ``theta_limit``;
    swingup never terminates.  Both are truncated at ``max_time`` of simulated time.
    A state that turns non-finite raises :class:`~pendulum_twin.errors.SimulationError`.
"""


def pulse_action(action) -> int:
    """A RigPulses action as ``Discrete(9).contains`` defines it (a Python or numpy integer,
    or a 0-d integer array, in 0..8; never a bool, a float or a string), as an int."""
    ok = (isinstance(action, (int, np.integer)) and not isinstance(action, (bool, np.bool_))) or (
        isinstance(action, np.ndarray) and action.shape == () and np.issubdtype(action.dtype, np.integer))
    if not ok or not 0 <= int(action) <= 8:
        raise ParameterError(f"action {action!r}: expected a Lab action index, an integer 0-8 "
                             "(the Discrete(9) action space)", argument="action")
    return int(action)


def voltage_action(action, shape=(1,)) -> float:
    """A Voltage action: a real number array of the Box's shape (1,), finite (values
    outside the Box are clipped to it, as the docstring says), as a float."""
    if type(action) is np.ndarray and action.shape == shape and action.dtype.kind == "f":
        u = float(action[0])  # what a policy passes: the checks below cost a third of a step
        if math.isfinite(u):
            return u
    try:
        a = np.asarray(action)
    except Exception:  # noqa: BLE001  (a ragged or exotic object)
        a = np.asarray(None)
    if a.dtype.kind not in "iuf":
        raise ParameterError(f"action {action!r}: expected a real number array of shape {shape} "
                             f"(the Box action space), got dtype {a.dtype}", argument="action")
    if a.shape != tuple(shape):
        raise ParameterError(f"action {action!r}: expected shape {tuple(shape)} (the Box action space), "
                             f"got shape {a.shape}", argument="action")
    u = float(a.reshape(-1)[0])
    if not math.isfinite(u):
        raise ParameterError(f"action {action!r} is not a finite number (nan would mean 'coast' to "
                             "the motor; expected a number in the Box)", argument="action")
    return u


class _TwinEnv(RenderMixin, gym.Env):
    """Shared machinery of the two single environments."""

    kind = ""
    metadata: dict[str, Any] = {"render_modes": ["human", "rgb_array"], "render_fps": 40}

    def __init__(self, task: str = "swingup", obs_mode: str = "state", params=None,
                 randomize: float = 0.03, dt: float | None = None, max_time: float | None = None,
                 angle: str = "cos_sin", init_spread: float = 0.05, theta_limit: float = 0.2,
                 w_x: float = 0.1, w_u: float = 0.01, sensor_noise: bool = True,
                 render_mode: str | None = None, **extra):
        check_render_mode(render_mode, self.metadata)
        self.config: EnvConfig = build(self.kind, params, task=task, obs_mode=obs_mode, angle=angle,
                                       dt=dt, max_time=max_time, randomize=randomize,
                                       init_spread=init_spread, theta_limit=theta_limit, w_x=w_x,
                                       w_u=w_u, sensor_noise=sensor_noise, **extra)
        c = self.config
        self.observation_space = c.observation_space
        self.action_space = c.action_space
        self.render_mode = render_mode
        # the kernel's working arrays, allocated once
        self._pnom, self._sa, self._cfg = c.pnom, c.sa, c.cfg
        self._p = c.pnom.copy()
        self._s = np.zeros(layout.N_STATE)
        self._tt = np.zeros(K.N_TT)
        self._rk = np.zeros(3, dtype=np.uint64)
        self._obs = np.zeros(c.observation_space.shape, dtype=np.float32)
        self._terms = REWARD_TERMS[c.task]
        self._term_values = self._tt[K.TT_TERMS:K.TT_TERMS + len(self._terms)]  # a view: the kernel's sums
        self._key_set = False
        self._renderer = None
        self._started = False

    # --- Gymnasium API -------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode.

        ``reset(seed=s)`` starts episode 0 of the key derived from s; every later
        ``reset()`` starts the next episode of that key (so a seeded sequence of episodes
        is reproducible, and equals sub-environment ``i`` of a vector environment seeded
        with ``s - i``).  Without any seed the key is drawn from ``np_random``.
        """
        if seed is not None:
            from ..checks import seed as check_seed
            seed = check_seed(seed)
        super().reset(seed=seed)
        if seed is not None:
            self._rk[K.RK_KEY] = K.key_of_seed(np.uint64(seed))
            self._rk[K.RK_EPISODE] = 0
            self._key_set = True
        elif not self._key_set:
            self._rk[K.RK_KEY] = np.uint64(self.np_random.integers(0, 2**63, dtype=np.int64))
            self._rk[K.RK_EPISODE] = 0
            self._key_set = True
        elif self._started:
            self._rk[K.RK_EPISODE] += np.uint64(1)
        self._started = True
        K.reset_one(self._pnom, self._p, self._s, self._sa, self._cfg, self._rk, self._tt, self._obs)
        if self.render_mode == "human":
            self._show(reset=True)
        return self._obs.copy(), {}

    def _status(self, status: int) -> None:
        if status == K.NONFINITE:
            raise SimulationError(f"{self.spec.id if self.spec else type(self).__name__}: the state turned "
                                  f"non-finite at t = {self._tt[K.TT_T]:.6g} s (state {self._s}); "
                                  "a smaller dt or physical parameters usually cure it")
        raise ParameterError("action is not a finite number (nan would mean 'coast' to the motor)")

    def _info(self) -> dict[str, Any]:
        """A step's info: the reward's terms (``{name: float}``, tasks.REWARD_TERMS)."""
        return {"reward_terms": dict(zip(self._terms, self._term_values.tolist()))}

    def _frames(self):
        return self._renderer_().frames([self._s], [self._caption()])[0]

    def close(self):
        self._close_renderer()

    # --- extras --------------------------------------------------------------------------
    @property
    def state(self) -> np.ndarray:
        """The engine state (5,) ``x, x_dot, theta, theta_dot, current`` (float64 copy)."""
        return self._s.copy()

    @property
    def time(self) -> float:
        """Simulated time since the reset [s]."""
        return float(self._tt[K.TT_T])

    @property
    def episode_params(self) -> Params:
        """The parameters of the current episode (after domain randomisation)."""
        return self.config.params.replace(dict(zip(PARAM_NAMES, map(float, self._p))))

    def _renderer_(self) -> Renderer:
        if self._renderer is None:
            self._renderer = Renderer(self.render_mode, float(self._p[P_XMAX]),
                                      float(self._p[P_L]), title=type(self).__name__)
        return self._renderer

    def _caption(self) -> str:
        return f"t = {self._tt[K.TT_T]:6.2f} s   theta = {math.degrees(self._s[layout.S_TH]):7.1f} deg"

    def _show(self, reset: bool = False) -> None:
        self._renderer_().show([self._s], float(self._tt[K.TT_T]), [self._caption()], reset=reset)


class RigPulsesEnv(_TwinEnv):
    __doc__ = """The rig as the Lab drives it: 9 discrete pulse actions at the firmware's timing.

    Action ``a`` in ``Discrete(9)`` is the Lab's index (:data:`~pendulum_twin.sim.schedule.ACTION_PULSES`):
    0 nothing, 1-4 left (-x) pulses of 50/100/150/200 ms, 5-8 right (+x) pulses of the same
    lengths.  A pulse drives the motor at the full supply (less the bridge drop), then the
    driver brakes (terminals shorted; ``idle="coast"`` opens them instead).

    Timing, as on the rig: the ESP32 samples every 25 ms and blocks while it drives, so no
    sample is taken during a pulse.  One step is therefore the pulse (if any) followed by
    one 25 ms sample period with the driver idle; the observation is the sample at its
    end.  A step lasts ``|pulse| + 25 ms``: 25 ms for action 0, 225 ms for a 200 ms pulse.
    The base period of the reward is 25 ms.  ``env.unwrapped.time`` is the simulated time.
""" + _COMMON_DOC

    kind = "rig"
    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 40}

    def step(self, action):
        a = pulse_action(action)
        r, te, tr, st = K.rig_step(self._p, self._s, self._sa, self._cfg, self._rk, self._tt, a, self._obs)
        if st:
            self._status(st)
        if self.render_mode == "human":
            self._show()
        return self._obs.copy(), r, te, tr, self._info()


class VoltageEnv(_TwinEnv):
    __doc__ = """The rig with a continuous motor voltage, a new command every 10 ms.

    Action: the duty cycle ``d`` in ``Box(-1, 1, (1,))`` (a normalised space, what
    Gymnasium's and Stable-Baselines3's checkers ask for): the PWM voltage ``d V_s`` (V_s
    the preset's supply, 12 V) asked of the H-bridge for the next 10 ms command period.
    With ``normalized_action=False`` the action is that voltage itself, in
    ``Box(-V_s, V_s, (1,))`` volts.  It is clipped to the Box and the bridge delivers
    ``u / V_s * (V_s - V_d)`` of the episode's (randomised) supply.  0 is braking
    (terminals shorted), as a PWM of zero duty.  A nan action raises ParameterError.
    Each step integrates 10 ms with RK4 steps of ``dt``; the reward's base period is
    10 ms.  In ``"sensors"`` mode the accelerations of the sample are those under the
    command just applied (the PWM still drives at the sampling instant).
""" + _COMMON_DOC

    kind = "voltage"
    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 100}

    def __init__(self, *args, normalized_action: bool = True, **kwargs):
        super().__init__(*args, normalized_action=normalized_action, **kwargs)

    def step(self, action):
        u = voltage_action(action, self.action_space.shape)
        r, te, tr, st = K.voltage_step(self._p, self._s, self._sa, self._cfg, self._rk, self._tt, u, self._obs)
        if st:
            self._status(st)
        if self.render_mode == "human":
            self._show()
        return self._obs.copy(), r, te, tr, self._info()

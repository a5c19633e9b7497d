"""What a RigPulses / Voltage environment is made of, shared by the single and vector forms.

:func:`build` turns the constructor's keyword arguments into the packed arrays the
compiled kernels read (nominal parameters, sensor constants, the configuration vector)
and the Gymnasium spaces, checking every argument and naming the bad one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from gymnasium import spaces

from ..checks import positive
from ..device.clock import SAMPLE_PERIOD
from ..errors import ParameterError
from ..physics import sensors
from ..physics.param_files import default_preset, preset, preset_names
from ..physics.params import Params
from ..sim.param_file import load_params
from . import _kernels as K
from .specs import COMMAND_PERIOD, DEFAULT_MAX_TIME
from .tasks import TASKS

KINDS = ("rig", "voltage")
OBS_MODES = {"state": K.OBS_STATE, "sensors": K.OBS_SENSORS}
ANGLES = {"cos_sin": K.ANGLE_COS_SIN, "wrapped": K.ANGLE_WRAPPED}
IDLES = {"brake": 0.0, "coast": math.nan}

#: Default RK4 step [s] of each kind (see docs/envs.md for the accuracy behind them).
DEFAULT_DT = {"rig": 5e-3, "voltage": 2e-3}
#: Observation bounds of the velocities (the observation is clipped to them).
X_DOT_MAX, THETA_DOT_MAX = 5.0, 40.0


def resolve_params(params: Params | str | Path | None) -> Params:
    """A Params, a preset name or a TOML file -> Params (None: :func:`default_preset`)."""
    if params is None:
        return preset(default_preset())
    if isinstance(params, Params):
        return params
    if isinstance(params, (str, Path)):
        text = str(params)
        if text in preset_names():
            return preset(text)
        if Path(text).exists():
            return load_params(text)
        raise ParameterError(f"params='{text}' is neither a preset ({', '.join(preset_names())}) "
                             "nor an existing parameter file")
    raise ParameterError(f"params must be a Params, a preset name or a file path; got {type(params).__name__}")


def _choice(name: str, value: str, options: dict) -> int | float:
    try:
        return options[value]
    except (KeyError, TypeError):
        raise ParameterError(f"{name}={value!r}: expected one of {', '.join(map(repr, options))}") from None


def _step_limit(value) -> int | None:
    """max_episode_steps: None or -1 (gymnasium.make's "no TimeLimit") -> None, else a
    positive integer."""
    integer = isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
    if value is None or (integer and value == -1):
        return None
    if not (integer and value >= 1):
        raise ParameterError(f"max_episode_steps={value!r}: expected a positive integer, or None / -1 "
                             "for no step limit", argument="max_episode_steps")
    return int(value)


def _substeps(name: str, period: float, dt: float) -> int:
    n = round(period / dt)
    if n < 1 or abs(n * dt - period) > 1e-9 * period:
        raise ParameterError(f"dt={dt} s: {name} ({period * 1000:g} ms) must be a whole number of steps")
    return n


def _default_dt(kind: str, p: Params) -> float:
    """The kind's default step, halved until it is well inside an inductive motor's L/R."""
    dt = DEFAULT_DT[kind]
    if p.motor.inductance > 0:
        tau = p.motor.inductance / p.motor.resistance
        while dt > 0.5 * tau and dt > 1e-5:
            dt /= 2.0 if kind == "voltage" else 5.0
    return dt


@dataclass
class EnvConfig:
    """Everything the kernels and the spaces need (built by :func:`build`)."""

    kind: str
    params: Params          # the nominal (not randomised) parameters
    pnom: np.ndarray        # (N_PARAMS,) packed nominal parameters
    sa: np.ndarray          # (len(SENSOR_NAMES),) packed sensor constants (physics.sensors)
    cfg: np.ndarray         # (N_CFG,) configuration vector
    task: str
    obs_mode: str
    angle: str
    dt: float
    max_time: float
    max_episode_steps: int | None  # the step limit, if any (truncation as by max_time)
    observation_space: spaces.Box
    action_space: spaces.Space
    base_period: float


#: The environment id of each kind (for messages).
KIND_IDS = {"rig": "RigPulses-v0", "voltage": "Voltage-v0"}
#: Keywords every environment takes besides :func:`build`'s (the single and vector forms).
COMMON_OPTIONS = ("render_mode",)
VECTOR_OPTIONS = ("num_envs", "render_envs", "num_threads")


def options(kind: str, vector: bool = False) -> tuple[str, ...]:
    """The keyword options an environment of this kind accepts."""
    import inspect

    names = [n for n, prm in inspect.signature(build).parameters.items()
             if prm.kind == prm.POSITIONAL_OR_KEYWORD and n != "kind"]
    if kind == "rig":
        names.remove("normalized_action")
    return tuple(names) + COMMON_OPTIONS + (VECTOR_OPTIONS if vector else ())


def check_render_mode(render_mode, metadata) -> None:
    """ParameterError unless render_mode is None or one of ``metadata["render_modes"]``."""
    if render_mode is not None and render_mode not in metadata["render_modes"]:
        raise ParameterError(f"render_mode={render_mode!r}: expected one of {metadata['render_modes']} or None")


def build(kind: str, params=None, task: str = "swingup", obs_mode: str = "state",
          angle: str = "cos_sin", dt: float | None = None, max_time: float | None = None,
          randomize: float = 0.03, init_spread: float = 0.05, theta_limit: float = 0.2,
          w_x: float = 0.1, w_u: float = 0.01, idle: str = "brake", sensor_noise: bool = True,
          normalized_action: bool | None = None, max_episode_steps: int | None = None,
          **unknown) -> EnvConfig:
    """Check the keyword arguments of an environment and pack them (see the env classes).

    An unknown keyword is a ParameterError naming it and the valid ones (:func:`options`).
    normalized_action (Voltage only; None: True): the action is the duty cycle in
    [-1, 1] rather than volts.  max_episode_steps: truncate after this many steps as well
    (None or -1: no step limit; ``make_vec`` passes the spec's, see envs/specs.py).
    """
    if kind not in KINDS:
        raise ParameterError(f"kind={kind!r}: expected one of {KINDS}")
    if unknown or (kind == "rig" and normalized_action is not None):
        bad = next(iter(unknown)) if unknown else "normalized_action"
        raise ParameterError(f"unknown option {bad!r} for a {KIND_IDS[kind]} environment; valid options: "
                             f"{', '.join(options(kind))}", argument=bad)
    normalized_action = True if normalized_action is None else bool(normalized_action)
    max_episode_steps = _step_limit(max_episode_steps)
    p = resolve_params(params)
    task_code = _choice("task", task, TASKS)
    obs_code = _choice("obs_mode", obs_mode, OBS_MODES)
    angle_code = _choice("angle", angle, ANGLES)
    idle_u = _choice("idle", idle, IDLES)
    dt = _default_dt(kind, p) if dt is None else positive("dt", dt, unit="s")
    max_time = DEFAULT_MAX_TIME[task] if max_time is None else positive("max_time", max_time, unit="s")
    theta_limit = positive("theta_limit", theta_limit, unit="rad")
    for name, v, hi in (("randomize", randomize, 0.3), ("init_spread", init_spread, 1.0),
                        ("w_x", w_x, math.inf), ("w_u", w_u, math.inf)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 <= v <= hi):
            raise ParameterError(f"{name}={v!r}: expected a number in [0, {hi}]")
    cfg = np.zeros(K.N_CFG)
    cfg[K.C_DT] = dt
    cfg[K.C_TASK] = task_code
    cfg[K.C_OBS] = obs_code
    cfg[K.C_ANGLE] = angle_code
    cfg[K.C_MAXTIME] = max_time
    cfg[K.C_THLIM] = theta_limit
    cfg[K.C_WX] = w_x
    cfg[K.C_WU] = w_u
    cfg[K.C_RAND] = randomize
    cfg[K.C_INIT] = init_spread
    cfg[K.C_IDLE] = idle_u
    cfg[K.C_NOISE] = 1.0 if sensor_noise else 0.0
    cfg[K.C_XDMAX] = X_DOT_MAX
    cfg[K.C_THDMAX] = THETA_DOT_MAX
    cfg[K.C_MAXSTEPS] = math.inf if max_episode_steps is None else max_episode_steps
    vs = p.drive.supply_voltage
    if kind == "rig":
        base = SAMPLE_PERIOD
        # the pulses are multiples of 50 ms and the sample period 25 ms: dt must divide 25 ms
        cfg[K.C_BASE_SUB] = _substeps("the 25 ms sample period", SAMPLE_PERIOD, dt)
        action_space = spaces.Discrete(len(K.ACTION_PULSES))
    else:
        base = COMMAND_PERIOD
        cfg[K.C_BASE_SUB] = _substeps("the 10 ms command period", COMMAND_PERIOD, dt)
        cfg[K.C_UMAX] = vs
        cfg[K.C_USCALE] = vs if normalized_action else 1.0
        hi = 1.0 if normalized_action else vs
        action_space = spaces.Box(-hi, hi, shape=(1,), dtype=np.float32)
    cfg[K.C_TBASE] = base
    # the accelerometer shows the state sensors.accel_delay before the sample (MODEL.md,
    # as the device reads it): that many sub-steps (a fraction: the kernels interpolate
    # between sub-steps) before the end of the step's last base period, at most the period
    cfg[K.C_DELAY_SUB] = min(p.sensors.accel_delay / dt, cfg[K.C_BASE_SUB])
    xmax = p.track.half_length
    if obs_code == K.OBS_SENSORS:
        enc = math.ceil(xmax / p.sensors.encoder_metres_per_count) + 1
        low = np.array([sensors.COUNT_MIN, sensors.COUNT_MIN, -enc], dtype=np.float32)
        high = np.array([sensors.COUNT_MAX, sensors.COUNT_MAX, enc], dtype=np.float32)
    elif angle_code == K.ANGLE_COS_SIN:
        high = np.array([xmax, X_DOT_MAX, 1.0, 1.0, THETA_DOT_MAX], dtype=np.float32)
        low = -high
    else:
        high = np.array([xmax, X_DOT_MAX, math.pi, THETA_DOT_MAX], dtype=np.float32)
        low = -high
    obs_space = spaces.Box(low, high, dtype=np.float32)
    return EnvConfig(kind, p, np.ascontiguousarray(p.to_array()), sensors.sensor_array(p), cfg, task,
                     obs_mode, angle, dt, max_time, max_episode_steps, obs_space, action_space, base)

"""``pendulum_twin/LiveRig-v0``: a Gymnasium environment on a rig over its serial link.

The real-robot counterpart of ``RigPulses-v0`` in ``obs_mode="sensors"`` (the same
spaces), as the real-robot environments of quanser_robots are: a policy trained on the
twin runs on the rig unchanged.  Give ``port=`` (the rig's serial port) or
``virtual=True`` (a virtual rig on a pseudo-terminal in this process, ``speed`` times
faster than real time: the tests, and a dry run of a policy).

Step: the action's pulse (:data:`~pendulum_twin.sim.schedule.ACTION_PULSES`) goes out at
the next sample the rig sends, through :class:`~pendulum_twin.rig.closed_loop.ClosedLoop`
(the end-stop guard refuses a pulse the twin predicts runs into a stop: ``info["refused"]``;
the watchdog's stop ends the episode, truncated); the step ends one sample period after
the pulse's end (as RigPulses-v0: ``|pulse| + 25 ms``), and the observation is that
sample's ``[accel_x, accel_z, encoder]`` counts.  The reward is RigPulses' swing-up rate
on the estimate of the state (the EKF of :class:`~pendulum_twin.control.estimator.PulseTracker`,
``info["state"]``), per 25 ms.

Reset: nothing is sent until the rod and the cart have come to rest (the estimate's swing
below 0.05 rad and the cart still for 1 s, or ``settle`` s at most): the rig is not reset
by software, it is waited for.  The episode is truncated after ``max_time`` s of rig time.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..control.base import Actuation
from ..device.clock import SAMPLE_PERIOD
from ..device.commands import ACTION_PULSES, Pulse
from ..device.wire import Garbled, parse_line
from ..errors import LinkError, require
from ..physics.layout import S_TH, S_THD, S_X, S_XD
from ..physics.param_files import preset
from ..physics.params import Params
from ..rig.closed_loop import READY_SAMPLES, ClosedLoop
from ..sim.param_file import load_params
from .config import build
from .rig import pulse_action

gym = require("gymnasium", "rl")


class _Next:
    """The controller the environment drives the loop with: the step's pulse, once."""

    name = "LiveRig-v0"

    def __init__(self):
        self.command = None

    def reset(self):
        self.command = None

    def __call__(self, obs):
        c, self.command = self.command, None
        return c


class LiveRigEnv(gym.Env):
    """A rig over its serial link, with the spaces of ``RigPulses-v0`` in sensors mode.

    Parameters
    ----------
    port : the rig's serial port (e.g. /dev/ttyUSB0); or ``virtual=True``.
    virtual : run a virtual rig on a pseudo-terminal in this process.
    firmware : ``"letters"`` (the eight key pulses: the Lab's actions) or ``"millis"``.
    params : the twin's parameters (a preset name, a TOML file or a Params; default
        ``"rig"``): the estimator's, the guard's and, for ``virtual=True``, the rig's.
    speed : the virtual rig's speed (rig seconds per wall second).
    max_time : episode length [s of rig time] (default 30).
    settle : longest wait for rest at reset [s of rig time] (default 20).
    silence : a port that gives no line of the rig's format within this [s] is refused.
    w_x, w_u : the swing-up reward's weights (as RigPulses-v0).
    """

    metadata = {"render_modes": []}

    def __init__(self, port: str | None = None, virtual: bool = False, firmware: str = "letters",
                 params: Params | str | None = None, speed: float = 1.0, max_time: float = 30.0,
                 settle: float = 20.0, silence: float = 2.0, w_x: float = 0.1, w_u: float = 0.01,
                 render_mode: str | None = None):
        if (port is None) == (not virtual):
            raise LinkError("LiveRig-v0: give port= (the rig's serial port) or virtual=True")
        if render_mode is not None:
            raise LinkError(f"LiveRig-v0: render_mode={render_mode!r}: the rig is its own display "
                            "(use `pendulum-twin live` for a window)")
        if isinstance(params, str):
            params = preset(params) if not params.endswith(".toml") else load_params(params)
        self.params = params or preset("rig")
        cfg = build("rig", self.params, task="swingup", obs_mode="sensors")
        self.observation_space, self.action_space = cfg.observation_space, cfg.action_space
        self.firmware, self.max_time, self.settle, self.silence = firmware, max_time, settle, silence
        self.w_x, self.w_u = w_x, w_u
        self.actuation = Actuation(firmware, (50, 100, 150, 200))
        self._rig = None
        if virtual:
            from ..device.rig import RigModel
            from ..rig.virtual import VirtualRig, start_in_thread
            self._rig = VirtualRig(RigModel(self.params, firmware=firmware), speed=speed)
            start_in_thread(self._rig)
            port = self._rig.port
        from ..rig.link import SerialLink
        self.port = port
        self.link = SerialLink(port, silence=silence, reconnect_timeout=0.0)
        self._scale = speed if virtual else 1.0
        self._pending: list[tuple[bytes, float]] = []
        self._open = False
        self._driver = _Next()
        self.loop: ClosedLoop | None = None

    # -- the stream ---------------------------------------------------------------------
    def _next_sample(self):
        """Feed the next well-formed sample to the loop; its (counts, pulse sent)."""
        waited = 0.0
        while not self._pending:
            t0 = self.link.now()
            self._pending = self.link.read_lines()
            waited += self.link.now() - t0
            if not self._pending and waited > self.silence:
                raise LinkError(f"LiveRig-v0: no line from {self.port} for {self.silence:g} s")
        rx, line = self._pending.pop(0)
        res = parse_line(line, self.firmware)
        if isinstance(res, Garbled):
            self.loop.garbled()
            return None, 0
        sent = self.loop.on_sample(res, rx)
        return res, sent

    def _obs(self, sample) -> np.ndarray:
        return np.array([sample.ax, sample.az, sample.encoder], dtype=np.float32)

    def _t(self) -> float:
        return self.loop.stats.t[-1] if self.loop.stats.t else 0.0

    # -- Gymnasium ------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if not self._open:
            self.link.open()
            self._open = True
        self.loop = ClosedLoop(self._driver, self.params, self.actuation, self._send, time_scale=self._scale)
        good = 0
        start = self.link.now()
        while good < READY_SAMPLES:
            sample, _ = self._next_sample()
            good += sample is not None
            if good == 0 and self.link.now() - start > self.silence:
                raise LinkError(f"LiveRig-v0: {self.port} gives no line in the {self.firmware} firmware's "
                                "format: not a rig, or not this firmware")
        still_since = self._t()
        last = sample
        while self._t() < self.settle:
            sample, _ = self._next_sample()
            if sample is None or sample.glitch:
                continue
            last = sample
            x = self.loop.guard.x
            if abs(math.remainder(x[S_TH], 2 * math.pi)) > 0.05 or abs(x[S_THD]) > 0.2 or abs(x[S_XD]) > 0.01:
                still_since = self._t()
            elif self._t() - still_since >= 1.0:
                break
        self._t0 = self._t()
        return self._obs(last), self._info(0, False)

    def _send(self, ms: int) -> bool:
        from ..device.wire import format_pulse
        return self.link.send(format_pulse(ms, self.firmware))

    def _info(self, pulse: int, refused: bool) -> dict:
        return {"t": self._t() - getattr(self, "_t0", 0.0), "pulse": pulse, "refused": refused,
                "state": np.array(self.loop.guard.x, dtype=float), "stopped": self.loop.stats.stopped}

    def _rate(self, driving: bool) -> float:
        x = self.loop.guard.x
        return float((1 - math.cos(x[S_TH])) / 2 - self.w_x * (x[S_X] / self.params.track.half_length) ** 2
                     - self.w_u * (1.0 if driving else 0.0))

    def step(self, action):
        if self.loop is None:
            raise LinkError("LiveRig-v0: call reset() before step()")
        ms = ACTION_PULSES[pulse_action(action)]
        self._driver.command = Pulse(ms) if ms else None
        refused_before = len(self.loop.stats.refused)
        t_start = self._t()
        sample, sent = None, 0
        while sample is None:
            sample, sent = self._next_sample()
        refused = len(self.loop.stats.refused) > refused_before
        if sent:
            # the sample after the pulse, then one sample period with the driver idle
            while self.loop.guard.pending:
                sample, _ = self._next_sample()
            sample = None
        while sample is None:
            sample, _ = self._next_sample()
        steps = max(1, round((self._t() - t_start) / SAMPLE_PERIOD))
        reward = self._rate(False) * steps - self.w_u * abs(sent) * 1e-3 / SAMPLE_PERIOD
        truncated = (self._t() - self._t0 >= self.max_time) or not self.loop.active
        return self._obs(sample), reward, False, truncated, self._info(sent, refused)

    def close(self):
        if self._open:
            self.link.close()
            self._open = False
        if self._rig is not None:
            self._rig.close()
            self._rig = None

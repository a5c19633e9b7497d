"""Vector environments: N rigs stepped in one parallel compiled call per step.

Registered as the ``vector_entry_point`` of both ids, so
``gymnasium.make_vec("pendulum_twin/Voltage-v0", num_envs=4096)`` builds one of these.
Autoreset follows Gymnasium 1.x's default, ``AutoresetMode.NEXT_STEP``: the step after
an environment terminated or was truncated resets it (its observation is the new
episode's first, reward 0, terminated and truncated False) and ignores its action.
Sub-environment ``i`` of ``reset(seed=s)`` is, step for step, the single environment
``reset(seed=s + i)`` followed by plain ``reset()`` calls at every episode end.

A step's info is what Gymnasium's ``SyncVectorEnv`` makes of the single environments'
(``info["reward_terms"][name]`` (N,) float64 with its mask ``info["reward_terms"]["_" +
name]``, and ``info["_reward_terms"]``; the masks are False for the environments that
were reset at that step), built from the kernel's per-environment sums without a loop
over environments.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..errors import ParameterError, SimulationError
from ..integrate import parallel
from ..physics import layout
from ..physics.layout import P_L, P_XMAX, PARAM_NAMES
from ..physics.params import Params
from . import _kernels as K
from .config import KIND_IDS, EnvConfig, build, check_render_mode
from .config import options as options_of
from .render import Renderer, RenderMixin
from .tasks import REWARD_TERMS


@K._jit
def _keys_of_seeds(seeds, out):
    for n in range(seeds.shape[0]):
        out[n] = K.key_of_seed(seeds[n])


class _TwinVectorEnv(RenderMixin, VectorEnv):
    kind = ""
    metadata: dict[str, Any] = {"render_modes": ["human", "rgb_array"], "render_fps": 40,
                                "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, *, render_mode: str | None = None, render_envs: int = 4,
                 num_threads: int | None = None, **options):
        """num_envs environments; ``options`` (task, obs_mode, params, randomize, dt, ...)
        as the single environment's (:class:`~.rig.RigPulsesEnv`), checked by the same
        :func:`~.config.build`; ``render_envs``: how many of them a render shows.

        num_threads: threads a step may use, 1..cores (None: the default of
        :mod:`pendulum_twin.integrate.parallel`, every core); a step small enough to lose
        by threading runs on the calling thread anyway.  Results never depend on it.
        """
        if not (isinstance(num_envs, (int, np.integer)) and not isinstance(num_envs, bool) and num_envs >= 1):
            raise ParameterError(f"num_envs={num_envs!r}: expected a positive integer", argument="num_envs")
        valid = options_of(self.kind, vector=True)
        for name in options:
            if name not in valid:
                raise ParameterError(f"unknown option {name!r} for a {KIND_IDS[self.kind]} vector environment; "
                                     f"valid options: {', '.join(valid)}", argument=name)
        self.num_threads = None if num_threads is None else parallel.check_num_threads(num_threads)
        check_render_mode(render_mode, self.metadata)
        self.config: EnvConfig = build(self.kind, **options)
        c = self.config
        n = int(num_envs)
        self.num_envs = n
        self.single_observation_space = c.observation_space
        self.single_action_space = c.action_space
        self.observation_space = batch_space(c.observation_space, n)
        self.action_space = batch_space(c.action_space, n)
        self.render_mode = render_mode
        self.render_envs = max(1, min(int(render_envs), n))
        self._pnom, self._sa, self._cfg = c.pnom, c.sa, c.cfg
        self._P = np.tile(c.pnom, (n, 1))  # a writable (N, N_PARAMS) copy (the episodes randomise it)
        self._S = np.zeros((n, layout.N_STATE))
        self._TT = np.zeros((n, K.N_TT))
        self._RK = np.zeros((n, 3), dtype=np.uint64)
        self._obs = np.zeros((n,) + c.observation_space.shape, dtype=np.float32)
        self._rew = np.zeros(n)
        self._term = np.zeros(n, dtype=np.bool_)
        self._trunc = np.zeros(n, dtype=np.bool_)
        self._status = np.zeros(n, dtype=np.int64)
        self._autoreset = np.zeros(n, dtype=np.bool_)
        self._keyed = False
        self._started = np.zeros(n, dtype=np.bool_)
        self._renderer = None
        self._rig = self.kind == "rig"
        self._terms = REWARD_TERMS[c.task]

    def reset(self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None):
        """Reset every environment (or those of ``options["reset_mask"]``).

        seed: an int s (environment i gets the key of s + i, episode 0), a list of N ints
        (None entries keep counting episodes of their key), or None (the next episode of
        every environment's key; keys drawn from ``np_random`` on the first call).
        """
        mask = np.ones(self.num_envs, dtype=np.bool_)
        if options and "reset_mask" in options:
            mask = np.asarray(options["reset_mask"], dtype=np.bool_)
            if mask.shape != (self.num_envs,):
                raise ParameterError(f"reset_mask has shape {mask.shape}; expected ({self.num_envs},)")
        if isinstance(seed, (list, tuple, np.ndarray)):
            if len(seed) != self.num_envs:
                raise ParameterError(f"{len(seed)} seeds for {self.num_envs} environments")
            from ..checks import seed as check_seed
            seed = [None if v is None else check_seed(v, f"seed[{i}]") for i, v in enumerate(seed)]
            super().reset(seed=None)
            seeded = np.array([s is not None for s in seed])
            seeds = np.array([0 if s is None else int(s) for s in seed], dtype=np.uint64)
        elif seed is not None:
            from ..checks import seed as check_seed
            seed = check_seed(seed, count=self.num_envs)
            super().reset(seed=int(seed))
            seeded = np.ones(self.num_envs, dtype=np.bool_)
            seeds = (np.uint64(int(seed)) + np.arange(self.num_envs, dtype=np.uint64))
        else:
            super().reset(seed=None)
            seeded = np.zeros(self.num_envs, dtype=np.bool_)
            seeds = np.zeros(self.num_envs, dtype=np.uint64)
        if not self._keyed and not seeded.all():
            # never seeded: random keys from np_random (gymnasium seeds it from the OS)
            draw = self.np_random.integers(0, 2**63, size=self.num_envs, dtype=np.int64).astype(np.uint64)
            self._RK[~seeded, K.RK_KEY] = draw[~seeded]
            self._RK[~seeded, K.RK_EPISODE] = 0
            fresh = ~seeded
        else:
            fresh = np.zeros(self.num_envs, dtype=np.bool_)
        keys = np.empty(self.num_envs, dtype=np.uint64)
        _keys_of_seeds(seeds, keys)
        take = seeded & mask
        self._RK[take, K.RK_KEY] = keys[take]
        self._RK[take, K.RK_EPISODE] = 0
        # environments neither seeded now nor freshly keyed start their key's next episode
        nxt = mask & ~seeded & ~fresh & self._started
        self._RK[nxt, K.RK_EPISODE] += np.uint64(1)
        self._keyed = True
        self._started |= mask
        K.vector_reset(self._pnom, self._P, self._S, self._sa, self._cfg, self._RK, self._TT, mask, self._obs,
                       self.num_threads)
        self._autoreset[mask] = False
        if self.render_mode == "human":
            self._show(reset=True)
        return self._obs.copy(), {}

    def step(self, actions):
        if not self._started.all():
            raise ParameterError(f"step() before reset(): {int((~self._started).sum())} of the "
                                 f"{self.num_envs} environments were never reset; call reset() first")
        actions = self._actions(actions)
        stepped = ~self._autoreset  # the others are reset by this step (NEXT_STEP)
        K.vector_step(self._rig, self._pnom, self._P, self._S, self._sa, self._cfg, self._RK, self._TT,
                      self._autoreset, actions, self._obs, self._rew, self._term, self._trunc, self._status,
                      self.num_threads)
        if self._status.any():
            self._raise()
        if self.render_mode == "human":
            self._show()
        return self._obs.copy(), self._rew.copy(), self._term.copy(), self._trunc.copy(), self._info(stepped)

    def _info(self, stepped: np.ndarray) -> dict[str, Any]:
        """The step's info in Gymnasium's vector convention (as ``SyncVectorEnv`` batches
        the single environments': nothing from an environment reset at this step)."""
        if not stepped.any():
            return {}
        terms: dict[str, np.ndarray] = {}
        for k, name in enumerate(self._terms):
            terms[name] = np.where(stepped, self._TT[:, K.TT_TERMS + k], 0.0)
            terms["_" + name] = stepped
        return {"reward_terms": terms, "_reward_terms": stepped}

    def _raise(self):
        bad = int(np.flatnonzero(self._status)[0])
        if self._status[bad] == K.NONFINITE:
            raise SimulationError(f"environment {bad} of the batch turned non-finite at "
                                  f"t = {self._TT[bad, K.TT_T]:.6g} s (state {self._S[bad]})")
        raise ParameterError(f"action of environment {bad} is nan (nan would mean 'coast' to the motor)")

    def _frames(self):
        return tuple(self._renderer_().frames(self._S[: self.render_envs], self._captions()))

    def close_extras(self, **kwargs):
        self._close_renderer()

    # --- extras --------------------------------------------------------------------------
    @property
    def states(self) -> np.ndarray:
        """(N, 5) engine states (copy)."""
        return self._S.copy()

    @property
    def times(self) -> np.ndarray:
        """(N,) simulated time of each environment's episode [s]."""
        return self._TT[:, K.TT_T].copy()

    def episode_params(self, n: int) -> Params:
        """The (randomised) parameters of environment n's current episode."""
        return self.config.params.replace(dict(zip(PARAM_NAMES, map(float, self._P[n]))))

    def _renderer_(self) -> Renderer:
        if self._renderer is None:
            self._renderer = Renderer(self.render_mode, float(self._pnom[P_XMAX]),
                                      float(self._pnom[P_L]), n=self.render_envs,
                                      title=type(self).__name__)
        return self._renderer

    def _captions(self):
        return [f"env {k}  t = {self._TT[k, K.TT_T]:6.2f} s" for k in range(self.render_envs)]

    def _show(self, reset: bool = False):
        self._renderer_().show(self._S[: self.render_envs], float(self._TT[0, K.TT_T]), self._captions(),
                               reset=reset)


class RigPulsesVectorEnv(_TwinVectorEnv):
    """N RigPulses-v0 rigs in one compiled call per step (see :class:`~.rig.RigPulsesEnv`).

    actions: (N,) Lab action indices 0-8.  The sub-environments' steps last different
    simulated times (25-225 ms); ``times`` holds each one's clock.
    """

    kind = "rig"
    metadata = dict(_TwinVectorEnv.metadata, render_fps=40)

    def _actions(self, actions):
        a = _as_array(actions)
        n = self.num_envs
        if a.dtype.kind not in "iu" or a.shape != (n,):
            raise ParameterError(f"actions {np.array2string(a, threshold=8)} of shape {a.shape} and dtype "
                                 f"{a.dtype}: expected ({n},) Lab action indices, integers 0-8 (the "
                                 "batched Discrete(9) space)", argument="actions")
        a = np.ascontiguousarray(a, dtype=np.int64)
        if a.min() < 0 or a.max() > 8:
            k = int(np.flatnonzero((a < 0) | (a > 8))[0])
            raise ParameterError(f"action {a[k]} of environment {k}: expected a Lab action index, an "
                                 "integer 0-8", argument="actions")
        return a


class VoltageVectorEnv(_TwinVectorEnv):
    """N Voltage-v0 rigs in one compiled call per step (see :class:`~.rig.VoltageEnv`).

    actions: (N, 1) or (N,) duty cycles in [-1, 1] (volts with ``normalized_action=False``).
    """

    kind = "voltage"
    metadata = dict(_TwinVectorEnv.metadata, render_fps=100)

    def _actions(self, actions):
        a = _as_array(actions)
        n = self.num_envs
        if a.dtype.kind not in "iuf" or a.shape not in ((n, 1), (n,)):
            raise ParameterError(f"actions of shape {a.shape} and dtype {a.dtype}: expected ({n}, 1) "
                                 f"(or ({n},)) real numbers (the batched Box action space)",
                                 argument="actions")
        a = np.ascontiguousarray(a.reshape(n), dtype=np.float64)
        if not np.isfinite(a).all():
            k = int(np.flatnonzero(~np.isfinite(a))[0])
            raise ParameterError(f"action {a[k]} of environment {k} is not a finite number (nan would "
                                 "mean 'coast' to the motor; expected a number in the Box)",
                                 argument="actions")
        return a


def _as_array(actions) -> np.ndarray:
    try:
        return np.asarray(actions)
    except Exception:  # noqa: BLE001  (ragged)
        return np.asarray(None)

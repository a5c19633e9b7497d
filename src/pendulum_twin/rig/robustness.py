"""The closed loop's robustness: the pulse controller on many virtual rigs unlike the twin.

Each run is a virtual rig (:class:`~pendulum_twin.device.rig.RigModel`) whose pendulum
length (its inertia with it), pivot friction (dry and drag), cart friction (dry and
viscous), motor constant and supply are drawn uniformly within +/- ``spread`` of the
twin's, with I2C glitches and garbled lines, behind its firmware
(:class:`~pendulum_twin.device.firmware.Firmware`) with a link latency drawn in
``[0, latency_max]``; the controller, :class:`~pendulum_twin.control.pulse_mpc.PulseSwingUp`
(swing-up and balance), plans on the twin's parameters from a guess of the latency
(the middle of the range).  Success: a stretch in the upright band (within
:data:`~pendulum_twin.sim.metrics.UPRIGHT_BAND` = 0.3 rad of pi, the closed loop's notion)
that begins by ``up_by`` s and lasts ``hold`` s, the cart never at a stop.

:class:`ClosedLoopTask` is a chunked task of the sweep machinery
(:func:`pendulum_twin.sweep.execute.executor`): run ``k`` draws from ``seed + k`` alone,
so the table is the same in this process, on a local cluster or on a Dask cluster, in any
chunking.  ``benchmarks/closed_loop_targets.py`` measures the targets with it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..control.base import Actuation
from ..control.pulse_mpc import PulseSwingUp
from ..device.rig import RigModel
from ..physics.layout import S_TH
from ..physics.params import Params
from ..sim.metrics import hit_stop, in_upright_band
from .closed_loop import run_in_process

#: The parameters drawn around the twin's.
VARIED = ("pendulum.length", "pendulum.dry", "pendulum.drag", "cart.dry", "cart.viscous", "motor.k",
          "drive.supply_voltage")


def true_rig(base: Params, spread: float, rng: np.random.Generator) -> Params:
    """``base`` with each of :data:`VARIED` scaled by U(1 - spread, 1 + spread) (the
    inertia follows the length squared)."""
    f = {name: 1.0 + spread * rng.uniform(-1, 1) for name in VARIED}
    values = {name: base.get(name) * f[name] for name in VARIED}
    values["pendulum.inertia"] = base.pendulum.inertia * f["pendulum.length"] ** 2
    return base.replace(values)


class HoldJudge:
    """``until(t [s], true state) -> bool`` for :func:`~.closed_loop.run_in_process`: True
    (end the run) once the rod has been upright ``hold`` [s] from a start by ``up_by`` [s]
    (then :attr:`held` is that start), or once ``up_by`` has passed with no such stretch
    begun; one sample at a time, so a run stops as soon as it is decided."""

    def __init__(self, up_by: float, hold: float):
        self.up_by, self.hold = up_by, hold
        self.since: float | None = None  # the start of the stretch upright now
        self.held: float | None = None  # the start of the held stretch

    def __call__(self, t: float, s: np.ndarray) -> bool:
        if not in_upright_band(s[S_TH]):
            self.since = None
        elif self.since is None:
            self.since = t
        if self.since is not None and self.since <= self.up_by and t - self.since >= self.hold:
            self.held = self.since
            return True
        return t > self.up_by and (self.since is None or self.since > self.up_by)


@dataclass(frozen=True)
class ClosedLoopTask:
    """Runs ``start..stop`` of a robustness study: ``task(start, stop) -> dict of (n,) arrays``
    ``success``, ``time_to_upright`` [s] (the start of the 30 s stretch, else the first
    upright, NaN if never), ``pulses``, ``max_abs_x`` [m], ``hit_stop``, ``latency`` [s].

    ``disturbance`` [N m rms] and ``accel_noise`` [counts rms, None: the rig's own] are the
    virtual rigs' (:class:`~pendulum_twin.device.rig.RigModel`); ``drive`` (lo, hi): each
    rig's full-pulse voltage (``drive.supply_voltage``) is also scaled by U(lo, hi), a drive
    unlike the twin's (drawn from its own stream, so the other draws stay as they were);
    ``identify``: the controller starts with its identification (``live --identify``: the
    rod at rest, then six probe pulses from a cart at rest, about 3 s)."""

    twin: Params
    firmware: str = "letters"
    spread: float = 0.05
    latency_max: float = 0.06
    glitch_rate: float = 0.01
    noise_rate: float = 0.01
    seed: int = 0
    up_by: float = 10.0
    hold: float = 30.0
    disturbance: float = 0.0
    accel_noise: float | None = None
    drive: tuple[float, float] = (1.0, 1.0)
    identify: bool = False

    @property
    def n_steps(self) -> int:
        """Physics steps of one run (the chunk sizing of the sweep machinery)."""
        return int(1000 * (self.up_by + self.hold))

    def one(self, k: int) -> tuple:
        rng = np.random.default_rng(self.seed + k)
        rig = true_rig(self.twin, self.spread, rng)
        latency = rng.uniform(0.0, self.latency_max)
        if self.drive != (1.0, 1.0):  # a drive unlike the twin's (its own draw: the rest stays as it was)
            f = np.random.default_rng([self.seed + k, 1]).uniform(*self.drive)
            rig = rig.replace({"drive.supply_voltage": rig.drive.supply_voltage * f})
        controller = PulseSwingUp(self.twin, Actuation(self.firmware, latency=0.5 * self.latency_max),
                                  identify=self.identify)
        model = RigModel(rig, firmware=self.firmware, glitch_rate=self.glitch_rate, noise_rate=self.noise_rate,
                         seed=self.seed + k, disturbance=self.disturbance, accel_noise=self.accel_noise)
        until = HoldJudge(self.up_by, self.hold)

        r = run_in_process(controller, model, self.twin, self.up_by + self.hold + 0.5, latency=latency, until=until)
        s = r.summary()
        hit = hit_stop(s["max_abs_x"], self.twin.track.half_length, sampled=True)
        ok = until.held is not None and not hit
        up = until.held if ok else s["time_to_upright"]
        return ok, math.nan if up is None else up, s["pulses_sent"], s["max_abs_x"], hit, latency

    def __call__(self, start: int, stop: int) -> dict:
        rows = [self.one(k) for k in range(start, stop)]
        names = ("success", "time_to_upright", "pulses", "max_abs_x", "hit_stop", "latency")
        return {name: np.array([r[j] for r in rows]) for j, name in enumerate(names)}


def robustness(task: ClosedLoopTask, runs: int, client=None, progress: bool = False) -> dict:
    """The ``runs`` runs of ``task`` through the sweep machinery (``client``: a Dask client,
    None in this process), one chunk per run; {column: (runs,) array} in run order."""
    from ..sweep.execute import executor
    return executor(client, chunk_size=1, progress=progress, name="closed-loop runs")(task, runs)

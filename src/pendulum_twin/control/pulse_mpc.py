"""Swing-up and balance with the firmware's own pulses, planned on the twin at every sample.

:class:`PulseSwingUp` is a :class:`~pendulum_twin.control.base.Controller`: it sees what
the rig gives (encoder and accelerometer counts with their time) and answers a
:class:`~pendulum_twin.device.commands.Pulse` of a length the firmware can drive, or
nothing.  It runs unchanged in the twin, on the virtual rig and on the real one.

At each sample:

1. the state comes from :class:`~pendulum_twin.control.estimator.PulseTracker`, the
   calibration's online EKF predicted through the pulses this controller had run;
2. while a pulse it asked for has not yet shown (the firmware takes no command during a
   pulse, and the millis firmware merges two commands into one number), it waits;
3. otherwise every candidate is rolled forward on the twin (the compiled engine) from
   the estimate, with the firmware's delay before the pulse starts (the link's latency,
   measured from the pulses that ran; for millis one 25 ms loop per character of the
   command, see :class:`~.base.Actuation`) and the brake after it, and the cheapest is
   sent:

   * swing-up (far from upright): no pulse or a pulse of each length the firmware gives,
     either way, judged by the rod's swing energy after the cart has come to rest against
     the energy of upright at rest, plus the cart's distance from the centre;
   * balance (within ``catch_angle`` of upright): a pulse of ``balance_min_ms`` or more
     now, the same a sample later (a plan that waits sends nothing now), or nothing,
     judged by the LQR cost along the candidate to the earliest time a next pulse could
     start, plus the cost-to-go there (``x' P x`` of the discrete LQR for that period,
     from :func:`~.lqr.design_lqr`'s weights);

   a candidate that the twin predicts takes the cart beyond ``x_guard`` from the centre
   (or, beyond it already, further out) is never sent.

The modes: ``"swingup-balance"`` (both, handing over near upright and back when it
falls), ``"swingup"`` (pumps to the energy of upright and stops there), ``"balance"``
(acts only within the catch region: for a rod lifted by hand).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import linalg

from ..device.clock import SAMPLE_PERIOD
from ..device.commands import Command, Observation, Pulse
from ..errors import ParameterError
from ..physics.dynamics import swing_energy
from ..physics.layout import S_TH, S_THD, S_X, S_XD
from ..physics.params import Params
from .adapt import RigLearner
from .base import Actuation
from .estimator import PulseTracker, predict_pulses
from .lqr import design_lqr
from .pulse_feedback import discretize

MODES = ("swingup-balance", "swingup", "balance")
#: The identification's pulses [signed ms] (the firmware's nearest lengths), alternating
#: so that the cart stays near the centre; two lengths per direction tell the drive from
#: the cart's dry friction.
IDENTIFY = (100, -100, 200, -200, 100, -100)
#: Samples of a cart at rest before the next identification pulse.
IDENTIFY_CALM = 6
#: With ``learn``, the first samples (the rod hanging at rest) give the accelerometer's
#: offset, and the controller acts only after them.
REST_SAMPLES = 10


def _cost_to_go(design, period: float) -> np.ndarray:
    """P (4, 4) of the discrete LQR for ``period`` [s] (zero-order hold) with the design's
    weights per second: the cost-to-go ``x' P x`` of a controller acting every period."""
    A, B = design.A[:4, :4], design.B[:4]
    if period <= 0:
        return design.P[:4, :4]
    Ad, Bd = discretize(A, B, period)
    return linalg.solve_discrete_are(Ad, Bd, design.Q[:4, :4] * period, design.R * period)


class PulseSwingUp:
    """Energy swing-up and LQR balance by one-pulse look-ahead on the twin.

    Parameters
    ----------
    params : the twin's parameters (the plan's model and the estimator's).
    actuation : the firmware's pulses (:class:`~.base.Actuation`: lengths, latency).
    mode : one of :data:`MODES`.
    x_guard : no pulse whose predicted travel passes |x| = x_guard [m] (default: the
        track's half length less 0.1 m).
    catch_angle : within this distance from upright [rad] the balance takes over; it
        hands back to the swing-up beyond ``1.5 catch_angle``.
    swing_tail : time [s] the swing-up's look-ahead runs on after a pulse (the brake
        brings the cart to rest within it).
    centre_weight : weight of the cart's distance from the centre (as a fraction of
        x_guard, squared) against the relative energy error, squared.
    value_period : the balance's cost-to-go is the discrete LQR's for this period [s]
        (default: a sample period plus the firmware's shortest command delay).
    energy_ratio : the swing-up pumps to this fraction of the energy of upright at rest.
    scales : the balance's LQR weights (:func:`~.lqr.design_lqr`; default its own).
    balance_min_ms : the balance uses no pulse shorter than this [ms]: the LQR cost-to-go
        counts on a correction of any size at every period, which the pulses cannot
        give, and so ranks the short pulses too well (on the twin's firmware the rod is up
        14 % of 3-10 s with 10-200 ms pulses, 100 % with 40-200 ms:
        benchmarks/pulse_controller_choices.py).
    adapt_latency : plan with the latency measured from the pulses that ran (the median
        of the last ``latency_window``: the time from the asking sample to the pulse's
        start, which the sample after the pulse gives) instead of ``actuation.latency``,
        which is then only the first guess.  A pulse 30 ms earlier than planned is
        enough to drop the rod at upright (its time constant is 80 ms).
    latency_window : how many of the last measured latencies the median takes.
    plan_delay : plan each pulse from when the firmware will start it (the link's latency
        and, for millis, its reading of the command: 75-125 ms); False plans as if it
        started at the asking sample (what a controller unaware of the firmware does; for
        the tests that show the difference).
    learn : learn the rig's drive per direction, the cart's dry friction and the
        accelerometer's x offset while it runs (:class:`~.adapt.RigLearner`), and plan
        and track with them: a team's rig is not the twin (drives 0.3-3x the preset's).
    identify : before the swing-up, a short identification: the rod's reading at rest,
        then :data:`IDENTIFY` pulses, each from a cart at rest (about 3 s): for a rig
        with no parameter file of its own.

    Attributes
    ----------
    tracker : the estimator.  learner : the :class:`~.adapt.RigLearner` (None without
        ``learn``).  mode_log : list of (t [s], "swingup" | "balance") changes.
    sent : list of (t [s], signed ms) asked for.
    """

    def __init__(self, params: Params, actuation: Actuation | None = None, mode: str = "swingup-balance",
                 x_guard: float | None = None, catch_angle: float = 0.5, swing_tail: float = 0.25,
                 centre_weight: float = 0.05, value_period: float | None = None,
                 adapt_latency: bool = True, latency_window: int = 5, energy_ratio: float = 1.0,
                 scales=None, balance_min_ms: int = 40, learn: bool = True, identify: bool = False,
                 plan_delay: bool = True):
        if mode not in MODES:
            raise ParameterError(f"mode {mode!r}: expected one of {', '.join(MODES)}", argument="mode")
        self.params = params
        self.actuation = actuation or Actuation()
        self.mode = mode
        self.name = f"pulse-{mode}"
        half = params.track.half_length
        self.x_guard = half - 0.1 if x_guard is None else float(x_guard)
        if not 0 < self.x_guard < half:
            raise ParameterError(f"x_guard = {self.x_guard!r} m: expected a number in (0, {half}) "
                                 "(inside the end stops)", argument="x_guard")
        self.catch_angle, self.swing_tail, self.centre_weight = catch_angle, swing_tail, centre_weight
        self.adapt_latency, self.latency_window = adapt_latency, latency_window
        self.plan_delay = plan_delay
        self.balance_min_ms = balance_min_ms
        self.tracker = PulseTracker(params, self.actuation)
        self.learner = RigLearner(params) if learn else None
        if self.learner is not None:
            self.tracker.learn(self.learner)
        self.identify = identify
        self._p = params.to_array()
        self.e_up = float(swing_energy(math.pi, 0.0, params)) * energy_ratio
        a = self.actuation
        design = design_lqr(params, scales) if scales is not None else design_lqr(params)
        self._Q = design.Q[:4, :4]
        self._r_drive = float(design.R[0, 0]) * (params.drive.supply_voltage - params.drive.bridge_drop) ** 2
        # the cost-to-go of a controller that can act only every `value_period` [s] (the
        # earliest a next pulse can start): the discrete-time LQR's, not the continuous one's,
        # which would count on a correction the firmware cannot make in time
        self.value_period = (SAMPLE_PERIOD + a.start_delay(min(a.lengths))) if value_period is None \
            else value_period
        self._P = _cost_to_go(design, self.value_period)
        self._cands = np.array([0] + [s * ms for ms in a.lengths for s in (-1, 1)], dtype=np.int64)
        self.reset()

    def _set_latency(self, latency: float) -> None:
        """Plan with this link latency [s]: each candidate's delay before its pulse starts."""
        a = Actuation(self.actuation.firmware, self.actuation.lengths, min(max(latency, 0.0), 1.0))
        self.latency = a.latency
        self._delay = np.array([round(1000 * a.start_delay(ms if ms else 1)) if self.plan_delay else 0
                                for ms in self._cands], dtype=np.int64)
        self._next_ms = int(round(1000 * (SAMPLE_PERIOD + a.start_delay(min(a.lengths)))))

    def _measured_latency(self) -> float | None:
        """The link's latency [s]: the median of the last ``latency_window`` measured."""
        d = self.tracker.latencies[-self.latency_window:]
        return float(np.median(d)) if d else None

    def reset(self) -> None:
        self._set_latency(self.actuation.latency)
        self.tracker.reset()
        if self.learner is not None:
            self.learner.reset()
        self._rest_ax: list[float] = []
        self._identify = list(IDENTIFY) if self.identify else []
        self._calm = 0
        self.samples = 0
        self._prev_t = None
        self.balancing = False
        self.mode_log: list[tuple[float, str]] = []
        self.sent: list[tuple[float, int]] = []

    def warm_up(self) -> None:
        """Load (or compile) the machine code of the estimator and the look-ahead now, so
        that the first samples on a live link are not held up."""
        from ..physics.layout import N_STATE
        s = np.zeros(N_STATE)
        self.plan(s)
        self.balancing = True
        self.plan(s)
        tr = self.tracker
        for k, enc in enumerate((0.0, 1.0)):
            tr.observe(Observation(SAMPLE_PERIOD * k, enc, 0.0, 1000.0))
        self.reset()

    # -- the plan ---------------------------------------------------------------------
    def _upright_deviation(self, s: np.ndarray) -> np.ndarray:
        d = np.array(s[..., :4], dtype=float)
        d[..., S_TH] = (d[..., S_TH] % (2 * math.pi)) - math.pi
        return d

    def _swing_cost(self, traj: np.ndarray) -> np.ndarray:
        end = traj[:, -1]
        e = swing_energy(end[:, S_TH], end[:, S_THD], self.params)
        err = (e - self.e_up) / self.e_up
        return err ** 2 + self.centre_weight * ((end[:, S_X] / self.x_guard) ** 2 + end[:, S_XD] ** 2)

    def _balance_cost(self, traj: np.ndarray, cands: np.ndarray, ends: np.ndarray) -> np.ndarray:
        """LQR stage cost of each candidate up to its end [ms] (K,), plus the cost-to-go there."""
        d = self._upright_deviation(traj)
        quad = np.einsum("khi,ij,khj->kh", d, self._Q, d) * 1e-3
        before = np.arange(traj.shape[1])[None, :] < ends[:, None]
        end = d[np.arange(len(ends)), ends]
        return (np.where(before, quad, 0.0).sum(axis=1) + self._r_drive * np.abs(cands) * 1e-3
                + np.einsum("ki,ij,kj->k", end, self._P, end))

    def plan(self, s: np.ndarray) -> tuple[int, np.ndarray]:
        """The pulse [signed ms, 0 none] for the state s (N_STATE,) and the candidates' costs
        (inf where the twin predicts the cart beyond x_guard).

        Swing-up: no pulse or a pulse now, each judged by the energy once the cart is at
        rest.  Balance: a pulse now, the same a sample later, or nothing, each judged by
        the LQR cost until a next pulse could start and the cost-to-go there (nothing:
        as far as the soonest pulse's plan); a plan that waits sends nothing now.
        Without the later pulses, nothing, judged over a shorter look-ahead than any
        pulse, would win sample after sample while the rod falls.
        """
        if self.balancing:
            now = self._cands[1:][np.abs(self._cands[1:]) >= self.balance_min_ms]
            if now.size == 0:
                now = self._cands[1:]
            cands = np.concatenate([now, now, [0]])
            d_now = self._delay[1:][np.isin(self._cands[1:], now)]
            delay = np.concatenate([d_now, d_now + round(1000 * SAMPLE_PERIOD), [0]])
            ends = delay + np.abs(cands) + self._next_ms
            ends[-1] = ends[:len(now)].min()  # nothing: as far as the soonest pulse's plan
            horizon = int(ends.max())
        else:
            cands, delay = self._cands, self._delay
            horizon = int((delay + np.abs(cands)).max() + round(1000 * self.swing_tail))
        p = self._p
        if self.learner is not None:  # each candidate with its direction's learned drive
            arrays = self.learner.arrays_for()
            p = np.stack([arrays[int(np.sign(c))] for c in cands])
        traj = predict_pulses(p, s, delay, cands, horizon)
        cost = self._balance_cost(traj, cands, ends) if self.balancing else self._swing_cost(traj)
        # the guard: the whole look-ahead, and the cart's coast-down after it; a cart
        # already beyond x_guard may not go further out
        reach = np.max(np.abs(traj[:, :, S_X]), axis=1)
        if self.learner is not None and self.learner.uncertain():
            # a drive not yet learnt may be 2-3x the twin's: the guard's look-ahead also
            # runs with the drive and the friction at their cautious bounds (a 200 ms
            # swing-up pulse of a 2x rig reaches the stop from the centre)
            hi = self.learner.arrays_for(self.learner.cautious())
            far = predict_pulses(np.stack([hi[int(np.sign(c))] for c in cands]), s, delay, cands, horizon)
            reach = np.maximum(reach, np.max(np.abs(far[:, :, S_X]), axis=1))
        cost = np.where(reach > max(self.x_guard, abs(s[S_X]) + 0.002), np.inf, cost)
        if not np.isfinite(cost).any():
            return 0, cost
        best = int(np.argmin(cost))
        waits = self.balancing and best >= (len(cands) - 1) // 2
        return (0 if waits else int(cands[best])), cost

    def _identification(self, obs: Observation, s: np.ndarray) -> Command:
        """The next of the identification's pulses once the cart is at rest (and the
        twin predicts it stays inside the guard), else nothing."""
        self._calm = self._calm + 1 if abs(s[S_XD]) < 0.01 else 0
        if self._calm < IDENTIFY_CALM:
            return None
        ms = min(self.actuation.lengths, key=lambda m: abs(m - abs(self._identify[0])))
        ms = int(math.copysign(ms, self._identify[0]))
        self._identify.pop(0)
        self._calm = 0
        self.tracker.asked(ms, obs.t)
        self.sent.append((obs.t, ms))
        return Pulse(ms)

    # -- the Controller protocol ---------------------------------------------------------
    def __call__(self, obs: Observation) -> Command:
        tr = self.tracker
        if tr.pending and self.sent and self.sent[-1][0] == self._prev_t and obs.last_command is None:
            tr.cancel()  # what it asked for at the previous sample was not sent (the link's guard)
            self.sent.pop()
        self._prev_t = obs.t
        if tr.observe(obs) and self.adapt_latency:
            self._set_latency(self._measured_latency())
        self.samples += 1
        if self.learner is not None and self.learner.accel_x_offset is None and self.samples <= REST_SAMPLES:
            self._rest_ax.append(obs.accel_x)
            if self.samples == REST_SAMPLES and abs(tr.x[S_TH]) < 0.2 and self.mode != "balance" \
                    and self.learner.rest_offset(np.array(self._rest_ax)) is not None:
                tr.use_offset(self.learner.accel_x_offset)
                tr.use_noise(self.learner.accel_noise)
        if tr.pending or self.samples < (REST_SAMPLES if self.learner is not None else 4):
            return None
        s = tr.state()
        if self._identify:
            return self._identification(obs, s)
        err = abs(((s[S_TH] % (2 * math.pi)) - math.pi))
        balancing = err < (1.5 * self.catch_angle if self.balancing else self.catch_angle)
        if self.mode == "swingup":
            balancing = False
        if balancing != self.balancing or not self.mode_log:
            self.mode_log.append((obs.t, "balance" if balancing else "swingup"))
        self.balancing = balancing
        if not balancing:
            if self.mode == "balance":
                return None
            if self.learner is not None and self.learner.measuring and self.learner.uncertain():
                return None  # a drive not yet known: the travel of its first pulse before another
            if self.mode == "swingup" and float(swing_energy(s[S_TH], s[S_THD], self.params)) >= self.e_up:
                return None
        ms, _ = self.plan(s)
        if ms == 0:
            return None
        tr.asked(ms, obs.t)
        self.sent.append((obs.t, ms))
        return Pulse(ms)

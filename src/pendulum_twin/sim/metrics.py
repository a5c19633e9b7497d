"""What a run achieved: upright, held, off the stops, balanced.  The one copy.

Every judgement of a trajectory in the project (the swing-up search, the sweeps, the LQR
and pulse balances, the closed loop on the rig, its robustness study, the kick test of
``control balance --disturbance``) asks this module, so a notion has one threshold with
one name.  Angles follow :mod:`pendulum_twin.physics.conventions` (theta 0 hanging, pi
upright, unwrapped: the distance from upright is ``|wrap_angle(theta - pi)|`` in [0, pi]).

Two notions of "upright", on purpose:

* the **upright box** (:data:`UPRIGHT_ANGLE`, :data:`UPRIGHT_RATE`): within 0.1 rad of pi
  *and* turning slower than 1 rad/s, i.e. slow enough there to be caught.  The target
  the swing-up search reaches, a sweep's ``time_to_upright`` and ``held``, the LQR's
  "upright for good".  The rate matters: a rod swinging through the top at 5 rad/s is
  not upright in this sense.
* the **upright band** (:data:`UPRIGHT_BAND`, angle only): within 0.3 rad (17 degrees) of pi.
  The report of a closed loop on the rig (``live --control``, the robustness study): the
  angle there is the firmware's estimate sampled every 25 ms, a pulse balance keeps it in
  a band of a few tenths of a radian and no rate is measured, so the box would call a
  balanced rig fallen.

Two notions of "hit a stop", for the same reason (the time base):

* **at a stop** on the states of every physics step (:data:`STOP_REL`): the stop holds the
  cart at ``track.half_length`` exactly (:mod:`pendulum_twin.physics.contact`), so only
  rounding is allowed for (a sweep's ``hit_stop``);
* **at a stop, sampled** (:data:`STOP_SAMPLED`, 1 mm): states at the firmware's 25 ms
  samples (the closed loop), where the cart may be sampled just after leaving the stop.

Other thresholds, each one notion: :data:`BALANCED_ANGLE` (a pulse-balanced run),
:data:`FALL_ANGLE` (a kick that made the balance lose the rod), :data:`STOP_MARGIN`
(the clearance from an end stop that counts as off the stops).  Not here:
``data.experiment.NEAR_UPRIGHT`` (2.6 rad from the rest angle), where a recorded release
is too close to upright to simulate from its first sample: a property of the data, not a
judgement of a run.

Everything is vectorised numpy (boolean masks, ``diff`` of a mask for the stretches); the
compiled helpers (``*_c``) are for kernels that score on the fly (sweep/kernel.py).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from ..errors import ParameterError
from ..physics.conventions import distance_from_upright, wrap_scalar
from ..physics.layout import S_TH, S_THD, S_X
from ..physics.params import Params

#: The upright box: |wrap_angle(theta - pi)| below this [rad] ...
UPRIGHT_ANGLE = 0.1
#: ... and |theta_dot| below this [rad/s] (slow enough at the top to be caught).
UPRIGHT_RATE = 1.0
#: The upright band, angle only [rad] (17 degrees): the closed loop's report on the rig, where
#: the angle is a 25 ms estimate, a pulse balance holds it within a few tenths and no rate
#: is measured (module docstring).
UPRIGHT_BAND = 0.3
#: Pulse-balanced: after :data:`BALANCE_SETTLE`, the distance from upright stays below
#: this [rad] (the pulses' 25 ms steps leave more wobble than the box allows).
BALANCED_ANGLE = 0.2
#: The time a balance is given to settle before :func:`balanced` judges it [s].
BALANCE_SETTLE = 2.0
#: A balance that let the rod get this far from upright [rad] lost it (a re-swing, not a
#: rejected kick): :func:`pendulum_twin.control.kick.kick_rejected`.
FALL_ANGLE = 0.8
#: Closest a judged run may bring the cart to an end stop [m] and count as off the stops.
STOP_MARGIN = 0.02
#: At a stop, every physics step: ``max |x| >= track.half_length * (1 - STOP_REL)`` (rounding).
STOP_REL = 1e-12
#: At a stop, on 25 ms samples: ``max |x| >= track.half_length - STOP_SAMPLED`` [m].
STOP_SAMPLED = 1e-3


# --- the notions on one sample (compiled, for kernels scoring on the fly) ------------------

@nb.njit(cache=True, inline="always")
def from_upright_c(theta):
    """|wrap_angle(theta - pi)| [rad] of one float (0 upright, pi hanging)."""
    return abs(wrap_scalar(theta - math.pi))


@nb.njit(cache=True, inline="always")
def in_upright_box_c(theta, theta_dot, angle, rate):
    """One sample in the box: distance from upright below ``angle`` [rad] and
    ``|theta_dot|`` below ``rate`` [rad/s] (pass :data:`UPRIGHT_ANGLE`, :data:`UPRIGHT_RATE`)."""
    return abs(wrap_scalar(theta - math.pi)) < angle and abs(theta_dot) < rate


# --- masks --------------------------------------------------------------------------------

def from_upright(theta) -> np.ndarray:
    """|wrap_angle(theta - pi)| [rad], the shape of ``theta``: 0 upright, pi hanging."""
    return distance_from_upright(theta)


def _states(states, name: str = "states") -> np.ndarray:
    s = np.asarray(states, dtype=float)
    if s.ndim < 1 or s.shape[-1] <= max(S_X, S_TH, S_THD):
        raise ParameterError(f"{name}: shape {s.shape}; expected (..., N_STATE) states "
                             "[x, x_dot, theta, theta_dot, i]", argument=name)
    return s


def upright_box(states, angle: float = UPRIGHT_ANGLE, rate: float = UPRIGHT_RATE) -> np.ndarray:
    """Boolean (...,): each state of ``states`` (..., N_STATE) in the upright box."""
    s = _states(states)
    return (from_upright(s[..., S_TH]) < angle) & (np.abs(s[..., S_THD]) < rate)


def box_distance(states, angle: float = UPRIGHT_ANGLE, rate: float = UPRIGHT_RATE) -> np.ndarray:
    """(...,) ``max(distance from upright / angle, |theta_dot| / rate)`` of states (..., N_STATE):
    below 1 inside the box, and how far outside it (the swing-up search ranks near misses
    with it)."""
    s = _states(states)
    return np.maximum(from_upright(s[..., S_TH]) / angle, np.abs(s[..., S_THD]) / rate)


def in_upright_band(theta, angle: float = UPRIGHT_BAND):
    """``theta`` [rad] (any shape, or a float) within ``angle`` of upright: a boolean array
    of its shape (a bool for a float)."""
    out = from_upright(theta) < angle
    return bool(out) if np.ndim(out) == 0 else out


# --- times along a trajectory (t (n,) [s] and a mask (n,) of the samples) -------------------

def _series(t, mask) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(t, dtype=float)
    m = np.asarray(mask, dtype=bool)
    if t.ndim != 1 or m.shape != t.shape:
        raise ParameterError(f"mask: shape {m.shape}; expected the shape of t, {t.shape} (one flag a sample)",
                             argument="mask")
    return t, m


def first_time(t, mask) -> float:
    """The first time [s] of ``t`` (n,) where ``mask`` (n,) holds, or inf if never."""
    t, m = _series(t, mask)
    return float(t[m.argmax()]) if m.any() else math.inf


def longest_stretch(t, mask) -> tuple[float, float | None]:
    """The longest continuous stretch of ``mask`` (n,): (its length [s] from its first to
    its last sample of ``t`` (n,), the time it began [s]); (0.0, None) if there is none of
    positive length (a single sample lasts 0 s).  The first of equally long stretches."""
    t, m = _series(t, mask)
    if not m.any():
        return 0.0, None
    edges = np.diff(np.concatenate(([0], m.view(np.int8), [0])))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1) - 1  # the last sample of each stretch
    length = t[ends] - t[starts]
    k = int(np.argmax(length))
    if not length[k] > 0.0:
        return 0.0, None
    return float(length[k]), float(t[starts[k]])


def held_to_end(t, mask) -> tuple[float, float]:
    """(The time [s] ``mask`` began to hold for good, to the last sample, or inf; how long
    [s] it held to the end, 0 if it does not hold at the end)."""
    t, m = _series(t, mask)
    if not m.size or not m[-1]:
        return math.inf, 0.0
    out = np.flatnonzero(~m)
    k = out[-1] + 1 if out.size else 0
    return float(t[k]), float(t[-1] - t[k])


def held_stretch(t, mask, up_by: float, hold: float) -> float | None:
    """The start [s] of the first stretch of ``mask`` (n,) over ``t`` (n,) [s] that begins
    by ``up_by`` [s] and lasts ``hold`` [s] or more, None if there is none: the closed
    loop's success (issue 23: upright by 10 s, held 30 s)."""
    t, m = _series(t, mask)
    edges = np.diff(np.concatenate(([0], m.view(np.int8), [0])))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1) - 1
    for a, b in zip(starts, ends):
        if t[a] > up_by:
            break
        if t[b] - t[a] >= hold:
            return float(t[a])
    return None


# --- the judgements -----------------------------------------------------------------------

def first_upright(t, states) -> float:
    """First time [s] a trajectory (t (n,), states (n, N_STATE)) is in the upright box, or inf."""
    return first_time(t, upright_box(states))


def upright_for_good(t, states) -> tuple[float, float]:
    """(When the trajectory entered the upright box for good [s] or inf, seconds held to the end)."""
    return held_to_end(t, upright_box(states))


def upright_stats(t, theta, angle: float = UPRIGHT_BAND) -> dict:
    """The closed loop's report on angles theta (n,) [rad] at times t (n,) [s]:
    ``time_to_upright`` [s] (the first sample within ``angle`` of pi, None if never),
    ``hold`` [s] (the longest stretch within it) and ``hold_from`` [s] (when that began,
    None if none lasted)."""
    t = np.asarray(t, dtype=float)
    if t.size == 0:
        return {"time_to_upright": None, "hold": 0.0, "hold_from": None}
    up = in_upright_band(np.asarray(theta, dtype=float), angle)
    first = first_time(t, up)
    hold, hold_from = longest_stretch(t, up)
    return {"time_to_upright": None if first == math.inf else first, "hold": hold, "hold_from": hold_from}


def track_clearance(states, params: Params) -> float:
    """Closest approach [m] of the cart to an end stop over states (n, N_STATE)
    (``track.half_length - max |x|`` of ``params``; 0: it touched one)."""
    s = _states(states)
    return float(params.track.half_length - np.abs(s[..., S_X]).max())


def hit_stop(max_abs_x, half_length, sampled: bool = False):
    """Whether a run whose largest ``|x|`` was ``max_abs_x`` [m] (a float or an array) reached
    an end stop at ``half_length`` [m] (``track.half_length``; broadcast): on every physics
    step (:data:`STOP_REL`), or with ``sampled`` on 25 ms samples (:data:`STOP_SAMPLED`)."""
    if sampled:
        out = np.asarray(max_abs_x) >= np.asarray(half_length) - STOP_SAMPLED
    else:
        out = np.asarray(max_abs_x) >= np.asarray(half_length) * (1 - STOP_REL)
    return bool(out) if out.ndim == 0 else out


def balanced(t, states, params: Params, settle: float = BALANCE_SETTLE) -> bool:
    """A pulse-balanced run (t (n,) [s], states (n, N_STATE)): from ``settle`` s on the
    distance from upright stays below :data:`BALANCED_ANGLE`, and the cart never comes
    within :data:`STOP_MARGIN` of a stop."""
    t = np.asarray(t, dtype=float)
    s = _states(states)
    err = from_upright(s[:, S_TH])[t >= settle]
    return bool(err.size and err.max() < BALANCED_ANGLE and track_clearance(s, params) > STOP_MARGIN)

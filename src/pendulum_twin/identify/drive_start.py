"""The drive's start from a recording's pulses: the encoder's response to each pulse
from rest (:func:`pulse_responses`), the driven and braked cart's travel in closed form
(:func:`cart_travel`), the three ratios a pulse fixes (:func:`drive_ratios`), the free
drive values fitted to the responses (:func:`drive_guess`), a drive scaled for the extra
starts (:func:`scaled_drive`), and the built-in drive class (:data:`DRIVE_GUESS`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from ..errors import ParameterError
from ..physics.params import Params
from ..physics.sensors import angle_from_counts
from .free import _bounds, _typical, apply_values, get_value

#: Drive starting point when the recordings give none (no pulse from rest): a geared motor
#: seen through a small effective pulley radius (the lab1 k = 0.0174 N m/A at r = 0.05 m
#: moves the cart a few cm per 200 ms pulse; the rig moves ~18 cm and stops within ~60 ms:
#: k / r must be ~15 times larger, and the effective mass about half the lab1 cart's).
DRIVE_GUESS = {"motor.k": 0.24, "drive.pulley_radius": 0.05, "cart.dry": 3.0, "drive.bridge_drop": 0.0,
               "cart.mass": 0.25}
#: Parameters the drive guess can set (they enter the three ratios a pulse fixes).
DRIVE_RATIO_NAMES = ("motor.k", "cart.mass", "cart.dry", "cart.viscous", "motor.resistance", "motor.inertia",
                     "motor.viscous", "drive.supply_voltage", "drive.bridge_drop", "drive.pulley_radius")
#: A pulse is used by the drive guess when the encoder was still over this many sample
#: intervals before it (the cart starts from rest) ...
REST_INTERVALS = 2
#: ... and it moved the cart at least this many counts.
MIN_GUESS_TRAVEL = 3.0
#: ... with the rod this still before it [rad] (90th percentile of the reading's
#: distance from its median over 0.5 s): a rod swinging 0.02 rad pushes the cart with
#: m l theta omega^2, about 1 % of the dry friction of a cart that a pulse moves at all.
ROD_STILL = 0.02
#: Seconds of a pulse's response used by the guess (or up to the next pulse).
RESPONSE_WINDOW = 1.5
#: The guess uses at most this many pulses, the first ones of each recording first.
MAX_GUESS_PULSES = 6
#: Strength factors of the extra starting points of a drive fit.
STRENGTH_FACTORS = (2.0, 0.5)


@dataclass
class PulseResponse:
    """The encoder's response to one pulse from rest: ``t`` [s] since the drive started
    (the samples after the gap), ``u`` counts moved in the pulse's direction, ``T`` the
    drive's length [s]."""

    name: str
    ms: int
    T: float
    t: np.ndarray
    u: np.ndarray

    def __str__(self) -> str:
        return f"{self.ms:+d} ms in {self.name} ({self.u[-1]:.0f} counts)"


def pulse_responses(recordings, params: Params, max_pulses: int = MAX_GUESS_PULSES) -> list[PulseResponse]:
    """The pulses that start with the cart at rest (the encoder still over
    :data:`REST_INTERVALS` sample intervals) and move it, with the rod still before them
    (its reading within :data:`ROD_STILL` of its median over the last 0.5 s), the first
    of each recording first (then the next of each, ...).  When no pulse finds the rod
    still, those with the cart at rest, the stillest rod first."""
    found = []  # (pulse's order in its recording, recording's order, swing [rad], response)
    for n_rec, rec in enumerate(recordings):
        enc = np.asarray(rec.encoder, dtype=float)
        theta = angle_from_counts(rec.ax, rec.az, params) if rec.has_z else np.full(len(rec), np.nan)
        for i, p in enumerate(rec.pulses):
            g = p.index
            if g < REST_INTERVALS or g + 2 > len(rec) - 1:
                continue
            if np.any(enc[g - REST_INTERVALS:g + 1] != enc[g]):
                continue  # the cart was rolling: the response is not from rest
            stop = rec.pulses[i + 1].index + 1 if i + 1 < len(rec.pulses) else len(rec)
            stop = min(stop, int(np.searchsorted(rec.t, p.end + RESPONSE_WINDOW)))
            k = np.arange(g + 1, stop)
            if k.size < 2:
                continue
            u = -math.copysign(1.0, p.ms) * (enc[k] - enc[g])  # counts grow towards -x (left)
            if u[-1] < MIN_GUESS_TRAVEL:
                continue
            before = theta[(rec.t > rec.t[g] - 0.5) & (np.arange(len(rec)) <= g)]
            before = before[np.isfinite(before)]
            swing = float(np.percentile(np.abs(before - np.median(before)), 90)) if before.size >= 3 else math.inf
            found.append((i, n_rec, swing, PulseResponse(rec.name, p.ms, abs(p.ms) / 1000.0, rec.t[k] - p.start, u)))
    still = [f for f in found if f[2] <= ROD_STILL]
    chosen = sorted(still, key=lambda f: (f[0], f[1])) if still else sorted(found, key=lambda f: f[2])
    return [f[3] for f in chosen[:max_pulses]]


#: The values the cart's response to a pulse depends on (:func:`cart_travel`).
_CART_NAMES = ("motor.k", "motor.resistance", "motor.inertia", "motor.viscous", "drive.supply_voltage",
               "drive.bridge_drop", "drive.pulley_radius", "cart.mass", "cart.dry", "cart.viscous",
               "cart.static_ratio", "pendulum.mass", "pendulum.length", "pendulum.inertia", "world.g",
               "drive.bridge_resistance")
#: Time step [s] of the grid that brackets the braked cart's stop (then bisected).
_STOP_STEP = 5e-3


def _cart_values(p: Params, names=(), values=()) -> dict:
    v = {n: p.get(n) for n in _CART_NAMES}
    v.update(zip(names, map(float, values)))
    return v


def _drive_forces(v: dict) -> tuple[float, float, float, float]:
    """(stall force F_s [N], damping D [N s/m] while driven, dry friction F_c [N], M_eq [kg])
    of the values ``v`` (:func:`_cart_values`): F_s = (k / r) (V_s - V_d) / (R + R_d),
    D = (k / r)^2 / (R + R_d) + c_x + B / r^2, M_eq = M + m + J / r^2 (R_d the bridge's
    series resistance while it drives, MODEL.md)."""
    r, k = v["drive.pulley_radius"], v["motor.k"]
    R = v["motor.resistance"] + v["drive.bridge_resistance"]
    F_s = k * (v["drive.supply_voltage"] - v["drive.bridge_drop"]) / (R * r)
    D = k * k / (R * r * r) + v["cart.viscous"] + v["motor.viscous"] / (r * r)
    M = v["cart.mass"] + v["pendulum.mass"] + v["motor.inertia"] / (r * r)
    return F_s, D, v["cart.dry"], M


def _brake_damping(v: dict) -> float:
    """The damping [N s/m] while braked (terminals shorted through the bridge's low sides,
    R alone): (k / r)^2 / R + c_x + B / r^2."""
    r, R, k = v["drive.pulley_radius"], v["motor.resistance"], v["motor.k"]
    return k * k / (R * r * r) + v["cart.viscous"] + v["motor.viscous"] / (r * r)


def cart_travel(v: dict, T: float, t) -> np.ndarray:
    """Travel [m] at times t >= T [s] since the drive started of a cart started at rest
    (the rod hanging still), driven for T [s] at full voltage, then braked (terminals
    shorted) until it stops; ``v``: the values of :data:`_CART_NAMES`.

    The physics (MODEL.md with L = 0, the rod's equation linearised about hanging, the
    pivot's friction left out): the cart sees the stall force F_s = (k / r) (V_s - V_d) /
    (R + R_d) while driven, the damping D = (k / r)^2 / (R + R_d) + c_x + B / r^2 driven
    and with R alone braked (back-EMF; R_d the bridge's series resistance while it drives)
    and the dry friction F_c against the motion::

        M_eq xdd + m l thdd = F - D xd,     m l xdd + J_p thdd = -m g l theta,

    with F = F_s - F_c driven and F = -F_c braked.  Each phase is linear with a constant
    force: (xd, theta, thd) relax to (F / D, 0, 0) through exp(B t) (B's eigenvalues: the
    cart's time constant, the rod's swing), solved exactly; the braked phase ends where
    xd reaches 0 and the cart stays (its dry friction holds it).  Without the rod this is
    ``M_eq xdd = F_s - D xd - F_c``: the travel of a pulse of length T and the time the
    cart takes to stop fix F_s / M_eq, D / M_eq and F_c / M_eq; the rod's reaction (it lags
    while the cart is driven and pulls it back while it stops) is what the linear rod
    adds.  A stall force below the static friction never breaks away: 0.
    """
    t = np.asarray(t, dtype=float)
    F_s, D_drive, F_c, M = _drive_forces(v)
    D_brake = _brake_damping(v)
    if F_s <= F_c * v["cart.static_ratio"] or D_drive <= 0.0 or D_brake <= 0.0:
        return np.zeros_like(t)
    ml = v["pendulum.mass"] * v["pendulum.length"]
    J = v["pendulum.inertia"] + ml * v["pendulum.length"]
    mgl = ml * v["world.g"]
    det = M * J - ml * ml
    p11, p12, p22 = J / det, -ml / det, M / det

    def system(D):
        B = np.array([[-p11 * D, -p12 * mgl, 0.0], [0.0, 0.0, 1.0], [-p12 * D, -p22 * mgl, 0.0]])
        lam, V = np.linalg.eig(B)
        return D, lam, V, np.linalg.inv(V)

    driven = system(D_drive)
    braked = driven if D_brake == D_drive else system(D_brake)

    def phase(sys_, y0, F, s):
        """(x (n,), y (n, 3)) after s (n,) [s] of the phase with force F from y0 = (xd, th, thd)."""
        D, lam, V, Vinv = sys_
        ys = np.array([F / D, 0.0, 0.0])
        c = Vinv @ (y0 - ys)
        e = np.exp(np.outer(s, lam))
        x = ys[0] * s + ((e - 1.0) / lam) @ (V[0] * c)
        y = ys + (e * c) @ V.T
        return x.real, y.real

    def speed(y0, F, s):
        D, lam, V, Vinv = braked
        c0 = V[0] * (Vinv @ (y0 - np.array([F / D, 0.0, 0.0])))
        return F / D + (np.exp(np.multiply.outer(s, lam)) @ c0).real

    xT, yT = phase(driven, np.zeros(3), F_s - F_c, np.array([T]))
    xT, yT = float(xT[0]), yT[0]
    if yT[0] <= 0.0:
        return np.zeros_like(t)
    # the braked phase ends at the first zero of the speed: bracketed on a coarse grid,
    # then bisected
    grid = np.arange(0.0, max(float(np.max(t)) - T, 0.0) + 2 * _STOP_STEP, _STOP_STEP)
    below = np.flatnonzero(speed(yT, -F_c, grid) <= 0.0)
    if below.size:
        lo_s, hi_s = grid[below[0] - 1], grid[below[0]]
        for _ in range(12):
            mid = 0.5 * (lo_s + hi_s)
            if speed(yT, -F_c, mid) > 0.0:
                lo_s = mid
            else:
                hi_s = mid
        s_stop = 0.5 * (lo_s + hi_s)
    else:
        s_stop = math.inf
    xs, _ = phase(braked, yT, -F_c, np.clip(t - T, 0.0, s_stop))
    return xT + xs


def drive_ratios(p: Params) -> tuple[float, float, float]:
    """(F_s / M_eq [m/s^2], D / M_eq [1/s], F_c / M_eq [m/s^2]) of a parameter set (see
    :func:`cart_travel`): what the pulses fix."""
    F_s, D, F_c, M = _drive_forces(_cart_values(p))
    return F_s / M, D / M, F_c / M


def _scaled_bounds(p: Params, names):
    typ = np.array([_typical(n) for n in names])
    lo = np.array([_bounds(n, p)[0] for n in names]) / typ
    hi = np.array([_bounds(n, p)[1] for n in names]) / typ
    pad = 1e-9 * np.where(np.isfinite(hi - lo), np.minimum(hi - lo, 1.0), 1.0)
    return typ, lo + pad, hi - pad


def _solve_ratios(p: Params, names, target) -> np.ndarray:
    """Values of ``names`` (the others as in ``p``) whose :func:`drive_ratios` are closest
    to ``target`` in logarithms (exact when the names can reach them: motor.k, cart.mass
    and cart.dry can)."""
    typ, lo, hi = _scaled_bounds(p, names)
    z0 = np.clip(np.array([get_value(p, n) for n in names]) / typ, lo, hi)
    lt = np.log(np.maximum(np.asarray(target, dtype=float), 1e-300))

    def resid(z):
        F_s, D, F_c, M = _drive_forces(_cart_values(p, names, z * typ))
        return np.log(np.maximum([F_s / M, D / M, F_c / M], 1e-300)) - lt

    sol = least_squares(resid, z0, bounds=(lo, hi), x_scale="jac", max_nfev=200)
    return sol.x * typ


@dataclass
class DriveGuess:
    """The free drive values the recordings' pulses give (:func:`drive_guess`)."""

    params: Params
    names: tuple
    rms: float        # the cart model's misfit [counts]
    responses: list

    def note(self) -> str:
        a, b, c = drive_ratios(self.params)
        M = self.params.M_eq
        vals = ", ".join(f"{n} = {get_value(self.params, n):.4g}" for n in self.names)
        return (f"{vals} from {len(self.responses)} pulse(s) from rest ({'; '.join(map(str, self.responses))}): "
                f"stall force {a * M:.3g} N, damping {b * M:.3g} N s/m (time constant {1e3 / b:.0f} ms), "
                f"dry friction {c * M:.3g} N, M_eq {M:.3g} kg; the cart model's misfit {self.rms:.2g} counts rms")


def drive_guess(recordings, params: Params, free) -> DriveGuess | None:
    """The free drive values from the recordings' pulses from rest (None: no such pulse, or
    no free drive value among :data:`DRIVE_RATIO_NAMES`); every other value is ``params``'.

    The encoder counts after each pulse (:func:`pulse_responses`) are fitted with
    :func:`cart_travel` (least squares in counts, soft-L1) over the free drive names.
    Started from a grid of the three ratios the pulse fixes: time constants M_eq / D from
    5 ms to 3 s, for each the stall force per mass that gives the first pulse's travel at
    its end with the rod left out, and three shares of it for the dry friction, each
    grid point turned into the free values by :func:`_solve_ratios`; the three cheapest
    are refined, the best kept.  Nothing here is tuned to a rig: the physics of the
    driven cart, the recording's counts and the encoder's scale.
    """
    names = tuple(n for n in free if n in DRIVE_RATIO_NAMES)
    if not names:
        return None
    responses = pulse_responses(recordings, params)
    if not responses:
        return None
    mpc = params.sensors.encoder_metres_per_count
    typ, lo, hi = _scaled_bounds(params, names)

    def resid(z):
        v = _cart_values(params, names, z * typ)
        return np.concatenate([cart_travel(v, r.T, r.t) / mpc - r.u for r in responses])

    def cost(z):
        r = resid(z)
        return float(np.sum(2.0 * (np.sqrt(1.0 + (r / 2.0) ** 2) - 1.0)))

    first = responses[0]
    u_end = max(float(first.u[0]), 1.0) * mpc   # travel at the first sample after the gap
    grid = []
    for tau in np.geomspace(0.005, 3.0, 10):
        b = 1.0 / tau
        vinf = u_end / (first.T + tau * math.expm1(-first.T / tau))
        for share in (0.1, 0.4, 0.7):
            a = vinf * b / (1.0 - share)
            z = np.clip(_solve_ratios(params, names, (a, b, share * a)) / typ, lo, hi)
            grid.append((cost(z), z))
    grid.sort(key=lambda g: g[0])
    best = None
    for _, z0 in grid[:3]:
        sol = least_squares(resid, z0, bounds=(lo, hi), loss="soft_l1", f_scale=2.0, x_scale="jac",
                            max_nfev=100)
        if best is None or sol.cost < best.cost:
            best = sol
    values = best.x * typ
    try:
        p = apply_values(params, names, values)
    except ParameterError:
        return None
    rms = float(np.sqrt(np.mean(best.fun ** 2)))
    return DriveGuess(p, names, rms, responses)


def scaled_drive(p: Params, free, factor: float) -> Params | None:
    """``p`` with a drive ``factor`` times as strong: motor.k scaled if free, else the
    cart's dry friction divided (None: neither is free or the value leaves its range)."""
    try:
        if "motor.k" in free:
            return p.replace({"motor.k": p.motor.k * factor})
        if "cart.dry" in free:
            return p.replace({"cart.dry": p.cart.dry / factor})
    except ParameterError:
        return None
    return None

"""Checks of the twin against theory: what ``pendulum-twin validate`` runs.

Every check simulates one scenario with the compiled core and compares one number with a
value derived by hand from the equations of MODEL.md (never with a number the code
printed before).  The derivations are in docs/validation.md; each check's docstring
names its formula.

A check returns a :class:`Check` row: name, theory, simulated, error (relative unless the
row says otherwise), tolerance, pass.  :func:`run_checks` runs them all.

Test hook: ``run_checks(sim_params=f)`` runs every simulation with ``f(params)`` while the
theory keeps the true parameters, so a test can show that a check fails when the physics
the simulator sees is wrong.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.integrate import quad, simpson
from scipy.special import ellipk

from .physics.params import Params, preset
from .sim.rollout import simulate
from .sim.schedule import from_pulses

ParamsHook = Callable[[Params], Params]


@dataclass
class Check:
    """One row of the report: a simulated number against its theoretical value.

    ``error`` is ``|simulated - theory| / |theory|`` when ``relative`` (the default), else
    ``|simulated - theory|`` in ``unit``; the check passes when ``error <= tolerance``.
    """

    group: str
    name: str
    theory: float
    simulated: float
    tolerance: float
    unit: str = ""
    relative: bool = True
    note: str = ""
    figure: str | None = None

    @property
    def error(self) -> float:
        d = abs(self.simulated - self.theory)
        if self.relative:
            return d / abs(self.theory) if self.theory != 0 else math.inf
        return d

    @property
    def passed(self) -> bool:
        return bool(np.isfinite(self.error) and self.error <= self.tolerance)


@dataclass
class Context:
    """What every check needs: the base parameters, quick or full, the simulator hook."""

    base: Params
    quick: bool = False
    sim_params: ParamsHook | None = None
    figures: dict[str, object] = field(default_factory=dict)  # name -> matplotlib figure

    def sim(self, params: Params, *args, **kwargs):
        """:func:`simulate` with the hooked parameters (the theory keeps ``params``)."""
        return simulate(self.sim_params(params) if self.sim_params else params, *args, **kwargs)


# -- scenarios -----------------------------------------------------------------------
_NO_FRICTION = {"cart.viscous": 0.0, "cart.dry": 0.0, "pendulum.viscous": 0.0, "pendulum.dry": 0.0,
                "pendulum.drag": 0.0, "motor.viscous": 0.0}
_LONG_TRACK = {"track.half_length": 1.0e4}  # the end stops out of reach
_HELD = {"cart.mass": 1.0e9}  # M_eq -> inf: the cart does not move (coupling (m l)^2 / M_eq J_p ~ 1e-11)


def frictionless(p: Params) -> Params:
    """Every friction term 0 and the end stops out of reach."""
    return p.replace({**_NO_FRICTION, **_LONG_TRACK})


def _upward_crossings(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Times where y crosses 0 upwards, by linear interpolation between samples."""
    k = np.flatnonzero((y[:-1] < 0.0) & (y[1:] >= 0.0))
    return t[k] - y[k] * (t[k + 1] - t[k]) / (y[k + 1] - y[k])


def _maxima(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local maxima (y > 0) refined by a parabola through the three samples around each."""
    k = np.flatnonzero((y[1:-1] > y[:-2]) & (y[1:-1] >= y[2:]) & (y[1:-1] > 0.0)) + 1
    ym, y0, yp = y[k - 1], y[k], y[k + 1]
    den = ym - 2.0 * y0 + yp
    with np.errstate(invalid="ignore", divide="ignore"):
        off = np.where(den != 0.0, 0.5 * (ym - yp) / den, 0.0)
    dt = t[1] - t[0]
    return t[k] + off * dt, y0 - 0.25 * (ym - yp) * off


def measured_period(tr) -> float:
    """Mean time between upward zero crossings of theta [s]."""
    c = _upward_crossings(tr.t, tr.theta)
    if len(c) < 2:
        return math.nan
    return float(np.mean(np.diff(c)))


# -- theory ----------------------------------------------------------------------------
def period_held(p: Params, amplitude: float) -> float:
    """Cart held: T = 4 sqrt(J_p / (m g l)) K(k^2), k = sin(amplitude / 2) (exact)."""
    mgl = p.pendulum.mass * p.world.g * p.pendulum.length
    return 4.0 * math.sqrt(p.J_p / mgl) * float(ellipk(math.sin(amplitude / 2.0) ** 2))


def period_free(p: Params, amplitude: float) -> float:
    """Cart free, coasting, no friction, zero momentum: the exact period.

    Momentum p = M_eq xd + m l cos(theta) thd = 0 removes xd; the energy is then
    1/2 J(theta) thd^2 - m g l cos(theta) with J(theta) = J_p - (m l cos theta)^2 / M_eq.
    With sin(theta / 2) = k sin(u), k = sin(amplitude / 2):
    T = 4 int_0^{pi/2} sqrt(J(theta(u)) / (m g l)) / sqrt(1 - k^2 sin^2 u) du,
    whose small-swing limit is 2 pi sqrt((J_p - (m l)^2 / M_eq) / (m g l)).
    """
    m, l = p.pendulum.mass, p.pendulum.length
    mgl = m * p.world.g * l
    k = math.sin(amplitude / 2.0)

    def integrand(u: float) -> float:
        th = 2.0 * math.asin(k * math.sin(u))
        j = p.J_p - (m * l * math.cos(th)) ** 2 / p.M_eq
        return math.sqrt(j / mgl) / math.sqrt(1.0 - (k * math.sin(u)) ** 2)

    return 4.0 * quad(integrand, 0.0, math.pi / 2.0, epsabs=1e-13, epsrel=1e-13)[0]


def period_free_small(p: Params) -> float:
    """2 pi sqrt((J_p - (m l)^2 / M_eq) / (m g l))."""
    m, l = p.pendulum.mass, p.pendulum.length
    return 2.0 * math.pi * math.sqrt((p.J_p - (m * l) ** 2 / p.M_eq) / (m * p.world.g * l))


def log_decrement(p: Params) -> float:
    """Viscous pivot, cart held, small swings: delta = 2 pi zeta / sqrt(1 - zeta^2),
    zeta = c_theta / (2 sqrt(J_p m g l))."""
    zeta = p.pendulum.viscous / (2.0 * math.sqrt(p.J_p * p.pendulum.mass * p.world.g * p.pendulum.length))
    return 2.0 * math.pi * zeta / math.sqrt(1.0 - zeta * zeta)


def dry_loss_per_period(p: Params) -> float:
    """Dry pivot torque tau_c, cart held, small swings: the amplitude drops by
    2 tau_c / (m g l) every half swing, 4 tau_c / (m g l) per period."""
    return 4.0 * p.pendulum.dry / (p.pendulum.mass * p.world.g * p.pendulum.length)


def stiction_edge(p: Params) -> float:
    """A rod at rest stays put while m g l |sin theta| <= tau_c: the edge asin(tau_c / (m g l))."""
    return math.asin(p.pendulum.dry / (p.pendulum.mass * p.world.g * p.pendulum.length))


def cart_response(p: Params, command: float) -> tuple[float, float]:
    """m = 0, L = 0, no dry friction, constant command: (steady speed [m/s], time constant [s]).

    MODEL.md: v_ss = k v r / (k^2 + B R + c_x R r^2), tau = M_eq R r^2 / (k^2 + B R + c_x R r^2),
    with the terminal voltage v = clip(u / V_s, -1, 1) (V_s - V_d).
    """
    k, R, B = p.motor.k, p.motor.resistance, p.motor.viscous
    r, cx = p.drive.pulley_radius, p.cart.viscous
    vs, vd = p.drive.supply_voltage, p.drive.bridge_drop
    v = max(-1.0, min(1.0, command / vs)) * (vs - vd)
    den = k * k + B * R + cx * R * r * r
    return k * v * r / den, p.M_eq * R * r * r / den


# -- the checks --------------------------------------------------------------------------
def check_conservation(ctx: Context) -> list[Check]:
    """No friction, coasting (bridge open, i = 0): energy and horizontal momentum are
    conserved exactly; each integrator's largest deviation over the run."""
    p = frictionless(ctx.base)
    x0 = [0.0, 0.1, 2.0, 0.0, 0.0]  # a large swing with the cart drifting: p0 != 0
    m, l, g = p.pendulum.mass, p.pendulum.length, p.world.g
    e_scale = m * g * l
    rows, curves = [], {}
    # bounds at dt = 1 ms (omega dt ~ 5e-3): RK4's error per period ~ (omega dt)^4 ~ 1e-9; the
    # reference runs at rtol 1e-11; semi-implicit Euler is first order and, the mass matrix
    # depending on theta, not symplectic for the coupled system: its energy error grows ~ dt t
    # (bounded only with the cart held, checked below), so its bound is the first-order one
    duration = 5.0 if ctx.quick else 20.0
    plan = [("euler", 1e-3, duration, 5e-2, 1e-2), ("rk4", 1e-3, duration, 1e-7, 1e-7),
            ("reference", 1e-2, 2.0 if ctx.quick else 4.0, 1e-7, 1e-7)]
    for method, dt, dur, tol_e, tol_p in plan:
        tr = ctx.sim(p, x0, None, duration=dur, dt=dt, method=method, idle="coast")
        e, mom = tr.energy, tr.momentum
        p_scale = max(abs(mom[0]), m * l * float(np.max(np.abs(tr.theta_dot))))
        curves[method] = (tr.t, (e - e[0]) / e_scale)
        rows.append(Check("conservation", f"energy, {method}, cart free (dt = {dt:g} s, {dur:g} s coasting)", 0.0,
                          float(np.max(np.abs(e - e[0])) / e_scale), tol_e, "m g l", relative=False,
                          note="max |E - E0| / (m g l)", figure="conservation.png"))
        rows.append(Check("conservation", f"momentum, {method} (dt = {dt:g} s)", 0.0,
                          float(np.max(np.abs(mom - mom[0])) / p_scale), tol_p, "1", relative=False,
                          note="max |p - p0| / max(|p0|, m l max|theta_dot|)", figure="conservation.png"))
    # semi-implicit Euler with the cart held (a separable Hamiltonian): symplectic, bounded error
    held = p.replace(_HELD)
    tr = ctx.sim(held, x0[:1] + [0.0] + x0[2:], None, duration=duration, dt=1e-3, method="euler", idle="coast")
    rows.append(Check("conservation", f"energy, euler, cart held (dt = 0.001 s, {duration:g} s)", 0.0,
                      float(np.max(np.abs(tr.energy - tr.energy[0])) / e_scale), 1e-2, "m g l", relative=False,
                      note="symplectic here: bounded, ~ omega dt"))
    # and its drift with the cart free is first order in dt
    drift = []
    for dt in (1e-3, 5e-4):
        tr = ctx.sim(p, x0, None, duration=duration, dt=dt, method="euler", idle="coast")
        drift.append(float(np.max(np.abs(tr.energy - tr.energy[0]))))
    rows.append(Check("conservation", "energy error order, euler, cart free (dt 1e-3 -> 5e-4 s)", 1.0,
                      math.log2(drift[0] / drift[1]), 0.15, "", relative=False,
                      note="log2 of the ratio of the largest energy errors"))
    ctx.figures["conservation.png"] = _fig_lines(curves, "time [s]", "(E - E0) / (m g l)",
                                                "Energy drift, no friction, coasting", logy=False)
    return rows


def check_periods(ctx: Context) -> list[Check]:
    """Periods with the cart held (M -> inf) and free (coasting, no friction), small and
    large swings, against the exact formulas."""
    base = frictionless(ctx.base)
    held = base.replace(_HELD)
    n_periods = 4 if ctx.quick else 10
    rows, curves = [], {}
    cases = [
        ("cart held, small swing (0.02 rad)", held, 0.02, 2 * math.pi * math.sqrt(held.J_p / (
            held.pendulum.mass * held.world.g * held.pendulum.length)), 2e-4,
         "2 pi sqrt(J_p / (m g l)); the amplitude adds theta0^2/16 = 2.5e-5"),
        ("cart held, large swing (2.5 rad)", held, 2.5, period_held(held, 2.5), 1e-5,
         "4 sqrt(J_p / (m g l)) K(sin^2(theta0 / 2))"),
        ("cart free, small swing (0.02 rad)", base, 0.02, period_free_small(base), 2e-4,
         "2 pi sqrt((J_p - (m l)^2 / M_eq) / (m g l))"),
        ("cart free, large swing (2.5 rad)", base, 2.5, period_free(base, 2.5), 1e-5,
         "quadrature of the reduced energy (docs/validation.md)"),
    ]
    for name, p, amp, theory, tol, note in cases:
        tr = ctx.sim(p, [0.0, 0.0, amp, 0.0], None, duration=(n_periods + 0.6) * theory, dt=1e-3,
                     method="rk4", idle="coast")
        curves[name] = (tr.t, tr.theta)
        rows.append(Check("periods", f"period, {name}", theory, measured_period(tr), tol, "s",
                          note=note, figure="periods.png"))
    # the two small-swing theories differ by ~6 %: the free-cart check can tell them apart
    ctx.figures["periods.png"] = _fig_lines(curves, "time [s]", "theta [rad]", "Swings (no friction)")
    return rows


def check_viscous_decay(ctx: Context) -> list[Check]:
    """Viscous pivot friction, cart held, small swing: logarithmic decrement per period."""
    p = ctx.base.replace({**_NO_FRICTION, **_HELD, "pendulum.viscous": ctx.base.pendulum.viscous or 1e-3})
    theory = log_decrement(p)
    n_periods = 6 if ctx.quick else 15
    tr = ctx.sim(p, [0.0, 0.0, 0.05, 0.0], None, duration=(n_periods + 0.5) * p.small_swing_period,
                 dt=1e-3, method="rk4", idle="coast")
    tp, yp = _maxima(tr.t, tr.theta)
    slope = np.polyfit(np.arange(len(yp)), np.log(yp), 1)[0]
    fig = _fig_points(np.arange(len(yp)), yp, yp[0] * np.exp(-theory * np.arange(len(yp))), "swing n",
                      "amplitude [rad]", f"Viscous decay: delta = {theory:.5f} per period", logy=True)
    ctx.figures["viscous.png"] = fig
    return [Check("friction", "viscous decay: logarithmic decrement", theory, float(-slope), 1e-2, "1/period",
                  note="2 pi zeta / sqrt(1 - zeta^2), zeta = c_theta / (2 sqrt(J_p m g l)); amplitude 0.05 rad",
                  figure="viscous.png")]


def check_dry_friction(ctx: Context) -> list[Check]:
    """Dry pivot friction (stick-slip), cart held, small swings: the amplitude falls
    linearly, by 4 tau_c / (m g l) per period; and the stiction band."""
    p0 = ctx.base.replace({**_NO_FRICTION, **_HELD})
    mgl = p0.pendulum.mass * p0.world.g * p0.pendulum.length
    p = p0.replace({"pendulum.dry": 5e-4 * mgl})  # 0.002 rad lost per period
    theory = dry_loss_per_period(p)
    n_periods = 6 if ctx.quick else 15
    tr = ctx.sim(p, [0.0, 0.0, 0.05, 0.0], None, duration=(n_periods + 0.5) * p.small_swing_period,
                 dt=1e-3, method="rk4", idle="coast")
    tp, yp = _maxima(tr.t, tr.theta)
    slope = np.polyfit(np.arange(len(yp)), yp, 1)[0]
    ctx.figures["dry.png"] = _fig_points(np.arange(len(yp)), yp, yp[0] - theory * np.arange(len(yp)), "swing n",
                                         "amplitude [rad]", "Dry friction: linear amplitude loss")
    rows = [Check("friction", "dry friction: amplitude loss per period", theory, float(-slope), 1e-2, "rad",
                  note="4 tau_c / (m g l); amplitude 0.05 rad (nonlinear correction ~ A^2 / 6 = 4e-4)",
                  figure="dry.png")]

    # stiction band: a rod released at rest inside it stays put; the edge found by bisection
    ps = ctx.base.replace({**_NO_FRICTION, "pendulum.dry": 0.05 * mgl, "track.half_length": 1e4})
    edge = stiction_edge(ps)

    def moves(theta0: float, duration: float = 0.02) -> float:
        tr_ = ctx.sim(ps, [0.0, 0.0, theta0, 0.0], None, duration=duration, dt=1e-3, method="rk4")
        return float(np.max(np.abs(tr_.theta - theta0)))

    lo, hi = 0.0, 0.2
    for _ in range(45):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if moves(mid) > 0.0 else (mid, hi)
    rows.append(Check("friction", "stiction band edge (cart free, braked)", edge, 0.5 * (lo + hi), 1e-9, "rad",
                      note="asin(tau_c / (m g l)), tau_c = 0.05 m g l; edge found by bisection on the release angle"))
    rows.append(Check("friction", "inside the band (0.99 x edge) the rod stays put for 2 s", 0.0,
                      moves(0.99 * edge, 2.0), 0.0, "rad", relative=False, note="max |theta - theta0|"))
    return rows


def check_cart_response(ctx: Context) -> list[Check]:
    """Cart alone (m = 0), L = 0, no dry friction, a constant 6 V: first-order speed response."""
    # m = 0 decouples the pendulum (its inertia must stay > 0 for a valid parameter set)
    p = ctx.base.replace({"pendulum.mass": 0.0, "pendulum.inertia": ctx.base.pendulum.inertia or 1e-3,
                          "cart.dry": 0.0, "motor.inductance": 0.0, **_LONG_TRACK})
    u = 6.0
    v_ss, tau = cart_response(p, u)
    dt = 1e-3
    duration = 14.0 * tau
    n = int(round(duration / dt))
    tr = ctx.sim(p, None, np.full(n, u), duration=duration, dt=dt, method="rk4")
    v = tr.x_dot
    v_end = float(v[-1])  # e^-14 = 8e-7 below the steady speed
    target = (1.0 - math.exp(-1.0)) * v_end
    k = int(np.flatnonzero(v >= target)[0])
    tau_sim = float(tr.t[k - 1] + (target - v[k - 1]) * dt / (v[k] - v[k - 1]))
    ctx.figures["cart.png"] = _fig_points(tr.t[::50], v[::50], v_ss * (1 - np.exp(-tr.t[::50] / tau)), "time [s]",
                                          "cart speed [m/s]", f"Cart under {u:g} V (m = 0)", markers=False)
    return [Check("motor", f"cart steady speed under {u:g} V (m = 0)", v_ss, v_end, 1e-5, "m/s",
                  note="k v r / (k^2 + B R + c_x R r^2)", figure="cart.png"),
            Check("motor", f"cart time constant under {u:g} V (m = 0)", tau, tau_sim, 1e-4, "s",
                  note="M_eq R r^2 / (k^2 + B R + c_x R r^2); time to reach (1 - 1/e) v_ss", figure="cart.png")]


def check_convergence(ctx: Context) -> list[Check]:
    """Measured order of each fixed-step integrator against ``method="reference"``:
    a 100 ms full pulse on a 1 rad swing, then braking, 1 s; final-state error vs dt."""
    # smooth dynamics: dry friction makes every method first order at its stick-slip events
    p = ctx.base.replace({"cart.dry": 0.0, "pendulum.dry": 0.0})
    x0 = [0.0, 0.0, 1.0, 0.0]
    sched = from_pulses([(0.1, 100)])
    duration = 1.0
    ref = ctx.sim(p, x0, sched, duration=duration, dt=0.02, method="reference").states[-1, :4]
    plans = {"rk4": ([0.02, 0.01, 0.005] if ctx.quick else [0.02, 0.01, 0.005, 0.0025], 4.0, 0.3),
             "euler": ([4e-3, 2e-3, 1e-3] if ctx.quick else [4e-3, 2e-3, 1e-3, 5e-4], 1.0, 0.15)}
    rows, curves = [], {}
    for method, (dts, order, tol) in plans.items():
        errs = []
        for dt in dts:
            s = ctx.sim(p, x0, sched, duration=duration, dt=dt, method=method).states[-1, :4]
            errs.append(float(np.max(np.abs(s - ref))))
        slope = float(np.polyfit(np.log(dts), np.log(errs), 1)[0])
        curves[f"{method} (order {slope:.2f})"] = (np.array(dts), np.array(errs))
        rows.append(Check("integrators", f"convergence order, {method} (dt {dts[0]:g} .. {dts[-1]:g} s)",
                          order, slope, tol, "", relative=False,
                          note="slope of log(max final-state error) vs log(dt)", figure="convergence.png"))
    ctx.figures["convergence.png"] = _fig_lines(curves, "dt [s]", "max |state - reference|",
                                                "Convergence against the adaptive reference", logx=True,
                                                logy=True, markers=True)
    return rows


def check_braking(ctx: Context) -> list[Check]:
    """Braking with every other friction off: the mechanical energy lost equals the heat
    in the armature resistance, integral of i^2 R dt (plus 1/2 L i^2 stored, for L > 0)."""
    rows = []
    for label, inductance, dt in (("L = 0", 0.0, 1e-3), ("L = 1 mH", 1e-3, 1e-5)):
        p = frictionless(ctx.base).replace({"motor.inductance": inductance})
        duration = 1.0 if ctx.quick else 5.0
        tr = ctx.sim(p, [0.0, 1.0, 0.5, 0.0, 0.0], None, duration=duration, dt=dt, method="rk4", idle="brake")
        i = tr.current
        heat = float(simpson(i * i * p.motor.resistance, x=tr.t))
        stored = 0.5 * inductance * i * i
        lost = float((tr.energy[0] + stored[0]) - (tr.energy[-1] + stored[-1]))
        rows.append(Check("motor", f"braking ({label}): energy lost = integral of i^2 R dt", heat, lost, 1e-6, "J",
                          note=f"{duration:g} s shorted terminals from 1 m/s, 0.5 rad"))
    return rows


def check_mirror(ctx: Context) -> list[Check]:
    """Mirror symmetry: (x, theta, v) -> (-x, -theta, -v) mirrors the trajectory."""
    p = ctx.base
    a = ctx.sim(p, [0.05, 0.1, 0.4, -0.3], from_pulses([(0.05, 150), (0.4, -100)]), duration=2.0, dt=1e-3)
    b = ctx.sim(p, [-0.05, -0.1, -0.4, 0.3], from_pulses([(0.05, -150), (0.4, 100)]), duration=2.0, dt=1e-3)
    d = float(np.max(np.abs(a.states[:, :4] + b.states[:, :4])))
    return [Check("symmetry", "mirror symmetry (x, theta, v) -> -(x, theta, v)", 0.0, d, 1e-12, "",
                  relative=False, note="max |state + mirrored state| over 2 s with pulses")]


def check_quadratic_drag(ctx: Context) -> list[Check]:
    """Quadratic air drag c_d thd |thd|, cart held, small swing: with theta = A sin(w t) a
    period dissipates c_d A^3 w^3 int |cos|^3 = (8/3) c_d A^3 w^2 of E = 1/2 J_p w^2 A^2, so
    1/A grows by (8/3) c_d / J_p per period."""
    p = ctx.base.replace({**_NO_FRICTION, **_HELD, "pendulum.drag": 2e-3})
    theory = 8.0 / 3.0 * p.pendulum.drag / p.J_p
    n_periods = 6 if ctx.quick else 15
    tr = ctx.sim(p, [0.0, 0.0, 0.05, 0.0], None, duration=(n_periods + 0.5) * p.small_swing_period,
                 dt=1e-3, method="rk4", idle="coast")
    _, yp = _maxima(tr.t, tr.theta)
    slope = float(np.polyfit(np.arange(len(yp)), 1.0 / yp, 1)[0])
    return [Check("friction", "quadratic drag: growth of 1/amplitude per period", theory, slope, 1e-2, "1/rad",
                  note="(8/3) c_d / J_p, c_d = 2e-3 N m s^2; amplitude 0.05 rad")]


def check_cart_dry(ctx: Context) -> list[Check]:
    """Cart dry friction F_c alone (m = 0, coasting): constant deceleration F_c / M_eq, so a
    cart launched at v0 stops after v0^2 M_eq / (2 F_c) and stays stopped; a motor force
    below F_c does not start it."""
    p = ctx.base.replace({**_NO_FRICTION, "pendulum.mass": 0.0, "pendulum.inertia": ctx.base.pendulum.inertia or 1e-3,
                          "cart.dry": 0.2, **_LONG_TRACK})
    v0 = 0.5
    tr = ctx.sim(p, [0.0, v0, 0.0, 0.0], None, duration=3.0, dt=1e-3, method="rk4", idle="coast")
    rows = [Check("friction", "cart dry friction: stopping distance from 0.5 m/s", v0 * v0 * p.M_eq / (2 * 0.2),
                  float(tr.x[-1]), 1e-4, "m", note="v0^2 M_eq / (2 F_c); the stop is located inside its step")]
    # k v / (R r) < F_c: the voltage that just fails to move the cart
    v_hold = 0.95 * p.cart.dry * p.motor.resistance * p.drive.pulley_radius / p.motor.k
    n = 1000
    tr = ctx.sim(p, None, np.full(n, v_hold), duration=n * 1e-3, dt=1e-3, method="rk4")
    rows.append(Check("friction", f"cart stiction: {v_hold:.3g} V (force 0.95 F_c) does not move it", 0.0,
                      float(np.max(np.abs(tr.x))), 0.0, "m", relative=False, note="max |x| over 1 s"))
    return rows


def check_end_stops(ctx: Context) -> list[Check]:
    """End stops: an elastic stop (e = 1) keeps the energy (the impulse does no work); with
    restitution e the cart leaves at -e times its speed (pendulum hanging still)."""
    p = ctx.base.replace({**_NO_FRICTION, "track.half_length": 0.1, "track.restitution": 1.0})
    tr = ctx.sim(p, [0.0, 0.5, 0.3, 0.0], None, duration=2.0 if ctx.quick else 5.0, dt=1e-3, method="rk4",
                 idle="coast")
    hits = int(np.sum(np.diff(np.sign(tr.x_dot)) != 0))
    e = tr.energy
    rows = [Check("end stops", f"elastic end stops (e = 1, {hits} reversals): energy", 0.0,
                  float(np.max(np.abs(e - e[0])) / abs(e[0] + p.pendulum.mass * p.world.g * p.pendulum.length)),
                  1e-7, "", relative=False, note="max |E - E0| / kinetic energy")]
    p = p.replace({"track.restitution": 0.5})
    tr = ctx.sim(p, [0.0, 0.5, 0.0, 0.0], None, duration=0.5, dt=1e-3, method="rk4", idle="coast")
    k = int(np.flatnonzero(np.diff(np.sign(tr.x_dot)) != 0)[0])
    rows.append(Check("end stops", "restitution e = 0.5: speed after / speed before", -0.5,
                      float(tr.x_dot[k + 1] / tr.x_dot[k]), 1e-9, "", note="cart speed just after / just before"))
    return rows


def check_inductance(ctx: Context) -> list[Check]:
    """Motor inductance L, cart held, constant voltage: i = v / R (1 - exp(-t R / L))."""
    p = ctx.base.replace({"motor.inductance": 1e-2, **_HELD})
    dt, n, u = 1e-5, 20000, 6.0
    tr = ctx.sim(p, None, np.full(n, u), duration=n * dt, dt=dt, method="rk4")
    i = tr.states[:, 4]
    i_ss = u * (p.drive.supply_voltage - p.drive.bridge_drop) / p.drive.supply_voltage / p.motor.resistance
    target = (1.0 - math.exp(-1.0)) * i_ss
    k = int(np.flatnonzero(i >= target)[0])
    tau = float(tr.t[k - 1] + (target - i[k - 1]) * dt / (i[k] - i[k - 1]))
    return [Check("motor", "current rise time constant, L = 10 mH, cart held", p.motor.inductance / p.motor.resistance,
                  tau, 1e-4, "s", note="L / R; time to (1 - 1/e) of v / R"),
            Check("motor", "steady current, L = 10 mH, cart held", i_ss, float(i[-1]), 1e-6, "A", note="v / R")]


def check_linearize(ctx: Context) -> list[Check]:
    """``dynamics.linearize`` (what LQR uses) against the hand-linearised equations.

    No friction and a vanishing motor constant: at the top the pendulum's growth rate is
    sqrt(m g l / (J_p - (m l)^2 / M_eq)), at the bottom the same value is the swing's
    angular frequency.  With the lab1 motor, L = 0, the voltage enters as the force
    k v / (R r), so at the top B = k / (R r) [J_p, m l] / (M_eq J_p - (m l)^2) for
    (x_ddot, theta_ddot).
    """
    from .physics.dynamics import linearize
    p = frictionless(ctx.base).replace({"motor.k": 1e-9})
    m, l, g = p.pendulum.mass, p.pendulum.length, p.world.g
    rate = math.sqrt(m * g * l / (p.J_p - (m * l) ** 2 / p.M_eq))
    top = float(np.max(np.linalg.eigvals(linearize(p, math.pi)[0]).real))
    bottom = float(np.max(np.linalg.eigvals(linearize(p, 0.0)[0]).imag))
    q = ctx.base.replace({"motor.inductance": 0.0})
    _, B = linearize(q, math.pi)
    m, l = q.pendulum.mass, q.pendulum.length
    gain = q.motor.k / (q.motor.resistance * q.drive.pulley_radius) / (q.M_eq * q.J_p - (m * l) ** 2)
    return [Check("linearize", "upright growth rate (no friction)", rate, top, 1e-6, "1/s",
                  note="sqrt(m g l / (J_p - (m l)^2 / M_eq)); central differences, eps = 1e-6"),
            Check("linearize", "hanging angular frequency (no friction)", rate, bottom, 1e-6, "rad/s"),
            Check("linearize", "upright input gain on x_ddot", gain * q.J_p, float(B[1, 0]), 1e-6, "m/s^2/V",
                  note="k / (R r) J_p / (M_eq J_p - (m l)^2)"),
            Check("linearize", "upright input gain on theta_ddot", gain * m * l, float(B[3, 0]), 1e-6, "rad/s^2/V",
                  note="k / (R r) m l / (M_eq J_p - (m l)^2): pushing the cart right tips the upright rod towards +theta")]


CHECKS: tuple[Callable[[Context], list[Check]], ...] = (
    check_conservation, check_periods, check_viscous_decay, check_dry_friction, check_cart_response,
    check_convergence, check_braking, check_quadratic_drag, check_cart_dry, check_end_stops, check_inductance,
    check_linearize, check_mirror,
)


def run_checks(base: Params | None = None, quick: bool = False, sim_params: ParamsHook | None = None,
               figures: bool = True) -> tuple[list[Check], dict[str, object]]:
    """Run every check; returns (rows, figures by file name).

    Parameters
    ----------
    base : parameters the scenarios start from (default the lab1 preset).
    quick : shorter runs and fewer step sizes (CI).
    sim_params : test hook, ``f(params) -> params`` seen by the simulator only.
    figures : make the matplotlib figures (False: none, faster).
    """
    base = base or preset("lab1")
    # the scenarios use the reduced motor model (L = 0) unless a check sets an inductance:
    # explicit steps of 1-20 ms need dt well below L / R otherwise
    ctx = Context(base.replace({"motor.inductance": 0.0}), quick, sim_params)
    rows: list[Check] = []
    for check in CHECKS:
        rows += check(ctx)
    if not figures:
        import matplotlib.pyplot as plt
        for fig in ctx.figures.values():
            plt.close(fig)
        ctx.figures.clear()
    return rows, ctx.figures


# -- figures ---------------------------------------------------------------------------
def _plt():
    from .viz import figures  # noqa: F401  (selects the Agg backend)
    import matplotlib.pyplot as plt
    return plt


def _fig_lines(curves, xlabel, ylabel, title, logx=False, logy=False, markers=False):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    for label, (x, y) in curves.items():
        ax.plot(x, y, "o-" if markers else "-", lw=1.0, ms=4, label=label)
    ax.set(xlabel=xlabel, ylabel=ylabel, title=title)
    if logx:
        ax.set_xscale("log")
    if logy:
        ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def _fig_points(x, y, theory, xlabel, ylabel, title, logy=False, markers=True):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    ax.plot(x, y, "o" if markers else "-", ms=4, label="simulated")
    ax.plot(x, theory, "--", lw=1.2, label="theory")
    ax.set(xlabel=xlabel, ylabel=ylabel, title=title)
    if logy:
        ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend()
    return fig


# -- the report ------------------------------------------------------------------------
def prepare_out_dir(path) -> "Path":
    """The report folder, created if missing; a clear OutputError if it cannot be."""
    from pathlib import Path

    from .errors import OutputError
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out}: exists and is not a folder (the report needs a folder for "
                          "report.md, report.html and the figures)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"--out {out}: cannot create the folder ({exc.strerror or exc})") from None
    return out


def _fmt(v: float) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "—"
    if v == 0:
        return "0"
    return f"{v:.8g}" if 1e-3 <= abs(v) < 1e6 else f"{v:.4e}"


def check_table(rows: list[Check]) -> tuple[list[str], list[list[str]]]:
    """The one table: check, theory, simulated, error, tolerance, pass."""
    head = ["#", "check", "theory", "simulated", "error", "tolerance", "pass"]
    body = []
    for n, r in enumerate(rows, 1):
        unit = f" {r.unit}" if r.unit and r.unit != "1" else ""
        err = f"{r.error:.2e}" + ("" if r.relative else unit)
        tol = f"{r.tolerance:g}" + (" (rel.)" if r.relative else unit)
        body.append([str(n), r.name, _fmt(r.theory) + unit, _fmt(r.simulated) + unit, err, tol,
                     "PASS" if r.passed else "**FAIL**"])
    return head, body


TABLE1_HEAD = ["key", "press [ms]", "model", "peak cart speed [m/s]", "cart travel after 3 s [cm]",
               "skeleton as written: travel [cm]", "swing amplitude [deg]", "energy error [of swing energy]",
               "swing at dt 20 ms [deg]", "travel at dt 20 ms [cm]", "swing at dt 50 ms [deg]",
               "travel at dt 50 ms [cm]"]


def table1_cells(rows: list[dict]) -> list[list[str]]:
    out = []
    for r in rows:
        def cm(v):
            return "—" if math.isnan(v) else f"{100 * v:.4g}"
        travel = cm(r["travel"]) + (" (through the end stops)" if r["through_stops"] else "")
        out.append([f"`{r['key']}`", str(r["press_ms"]), r["model"], f"{r['peak_speed']:.4g}", travel,
                    cm(r["skeleton_travel"]), f"{r['swing_deg']:.4g}",
                    "—" if math.isnan(r["energy_error"]) else f"{r['energy_error']:.2e}",
                    f"{r['swing_deg@0.02']:.4g}", cm(r["travel@0.02"]), f"{r['swing_deg@0.05']:.4g}",
                    cm(r["travel@0.05"])])
    return out


def _md_table(head, body) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(c.replace("|", "\\|") for c in row) + " |" for row in body]
    return "\n".join(lines)


def _html_table(head, body) -> str:
    import html
    h = "".join(f"<th>{html.escape(c)}</th>" for c in head)
    rows = []
    for row in body:
        cells = []
        for c in row:
            fail = "**FAIL**" in c
            text = html.escape(c.replace("**", "").replace("`", ""))
            cells.append(f'<td class="fail">{text}</td>' if fail else f"<td>{text}</td>")
        rows.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><thead><tr>{h}</tr></thead><tbody>{''.join(rows)}</tbody></table>"


def write_report(out_dir, rows: list[Check], figures: dict[str, object], table1_rows: list[dict] | None = None,
                 key_figures: dict[str, list[str]] | None = None, title_note: str = "") -> tuple["Path", "Path"]:
    """Write out_dir/report.md and out_dir/report.html (figures as PNG beside, and
    embedded in the HTML).  Returns the two paths."""
    import base64
    import html
    from pathlib import Path

    import matplotlib.pyplot as plt

    out = prepare_out_dir(out_dir)
    for name, fig in figures.items():
        fig.savefig(out / name, dpi=100)
        plt.close(fig)
    n_pass = sum(r.passed for r in rows)
    head, body = check_table(rows)
    md = [f"# pendulum-twin validate: {n_pass} of {len(rows)} checks pass", "",
          title_note, "",
          "Every number under *theory* is derived by hand from the equations of MODEL.md "
          "(docs/validation.md has the derivations); *simulated* is measured on a run of the "
          "compiled core.  *error* is relative unless a unit is given.", "",
          _md_table(head, body), "", "## Notes", ""]
    md += [f"{n}. {r.note}" for n, r in enumerate(rows, 1) if r.note]
    md += ["", "## Figures", ""]
    md += [f"![{name}]({name})" for name in figures]
    if table1_rows:
        md += ["", "## Lab-1 Table 1, with numbers", "", TABLE1_TEXT, "",
               _md_table(TABLE1_HEAD, table1_cells(table1_rows)), ""]
        for key, paths in (key_figures or {}).items():
            md += [f"### key `{key}`", ""] + [f"![{Path(p).name}]({Path(p).name})" for p in paths] + [""]
    md_path = out / "report.md"
    md_path.write_text("\n".join(md) + "\n")

    def img(name: str) -> str:
        data = base64.b64encode((out / name).read_bytes()).decode()
        return f'<figure><img src="data:image/png;base64,{data}" alt="{html.escape(name)}"><figcaption>{html.escape(name)}</figcaption></figure>'

    parts = [f"<h1>pendulum-twin validate: {n_pass} of {len(rows)} checks pass</h1>",
             f"<p>{html.escape(title_note)}</p>", _html_table(head, body), "<h2>Notes</h2><ol>"]
    parts += [f"<li value='{n}'>{html.escape(r.note)}</li>" for n, r in enumerate(rows, 1) if r.note]
    parts += ["</ol><h2>Figures</h2>"] + [img(name) for name in figures]
    if table1_rows:
        parts += ["<h2>Lab-1 Table 1, with numbers</h2>", f"<p>{html.escape(TABLE1_TEXT)}</p>",
                  _html_table(TABLE1_HEAD, table1_cells(table1_rows))]
        for key, paths in (key_figures or {}).items():
            parts += [f"<h3>key {html.escape(key)}</h3>"] + [img(Path(p).name) for p in paths]
    style = ("body{font-family:sans-serif;max-width:1200px;margin:auto}table{border-collapse:collapse;"
             "font-size:13px}td,th{border:1px solid #bbb;padding:3px 6px}td.fail{background:#f8d0d0;"
             "font-weight:bold}img{max-width:100%}")
    html_path = out / "report.html"
    html_path.write_text(f"<!doctype html><html><head><meta charset='utf-8'><title>pendulum-twin validate"
                         f"</title><style>{style}</style></head><body>{''.join(parts)}</body></html>\n")
    return md_path, html_path


TABLE1_TEXT = (
    "One key press of each length at t = 0.1 s from rest, 3 s, Lab step dt = 5 ms, lab1 preset. "
    "'initial' and 'Lab refined profile' are the Lab's kinematic models (the cart follows the profile, "
    "x = r phi; the pendulum is stepped by the skeleton's forward Euler); 'refined' is the coupled core "
    "(DigitalTwin's default). 'skeleton as written' is the travel the skeleton's step() reports (it adds "
    "r phi, the angle since the press, at every step). 'energy error' is the work-energy residual "
    "E(T) - E(0) - (work of the motor and the friction), relative to the swing's largest energy: what the "
    "integration made up. The larger-dt columns rerun the same press with the Lab's step at 20 and 50 ms "
    "(the refined model sub-steps at <= 1 ms; '1 RK4 step per dt' does not). The Eq. (6) profile's peak "
    "acceleration a_m = 0.05 rad/s^2 is the skeleton's value; the Eq. (15) listing has no load on the motor "
    "(T_q = 0), so it accelerates the bare rotor, not the cart."
)

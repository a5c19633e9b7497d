"""The checks: each runs the twin through :func:`~pendulum_twin.sim.rollout.simulate`
and compares one measured number with its closed form from :mod:`.theory`.

A check takes a :class:`Context` and returns :class:`Check` rows (name, theory, simulated,
error, tolerance, pass); it may also leave the data of a figure, a :class:`Plot`, in
``ctx.figures`` for the report to draw (no matplotlib here).  :data:`CHECKS` lists them in
report order; :func:`run_checks` runs them all.

Test hook: ``run_checks(sim_params=f)`` runs every simulation with ``f(params)`` while the
theory keeps the true parameters, so a test can show that a check fails when the physics
the simulator sees is wrong.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..data.swing import swing_frequency
from ..physics.dynamics import linearize
from ..physics.layout import S_I, S_THD, S_XD
from ..physics.param_files import preset
from ..physics.params import Params
from ..progress import progress_bar
from ..sim.rollout import simulate
from ..sim.schedule import from_pulses
from .theory import (
    armature_heat,
    cart_response,
    cart_stopping_distance,
    current_time_constant,
    drag_growth_per_period,
    dry_loss_per_period,
    free_swing_rate,
    gravity_torque,
    log_decrement,
    period_free,
    period_free_small,
    period_held,
    period_held_small,
    stall_voltage,
    steady_current,
    stiction_edge,
    upright_input_gain,
)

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
    figure: str | None = None  # file name of the figure the row is drawn in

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
class Plot:
    """The data of one report figure; :func:`.report.draw` makes it a matplotlib figure.

    Without ``theory``: one line per entry of ``curves`` (label -> (x, y)).  With
    ``theory``: ``curves`` holds the one simulated series and ``theory`` its closed form at
    the same x, drawn dashed over it.
    """

    curves: dict[str, tuple[np.ndarray, np.ndarray]]
    xlabel: str
    ylabel: str
    title: str
    theory: np.ndarray | None = None
    logx: bool = False
    logy: bool = False
    markers: bool = False


@dataclass
class Context:
    """What every check needs: the base parameters, quick or full, the simulator hook."""

    base: Params
    quick: bool = False
    sim_params: ParamsHook | None = None
    figures: dict[str, Plot] = field(default_factory=dict)  # file name -> figure data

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


def _without_pendulum(base: Params) -> dict[str, float]:
    """Overrides that leave the cart alone: m = 0 decouples the rod, whose inertia must stay
    > 0 for a valid parameter set."""
    return {"pendulum.mass": 0.0, "pendulum.inertia": base.pendulum.inertia or 1e-3}


# -- measurements on a run ---------------------------------------------------------------
def _maxima(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local maxima (y > 0) refined by a parabola through the three samples around each:
    (times [s], values)."""
    k = np.flatnonzero((y[1:-1] > y[:-2]) & (y[1:-1] >= y[2:]) & (y[1:-1] > 0.0)) + 1
    ym, y0, yp = y[k - 1], y[k], y[k + 1]
    den = ym - 2.0 * y0 + yp
    with np.errstate(invalid="ignore", divide="ignore"):
        off = np.where(den != 0.0, 0.5 * (ym - yp) / den, 0.0)
    dt = t[1] - t[0]
    return t[k] + off * dt, y0 - 0.25 * (ym - yp) * off


def _time_to_reach(t: np.ndarray, y: np.ndarray, level: float, dt: float) -> float:
    """First time [s] a rising y reaches ``level``, interpolated within the step dt [s]."""
    k = int(np.flatnonzero(y >= level)[0])
    return float(t[k - 1] + (level - y[k - 1]) * dt / (y[k] - y[k - 1]))


def _reversals(v: np.ndarray) -> np.ndarray:
    """Sample indices after which v changes sign (the cart bouncing off a stop)."""
    return np.flatnonzero(np.diff(np.sign(v)) != 0)


def _held_swing_peaks(ctx: Context, p: Params) -> np.ndarray:
    """Peak angles [rad] of a 0.05 rad swing released at rest under ``p`` (the cart held),
    over 6 periods (quick) or 15: the run the pivot-friction checks fit their decay to."""
    n_periods = 6 if ctx.quick else 15
    tr = ctx.sim(p, [0.0, 0.0, 0.05, 0.0], None, duration=(n_periods + 0.5) * p.small_swing_period,
                 dt=1e-3, method="rk4", idle="coast")
    return _maxima(tr.t, tr.theta)[1]


# -- the checks --------------------------------------------------------------------------
def check_conservation(ctx: Context) -> list[Check]:
    """No friction, coasting (bridge open, i = 0): energy and horizontal momentum are
    conserved exactly; each integrator's largest deviation over the run."""
    p = frictionless(ctx.base)
    x0 = [0.0, 0.1, 2.0, 0.0, 0.0]  # a large swing with the cart drifting: p0 != 0
    m, l = p.pendulum.mass, p.pendulum.length
    e_scale = gravity_torque(p)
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
    ctx.figures["conservation.png"] = Plot(curves, "time [s]", "(E - E0) / (m g l)",
                                           "Energy drift, no friction, coasting")
    return rows


def check_periods(ctx: Context) -> list[Check]:
    """Periods with the cart held (M -> inf) and free (coasting, no friction), small and
    large swings, against the exact formulas."""
    base = frictionless(ctx.base)
    held = base.replace(_HELD)
    n_periods = 4 if ctx.quick else 10
    rows, curves = [], {}
    cases = [
        ("cart held, small swing (0.02 rad)", held, 0.02, period_held_small(held), 2e-4,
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
        # the twin's one swing-frequency estimate; "crossings": a noiseless run, at its amplitude
        f = swing_frequency(tr.t, tr.theta, "crossings")
        rows.append(Check("periods", f"period, {name}", theory, 1.0 / f if f else math.nan, tol, "s",
                          note=note, figure="periods.png"))
    # the two small-swing theories differ by ~6 %: the free-cart check can tell them apart
    ctx.figures["periods.png"] = Plot(curves, "time [s]", "theta [rad]", "Swings (no friction)")
    return rows


def check_viscous_decay(ctx: Context) -> list[Check]:
    """Viscous pivot friction, cart held, small swing: logarithmic decrement per period."""
    p = ctx.base.replace({**_NO_FRICTION, **_HELD, "pendulum.viscous": ctx.base.pendulum.viscous or 1e-3})
    theory = log_decrement(p)
    yp = _held_swing_peaks(ctx, p)
    n = np.arange(len(yp))
    slope = np.polyfit(n, np.log(yp), 1)[0]
    ctx.figures["viscous.png"] = Plot({"simulated": (n, yp)}, "swing n", "amplitude [rad]",
                                      f"Viscous decay: delta = {theory:.5f} per period",
                                      theory=yp[0] * np.exp(-theory * n), logy=True, markers=True)
    return [Check("friction", "viscous decay: logarithmic decrement", theory, float(-slope), 1e-2, "1/period",
                  note="2 pi zeta / sqrt(1 - zeta^2), zeta = c_theta / (2 sqrt(J_p m g l)); amplitude 0.05 rad",
                  figure="viscous.png")]


def check_dry_friction(ctx: Context) -> list[Check]:
    """Dry pivot friction (stick-slip), cart held, small swings: the amplitude falls
    linearly, by 4 tau_c / (m g l) per period; and the stiction band."""
    mgl = gravity_torque(ctx.base)
    p = ctx.base.replace({**_NO_FRICTION, **_HELD, "pendulum.dry": 5e-4 * mgl})  # 0.002 rad lost per period
    theory = dry_loss_per_period(p)
    yp = _held_swing_peaks(ctx, p)
    n = np.arange(len(yp))
    slope = np.polyfit(n, yp, 1)[0]
    ctx.figures["dry.png"] = Plot({"simulated": (n, yp)}, "swing n", "amplitude [rad]",
                                  "Dry friction: linear amplitude loss", theory=yp[0] - theory * n, markers=True)
    rows = [Check("friction", "dry friction: amplitude loss per period", theory, float(-slope), 1e-2, "rad",
                  note="4 tau_c / (m g l); amplitude 0.05 rad (nonlinear correction ~ A^2 / 6 = 4e-4)",
                  figure="dry.png")]

    # stiction band: a rod released at rest inside it stays put; the edge found by bisection
    ps = ctx.base.replace({**_NO_FRICTION, **_LONG_TRACK, "pendulum.dry": 0.05 * mgl})
    edge = stiction_edge(ps)

    def moves(theta0: float, duration: float = 0.02) -> float:
        """Largest |theta - theta0| [rad] over ``duration`` [s] after a release at rest."""
        tr_ = ctx.sim(ps, [0.0, 0.0, theta0, 0.0], None, duration=duration, dt=1e-3, method="rk4")
        return float(np.max(np.abs(tr_.theta - theta0)))

    lo, hi = 0.0, 0.2
    for _ in range(45):  # 0.2 / 2^45 ~ 6e-15 rad: well inside the 1e-9 tolerance
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if moves(mid) > 0.0 else (mid, hi)
    rows.append(Check("friction", "stiction band edge (cart free, braked)", edge, 0.5 * (lo + hi), 1e-9, "rad",
                      note="asin(tau_c / (m g l)), tau_c = 0.05 m g l; edge found by bisection on the release angle"))
    rows.append(Check("friction", "inside the band (0.99 x edge) the rod stays put for 2 s", 0.0,
                      moves(0.99 * edge, 2.0), 0.0, "rad", relative=False, note="max |theta - theta0|"))
    return rows


def check_cart_response(ctx: Context) -> list[Check]:
    """Cart alone (m = 0), L = 0, no dry friction, a constant 6 V: first-order speed response."""
    p = ctx.base.replace({**_without_pendulum(ctx.base), "cart.dry": 0.0, "motor.inductance": 0.0, **_LONG_TRACK})
    u = 6.0
    v_ss, tau = cart_response(p, u)
    dt = 1e-3
    duration = 14.0 * tau
    n = int(round(duration / dt))
    tr = ctx.sim(p, None, np.full(n, u), duration=duration, dt=dt, method="rk4")
    v = tr.x_dot
    v_end = float(v[-1])  # e^-14 = 8e-7 below the steady speed
    # measured against the simulated end speed, so an error in v_ss does not leak into tau
    tau_sim = _time_to_reach(tr.t, v, (1.0 - math.exp(-1.0)) * v_end, dt)
    ctx.figures["cart.png"] = Plot({"simulated": (tr.t[::50], v[::50])}, "time [s]", "cart speed [m/s]",
                                   f"Cart under {u:g} V (m = 0)", theory=v_ss * (1 - np.exp(-tr.t[::50] / tau)))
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
    ctx.figures["convergence.png"] = Plot(curves, "dt [s]", "max |state - reference|",
                                          "Convergence against the adaptive reference", logx=True, logy=True,
                                          markers=True)
    return rows


def check_braking(ctx: Context) -> list[Check]:
    """Braking with every other friction off: the mechanical energy lost equals the heat
    in the armature resistance, integral of i^2 R dt (plus 1/2 L i^2 stored, for L > 0)."""
    rows = []
    # dt well below L / R = 0.12 ms for the inductive case
    for label, inductance, dt in (("L = 0", 0.0, 1e-3), ("L = 1 mH", 1e-3, 1e-5)):
        p = frictionless(ctx.base).replace({"motor.inductance": inductance})
        duration = 1.0 if ctx.quick else 5.0
        tr = ctx.sim(p, [0.0, 1.0, 0.5, 0.0, 0.0], None, duration=duration, dt=dt, method="rk4", idle="brake")
        i = tr.current
        stored = 0.5 * inductance * i * i
        lost = float((tr.energy[0] + stored[0]) - (tr.energy[-1] + stored[-1]))
        rows.append(Check("motor", f"braking ({label}): energy lost = integral of i^2 R dt",
                          armature_heat(p, tr.t, i), lost, 1e-6, "J",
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
    """Quadratic air drag c_d thd |thd|, cart held, small swing: 1/amplitude grows linearly,
    by (8/3) c_d / J_p per period."""
    p = ctx.base.replace({**_NO_FRICTION, **_HELD, "pendulum.drag": 2e-3})
    yp = _held_swing_peaks(ctx, p)
    slope = float(np.polyfit(np.arange(len(yp)), 1.0 / yp, 1)[0])
    return [Check("friction", "quadratic drag: growth of 1/amplitude per period", drag_growth_per_period(p), slope,
                  1e-2, "1/rad", note="(8/3) c_d / J_p, c_d = 2e-3 N m s^2; amplitude 0.05 rad")]


def check_cart_dry(ctx: Context) -> list[Check]:
    """Cart dry friction F_c alone (m = 0, coasting): constant deceleration F_c / M_eq, so a
    cart launched at v0 stops after v0^2 M_eq / (2 F_c) and stays stopped; a motor force
    below F_c does not start it."""
    p = ctx.base.replace({**_NO_FRICTION, **_without_pendulum(ctx.base), "cart.dry": 0.2, **_LONG_TRACK})
    v0 = 0.5
    tr = ctx.sim(p, [0.0, v0, 0.0, 0.0], None, duration=3.0, dt=1e-3, method="rk4", idle="coast")
    rows = [Check("friction", "cart dry friction: stopping distance from 0.5 m/s", cart_stopping_distance(p, v0),
                  float(tr.x[-1]), 1e-4, "m", note="v0^2 M_eq / (2 F_c); the stop is located inside its step")]
    # k v / (R r) < F_c: the voltage that just fails to move the cart
    v_hold = stall_voltage(p, 0.95 * p.cart.dry)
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
    hits = len(_reversals(tr.x_dot))
    e = tr.energy
    # the energy's zero is the rod hanging at rest, E = -m g l: the scale is the energy above it
    rows = [Check("end stops", f"elastic end stops (e = 1, {hits} reversals): energy", 0.0,
                  float(np.max(np.abs(e - e[0])) / abs(e[0] + gravity_torque(p))),
                  1e-7, "", relative=False, note="max |E - E0| / kinetic energy")]
    p = p.replace({"track.restitution": 0.5})
    tr = ctx.sim(p, [0.0, 0.5, 0.0, 0.0], None, duration=0.5, dt=1e-3, method="rk4", idle="coast")
    k = int(_reversals(tr.x_dot)[0])
    rows.append(Check("end stops", "restitution e = 0.5: speed after / speed before", -0.5,
                      float(tr.x_dot[k + 1] / tr.x_dot[k]), 1e-9, "", note="cart speed just after / just before"))
    return rows


def check_inductance(ctx: Context) -> list[Check]:
    """Motor inductance L, cart held, constant voltage: i = v / R (1 - exp(-t R / L))."""
    p = ctx.base.replace({"motor.inductance": 1e-2, **_HELD})
    dt, n, u = 1e-5, 20000, 6.0  # 0.2 s ~ 160 L / R, and L / R ~ 120 steps
    tr = ctx.sim(p, None, np.full(n, u), duration=n * dt, dt=dt, method="rk4")
    i = tr.states[:, S_I]
    i_ss = steady_current(p, u)
    tau = _time_to_reach(tr.t, i, (1.0 - math.exp(-1.0)) * i_ss, dt)
    return [Check("motor", "current rise time constant, L = 10 mH, cart held", current_time_constant(p),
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
    # k -> 0 takes the back-EMF damping out of the A matrix
    p = frictionless(ctx.base).replace({"motor.k": 1e-9})
    rate = free_swing_rate(p)
    top = float(np.max(np.linalg.eigvals(linearize(p, math.pi)[0]).real))
    bottom = float(np.max(np.linalg.eigvals(linearize(p, 0.0)[0]).imag))
    q = ctx.base.replace({"motor.inductance": 0.0})
    _, B = linearize(q, math.pi)
    gain_x, gain_theta = upright_input_gain(q)
    return [Check("linearize", "upright growth rate (no friction)", rate, top, 1e-6, "1/s",
                  note="sqrt(m g l / (J_p - (m l)^2 / M_eq)); central differences, eps = 1e-6"),
            Check("linearize", "hanging angular frequency (no friction)", rate, bottom, 1e-6, "rad/s"),
            Check("linearize", "upright input gain on x_ddot", gain_x, float(B[S_XD, 0]), 1e-6, "m/s^2/V",
                  note="k / (R r) J_p / (M_eq J_p - (m l)^2)"),
            Check("linearize", "upright input gain on theta_ddot", gain_theta, float(B[S_THD, 0]), 1e-6, "rad/s^2/V",
                  note="k / (R r) m l / (M_eq J_p - (m l)^2): pushing the cart right tips the upright rod towards +theta")]


CHECKS: tuple[Callable[[Context], list[Check]], ...] = (
    check_conservation, check_periods, check_viscous_decay, check_dry_friction, check_cart_response,
    check_convergence, check_braking, check_quadratic_drag, check_cart_dry, check_end_stops, check_inductance,
    check_linearize, check_mirror,
)


def run_checks(base: Params | None = None, quick: bool = False, sim_params: ParamsHook | None = None,
               figures: bool = True, progress: bool = False) -> tuple[list[Check], dict[str, Plot]]:
    """Run every check; returns (rows, figure data by file name, for :func:`.report.write_report`).

    Parameters
    ----------
    base : parameters the scenarios start from (default the lab1 preset).
    quick : shorter runs and fewer step sizes (CI).
    sim_params : test hook, ``f(params) -> params`` seen by the simulator only.
    figures : return the figures' data (False: an empty dict).
    progress : a progress bar on stderr, one step per group of :data:`CHECKS`
        (:mod:`pendulum_twin.progress`).
    """
    if base is not None:
        from ..physics.param_checks import check_swing
        check_swing(base, "the checks against theory (a swing's period, upright's stability)")
    base = base or preset("lab1")
    # the scenarios use the reduced motor model (L = 0) unless a check sets an inductance:
    # explicit steps of 1-20 ms need dt well below L / R otherwise
    ctx = Context(base.replace({"motor.inductance": 0.0}), quick, sim_params)
    rows: list[Check] = []
    with progress_bar(len(CHECKS), "validate", progress, unit="check") as bar:
        for check in CHECKS:
            rows += check(ctx)
            bar.update(1)
    return rows, (ctx.figures if figures else {})

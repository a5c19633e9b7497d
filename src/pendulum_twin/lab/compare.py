"""The Lab-1 document's Table 1 with numbers: the initial model against the refined one.

For one key press of each duration (the right keys j k l ; = 50 100 150 200 ms, pressed
at t = 0.1 s from rest, 3 s run) four models:

* ``initial``: the skeleton's model, Eq. (6) predefined profile, kinematic cart, the
  pendulum stepped by the skeleton's forward Euler (its bugs fixed, docs/lab1.md);
* ``lab refined profile``: the Lab's section-6 listing (Eq. (15) shaped by the three
  phases), otherwise as ``initial``;
* ``refined``: the coupled core (cart, pendulum, motor, H-bridge pulse then brake), RK4
  in 1 ms steps -- what ``DigitalTwin()`` does by default;
* ``refined, 1 RK4 step per dt``: the same with one integrator step per Lab step.

Metrics: peak cart speed, cart travel at the end, swing amplitude, the work-energy
residual (how much energy the integration created or lost, beyond what the forces did)
and the swing and travel at larger Lab time steps (20 ms and 50 ms).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import simpson, trapezoid

from ..physics import dynamics
from ..physics.dynamics import swing_energy
from ..physics.layout import S_I
from ..physics.param_files import preset
from ..physics.params import Params
from ..sim.rollout import simulate
from ..sim.schedule import from_pulses
from .digital_twin import DigitalTwin

KEYS = (("j", 50), ("k", 100), ("l", 150), (";", 200))
PRESS_AT = 0.1  # [s]
DURATION = 3.0  # [s]
BASE_DT = 0.005  # the Lab's delta_t [s]
LARGER_DT = (0.02, 0.05)

MODELS = {
    "initial (Eq. 6 profile, forward Euler)": dict(mode="lab1", profile="predefined", integrator="forward"),
    "Lab refined profile (Eq. 15 listing)": dict(mode="lab1", profile="real", integrator="forward"),
    "refined: coupled core, RK4 1 ms": dict(mode="physical"),
    "refined: 1 RK4 step per dt": dict(mode="physical", one_step=True),
}


@dataclass
class Run:
    """Records of one DigitalTwin run at its step times (rows after each step)."""

    t: np.ndarray
    x: np.ndarray
    x_dot: np.ndarray
    theta: np.ndarray
    theta_dot: np.ndarray
    x_ddot: np.ndarray  # the cart acceleration used in each step [m/s^2]


def run_twin(params: Params, model: dict, press_ms: int, delta_t: float = BASE_DT,
             duration: float = DURATION) -> tuple[Run, DigitalTwin]:
    """Drive a DigitalTwin the Lab's way (one press, step() in a loop) and record it."""
    kw = dict(model)
    one_step = kw.pop("one_step", False)
    if one_step:
        kw["max_physics_dt"] = delta_t
    tw = DigitalTwin(params, delta_t=delta_t, **kw)
    n = int(round(duration / delta_t))
    k_press = int(round(PRESS_AT / delta_t))
    rec = np.empty((n + 1, 5))
    rec[0] = (tw.x_pivot, tw.x_dot, tw.theta, tw.theta_dot, 0.0)
    for k in range(n):
        if k == k_press:
            tw.perform_action("right", press_ms)
        tw.step()
        a = tw.R_pulley * tw.currentmotor_acceleration
        rec[k + 1] = (tw.x_pivot, tw.x_dot, tw.theta, tw.theta_dot, a)
    t = np.arange(n + 1) * delta_t
    return Run(t, rec[:, 0], rec[:, 1], rec[:, 2], rec[:, 3], rec[:, 4]), tw


def kinematic_energy_residual(run: Run, p: Params) -> float:
    """Work-energy residual of the pendulum driven by a prescribed cart acceleration [J].

    In the cart's frame E = 1/2 J_p thd^2 - m g l cos(theta) changes at the rate
    P = -m l cos(theta) xdd thd - c_theta thd^2 - tau_c |thd| - c_d |thd|^3; the residual
    E(T) - E(0) - int P dt (trapezoid over the steps) is what the integration made up.
    """
    m, l, g = p.pendulum.mass, p.pendulum.length, p.world.g
    e = 0.5 * p.J_p * run.theta_dot ** 2 - m * g * l * np.cos(run.theta)
    w = run.theta_dot
    # step k uses the acceleration recorded at its end (the popped profile value)
    a = np.r_[run.x_ddot[1:], 0.0]
    power = (-m * l * np.cos(run.theta) * a * w - p.pendulum.viscous * w * w - p.pendulum.dry * np.abs(w)
             - p.pendulum.drag * np.abs(w) ** 3)
    return float(e[-1] - e[0] - trapezoid(power, run.t))


def coupled_energy_residual(tr) -> float:
    """Work-energy residual of a coupled run [J]: E(T) - E(0) minus the work of the motor
    force k i / r and of every friction term.

    Simpson's rule on each interval of constant command (the current jumps where the
    command switches), with the current under that interval's command from the core.
    """
    p = tr.params
    pa = p.to_array()
    r = p.drive.pulley_radius
    u = np.asarray(tr.commands, dtype=float)
    same = (u[1:] == u[:-1]) | (np.isnan(u[1:]) & np.isnan(u[:-1]))
    edges = np.r_[0, np.flatnonzero(~same) + 1, len(u) - 1]
    total = 0.0
    for a, b in zip(edges[:-1], edges[1:]):
        if b <= a:
            continue
        seg = slice(a, b + 1)
        xd, w = tr.x_dot[seg], tr.theta_dot[seg]
        cur = np.array([dynamics.motor_current(v, i, float(u[a]), pa) for v, i in zip(xd, tr.states[seg, S_I])])
        power = (p.motor.k * cur / r * xd - (p.cart.viscous + p.motor.viscous / r ** 2) * xd * xd
                 - p.cart.dry * np.abs(xd) - p.pendulum.viscous * w * w - p.pendulum.dry * np.abs(w)
                 - p.pendulum.drag * np.abs(w) ** 3)
        total += simpson(power, x=tr.t[seg]) if b - a >= 2 else trapezoid(power, tr.t[seg])
    return float(tr.energy[-1] - tr.energy[0] - total)


def skeleton_travel(params: Params, press_ms: int, predefined: bool, delta_t: float = BASE_DT) -> float:
    """Cart travel of the skeleton as written [m]: its step() adds R phi_k (the motor angle
    since the press) to x_pivot at every step instead of the change of the angle."""
    tw = DigitalTwin(params, delta_t=delta_t)  # physical mode: the profile functions only report
    prof = (tw.update_motor_accelerations if predefined else tw.update_motor_accelerations_real)(
        "right", press_ms / 1000.0)
    return float(params.drive.pulley_radius * np.sum(prof.phi))


def table1(params: Params | None = None, keys=KEYS, larger_dt=LARGER_DT) -> list[dict]:
    """Rows of Table 1: one per (key, model), the metrics as floats (SI, angles in degrees)."""
    p = params or preset("lab1")
    rows = []

    def largest_swing_energy(theta, theta_dot):
        # the pendulum's energy in the cart's frame above rest, at its largest [J]
        return float(np.max(swing_energy(theta, theta_dot, p)))

    for key, ms in keys:
        tr = simulate(p, None, from_pulses([(PRESS_AT, ms)]), duration=DURATION, dt=1e-3)
        for name, model in MODELS.items():
            run, tw = run_twin(p, model, ms)
            row = dict(key=key, press_ms=ms, model=name,
                       peak_speed=float(np.max(np.abs(run.x_dot))),
                       travel=float(run.x[-1] - run.x[0]),
                       swing_deg=math.degrees(float(np.max(np.abs(run.theta)))),
                       through_stops=bool(np.max(np.abs(run.x)) > p.track.half_length))
            if model["mode"] == "lab1":
                row["energy_error"] = kinematic_energy_residual(run, p) / largest_swing_energy(run.theta, run.theta_dot)
                row["skeleton_travel"] = skeleton_travel(p, ms, model["profile"] == "predefined")
            elif model.get("one_step"):
                # the same run as simulate at dt = delta_t (one RK4 step per Lab step)
                tr_big = simulate(p, None, from_pulses([(PRESS_AT, ms)]), duration=DURATION, dt=BASE_DT)
                row["energy_error"] = coupled_energy_residual(tr_big) / largest_swing_energy(tr_big.theta, tr_big.theta_dot)
                row["skeleton_travel"] = math.nan
            else:
                row["energy_error"] = coupled_energy_residual(tr) / largest_swing_energy(tr.theta, tr.theta_dot)
                row["skeleton_travel"] = math.nan
            for dt in larger_dt:
                big, _ = run_twin(p, model, ms, delta_t=dt)
                row[f"swing_deg@{dt:g}"] = math.degrees(float(np.max(np.abs(big.theta))))
                row[f"travel@{dt:g}"] = float(big.x[-1] - big.x[0])
            rows.append(row)
    return rows


def key_trajectories(params: Params | None = None, keys=KEYS):
    """The refined model's trajectory for each key (for the document's Figures 2 and 3)."""
    p = params or preset("lab1")
    return {key: simulate(p, None, from_pulses([(PRESS_AT, ms)]), duration=DURATION, dt=1e-3)
            for key, ms in keys}


def figure_profiles(params: Params | None, key: str, ms: int):
    """Figure 2 side by side: motor acceleration, velocity and angle of the three models."""
    import matplotlib.pyplot as plt

    from ..viz import figures  # noqa: F401  (Agg backend)
    p = params or preset("lab1")
    r = p.drive.pulley_radius
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True, constrained_layout=True)
    for name in list(MODELS)[:3]:
        run, _ = run_twin(p, MODELS[name], ms, duration=1.0)
        axes[0].plot(run.t, run.x_ddot / r, lw=1.1, label=name)
        axes[1].plot(run.t, run.x_dot / r, lw=1.1)
        axes[2].plot(run.t, run.x / r, lw=1.1)
    for ax, lab in zip(axes, ("motor acceleration [rad/s$^2$]", "motor velocity [rad/s]", "motor angle [rad]")):
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
        ax.set_yscale("symlog", linthresh=1.0)
    axes[0].legend(fontsize=7)
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title(f"Key '{key}' ({ms} ms): the three motor models (symlog scale)")
    return fig

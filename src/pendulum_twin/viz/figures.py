"""matplotlib figures of a run: the Lab-1 document's Figures 2 and 3.

Each function returns a :class:`matplotlib.figure.Figure` built without pyplot (no
global figure state, the user's backend left as it is: it shows in a notebook, saves with
``fig.savefig`` on a machine with no display).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from ..sim.trajectory import Trajectory


def _motor_signals(tr: Trajectory):
    r = tr.params.drive.pulley_radius
    return tr.x_ddot / r, tr.x_dot / r, tr.x / r


def figure_motor(tr: Trajectory, title: str = "") -> Figure:
    """Lab-1 Figure 2: motor angular acceleration, velocity and angle over time."""
    alpha, omega, phi = _motor_signals(tr)
    fig = Figure(figsize=(8, 7), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    for ax, y, label in zip(axes, (alpha, omega, phi),
                            ("motor acceleration [rad/s$^2$]", "motor velocity [rad/s]", "motor angle [rad]")):
        ax.plot(tr.t, y, lw=1.2)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title(title or "Motor: acceleration, velocity and angle (phi = x / r)")
    _shade_pulses(axes, tr)
    return fig


def figure_pendulum(tr: Trajectory, title: str = "") -> Figure:
    """Lab-1 Figure 3: pendulum angle, angular velocity, state-space plot, cart position."""
    fig = Figure(figsize=(10, 7), layout="constrained")
    axes = fig.subplots(2, 2)
    (a, b), (c, d) = axes
    a.plot(tr.t, np.degrees(tr.theta), lw=1.2)
    a.set(xlabel="time [s]", ylabel="pendulum angle theta [deg]", title="angle (0 = hanging)")
    b.plot(tr.t, tr.theta_dot, lw=1.2, color="C1")
    b.set(xlabel="time [s]", ylabel="angular velocity [rad/s]", title="angular velocity")
    c.plot(tr.theta, tr.theta_dot, lw=1.0, color="C2")
    c.plot(tr.theta[:1], tr.theta_dot[:1], "o", color="C3", label="start")
    c.set(xlabel="theta [rad]", ylabel="theta_dot [rad/s]", title="state space")
    c.legend(loc="best")
    d.plot(tr.t, 100 * tr.x, lw=1.2, color="C4")
    xm = 100 * tr.params.track.half_length
    d.axhline(xm, color="k", ls="--", lw=0.8)
    d.axhline(-xm, color="k", ls="--", lw=0.8, label="end stops")
    d.set(xlabel="time [s]", ylabel="cart position x [cm]", title="cart position")
    d.legend(loc="best")
    for ax in axes.flat:
        ax.grid(alpha=0.3)
    fig.suptitle(title or "Pendulum behaviour and state space")
    return fig


def _shade_pulses(axes, tr: Trajectory) -> None:
    driving = tr.drive == "drive"
    if not driving.any():
        return
    edges = np.flatnonzero(np.diff(np.r_[0, driving.astype(int), 0]))
    for ax in axes:
        for s, e in zip(edges[::2], edges[1::2]):
            ax.axvspan(tr.t[s], tr.t[min(e, len(tr.t) - 1)], color="orange", alpha=0.15, lw=0)


def save_figures(tr: Trajectory, path: str | Path, title: str = "") -> list[Path]:
    """Write Figure 3 to ``path`` and Figure 2 beside it as ``<stem>_motor<suffix>``."""
    path = Path(path)
    paths = [path, path.with_name(f"{path.stem}_motor{path.suffix or '.png'}")]
    for fig, p in zip((figure_pendulum(tr, title), figure_motor(tr, title)), paths):
        fig.savefig(p, dpi=110)
    return paths

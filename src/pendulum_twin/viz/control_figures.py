"""matplotlib figures of the control work: search convergence, a controlled run.

Figures built without pyplot (:class:`matplotlib.figure.Figure`: the user's backend left
alone, no display needed), as :mod:`pendulum_twin.viz.figures`.
"""

from __future__ import annotations

import math
import textwrap
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from ..physics.conventions import wrap_angle
from ..sim.metrics import UPRIGHT_ANGLE


def convergence_figure(results: dict, path: str | Path | None = None, title: str = "", horizon: float | None = None):
    """Best cost so far against rollouts for several searches.

    results : {label: SearchResult} (``history`` rows: evaluations, best cost, seconds),
        or {label: [SearchResult, ...]} for several seeds (median line, min-max band).
    Costs below the horizon are times to upright [s]; above it the sequence failed.
    """
    fig = Figure(figsize=(8, 4.8), layout="constrained")
    ax = fig.subplots()
    for label, res in results.items():
        runs = res if isinstance(res, (list, tuple)) else [res]
        finite = [r for r in runs if r.history.size and np.isfinite(r.history[:, 1]).any()]
        if not finite:
            continue
        grid = np.unique(np.concatenate([r.history[:, 0] for r in finite]))
        curves = np.array([np.interp(grid, r.history[:, 0], r.history[:, 1], left=np.nan, right=r.history[-1, 1])
                           for r in finite])
        line, = ax.plot(grid, np.nanmedian(curves, axis=0), lw=2,
                        label=f"{label} (best {min(r.cost for r in finite):.3f})")
        if len(finite) > 1:
            ax.fill_between(grid, np.nanmin(curves, axis=0), np.nanmax(curves, axis=0), color=line.get_color(),
                            alpha=0.2)
    if horizon is not None:
        ax.axhline(horizon, color="k", lw=0.8, ls="--")
        ax.text(ax.get_xlim()[0], horizon, "  horizon: above it no upright", va="bottom", fontsize=9)
    ax.set_xlabel("rollouts evaluated")
    ax.set_ylabel("best cost: time to upright [s]")
    ax.set_title(textwrap.fill(title or "search convergence", 80), fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend()
    if path is not None:
        fig.savefig(path, dpi=120)
    return fig


def control_figure(tr, path: str | Path | None = None, title: str = ""):
    """Angle error from upright [rad], cart position [cm] and the motor voltage [V] the
    bridge applied (a pulse controller's pulses show as full-voltage blocks) of a
    controlled run (a :class:`~pendulum_twin.sim.trajectory.Trajectory`)."""
    err = wrap_angle(tr.theta - math.pi)
    v = tr.voltage
    fig = Figure(figsize=(8, 7), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    axes[0].plot(tr.t, err, lw=1.2)
    axes[0].axhspan(-UPRIGHT_ANGLE, UPRIGHT_ANGLE, color="g", alpha=0.15, label="upright box")
    axes[0].set_ylabel("theta - pi (wrapped) [rad]")
    axes[0].legend(loc="upper right")
    axes[1].plot(tr.t, 100 * tr.x, lw=1.2)
    xm = 100 * tr.params.track.half_length
    for s in (-1, 1):
        axes[1].axhline(s * xm, color="r", lw=0.8, ls="--")
    axes[1].set_ylabel("cart x [cm] (stops dashed)")
    axes[2].plot(tr.t, v, lw=0.8, drawstyle="steps-post")
    axes[2].set_ylabel("motor voltage [V]")
    axes[2].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].set_title(textwrap.fill(title, 80), fontsize=10)  # --set lists can be long
    if path is not None:
        fig.savefig(path, dpi=120)
    return fig

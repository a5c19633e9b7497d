"""Figures of replays: measured and predicted angle reading and encoder count.

:class:`matplotlib.figure.Figure` objects built without pyplot (the user's backend left
alone).  :func:`replay_figure` shows one replay (``pendulum-twin replay --plot``);
:func:`fit_figure` the fitted twin's replay of each recording of a fit, one row each
(``pendulum-twin fit --plot``).  Both draw with :func:`draw_replay`.
"""

from __future__ import annotations

import textwrap

from matplotlib.figure import Figure

#: The most recordings :func:`fit_figure` draws (one row each); the rest are named in its title.
MAX_FIT_ROWS = 8


def draw_replay(res, angle_ax, encoder_ax, title: str | None = None) -> None:
    """One replay (:class:`pendulum_twin.identify.replay.ReplayResult`) on two axes: the
    angle reading [rad] and the encoder [counts] against time [s], measured as dots, the
    twin as a line, the recording's pulses shaded."""
    t = res.exp.rec.t
    angle_ax.plot(t, res.theta_meas, ".", ms=2.5, color="0.3", label="measured (atan2 of the calibrated axes)")
    angle_ax.plot(t, res.theta_pred, "-", lw=1.0, color="C3", label="twin (simulated reading)")
    angle_ax.set_ylabel("angle reading [rad]")
    angle_ax.set_title(title if title is not None else f"{res.name}: angle rms {res.angle_rms:.4f} rad",
                       fontsize=10)
    angle_ax.legend(loc="best", fontsize=8)
    encoder_ax.plot(t, res.encoder_meas, ".", ms=2.5, color="0.3", label="measured")
    encoder_ax.plot(t, res.encoder_pred, "-", lw=1.0, color="C0", label="twin")
    encoder_ax.set_ylabel("cart: encoder [counts]")
    encoder_ax.legend(loc="best", fontsize=8)
    for p in res.exp.rec.pulses:
        for a in (angle_ax, encoder_ax):
            a.axvspan(p.start, p.end, color="C1", alpha=0.25, lw=0)
    for a in (angle_ax, encoder_ax):
        a.grid(alpha=0.3)


def replay_figure(res, path=None) -> Figure:
    """Two panels (angle reading [rad], encoder [counts]) against time [s]; pulses shaded.
    Saved to ``path`` when given; returned."""
    fig = Figure(figsize=(11, 6.5))
    a1, a2 = fig.subplots(2, 1, sharex=True)
    draw_replay(res, a1, a2)
    a2.set_xlabel("time [s]")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def fit_figure(results: list, path=None, title: str = "", skipped: list[str] | None = None) -> Figure:
    """The fitted twin against each recording: one row per replay in ``results`` (at most
    :data:`MAX_FIT_ROWS`), the angle reading on the left, the encoder on the right.

    results : replays (:class:`~pendulum_twin.identify.replay.ReplayResult`) under the
        fitted parameters; skipped : lines naming recordings that could not be replayed
        (shown under the title).  Saved to ``path`` (dpi 100) when given; returned.
    """
    shown = results[:MAX_FIT_ROWS]
    notes = list(skipped or [])
    if len(results) > len(shown):
        notes.append(f"{len(results) - len(shown)} more recording(s) not drawn: "
                     + ", ".join(r.name for r in results[len(shown):]))
    rows = max(1, len(shown))
    fig = Figure(figsize=(13, 2.9 * rows + 0.9 + 0.25 * len(notes)), layout="constrained")
    axes = fig.subplots(rows, 2, squeeze=False)
    for res, (a1, a2) in zip(shown, axes):
        draw_replay(res, a1, a2, title=f"{res.name}: angle rms {res.angle_rms:.4f} rad")
        a2.set_title(f"{res.name}: cart", fontsize=10)
    if not shown:
        for a in axes[0]:
            a.text(0.5, 0.5, "no recording could be replayed", ha="center", va="center", transform=a.transAxes)
    for a in axes[-1]:
        a.set_xlabel("time [s]")
    head = title or "fitted twin against the recordings"
    fig.suptitle("\n".join([textwrap.fill(head, 110)] + [textwrap.fill(n, 130) for n in notes]), fontsize=11)
    if path is not None:
        fig.savefig(path, dpi=100)
    return fig

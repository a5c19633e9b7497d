"""Figure of a replay: measured and predicted angle reading and encoder count.

A :class:`matplotlib.figure.Figure` built without pyplot (the user's backend left alone).
"""

from __future__ import annotations

from matplotlib.figure import Figure


def replay_figure(res, path=None) -> Figure:
    """Two panels (angle reading [rad], encoder [counts]) against time [s]; pulses shaded.
    Saved to ``path`` when given; returned."""
    t = res.exp.rec.t
    fig = Figure(figsize=(11, 6.5))
    a1, a2 = fig.subplots(2, 1, sharex=True)
    a1.plot(t, res.theta_meas, ".", ms=2.5, color="0.3", label="measured (atan2 of the calibrated axes)")
    a1.plot(t, res.theta_pred, "-", lw=1.0, color="C3", label="twin (simulated reading)")
    a1.set_ylabel("angle reading [rad]")
    a1.set_title(f"{res.name}: angle rms {res.angle_rms:.4f} rad")
    a1.legend(loc="upper right", fontsize=8)
    a2.plot(t, res.encoder_meas, ".", ms=2.5, color="0.3", label="measured")
    a2.plot(t, res.encoder_pred, "-", lw=1.0, color="C0", label="twin")
    a2.set_ylabel("encoder [counts]")
    a2.set_xlabel("time [s]")
    a2.legend(loc="upper right", fontsize=8)
    for p in res.exp.rec.pulses:
        for a in (a1, a2):
            a.axvspan(p.start, p.end, color="C1", alpha=0.25, lw=0)
    for a in (a1, a2):
        a.grid(alpha=0.3)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig

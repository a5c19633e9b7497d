"""The report of ``pendulum-twin validate``: DIR/report.md, DIR/report.html and the figures.

The checks hand over :class:`~.checks.Check` rows and :class:`~.checks.Plot` data; this
module draws the plots with matplotlib (imported only when a report is written, so that
``import pendulum_twin.validation`` stays light), saves them as PNG beside the report and
embeds them in the HTML.  Without ``--quick`` the report also carries the Lab-1 document's
Table 1 in numbers (rows from :func:`pendulum_twin.lab.compare.table1`).
"""

from __future__ import annotations

import base64
import html
import math
from pathlib import Path

from ..errors import OutputError
from .checks import Check, Plot


# -- figures ---------------------------------------------------------------------------
def _pyplot():
    """matplotlib.pyplot, on the Agg backend that viz.figures selects (no display needed)."""
    import matplotlib.pyplot as plt

    from ..viz import figures  # noqa: F401
    return plt


def draw(plot: Plot):
    """The matplotlib figure of one :class:`Plot` (7 x 4 in)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    if plot.theory is None:
        for label, (x, y) in plot.curves.items():
            ax.plot(x, y, "o-" if plot.markers else "-", lw=1.0, ms=4, label=label)
    else:
        (x, y), = plot.curves.values()
        ax.plot(x, y, "o" if plot.markers else "-", ms=4, label="simulated")
        ax.plot(x, plot.theory, "--", lw=1.2, label="theory")
    ax.set(xlabel=plot.xlabel, ylabel=plot.ylabel, title=plot.title)
    if plot.logx:
        ax.set_xscale("log")
    if plot.logy:
        ax.set_yscale("log")
    ax.grid(alpha=0.3)
    if plot.theory is None:
        ax.legend(fontsize=8)
    else:
        ax.legend()
    return fig


# -- tables ----------------------------------------------------------------------------
def prepare_out_dir(path) -> Path:
    """The report folder, created if missing; a clear OutputError if it cannot be."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise OutputError(f"out {out}: exists and is not a folder (the report needs a folder for "
                          "report.md, report.html and the figures)", argument="out")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"out {out}: cannot create the folder ({exc.strerror or exc})", argument="out") from None
    return out


def _fmt(v: float) -> str:
    """A table number: 8 significant digits, exponent form outside [1e-3, 1e6), '—' for nan."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "—"
    if v == 0:
        return "0"
    return f"{v:.8g}" if 1e-3 <= abs(v) < 1e6 else f"{v:.4e}"


def check_table(rows: list[Check]) -> tuple[list[str], list[list[str]]]:
    """The one table: check, theory, simulated, error, tolerance, pass (head, body)."""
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


def _cm(v: float) -> str:
    """A length [m] in cm, '—' for nan."""
    return "—" if math.isnan(v) else f"{100 * v:.4g}"


def table1_cells(rows: list[dict]) -> list[list[str]]:
    """The body of Table 1 (columns :data:`TABLE1_HEAD`) from lab.compare.table1's rows."""
    out = []
    for r in rows:
        travel = _cm(r["travel"]) + (" (through the end stops)" if r["through_stops"] else "")
        out.append([f"`{r['key']}`", str(r["press_ms"]), r["model"], f"{r['peak_speed']:.4g}", travel,
                    _cm(r["skeleton_travel"]), f"{r['swing_deg']:.4g}",
                    "—" if math.isnan(r["energy_error"]) else f"{r['energy_error']:.2e}",
                    f"{r['swing_deg@0.02']:.4g}", _cm(r["travel@0.02"]), f"{r['swing_deg@0.05']:.4g}",
                    _cm(r["travel@0.05"])])
    return out


def _md_table(head, body) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(c.replace("|", "\\|") for c in row) + " |" for row in body]
    return "\n".join(lines)


def _html_table(head, body) -> str:
    """The table in HTML, the markdown marks (** and `) dropped, FAIL cells highlighted."""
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


# -- the report ------------------------------------------------------------------------
_STYLE = ("body{font-family:sans-serif;max-width:1200px;margin:auto}table{border-collapse:collapse;"
          "font-size:13px}td,th{border:1px solid #bbb;padding:3px 6px}td.fail{background:#f8d0d0;"
          "font-weight:bold}img{max-width:100%}")


def write_report(out_dir, rows: list[Check], figures: dict[str, Plot], table1_rows: list[dict] | None = None,
                 key_figures: dict[str, list[str]] | None = None, title_note: str = "") -> tuple[Path, Path]:
    """Write out_dir/report.md and out_dir/report.html; returns the two paths.

    ``figures`` (file name -> :class:`Plot`, from run_checks) are drawn and saved as PNG
    beside the report and embedded in the HTML; ``key_figures`` (key -> PNG paths already
    in out_dir) follow Table 1.
    """
    out = prepare_out_dir(out_dir)
    if figures:
        plt = _pyplot()
        for name, plot in figures.items():
            fig = draw(plot)
            fig.savefig(out / name, dpi=100)
            plt.close(fig)
    title = f"pendulum-twin validate: {sum(r.passed for r in rows)} of {len(rows)} checks pass"
    head, body = check_table(rows)
    notes = [(n, r.note) for n, r in enumerate(rows, 1) if r.note]  # numbered as the table's rows
    table1 = (TABLE1_HEAD, table1_cells(table1_rows)) if table1_rows else None
    key_pngs = {key: [Path(p).name for p in paths] for key, paths in (key_figures or {}).items()}

    md = [f"# {title}", "", title_note, "",
          "Every number under *theory* is derived by hand from the equations of MODEL.md "
          "(docs/validation.md has the derivations); *simulated* is measured on a run of the "
          "compiled core.  *error* is relative unless a unit is given.", "",
          _md_table(head, body), "", "## Notes", ""]
    md += [f"{n}. {note}" for n, note in notes]
    md += ["", "## Figures", ""]
    md += [f"![{name}]({name})" for name in figures]
    if table1:
        md += ["", "## Lab-1 Table 1, with numbers", "", TABLE1_TEXT, "", _md_table(*table1), ""]
        for key, names in key_pngs.items():
            md += [f"### key `{key}`", ""] + [f"![{name}]({name})" for name in names] + [""]
    md_path = out / "report.md"
    md_path.write_text("\n".join(md) + "\n")

    def img(name: str) -> str:
        data = base64.b64encode((out / name).read_bytes()).decode()
        return (f'<figure><img src="data:image/png;base64,{data}" alt="{html.escape(name)}">'
                f'<figcaption>{html.escape(name)}</figcaption></figure>')

    parts = [f"<h1>{title}</h1>", f"<p>{html.escape(title_note)}</p>", _html_table(head, body), "<h2>Notes</h2><ol>"]
    parts += [f"<li value='{n}'>{html.escape(note)}</li>" for n, note in notes]
    parts += ["</ol><h2>Figures</h2>"] + [img(name) for name in figures]
    if table1:
        parts += ["<h2>Lab-1 Table 1, with numbers</h2>", f"<p>{html.escape(TABLE1_TEXT)}</p>", _html_table(*table1)]
        for key, names in key_pngs.items():
            parts += [f"<h3>key {html.escape(key)}</h3>"] + [img(name) for name in names]
    html_path = out / "report.html"
    html_path.write_text(f"<!doctype html><html><head><meta charset='utf-8'><title>pendulum-twin validate"
                         f"</title><style>{_STYLE}</style></head><body>{''.join(parts)}</body></html>\n")
    return md_path, html_path

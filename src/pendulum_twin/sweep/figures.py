"""A sweep's table as a map: the success rate against two varied parameters."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ParameterError
from ..physics.param_checks import suggest

#: A column with more distinct values than this is binned (random draws); fewer: one cell each (a grid).
MAX_LEVELS = 30
#: Bins of a binned axis (equal counts).
BINS = 12


def _edges(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(cell index of each value (n,), cell edges (m + 1,))."""
    levels = np.unique(v)
    if levels.size <= MAX_LEVELS:
        mids = (levels[1:] + levels[:-1]) / 2 if levels.size > 1 else np.array([])
        lo = levels[0] - (mids[0] - levels[0] if mids.size else 0.5 * abs(levels[0]) or 0.5)
        hi = levels[-1] + (levels[-1] - mids[-1] if mids.size else 0.5 * abs(levels[-1]) or 0.5)
        return np.searchsorted(levels, v), np.concatenate([[lo], mids, [hi]])
    edges = np.unique(np.quantile(v, np.linspace(0, 1, BINS + 1)))
    return np.clip(np.searchsorted(edges, v, side="right") - 1, 0, edges.size - 2), edges


def success_map(df, x: str, y: str, path: str | Path, metric: str = "success", title: str | None = None) -> Path:
    """Write the mean of ``metric`` (default the success rate) in cells of ``x`` and ``y``
    (two columns of the table: grid values one cell each, random draws in 12 equal-count
    bins) as a colour map to ``path`` (PNG); returns the path."""
    for name in (x, y, metric):
        if name not in df.columns:
            raise ParameterError(f"map: '{name}' is not a column of the table{suggest(name, list(df.columns))}; "
                                 f"the columns are {', '.join(df.columns)}", argument="map")
    from matplotlib.figure import Figure  # no pyplot: the user's backend is left alone

    vx, vy = df[x].to_numpy(float), df[y].to_numpy(float)
    ix, ex = _edges(vx)
    iy, ey = _edges(vy)
    val = df[metric].to_numpy(float)
    total = np.zeros((ey.size - 1, ex.size - 1))
    count = np.zeros_like(total)
    np.add.at(total, (iy, ix), val)
    np.add.at(count, (iy, ix), 1.0)
    with np.errstate(invalid="ignore"):
        rate = total / count
    fig = Figure(figsize=(6.4, 4.8), layout="constrained")
    ax = fig.add_subplot()
    mesh = ax.pcolormesh(ex, ey, rate, cmap="viridis", vmin=0.0, vmax=1.0 if metric == "success" else None)
    fig.colorbar(mesh, ax=ax, label="success rate" if metric == "success" else f"mean {metric}")
    from .spec import _RANGES
    unit = lambda n: f" [{_RANGES[n][3]}]" if n in _RANGES else ""  # noqa: E731
    ax.set_xlabel(x + unit(x))
    ax.set_ylabel(y + unit(y))
    lo, hi = int(count.min()), int(count.max())
    ax.set_title(title or f"{metric} of {len(df)} runs, {lo if lo == hi else f'{lo}-{hi}'} per cell")
    path = Path(path)
    fig.savefig(path, dpi=110)
    return path

"""The play window's strip charts: the angle and the cart over the last ``STRIP_SECONDS``.

:class:`Strip` is the ring buffer of (t, theta, x) samples; :class:`ChartsMixin` draws
the two charts of :class:`~.viewer.Viewer` (its ``surface``, ``layout``, ``twin``,
``strip``, ``_ghost_strip``, ``_text`` and ``_panel``), the recording shown beside the
twin as a second line.
"""

from __future__ import annotations

import math

import numpy as np

from ..physics.conventions import wrap_angle
from .scene import GHOST
from .screen import BORDER, MUTED, TEXT, THETA_LINE, X_LINE

STRIP_SECONDS = 10.0  # strip charts show the last 10 s
STRIP_RATE = 200.0   # [samples/s] kept for the strip charts


class Strip:
    """Ring buffer of (t, theta, x) samples for the strip charts."""

    def __init__(self, capacity: int) -> None:
        self.data = np.empty((2 * capacity, 3))
        self.capacity = capacity
        self.n = 0

    def clear(self) -> None:
        self.n = 0

    def extend(self, rows: np.ndarray) -> None:
        rows = rows[-self.capacity:]
        if self.n + len(rows) > len(self.data):
            keep = self.capacity - len(rows)
            self.data[:keep] = self.data[self.n - keep:self.n]
            self.n = keep
        self.data[self.n:self.n + len(rows)] = rows
        self.n += len(rows)

    def since(self, t0: float) -> np.ndarray:
        d = self.data[:self.n]
        return d[np.searchsorted(d[:, 0], t0):]


class ChartsMixin:
    """The strip charts of :class:`~.viewer.Viewer` (theta above, x below)."""

    def _chart_specs(self):
        xmax = self.twin.params.track.half_length
        return (
            (self.layout.chart_theta, (-180.0, 180.0), (-180, -90, 0, 90, 180),
             "theta [deg] (0 hanging, +-180 upright)"),
            (self.layout.chart_x, (-100 * xmax, 100 * xmax), (-100 * xmax, -50 * xmax, 0, 50 * xmax, 100 * xmax),
             "x [cm] (end stops at the limits)"),
        )

    def draw_charts(self, static: bool = False) -> None:
        (rect_th, range_th, ticks_th, title_th), (rect_x, range_x, ticks_x, title_x) = self._chart_specs()
        if static:
            for rect, yrange, yticks, title in self._chart_specs():
                self._chart_frame(rect, yrange, yticks, title)
            return
        t_now = self.twin.t
        t0 = t_now - STRIP_SECONDS if t_now > STRIP_SECONDS else 0.0
        data = self.strip.since(t0)
        ghost = None
        if self._ghost_strip is not None:
            g = self._ghost_strip.since(t0)
            g = g[:np.searchsorted(g[:, 0], t_now, side="right")]
            ghost = (g[:, 0], g[:, 2], g[:, 1])  # t, x, theta
        self._chart(rect_th, range_th, t0, data[:, 0], np.degrees(wrap_angle(data[:, 1])), THETA_LINE,
                    None if ghost is None else (ghost[0], np.degrees(wrap_angle(ghost[2]))), wraps=True)
        self._chart(rect_x, range_x, t0, data[:, 0], 100 * data[:, 2], X_LINE,
                    None if ghost is None else (ghost[0], 100 * ghost[1]))

    @staticmethod
    def _plot_area(rect):
        x, yy, w, h = rect
        return x + 64, x + w - 24, yy + 28, yy + h - 26  # left, right, top, bottom

    def _chart_frame(self, rect, yrange, yticks, title) -> None:
        pg = self.pg
        self._panel(rect)
        left, right, top, bottom = self._plot_area(rect)
        lo, hi = yrange
        for tick in yticks:
            ty = bottom - (tick - lo) / (hi - lo) * (bottom - top)
            pg.draw.line(self.surface, (228, 228, 224), (left, ty), (right, ty), 1)
            self._text(f"{tick:g}", (left - 6, ty), MUTED, self.font_small, "midright")
        pg.draw.rect(self.surface, BORDER, (left, top, right - left, bottom - top), 1)
        self._text(title, (left, rect[1] + 10), TEXT, self.font_small)
        self._text("t [s]", (right, rect[1] + 10), MUTED, self.font_small, "topright")

    def _chart(self, rect, yrange, t0, t, y, colour, ghost=None, wraps=False) -> None:
        pg = self.pg
        left, right, top, bottom = self._plot_area(rect)
        lo, hi = yrange

        def px(tv):
            return left + (np.asarray(tv) - t0) / STRIP_SECONDS * (right - left)

        def py(v):
            return bottom - (np.clip(v, lo, hi) - lo) / (hi - lo) * (bottom - top)

        # whole seconds scroll with the time axis
        for sec in range(math.ceil(t0 - 1e-9), math.floor(t0 + STRIP_SECONDS + 1e-9) + 1):
            tx = float(px(sec))
            pg.draw.line(self.surface, (232, 232, 228), (tx, top + 1), (tx, bottom - 1), 1)
            self._text(f"{sec:d}", (tx, bottom + 4), MUTED, self.font_small, "midtop")
        if ghost is not None and len(ghost[0]) > 1:
            self._polyline(px(ghost[0]), py(ghost[1]), GHOST, wraps, bottom - top)
        if len(t) > 1:
            self._polyline(px(t), py(y), colour, wraps, bottom - top)

    def _polyline(self, xs, ys, colour, wraps, jump) -> None:
        # a wrapped angle jumps by 360 deg: break the line there instead of drawing across
        pts = np.column_stack([xs, ys])
        # no more than about one point per pixel column (a 1 ms recording has 10 000 in 10 s)
        stride = max(1, int(math.ceil(len(pts) / max(1.0, float(pts[-1, 0] - pts[0, 0])))))
        if stride > 1:
            pts = np.vstack([pts[:-1:stride], pts[-1:]])
        cuts = np.flatnonzero(np.abs(np.diff(pts[:, 1])) > 0.5 * jump) + 1 if wraps else []
        for seg in np.split(pts, cuts):
            if len(seg) > 1:
                self.pg.draw.lines(self.surface, colour, False, seg.tolist(), 2)

"""The play window's content around one :class:`~pendulum_twin.sim.live.LiveTwin` (``pendulum-twin play``).

:class:`Viewer` holds the window's state (the twin, the strip data, pause, the recorder,
the autopilot) and draws a frame: the static parts once into a background, then the
scene, the panels and the charts.  Its jobs live in their own modules, as mixins:
the keys (:mod:`.play_keys`), recordings and screenshots (:mod:`.play_recording`), the
info and key panels (:mod:`.play_panels`), the strip charts (:mod:`.play_charts`); the
frame loop is :func:`~.play_loop.run_play`.

The rig (track, end stops, cart, rod, the ghost) is painted by :mod:`.scene` through
:class:`~.screen.WorldToScreen` (a :class:`~.scene.Scene` built from the parameters:
track half-length, pendulum length and inertia); the physics never sees a pixel.  pygame
is imported lazily through :func:`pendulum_twin.errors.require` so the rest of the
package works without it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..data.tracks import ReplayTrack
from ..errors import require
from ..physics.layout import S_TH, S_X
from ..sim.live import CsvRecorder, LiveTwin
from .play_charts import STRIP_RATE, STRIP_SECONDS, ChartsMixin, Strip
from .play_keys import KeysMixin
from .play_panels import INFO_HEIGHT, PanelsMixin
from .play_recording import RecordingMixin
from .scene import CART_HEIGHT, GHOST, RAIL, Style
from .screen import BG, BORDER, DRIVING, MUTED, PANEL, REC, TEXT, WorldToScreen

# ---- drawing constants (sizes on screen; none enters the physics; the rig's own: .scene) ----
WINDOW_SIZE = (1280, 800)


@dataclass
class Layout:
    """Screen rectangles (x, y, w, h) for a window size."""

    size: tuple[int, int] = WINDOW_SIZE

    def __post_init__(self) -> None:
        w, h = self.size
        side = max(320, int(0.3 * w))
        charts = max(220, int(0.34 * h))
        self.scene = (0, 0, w - side, h - charts)
        self.info = (w - side, 0, side, min(INFO_HEIGHT, int(0.6 * (h - charts))))
        self.keys = (w - side, self.info[3], side, h - charts - self.info[3])
        half = charts // 2
        self.chart_theta = (0, h - charts, w, half)
        self.chart_x = (0, h - charts + half, w, charts - half)


@dataclass
class FrameStats:
    frames: int = 0
    steps: int = 0
    physics_s: float = 0.0
    draw_s: float = 0.0
    record_s: float = 0.0
    capped: int = 0  # frames that could not catch up with the wall clock
    last_fps: float = 0.0


class Viewer(KeysMixin, RecordingMixin, PanelsMixin, ChartsMixin):
    """The window's content and its key handling around one :class:`LiveTwin`.

    Parameters
    ----------
    twin : the live rig.
    surface : the pygame Surface to draw on (the display, or any Surface).
    ghost : a recording to show beside the twin, or None.
    record_path : file for recordings (``--record``); the recording key writes here,
        then to FILE-2.csv, FILE-3.csv ...; None: ``play-YYYYmmdd-HHMMSS.csv``.
    """

    def __init__(self, twin: LiveTwin, surface, ghost: ReplayTrack | None = None,
                 record_path: str | Path | None = None) -> None:
        self.pg = require("pygame", "viewer")
        pg = self.pg
        if not pg.font.get_init():
            pg.font.init()
        self.twin = twin
        self.surface = surface
        self.ghost = ghost
        self._ghost_strip = None
        if ghost is not None:
            # the charts need no more than STRIP_RATE samples per second of the recording
            rel = ghost.t - ghost.t[0]
            step = float(np.median(np.diff(rel))) if len(rel) > 1 else 1.0
            k = max(1, int(1.0 / (STRIP_RATE * step)))
            idx = np.unique(np.append(np.arange(0, len(rel), k), len(rel) - 1))
            self._ghost_strip = Strip(len(idx))
            self._ghost_strip.extend(np.column_stack([rel[idx], ghost.theta[idx], ghost.x[idx]]))
        self.layout = Layout(surface.get_size())
        self.world = WorldToScreen(twin.params, self.layout.scene)
        self.style = Style.to_scale(self.world)
        self.font = pg.font.Font(None, 22)
        self.font_big = pg.font.Font(None, 28)
        self.font_small = pg.font.Font(None, 18)
        self._text_cache: dict = {}
        self._background = None  # the static part of the frame, drawn once
        self._boxes = None
        self.strip = Strip(int(STRIP_SECONDS * STRIP_RATE * 1.2) + 16)
        self._stride = max(1, int(round(1.0 / (STRIP_RATE * twin.dt))))
        self.paused = False
        self.quit = False
        self.stats = FrameStats()
        self.wall_start = time.perf_counter()
        self.record_path = Path(record_path) if record_path else None
        self._record_count = 0
        self.recorder: CsvRecorder | None = None
        self.written: list[Path] = []
        self.restarts = 0
        self.autopilot = None  # the key g hands the rig to a controller (control/autopilot.py)
        self._push_strip(np.array([twin.t]), twin.state.reshape(1, -1))

    # -- time -----------------------------------------------------------------------------
    def advance(self, n_steps: int) -> None:
        """Advance the rig n_steps (compiled calls; with the autopilot, in blocks that end
        at its samples), record and keep the strip data."""
        t0 = time.perf_counter()
        blocks = self.autopilot.advance(n_steps) if self.autopilot is not None else [self.twin.advance(n_steps)]
        t1 = time.perf_counter()
        k0 = self.twin.step_index - sum(len(b) for b in blocks)
        for block in blocks:
            if self.recorder is not None:
                self.recorder.write_block(block)
            j = np.arange(1, len(block) + 1)
            keep = j[(k0 + j) % self._stride == 0]
            if len(keep):
                self._push_strip(block.t[keep], block.states[keep])
            k0 += len(block)
            self.stats.steps += len(block)
        t2 = time.perf_counter()
        self.stats.physics_s += t1 - t0
        self.stats.record_s += t2 - t1

    def _push_strip(self, t: np.ndarray, states: np.ndarray) -> None:
        self.strip.extend(np.column_stack([t, states[:, S_TH], states[:, S_X]]))

    # -- drawing --------------------------------------------------------------------------
    def _text(self, text: str, pos, colour=TEXT, font=None, anchor="topleft", cache=True) -> None:
        font = font or self.font
        key = (text, colour, id(font))
        img = self._text_cache.get(key) if cache else font.render(text, True, colour)
        if img is None:
            # labels repeat every frame: render each once (halves the drawing time)
            if len(self._text_cache) > 2000:
                self._text_cache.clear()
            img = self._text_cache[key] = font.render(text, True, colour)
        rect = img.get_rect(**{anchor: pos})
        self.surface.blit(img, rect)

    def _panel(self, rect) -> None:
        pg = self.pg
        x, y, w, h = rect
        pg.draw.rect(self.surface, PANEL, (x + 6, y + 6, w - 12, h - 12), border_radius=6)
        pg.draw.rect(self.surface, BORDER, (x + 6, y + 6, w - 12, h - 12), 1, border_radius=6)

    def draw(self) -> None:
        """Draw the whole frame on the surface (does not flip the display).

        What never changes (panels, labels, the track, the key boxes, chart frames) is
        drawn once into a background surface; a frame blits it and draws the rest."""
        t0 = time.perf_counter()
        if self._background is None:
            target = self.surface
            self._background = self.pg.Surface(target.get_size())
            self.surface = self._background
            try:
                self.surface.fill(BG)
                self.draw_scene(static=True)
                self.draw_info(static=True)
                self.draw_keys(static=True)
                self.draw_charts(static=True)
            finally:
                self.surface = target
        self.surface.blit(self._background, (0, 0))
        self.draw_scene()
        self.draw_info()
        self.draw_keys()
        self.draw_charts()
        self.stats.draw_s += time.perf_counter() - t0

    def draw_rig(self, surface, x: float, theta: float, colours: dict, outline: bool = False) -> None:
        """Cart and pendulum at (x, theta) to scale, on ``surface`` (``colours``: "cart", "rod";
        ``outline``: the ghost's look, no markers)."""
        style = self.style.as_ghost(colours["cart"], colours["rod"]) if outline else \
            replace(self.style, cart=colours["cart"], rod=colours["rod"])
        self.world.draw_rig(surface, x, theta, style)

    def draw_scene(self, static: bool = False) -> None:
        pg, w, surf = self.pg, self.world, self.surface
        x0, y0, sw, sh = self.layout.scene
        if static:
            # track: rail and end stops at +/- (x_max + half the drawn cart), centimetre ticks
            w.draw_track(surf, self.style)
            right = w.point(w.stop_x, 0.0)
            above = w.length(CART_HEIGHT) // 2
            xmax_cm = int(self.twin.params.track.half_length * 100)
            for cm in range(-xmax_cm, xmax_cm + 1, 10):
                px, py = w.point(cm / 100.0, 0.0)
                big = cm % 50 == 0
                pg.draw.line(surf, RAIL, (px, py - above - (9 if big else 5)), (px, py - above - 2), 1)
                if big:
                    self._text(f"{cm}", (px, py - above - 10), MUTED, self.font_small, "midbottom")
            self._text("cm", (right[0] + 8, right[1] - above - 10), MUTED, self.font_small, "bottomleft")
            return
        # the ghost first, so the live twin stays on top; an outline in light colours
        # (an alpha overlay would cost more than the rest of the scene)
        s = self.twin.state
        w.draw(surf, float(s[S_X]), float(s[S_TH]), self.style, track=False,
               ghost=None if self.ghost is None else self.ghost.at(self.twin.t))
        elapsed = time.perf_counter() - self.wall_start
        line = (f"sim {self.twin.t:8.3f} s    wall {elapsed:8.3f} s    "
                f"{self.stats.last_fps:5.1f} fps    {self._steps_per_frame():.1f} steps/frame "
                f"(dt {self.twin.dt * 1e3:g} ms)")
        self._text(line, (x0 + 14, y0 + 12), TEXT, self.font, cache=False)
        flags = []
        if self.paused:
            flags.append(("PAUSED (p)", DRIVING))
        if self.recorder is not None:
            flags.append((f"REC {self.recorder.path.name} ({self.recorder.rows} rows)", REC))
        if self.ghost is not None:
            end = " (ended)" if self.twin.t > self.ghost.duration else ""
            flags.append((f"ghost: {self.ghost.name} ({self.ghost.kind}){end}", GHOST))
        fy = y0 + 36
        for text, colour in flags:
            self._text(text, (x0 + 14, fy), colour, self.font, cache=False)
            fy += 22

    def _steps_per_frame(self) -> float:
        return self.stats.steps / self.stats.frames if self.stats.frames else 0.0

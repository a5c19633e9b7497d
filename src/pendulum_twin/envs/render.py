"""Drawing the rig for the environments: pygame surfaces, offscreen or in a window.

pygame is imported lazily (the ``viewer`` extra); ``rgb_array`` rendering only draws on
``pygame.Surface`` objects and works without a display (``SDL_VIDEODRIVER=dummy``).
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..errors import require
from ..physics.layout import S_TH, S_X
from ..viz.scene import Scene, Style

WIDTH, HEIGHT = 600, 300

#: The environments' look (the scene is painted by :mod:`pendulum_twin.viz.scene`).
STYLE = Style(background=(250, 250, 248), rail=(60, 60, 60), rail_width=2, stop=(170, 40, 40),
              stop_shape="post", stop_size=14, cart=(40, 90, 170), cart_size=(48, 24), cart_radius=4,
              rod=(200, 120, 30), rod_width=5, pivot=(30, 30, 30), pivot_radius=5)


def _pygame():
    return require("pygame", "viewer")


def _scene(surface, half_length: float, length: float) -> Scene:
    """The :class:`~pendulum_twin.viz.scene.Scene` of a frame: the track (+/- half_length
    [m], the end stops 12 px beyond it) and the rod (drawn 2 l long, the Lab-1 rod pivoted
    at its end) fitted into the whole surface."""
    w, h = surface.get_size()
    scale = min(0.9 * w / (2 * half_length + 0.2), 0.42 * h / (2.0 * length))
    return Scene(half_length, length, (0, 0, w, h), scale=scale, stop_x=half_length + 12 / scale)


def draw(surface, state, half_length: float, length: float, caption: str = "") -> None:
    """Draw the track, the cart and the rod of ``state`` (x, x_dot, theta, ...) on surface.

    The scale fits the track (+/- half_length [m]) and the rod (drawn 2 l long, the Lab-1
    rod pivoted at its end) into the surface.
    """
    _scene(surface, half_length, length).draw(surface, float(state[S_X]), float(state[S_TH]), STYLE)
    pg = _pygame()
    if caption and pg.font.get_init():
        font = _font(pg)
        surface.blit(font.render(caption, True, (20, 20, 20)), (8, 6))


_FONT = None


def _font(pg):
    global _FONT
    if _FONT is None:
        _FONT = pg.font.Font(None, 18)  # pygame's bundled default font: no system lookup
    return _FONT


def to_array(surface) -> np.ndarray:
    """(H, W, 3) uint8 copy of a surface."""
    pg = _pygame()
    return np.ascontiguousarray(np.transpose(pg.surfarray.array3d(surface), (1, 0, 2)))


class Renderer:
    """Frames of one or more rigs: offscreen ("rgb_array") or in a window ("human").

    In human mode the window is paced to real time: a frame is shown no earlier than the
    simulated time it belongs to (``show(..., sim_time)``), like the rig would move.
    """

    def __init__(self, mode: str, half_length: float, length: float, n: int = 1, title: str = "pendulum-twin"):
        self.mode, self.half_length, self.length, self.n = mode, half_length, length, n
        self.title = title
        self.cols = min(n, 4)
        self.rows = math.ceil(n / self.cols)
        self.window = None
        self.surfaces = None
        self._wall0 = None
        self._sim0 = 0.0

    def _ensure(self):
        if self.surfaces is not None:
            return
        pg = _pygame()
        try:
            pg.font.init()  # captions only; frames are drawn without it if it fails
        except Exception:  # pragma: no cover - pygame builds without SDL_ttf
            pass
        if self.mode == "human":
            pg.display.init()
            self.window = pg.display.set_mode((WIDTH * self.cols, HEIGHT * self.rows))
            pg.display.set_caption(self.title)
        self.surfaces = [pg.Surface((WIDTH, HEIGHT)) for _ in range(self.n)]

    def frames(self, states, captions=None) -> list[np.ndarray]:
        """Draw every state; return the (H, W, 3) uint8 images."""
        self._ensure()
        for k, surf in enumerate(self.surfaces):
            draw(surf, states[k], self.half_length, self.length, captions[k] if captions else "")
        return [to_array(s) for s in self.surfaces] if self.mode == "rgb_array" else []

    def show(self, states, sim_time: float, captions=None, reset: bool = False) -> None:
        """Human mode: draw into the window and wait until real time catches up."""
        pg = _pygame()
        self._ensure()
        for k, surf in enumerate(self.surfaces):
            draw(surf, states[k], self.half_length, self.length, captions[k] if captions else "")
            self.window.blit(surf, ((k % self.cols) * WIDTH, (k // self.cols) * HEIGHT))
        pg.event.pump()
        pg.display.flip()
        now = time.perf_counter()
        if reset or self._wall0 is None or sim_time < self._sim0:
            self._wall0, self._sim0 = now, sim_time
        wait = (sim_time - self._sim0) - (now - self._wall0)
        if wait > 0:
            time.sleep(min(wait, 1.0))

    def close(self) -> None:
        if self.window is not None:
            pg = _pygame()
            pg.display.quit()
            self.window = None
        self.surfaces = None


class RenderMixin:
    """``render()`` and the window's closing, shared by the single and the vector
    environments.  The class supplies ``render_mode``, ``_show()`` (draw into the window)
    and ``_frames()`` (the rgb_array result: one frame, or a tuple of them)."""

    _renderer: Renderer | None = None

    def render(self):
        if self.render_mode is None:
            from gymnasium import logger
            logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        if self.render_mode == "human":
            self._show()
            return None
        return self._frames()

    def _close_renderer(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

"""The shadow-mode window of ``pendulum-twin live``: the rig as measured beside the twin.

The scene (painted by :mod:`.scene`) draws the rig as its sensors show it (cart at the
encoder's position, rod at the accelerometer's ``atan2`` angle, an orange outline: the
ghost of the play window) and the twin solid on top, to the scale of
:class:`~pendulum_twin.viz.screen.WorldToScreen`; below, strip charts of the cart
position and the angle, rig and twin, over the last 10 s; beside, the divergence and the link's counters.  The rig's keys
(``a s d f`` / ``; l k j``) are returned to ``live``, which sends them to the rig and
to the twin; Esc or closing the window ends the session.

It implements the ``ShadowDisplay`` protocol of :mod:`.live_display`
(``update(status) -> keys``, ``close()``, ``closed``).  Under ``SDL_VIDEODRIVER=dummy``
it draws the same frames without a window (the tests use that and ``screenshot``).
"""

from __future__ import annotations

import math
import os
import time
from collections import deque
from pathlib import Path

from ..device.commands import KEY_PULSES
from ..errors import require
from ..physics import sensors
from ..physics.params import Params
from .scene import GHOST, Style
from .screen import BG, BORDER, MUTED, PANEL, TEXT, THETA_LINE, X_LINE, WorldToScreen

#: Seconds of history in the strip charts.
STRIP_SECONDS = 10.0
#: Window size [px].
SHADOW_WINDOW_SIZE = (1100, 720)


class ShadowWindow:
    """A pygame window showing a live session's latest rig/twin comparison.

    Parameters
    ----------
    params : Params
        The twin's parameters (the drawing scale and the rod's extent).
    fps : float
        Most frames per second drawn (``update`` may be called more often).
    size : (int, int)
        Window size [px].
    title : str
        Window caption.
    """

    def __init__(self, params: Params, fps: float = 30.0, size=SHADOW_WINDOW_SIZE,
                 title: str = "pendulum-twin live: rig (outline) and twin"):
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        self.pg = pg = require("pygame", "viewer")
        pg.display.init()
        pg.font.init()
        self.screen = pg.display.set_mode(size)
        pg.display.set_caption(title)
        self.params = params
        self._sa = sensors.sensor_array(params)
        w, h = size
        self.scene_rect = (0, 0, int(w * 0.7), int(h * 0.62))
        self.info_rect = (self.scene_rect[2], 0, w - self.scene_rect[2], self.scene_rect[3])
        chart_h = (h - self.scene_rect[3]) // 2
        self.chart_x = (0, self.scene_rect[3], w, chart_h)
        self.chart_th = (0, self.scene_rect[3] + chart_h, w, h - self.scene_rect[3] - chart_h)
        self.world = WorldToScreen(params, self.scene_rect)
        self.style = Style.to_scale(self.world)
        # the rig's outline is drawn a little larger, so it stays visible around a twin
        # that sits exactly on it
        self.rig_style = self.style.as_ghost(grow=8)
        self.font = pg.font.Font(None, 22)
        self.font_small = pg.font.Font(None, 18)
        self.min_frame = 1.0 / fps
        self._last_frame = -math.inf
        self.history: deque = deque()  # (t, x_rig, x_twin, angle_rig, theta_twin wrapped, twin atan2): one convention
        self.closed = False
        self.frames = 0

    # -- the ShadowDisplay protocol ---------------------------------------------------
    def update(self, status) -> list[str]:
        """Draw the latest state (at most ``fps`` times a second); the rig keys pressed."""
        keys = self._events()
        c = status.last
        if c is not None and (not self.history or c.t > self.history[-1][0]):
            # the twin's angle as the accelerometer would show it (atan2 of its predicted
            # counts): the like-for-like trace to the rig's atan2 during a swing
            seen = sensors.reading_angle(float(c.ax_twin), float(c.az_twin), self._sa)
            self.history.append((c.t, c.x_rig, c.x_twin, c.angle_rig, c.theta_twin_wrapped, seen))
            while self.history and self.history[0][0] < c.t - STRIP_SECONDS:
                self.history.popleft()
        now = time.monotonic()
        if now - self._last_frame >= self.min_frame:
            self._last_frame = now
            self.draw(status)
            self.pg.display.flip()
            self.frames += 1
        return keys

    def close(self) -> None:
        self.pg.display.quit()

    def screenshot(self, path: str | Path, status) -> Path:
        """Draw the frame for ``status`` and save it as a PNG."""
        self.draw(status)
        self.pg.image.save(self.screen, str(path))
        return Path(path)

    # -- input ------------------------------------------------------------------------------
    def _events(self) -> list[str]:
        pg = self.pg
        keys = []
        for ev in pg.event.get():
            if ev.type == pg.QUIT or (ev.type == pg.KEYDOWN and ev.key == pg.K_ESCAPE):
                self.closed = True
            elif ev.type == pg.KEYDOWN and getattr(ev, "unicode", "") in KEY_PULSES:
                keys.append(ev.unicode)
        return keys

    # -- drawing -----------------------------------------------------------------------------
    def _text(self, text, pos, colour=TEXT, font=None, anchor="topleft") -> None:
        img = (font or self.font).render(text, True, colour)
        self.screen.blit(img, img.get_rect(**{anchor: pos}))

    def draw(self, status) -> None:
        surf = self.screen
        surf.fill(BG)
        c = status.last
        if c is None:
            self.world.draw_track(surf, self.style)
        else:  # the rig (measured) as the outline, the twin solid on top
            self.world.draw(surf, c.x_twin, c.theta_twin, self.style, ghost=(c.x_rig, c.angle_rig),
                            ghost_style=self.rig_style)
        x0, y0 = self.scene_rect[:2]
        self._text(f"t {status.t:7.2f} s   rows {status.samples}   rig: orange outline, twin: solid",
                   (x0 + 12, y0 + 10))
        self._info(status)
        self._chart(self.chart_x, 1, 2, 100.0, "cart x [cm]: rig (orange), twin")
        self._chart(self.chart_th, 3, 4, 180.0 / math.pi,
                    "angle [deg]: rig's atan2 (orange), twin (blue), twin's atan2 as the sensor would read it (grey)",
                    i_seen=5)

    def _info(self, status) -> None:
        pg, surf = self.pg, self.screen
        x, y, w, h = self.info_rect
        pg.draw.rect(surf, PANEL, (x + 6, y + 6, w - 12, h - 12), border_radius=6)
        pg.draw.rect(surf, BORDER, (x + 6, y + 6, w - 12, h - 12), 1, border_radius=6)
        rows = []
        c = status.last
        if c is not None:
            rows += [f"cart rig  {c.x_rig * 100:+7.2f} cm", f"cart twin {c.x_twin * 100:+7.2f} cm",
                     f"  rig - twin {c.dx * 100:+6.2f} cm",
                     f"angle rig  {math.degrees(c.angle_rig):+7.2f} deg",
                     f"angle twin {math.degrees(c.theta_twin_wrapped):+7.2f} deg",
                     f"  rig - twin {math.degrees(c.dangle):+6.2f} deg" + (" (rest)" if c.twin_at_rest else "")]
        rows += ["", f"commands sent {status.commands_sent}", f"I2C glitches {status.glitches}",
                 f"garbled lines {sum(status.garbled.values())}", f"board resets {status.resets}",
                 "", "keys: a s d f  left", "      ; l k j  right", "Esc: quit"]
        for i, text in enumerate(rows):
            self._text(text, (x + 18, y + 18 + 22 * i), TEXT if i < 6 else MUTED)

    def _chart(self, rect, i_rig: int, i_twin: int, scale: float, title: str, i_seen=None) -> None:
        pg, surf = self.pg, self.screen
        x, y, w, h = rect
        pg.draw.rect(surf, PANEL, (x + 6, y + 4, w - 12, h - 8), border_radius=6)
        pg.draw.rect(surf, BORDER, (x + 6, y + 4, w - 12, h - 8), 1, border_radius=6)
        self._text(title, (x + 16, y + 8), MUTED, self.font_small)
        if len(self.history) < 2:
            return
        t_end = self.history[-1][0]
        cols = (i_rig, i_twin) if i_seen is None else (i_rig, i_twin, i_seen)
        vals = [row[i] * scale for row in self.history for i in cols]
        lo, hi = min(vals), max(vals)
        if hi - lo < 1e-9:
            lo, hi = lo - 1.0, hi + 1.0
        left, right, top, bottom = x + 16, x + w - 16, y + 24, y + h - 10

        def pts(i):
            return [(left + (right - left) * (1 - (t_end - row[0]) / STRIP_SECONDS),
                     bottom - (bottom - top) * (row[i] * scale - lo) / (hi - lo)) for row in self.history]

        if i_seen is not None:
            pg.draw.lines(surf, MUTED, False, pts(i_seen), 1)
        pg.draw.lines(surf, GHOST, False, pts(i_rig), 2)
        pg.draw.lines(surf, THETA_LINE if i_twin == 4 else X_LINE, False, pts(i_twin), 2)
        self._text(f"{hi:+.1f}", (right, top), MUTED, self.font_small, "topright")
        self._text(f"{lo:+.1f}", (right, bottom), MUTED, self.font_small, "bottomright")

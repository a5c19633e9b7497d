"""The play window's panels: the rig's numbers (the info panel) and the keys as the rig has them.

:class:`PanelsMixin` draws them for :class:`~.viewer.Viewer` (its ``surface``,
``layout``, ``twin``, ``autopilot``, ``wall_start``, ``_boxes``, ``_text``, ``_panel``
and the fonts): what never changes once into the background, the values and the
highlighted boxes every frame.
"""

from __future__ import annotations

import math
import time

from ..device.commands import ACTION_PULSES, KEY_PULSES
from ..physics.conventions import wrap_angle
from .screen import BORDER, DRIVING, HIGHLIGHT, MUTED, PANEL, TEXT

INFO_ROWS = 12
INFO_HEIGHT = 44 + 21 * INFO_ROWS + 14  # [px] the info panel, so the key panel gets the rest


class PanelsMixin:
    """The info panel and the key panel of :class:`~.viewer.Viewer`."""

    INFO_LABELS = ("sim time", "wall time", "angle", "angular velocity", "cart position", "cart velocity",
                   "motor current", "motor voltage", "driver", "last action", "presses", "energy")

    def _info_rows(self):
        x, y, w, h = self.layout.info
        step = max(16, min(21, (h - 58) // len(self.INFO_LABELS)))
        return [(label, y + 44 + n * step) for n, label in enumerate(self.INFO_LABELS)]

    def draw_info(self, static: bool = False) -> None:
        x, y, w, h = self.layout.info
        if static:
            self._panel(self.layout.info)
            self._text("Rig", (x + 18, y + 14), TEXT, self.font_big)
            for label, yy in self._info_rows():
                self._text(label, (x + 18, yy), MUTED)
            return
        sig = self.twin.signals()
        u = sig["command"]
        if math.isnan(u):
            driver = "coast"
        elif u == 0.0:
            driver = "brake"
        else:
            driver = "drive " + ("right (+x)" if u > 0 else "left (-x)")
        active, remaining, queued = self.twin.pulse_state()
        if active is not None:
            driver += f", {remaining * 1e3:.0f} ms left"
        if self.autopilot is not None:
            driver = "autopilot (g): " + driver
        last = self.twin.last_press
        if last is None:
            last_text = "none"
        elif last.ms == 0:
            last_text = "0: no action"
        else:
            key = next(k for k, v in KEY_PULSES.items() if v == last.ms)
            last_text = f"{key}  {'left' if last.ms < 0 else 'right'} {abs(last.ms)} ms  (action {last.action})"
        volts = "coast (open)" if math.isnan(sig["voltage"]) else f"{sig['voltage']:+.2f} V"
        values = (
            f"{self.twin.t:.3f} s",
            f"{time.perf_counter() - self.wall_start:.3f} s",
            f"{math.degrees(float(wrap_angle(sig['theta']))):+.1f} deg",
            f"{sig['theta_dot']:+.3f} rad/s",
            f"{100 * sig['x']:+.2f} cm",
            f"{100 * sig['x_dot']:+.1f} cm/s",
            f"{sig['current']:+.3f} A",
            volts,
            driver,
            last_text,
            f"{len(self.twin.presses)}" + (f"  ({queued} queued)" if queued else ""),
            f"{sig['energy']:+.4f} J",
        )
        for (label, yy), value in zip(self._info_rows(), values):
            self._text(value, (x + w - 18, yy), TEXT, anchor="topright", cache=False)

    def _key_boxes(self):
        """(label, sub-label, rect, matches(press)) of every box of the key panel."""
        x, y, w, h = self.layout.keys
        gap, bh = 6, 44
        bw = (w - 36 - gap * 8) // 8
        boxes = []
        for n, key in enumerate(["a", "s", "d", "f", "j", "k", "l", ";"]):  # keyboard order
            ms = KEY_PULSES[key]
            bx = x + 18 + n * (bw + gap) + (gap * 2 if n >= 4 else 0)
            boxes.append((key, f"{'L' if ms < 0 else 'R'}{abs(ms)}", (bx, y + 44, bw, bh),
                          lambda pr, ms=ms: pr.ms == ms))
        bw2 = (w - 36 - gap * 8) // 9
        for a, ms in enumerate(ACTION_PULSES):
            bx = x + 18 + a * (bw2 + gap)
            label = "none" if ms == 0 else f"{'L' if ms < 0 else 'R'}{abs(ms)}"
            boxes.append((str(a), label, (bx, y + 44 + bh + 10, bw2, bh), lambda pr, a=a: pr.action == a))
        return boxes

    def _key_box(self, label, sub, rect, fill) -> None:
        pg = self.pg
        bx, yy, bw, bh = rect
        pg.draw.rect(self.surface, fill, rect, border_radius=4)
        pg.draw.rect(self.surface, BORDER, rect, 1, border_radius=4)
        self._text(label, (bx + bw // 2, yy + 4), TEXT, self.font_big, "midtop")
        self._text(sub, (bx + bw // 2, yy + bh - 3), MUTED, self.font_small, "midbottom")

    def draw_keys(self, static: bool = False) -> None:
        if self._boxes is None:
            self._boxes = self._key_boxes()
        if static:
            self._panel(self.layout.keys)
            x, y, w, h = self.layout.keys
            self._text("Keys (as the rig)", (x + 18, y + 14), TEXT, self.font_big)
            for label, sub, rect, _ in self._boxes:
                self._key_box(label, sub, rect, PANEL)
            yy = self._boxes[-1][2][1] + self._boxes[-1][2][3] + 12
            for line in ("L/R: pulse to the left (-x) / right (+x), ms;",
                         "a press during a pulse waits for it (firmware).",
                         "r restart   p pause   c or F5 record   Esc quit"):
                if yy + 18 > y + h - 8:
                    break
                self._text(line, (x + 18, yy), MUTED, self.font_small)
                yy += 18
            return
        # only the highlighted boxes are drawn again: the last press, the pulse driving now
        last = self.twin.last_press
        active, _, _ = self.twin.pulse_state()
        for label, sub, rect, matches in self._boxes:
            if active is not None and matches(active):
                self._key_box(label, sub, rect, DRIVING)
            elif last is not None and matches(last):
                self._key_box(label, sub, rect, HIGHLIGHT)

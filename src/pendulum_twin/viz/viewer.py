"""The interactive twin: a pygame window that runs the rig in real time (``pendulum-twin play``).

One frame of :func:`run_play`'s loop:

1. the sim time the frame must reach is read from the clock (the wall clock, anchored
   at start / restart / un-pause, so the twin never runs slower than real time; or a
   virtual clock that adds 1/fps per frame with ``fast=True``);
2. scripted presses (``--keys``/``--sequence``/``--actions``) due before that time are
   posted as ordinary pygame KEYDOWN events carrying their exact press time;
3. the events are handled (rig keys, 0-8, r, p, c/F5, g, Esc);
4. the rig advances to the target time with ONE call of the compiled core
   (:meth:`pendulum_twin.sim.live.LiveTwin.advance`), the recorder writes the block;
5. the scene, the panels and the strip charts are drawn and the display is flipped
   (``--headless``: SDL's dummy driver, no window; the drawing is the same).

The rig (track, end stops, cart, rod, the ghost) is painted by :mod:`.scene` through
:class:`WorldToScreen` (a :class:`~.scene.Scene` built from the parameters: track
half-length, pendulum length and inertia); the physics never sees a pixel.  pygame is
imported lazily through :func:`pendulum_twin.errors.require` so the rest of the package
works without it.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..data.tracks import ReplayTrack
from ..device.commands import ACTION_PULSES, KEY_PULSES
from ..errors import OutputError, require
from ..physics.conventions import wrap_angle
from ..physics.params import Params
from ..sim.live import CsvRecorder, LiveTwin, numbered_path
from .scene import (  # noqa: F401
    CART,
    CART_HEIGHT,
    CART_WIDTH,
    COM,
    GHOST,
    GHOST_ROD,
    PIVOT,
    RAIL,
    ROD,
    ROD_WIDTH,
    STOP,
    TIP,
    Scene,
    Style,
    rod_extent,
    rod_point,
)

# ---- drawing constants (sizes on screen; none enters the physics; the rig's own: .scene) ----
WINDOW_SIZE = (1280, 800)
STRIP_SECONDS = 10.0  # strip charts show the last 10 s
STRIP_RATE = 200.0   # [samples/s] kept for the strip charts
INFO_ROWS = 12
INFO_HEIGHT = 44 + 21 * INFO_ROWS + 14  # [px] the info panel, so the key panel gets the rest

BG = (244, 244, 240)
PANEL = (255, 255, 255)
BORDER = (190, 190, 185)
TEXT = (25, 25, 30)
MUTED = (110, 110, 120)
THETA_LINE = (40, 90, 200)
X_LINE = (20, 140, 80)
HIGHLIGHT = (255, 214, 90)
DRIVING = (255, 150, 60)
REC = (200, 0, 0)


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


class WorldToScreen(Scene):
    """Metres in the rig's plane (x right, y up, pivot height y = 0) -> pixels: the
    :class:`~.scene.Scene` of the play and live windows.

    The scale fits the track (both end stops, at +/- (x_max + half the drawn cart)) and
    the pendulum's full swing (up and down) into the scene rectangle, from the
    parameters alone.
    """

    def __init__(self, params: Params, rect: tuple[int, int, int, int], margin_px: int = 28) -> None:
        super().__init__(params.track.half_length, params.pendulum.length, rect, rod=rod_extent(params),
                         stop_x=params.track.half_length + CART_WIDTH / 2, margin_px=margin_px, top_px=36)
        self.params = params


def pendulum_tip(params: Params, x: float, theta: float) -> tuple[float, float]:
    """World position [m] of the drawn rod's far end (the tip) for cart x, angle theta."""
    return rod_point(x, theta, rod_extent(params)[1])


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


@dataclass
class FrameStats:
    frames: int = 0
    steps: int = 0
    physics_s: float = 0.0
    draw_s: float = 0.0
    record_s: float = 0.0
    capped: int = 0  # frames that could not catch up with the wall clock
    last_fps: float = 0.0


class Viewer:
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

    # -- events --------------------------------------------------------------------------
    def key_name(self, event) -> str:
        """The character of a KEYDOWN event ('a', ';', '5', 'escape', 'f5' ...)."""
        pg = self.pg
        uni = getattr(event, "unicode", "") or ""
        if uni and uni.isprintable() and uni != " ":
            return uni.lower()
        name = pg.key.name(event.key)
        if name.startswith("[") and name.endswith("]"):  # keypad digits: "[5]"
            name = name[1:-1]
        return name.lower()

    def handle(self, event) -> None:
        """React to one pygame event (quit, keys)."""
        pg = self.pg
        if event.type == pg.QUIT:
            self.quit = True
            return
        if event.type != pg.KEYDOWN:
            return
        if event.key == pg.K_ESCAPE:
            self.quit = True
            return
        if event.key == pg.K_F5:
            self.toggle_recording()
            return
        name = self.key_name(event)
        t = getattr(event, "sim_time", None)  # scripted presses carry their exact time
        if name in KEY_PULSES:
            self.twin.press_key(name, t)
        elif len(name) == 1 and name.isdigit() and int(name) < len(ACTION_PULSES):
            self.twin.press_action(int(name), t)
        elif name == "r":
            self.restart()
        elif name == "p":
            self.paused = not self.paused
        elif name == "c":
            self.toggle_recording()
        elif name == "g":
            self.toggle_autopilot()

    def toggle_autopilot(self) -> None:
        """Hand the rig to the pulse controller (swing-up and balance with the rig's own
        keys, :class:`~pendulum_twin.control.pulse_mpc.PulseSwingUp`), or take it back."""
        if self.autopilot is not None:
            self.autopilot = None
            return
        from ..control.autopilot import Autopilot
        from ..control.base import Actuation
        from ..control.pulse_mpc import PulseSwingUp
        self.autopilot = Autopilot(self.twin, PulseSwingUp(self.twin.params, Actuation("letters")))

    def restart(self) -> None:
        """Back to the initial state at t = 0; a running recording continues in a new file."""
        recording = self.recorder is not None
        self.stop_recording()
        self.twin.reset()
        if self.autopilot is not None:
            self.autopilot.reset()
        self.strip.clear()
        self._push_strip(np.array([self.twin.t]), self.twin.state.reshape(1, -1))
        self.restarts += 1
        if recording:
            self.start_recording()

    # -- recording ------------------------------------------------------------------------
    def start_recording(self) -> Path:
        if self.recorder is not None:
            return self.recorder.path
        self._record_count += 1
        if self.record_path is not None:
            path = numbered_path(self.record_path, self._record_count)
        else:
            path = Path(time.strftime("play-%Y%m%d-%H%M%S.csv"))
            n = 1
            while path.exists():
                n += 1
                path = Path(time.strftime(f"play-%Y%m%d-%H%M%S-{n}.csv"))
        self.recorder = CsvRecorder(path, self.twin.params)
        return path

    def stop_recording(self) -> None:
        if self.recorder is not None:
            self.recorder.close()
            self.written.append(self.recorder.path)
            self.recorder = None

    def toggle_recording(self) -> None:
        if self.recorder is None:
            self.start_recording()
        else:
            self.stop_recording()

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
        self.strip.extend(np.column_stack([t, states[:, 2], states[:, 0]]))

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
        w.draw(surf, float(s[0]), float(s[2]), self.style, track=False,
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

    def screenshot(self, path: str | Path) -> Path:
        path = Path(path)
        try:
            self.pg.image.save(self.surface, str(path))
        except Exception as exc:  # pygame.error: unknown extension, unwritable directory
            raise OutputError(f"screenshot {path}: cannot save the image ({exc})", argument="screenshot") from None
        return path


@dataclass
class PlaySummary:
    sim_time: float
    wall_time: float
    frames: int
    steps: int
    fps: float
    steps_per_frame: float
    physics_ms_per_frame: float
    draw_ms_per_frame: float
    record_ms_per_frame: float
    capped_frames: int
    presses: int
    restarts: int
    final_state: np.ndarray
    written: list[Path] = field(default_factory=list)


def use_dummy_video() -> None:
    """Select SDL's dummy video driver: headless means no window, whatever the environment."""
    os.environ["SDL_VIDEODRIVER"] = "dummy"
    os.environ.setdefault("SDL_AUDIODRIVER", "dummy")


def run_play(twin: LiveTwin, *, headless: bool = False, fast: bool = False, duration: float | None = None,
             scripted: list[tuple[float, str]] | None = None, ghost: ReplayTrack | None = None,
             record: str | Path | None = None, screenshot: str | Path | None = None, fps: float = 60.0,
             size: tuple[int, int] = WINDOW_SIZE, max_catch_up: float = 0.25, on_frame=None) -> PlaySummary:
    """Run the interactive twin until Esc / window close / ``duration`` of sim time.

    Parameters
    ----------
    twin : the live rig (its current state is the start).
    headless : draw on SDL's dummy driver (no window), same loop.
    fast : virtual clock, 1/fps of sim time per frame, no sleeping (tests, benchmarks);
        otherwise the wall clock sets the sim time (real time).
    duration : stop when the sim time reaches it [s] (None: run until quit).
    scripted : presses (time [s], key) posted as KEYDOWN events at their exact times
        (keys: the rig's keys or the digits 0-8).
    ghost : a recording shown beside the twin.
    record : start recording to this CSV at once.
    screenshot : save the last frame as this PNG.
    fps : frames per second of the display [1/s].
    max_catch_up : most sim time one frame may advance [s]; a frame that falls further
        behind the wall clock (e.g. the window was dragged) lets the twin skip ahead.
    on_frame : optional callback ``f(viewer)`` after each frame (tests, benchmarks).
    """
    if headless:
        use_dummy_video()
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    pg = require("pygame", "viewer")
    pg.display.init()
    pg.font.init()
    try:
        screen = pg.display.set_mode(size)
        pg.display.set_caption("pendulum-twin: the Lab-1 rig")
        viewer = Viewer(twin, screen, ghost=ghost, record_path=record)
        if record:
            viewer.start_recording()
        summary = _loop(pg, viewer, headless, fast, duration, sorted(scripted or []), fps, max_catch_up, on_frame)
        if screenshot:
            viewer.draw()
            summary.written.append(viewer.screenshot(screenshot))
        return summary
    finally:
        if "viewer" in locals():
            viewer.stop_recording()
        pg.display.quit()


def _loop(pg, viewer: Viewer, headless, fast, duration, scripted, fps, max_catch_up, on_frame) -> PlaySummary:
    twin = viewer.twin
    dt = twin.dt
    frame_dt = 1.0 / fps
    twin.warm_up()
    viewer.draw()
    wall_start = time.perf_counter()
    viewer.wall_start = wall_start
    # the clock that sets the sim time: the wall clock, or with fast=True a virtual one
    # that moves on by exactly 1/fps per frame
    virtual = [0.0]
    clock_now = (lambda: virtual[0]) if fast else time.perf_counter
    anchor_wall, anchor_sim = clock_now(), twin.t
    next_deadline = time.perf_counter() + frame_dt
    next_script = 0
    was_paused = False
    restarts = viewer.restarts
    fps_window: list[float] = []
    first_end = last_end = None
    while not viewer.quit:
        if fast:
            virtual[0] += frame_dt
        now = clock_now()
        # the sim time this frame must reach
        target = anchor_sim + (now - anchor_wall)
        if duration is not None:
            target = min(target, duration)
        # scripted presses due before the target: the same path as a real key press
        while next_script < len(scripted) and scripted[next_script][0] < target - 0.5 * dt:
            t_press, key = scripted[next_script]
            pg.event.post(_key_event(pg, key, t_press))
            next_script += 1
        for event in pg.event.get():
            viewer.handle(event)
        if viewer.restarts != restarts:  # restart: sim time and the script start again
            restarts = viewer.restarts
            anchor_wall, anchor_sim = clock_now(), twin.t
            next_script = 0
            continue
        if viewer.quit:
            break
        if viewer.paused:
            was_paused = True
        else:
            if was_paused:
                anchor_wall, anchor_sim = now - frame_dt if fast else now, twin.t
                target = anchor_sim + (now - anchor_wall)
                was_paused = False
            n = int(math.floor((target - twin.t) / dt + 0.5))
            cap = max(1, int(round(max_catch_up / dt)))
            if n > cap:
                viewer.stats.capped += 1
                n = cap
                anchor_wall, anchor_sim = now, twin.t + n * dt
            viewer.advance(max(0, n))
        viewer.draw()
        if not headless:
            pg.display.flip()
        viewer.stats.frames += 1
        frame_end = last_end = time.perf_counter()
        if first_end is None:
            first_end = frame_end
        fps_window.append(frame_end)
        if len(fps_window) > 30:
            fps_window.pop(0)
        if len(fps_window) > 1:
            viewer.stats.last_fps = (len(fps_window) - 1) / (fps_window[-1] - fps_window[0])
        if on_frame is not None:
            on_frame(viewer)
        if duration is not None and twin.t >= duration - 0.5 * dt:
            break
        if not fast:
            # sleep to a deadline schedule (not "1/fps after the last frame"): an oversleep
            # is made up by the next frame, so the average rate is fps on a busy machine
            wait = next_deadline - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
                next_deadline += frame_dt
            else:
                next_deadline = time.perf_counter() + frame_dt  # behind: do not race to catch up
    wall = time.perf_counter() - wall_start
    st = viewer.stats
    frames = max(st.frames, 1)
    # the frame rate of the loop itself: from the first frame's end to the last's
    loop_fps = (st.frames - 1) / (last_end - first_end) if st.frames > 1 and last_end > first_end else math.nan
    viewer.stop_recording()
    return PlaySummary(sim_time=twin.t, wall_time=wall, frames=st.frames, steps=st.steps,
                       fps=loop_fps, steps_per_frame=st.steps / frames,
                       physics_ms_per_frame=1e3 * st.physics_s / frames, draw_ms_per_frame=1e3 * st.draw_s / frames,
                       record_ms_per_frame=1e3 * st.record_s / frames, capped_frames=st.capped,
                       presses=len(twin.presses), restarts=viewer.restarts, final_state=twin.state.copy(),
                       written=list(viewer.written))


def _key_event(pg, key: str, t_press: float | None = None):
    """A KEYDOWN event for one of the rig's keys, a digit, or r/p/c (as a keyboard sends it)."""
    codes = {";": pg.K_SEMICOLON}
    code = codes.get(key, pg.key.key_code(key) if len(key) == 1 else pg.key.key_code(key))
    attrs = dict(key=code, unicode=key if len(key) == 1 else "", mod=0, scancode=0)
    if t_press is not None:
        attrs["sim_time"] = float(t_press)
    return pg.event.Event(pg.KEYDOWN, attrs)


def key_event(key: str, t_press: float | None = None):
    """Public form of the KEYDOWN event :func:`run_play` posts for a scripted press."""
    return _key_event(require("pygame", "viewer"), key, t_press)

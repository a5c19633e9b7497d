"""The interactive twin's loop: a pygame window that runs the rig in real time (``pendulum-twin play``).

One frame of :func:`run_play`'s loop:

1. the sim time the frame must reach is read from the clock (the wall clock, anchored
   at start / restart / un-pause, so the twin never runs slower than real time; or a
   virtual clock that adds 1/fps per frame with ``fast=True``);
2. scripted presses (``--keys``/``--sequence``/``--actions``) due before that time are
   posted as ordinary pygame KEYDOWN events carrying their exact press time
   (:func:`~.play_keys.key_event`);
3. the events are handled (rig keys, 0-8, r, p, c/F5, g, Esc: :mod:`.play_keys`);
4. the rig advances to the target time with ONE call of the compiled core
   (:meth:`pendulum_twin.sim.live.LiveTwin.advance`), the recorder writes the block;
5. the scene, the panels and the strip charts are drawn (:class:`~.viewer.Viewer`) and
   the display is flipped (``--headless``: SDL's dummy driver, no window; the drawing is
   the same).

pygame is imported lazily through :func:`pendulum_twin.errors.require` so the rest of
the package works without it.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..data.tracks import ReplayTrack
from ..errors import require
from ..sim.live import LiveTwin
from .play_keys import _key_event
from .viewer import WINDOW_SIZE, Viewer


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

"""Frames per second and physics steps per frame of ``pendulum-twin play`` (headless).

Runs the real loop (pygame on SDL's dummy driver: the same drawing as in a window, no
flip) side by side in several configurations and prints one table:

* ``fast``: the virtual clock (1/60 s of sim time per frame, no sleeping): how many
  frames per second the machine can draw, i.e. the headroom over the 60 fps display;
* ``real time``: paced by the wall clock as in a window: the frame rate achieved and
  the sim time over the wall time (1.00 = real time; the twin never falls behind as
  long as a frame costs less than 1/60 s).

Usage::

    PYTHONPATH=src python benchmarks/bench_play.py [--seconds 10] [--realtime-seconds 5]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

from pendulum_twin.data.tracks import load_replay  # noqa: E402
from pendulum_twin.physics.param_files import preset  # noqa: E402
from pendulum_twin.sim.live import LiveTwin  # noqa: E402
from pendulum_twin.viz.play_loop import run_play  # noqa: E402

KEYS = "asdf;lkj"


def presses(seconds: float) -> list[tuple[float, str]]:
    """A press every 0.7 s, cycling through the rig's keys (keeps the rig moving)."""
    return [(0.5 + 0.7 * n, KEYS[n % len(KEYS)]) for n in range(int((seconds - 0.5) / 0.7))]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="sim seconds per fast run (default 10)")
    ap.add_argument("--realtime-seconds", type=float, default=5.0, help="sim seconds of the real-time run (default 5)")
    args = ap.parse_args()
    params = preset("lab1")
    x0 = [0.0, 0.0, 0.5, 0.0, 0.0]
    with tempfile.TemporaryDirectory() as tmp:
        ghost_file = Path(tmp) / "ghost.csv"
        run_play(LiveTwin(params, x0), headless=True, fast=True, duration=args.seconds,
                 scripted=presses(args.seconds), record=ghost_file)  # also warms numba and pygame
        ghost = load_replay(ghost_file)
        cases = [
            ("fast, dt 1 ms", dict(dt=1e-3), {}),
            ("fast, dt 1 ms, recording", dict(dt=1e-3), dict(record=Path(tmp) / "r1.csv")),
            ("fast, dt 1 ms, recording + ghost", dict(dt=1e-3), dict(record=Path(tmp) / "r2.csv", ghost=ghost)),
            ("fast, dt 0.1 ms", dict(dt=1e-4), {}),
            ("fast, dt 0.01 ms", dict(dt=1e-5), {}),
            ("real time, dt 1 ms, recording + ghost", dict(dt=1e-3),
             dict(record=Path(tmp) / "r3.csv", ghost=ghost, fast=False)),
        ]
        print(f"{'configuration':40s} {'fps':>7s} {'steps/frame':>11s} {'physics':>9s} {'draw':>8s} "
              f"{'record':>8s} {'sim/wall':>8s}   (ms per frame)")
        for name, twin_kw, run_kw in cases:
            fast = run_kw.pop("fast", True)
            seconds = args.seconds if fast else args.realtime_seconds
            s = run_play(LiveTwin(params, x0, **twin_kw), headless=True, fast=fast, duration=seconds,
                         scripted=presses(seconds), **run_kw)
            print(f"{name:40s} {s.fps:7.1f} {s.steps_per_frame:11.1f} {s.physics_ms_per_frame:9.3f} "
                  f"{s.draw_ms_per_frame:8.3f} {s.record_ms_per_frame:8.3f} {s.sim_time / s.wall_time:8.2f}")
    print("fps: frames per second of the loop (the display runs at 60 in real time); "
          "sim/wall: sim time over wall time (fast runs: the headroom over real time)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

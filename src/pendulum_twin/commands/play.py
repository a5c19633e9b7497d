"""``pendulum-twin play``: the interactive twin, in real time, with the rig's keys.

With no display (no DISPLAY / WAYLAND_DISPLAY on Linux) and no ``--headless`` it says
what to do instead of failing inside SDL.
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path

from ..checks import positive
from ..errors import RecordingError, ScheduleError
from ..inputs import MAX_SMALL_BYTES, read_text
from ._options import add_param_options, params_from_args
from .simulate import add_input_options, schedule_from_args

NO_DISPLAY = (
    "pendulum-twin play: no display to open a window on ({why}).\n"
    "  Run it on a desktop session for the interactive window, or add --headless to run the same\n"
    "  loop without a window, e.g.\n"
    "    pendulum-twin play --headless --keys \"0.5:a,1.5:l\" --duration 5 --screenshot play.png\n"
    "  (--record FILE.csv writes the run; --sequence SEQ.json plays a key sequence file)."
)
#: What a bare ``pendulum-twin play`` does on a machine with no display: the same loop
#: headless, with a few presses, so the main job still shows what the twin does.
#: The highest --fps: a display shows 60-240 frames a second.
MAX_FPS = 1000
DEMO = dict(keys="0.5:a,1.1:;,1.8:s,2.5:l", duration=6.0, record="play.csv", screenshot="play.png")


def add_arguments(parser) -> None:
    add_param_options(parser)
    add_input_options(parser, voltage=False)  # play sends pulses, as the rig's keys do
    parser.add_argument("--init", default="", metavar="STATE",
                        help='initial state by name, the rest zero (default: at rest, hanging), e.g. "theta=3.0"')
    parser.add_argument("--dt", type=float, default=1e-3, metavar="S", help="physics step (default 0.001)")
    parser.add_argument("--method", choices=("rk4", "euler"), default="rk4")
    parser.add_argument("--fps", type=float, default=60.0, help="display frames per second (default 60)")
    parser.add_argument("--record", metavar="FILE.csv",
                        help="record from the start to FILE.csv (the key c or F5 toggles recording; "
                             "later recordings go to FILE-2.csv, FILE-3.csv ...)")
    parser.add_argument("--replay", metavar="FILE.csv",
                        help="show a recording (simulate --out or play --record) as a ghost beside the twin")
    parser.add_argument("--headless", action="store_true",
                        help="no window (SDL's dummy video driver): for tests and machines with no display")
    parser.add_argument("--fast", action="store_true",
                        help="do not wait for the wall clock: 1/fps of sim time per frame, as fast as it goes")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after S seconds of sim time (default: until Esc; with --headless 10)")
    parser.add_argument("--screenshot", metavar="FILE.png", help="save the last frame as FILE.png")


def display_problem() -> str | None:
    """Why no window can open here, or None if one probably can."""
    if os.environ.get("SDL_VIDEODRIVER"):
        return None  # the user chose a driver
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return "neither DISPLAY nor WAYLAND_DISPLAY is set"
    return None


def _bare(args) -> bool:
    """True if play was run with no options that ask for something specific."""
    asked = ("keys", "actions", "sequence", "record", "replay", "screenshot", "duration", "params")
    return not any(getattr(args, a, None) for a in asked) and not args.set and not args.init


def scripted_presses(args) -> list[tuple[float, str]]:
    """(press time [s], key) of --keys / --actions / --sequence, as typed (validated by the
    schedule parsers first); presses that overlap a pulse queue in the twin, as on the rig."""
    import json
    sched = schedule_from_args(args)  # validates every token, with its error messages
    if args.keys is not None:
        return [(float(t), key) for t, _, key in (tok.strip().rpartition(":") for tok in args.keys.split(","))]
    if args.actions is not None:
        return [(n * args.action_period, tok.strip()) for n, tok in enumerate(args.actions.split(","))]
    if args.sequence:
        body = read_text(args.sequence, "a key sequence file SEQ.json", max_bytes=MAX_SMALL_BYTES,
                         error=ScheduleError)  # (checked and parsed once already, by the schedule)
        return [(float(t), str(k)) for t, k in json.loads(body)["keys"]]
    assert not sched.times
    return []


def run(args) -> int:
    from ..physics.layout import S_TH, S_X
    from ..sim.live import LiveTwin
    from ..sim.rollout import parse_state
    params = params_from_args(args)
    scripted = scripted_presses(args)
    for name in ("fps", "duration"):
        if getattr(args, name) is not None:
            positive(f"--{name}", getattr(args, name), error=ScheduleError)
    if not args.fps <= MAX_FPS:
        raise ScheduleError(f"--fps {args.fps:g}: at most {MAX_FPS} frames per second (a display shows "
                            "60-240; each frame is one physics block and one drawing)")
    duration = args.duration if args.duration is not None else (10.0 if args.headless else None)
    if args.screenshot:  # fail now, not after the run
        shot = Path(args.screenshot)
        if shot.suffix.lower() not in (".png", ".jpg", ".jpeg", ".bmp", ".tga"):
            raise RecordingError(f"--screenshot {shot}: expected a .png (or .jpg, .bmp, .tga) file name")
        if not shot.resolve().parent.is_dir():
            raise RecordingError(f"--screenshot {shot}: the directory {shot.resolve().parent} does not exist")
    from ..outputs import CSV_SUFFIXES, check_distinct
    from ._options import inputs_of
    if args.record:
        from ..outputs import check_output
        check_output(args.record, "record", CSV_SUFFIXES)
    check_distinct([("record", args.record), ("screenshot", args.screenshot)], inputs_of(args))
    twin = LiveTwin(params, parse_state(args.init, params), dt=args.dt, method=args.method, idle=args.idle)
    ghost = None
    if args.replay:
        from ..data.tracks import load_replay
        ghost = load_replay(args.replay, params)
    if not args.headless:
        why = display_problem()
        if why:
            print(NO_DISPLAY.format(why=why), file=sys.stderr)
            if not _bare(args):
                return 2
            # a bare `pendulum-twin play` (the README's first command): show the demo headless
            print(f"  Running a {DEMO['duration']:g} s headless demo instead (keys {DEMO['keys']}).",
                  file=sys.stderr)
            args.headless, duration = True, DEMO["duration"]
            scripted = [(float(t), k) for t, k in (tok.split(":") for tok in DEMO["keys"].split(","))]
            args.record, args.screenshot = DEMO["record"], DEMO["screenshot"]
    from ..viz.play_loop import run_play
    try:
        summary = run_play(twin, headless=args.headless, fast=args.fast, duration=duration, scripted=scripted,
                           ghost=ghost, record=args.record, screenshot=args.screenshot, fps=args.fps)
    except Exception as exc:
        # SDL could not open a window after all (e.g. a DISPLAY that points nowhere)
        pygame = sys.modules.get("pygame")
        if pygame is not None and isinstance(exc, pygame.error) and not args.headless:
            print(NO_DISPLAY.format(why=f"SDL: {exc}"), file=sys.stderr)
            return 2
        raise
    s = summary
    rt = s.sim_time / s.wall_time if s.wall_time > 0 else math.inf
    print(f"played {s.sim_time:.3f} s of sim time in {s.wall_time:.3f} s of wall time ({rt:.2f}x real time); "
          f"{s.frames} frames ({s.fps:.1f} fps), {s.steps_per_frame:.1f} physics steps per frame; "
          f"{s.presses} presses; final x = {100 * s.final_state[S_X]:.2f} cm, "
          f"theta = {math.degrees(s.final_state[S_TH]):.1f} deg")
    if s.written:
        print("wrote " + ", ".join(str(p) for p in s.written))
    return 0

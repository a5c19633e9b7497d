"""``pendulum-twin live``: the rig over its serial port, recorded, with the twin alongside.

Sends key commands (``--keys`` at times from the start), records the raw stream in the
format of shared/data/rig (``--record``, every whole line flushed as it arrives), and
runs the twin in shadow mode: the same commands, clocked by the rig's samples, compared
with the measurements (``--track`` keeps it on them).  Garbled lines are counted and
skipped, silence and a vanished port are reported and survived (reconnect attempts for
``--reconnect-timeout`` s, then a clear message); the report at the end says what
happened.  ``--virtual`` runs a virtual rig in-process instead of opening a port.

Threads: the port is read on a thread of its own (``LiveSession.start``,
:mod:`pendulum_twin.rig.realtime`), which stamps each line on arrival and, with
``--control``, runs the tracker and the controller and sends the pulse before the
sample's deadline; this (main) thread sends the keys, shows the window or the status
lines, records the stream and runs the shadow twin, from a queue.

The window (:class:`~pendulum_twin.viz.shadow_window.ShadowWindow`, pygame) shows the
rig as measured beside the twin and returns the keys pressed; ``--headless`` prints a
status line every ``--status-every`` s instead
(:class:`~pendulum_twin.viz.live_display.HeadlessDisplay`).  Both implement
:class:`~pendulum_twin.viz.live_display.ShadowDisplay`.  The session, its closed loop
(``--control``) and the link's checks are :mod:`pendulum_twin.rig.session`'s; the
end-of-run report is :mod:`pendulum_twin.rig.live_report`'s.
"""

from __future__ import annotations

import signal
import sys
from pathlib import Path

from ..checks import positive
from ..outputs import check_output, write_text
from ..errors import ControllerError, LinkError, OutputError, ScheduleError
from ._options import add_param_options, add_rig_truth_options, check_rig_truth_options, params_from_args


def add_arguments(parser) -> None:
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--port", help="the rig's serial port, e.g. /dev/ttyUSB0, COM3, a virtual rig's "
                                    "/dev/pts/N or socket://127.0.0.1:PORT, or a pyserial URL "
                                    "(spy://PORT?file=dump.txt: a hex dump of the traffic)")
    src.add_argument("--virtual", action="store_true",
                     help="run a virtual rig in this process (its true parameters: --rig-params, "
                          "default the twin's), on a pty, or a local socket where there are no "
                          "pseudo-terminals (Windows)")
    parser.add_argument("--baud", type=int, default=115200, help="(default 115200)")
    parser.add_argument("--firmware", choices=("letters", "millis", "ours", "ours-sil"), default="letters",
                        help="letters: one byte per key, lines x,y,z,enc,micros (default); "
                             "millis: the course firmware, signed ms as text, lines x,y,z,enc,; "
                             "ours: this project's firmware (docs/firmware.md), command lines, lines "
                             "x,y,z,enc,micros,command,start,seq; ours-sil (with --virtual): the virtual "
                             "rig runs that firmware's C++ core compiled for this machine")
    parser.add_argument("--record", metavar="FILE.csv",
                        help="record the stream (xAccl,yAccl,zAccl,newPosition,time,pcTime,sent); an existing "
                             "file is refused unless --overwrite")
    parser.add_argument("--overwrite", action="store_true", help="let --record (and --truth) replace an existing file")
    parser.add_argument("--headless", action="store_true", help="no window: status lines on stdout")
    parser.add_argument("--screenshot", metavar="FILE.png", help="save the window's last frame")
    parser.add_argument("--report", metavar="FILE.json", help="also write the end-of-run report as JSON")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after S seconds (default: until Ctrl-C)")
    parser.add_argument("--keys", default=None,
                        help='key presses at times [s] from the start, e.g. "1:a,3:l" '
                             "(a s d f left 200 150 100 50 ms, ; l k j right)")
    parser.add_argument("--track", action="store_true",
                        help="keep the twin on the measurements: the calibration's extended Kalman "
                             "filter, one sample at a time (encoder and accelerometer through the "
                             "measurement model; needs motor.inductance = 0)")
    c = parser.add_argument_group("closed loop (--control)")
    c.add_argument("--control", choices=("swingup", "balance", "swingup-balance"),
                   help="drive the rig with the pulse controller (control/pulse_mpc.py): swing-up, "
                        "balance (a rod held near upright), or both with the handover")
    c.add_argument("--dry-run", action="store_true",
                   help="with --control: print the pulses it would send, send none")
    c.add_argument("--latency", type=float, default=0.0, metavar="S",
                   help="the link's delay the controller plans with, from a sample to its command's "
                        "arrival at the board (default 0)")
    c.add_argument("--identify", action="store_true",
                   help="before the swing-up, a short identification (the rod at rest, then 6 pulses "
                        "from a cart at rest, about 3 s): for a rig with no parameter file of its own")
    c.add_argument("--no-learn", action="store_true",
                   help="plan on --params as they are (by default the controller learns the rig's drive per "
                        "direction, its cart's dry friction and its accelerometer's offset as it runs)")
    c.add_argument("--save-params", metavar="FILE.toml",
                   help="at the end, write --params with what the controller learned (and its provenance)")
    c.add_argument("--pulse-lengths", metavar="MS,...",
                   help="the pulse lengths the controller may use (default: all the firmware gives; "
                        "letters 50,100,150,200)")
    parser.add_argument("--silence", type=float, default=1.0, metavar="S",
                        help="report silence after S s without data (default 1)")
    parser.add_argument("--reconnect-timeout", type=float, default=5.0, metavar="S",
                        help="keep reopening a vanished port for S s, then stop (default 5)")
    parser.add_argument("--status-every", type=float, default=1.0, metavar="S",
                        help="headless status line period (default 1 s; 0: none)")
    g = parser.add_argument_group("virtual rig (--virtual)")
    g.add_argument("--rig-params", metavar="P.toml", help="the virtual rig's true parameters")
    g.add_argument("--glitch-rate", type=float, default=0.0, metavar="R",
                   help="probability per sample of an I2C read failure (default 0)")
    g.add_argument("--noise-rate", type=float, default=0.0, metavar="R",
                   help="probability per sample of a line corrupted on the wire (default 0)")
    g.add_argument("--seed", type=int, default=None, help="seed of the virtual rig's noise and faults")
    g.add_argument("--speed", type=float, default=1.0, metavar="X",
                   help="the virtual rig's time runs X times faster than the wall clock (default 1)")
    g.add_argument("--link-latency", type=float, default=0.0, metavar="S",
                   help="the virtual rig's delay from a command's write to its arrival (default 0)")
    add_rig_truth_options(g)
    add_param_options(parser)


def _make_display(args, params):
    """The window, or with --headless the status lines (a ``viz.live_display.ShadowDisplay``)."""
    if args.headless:
        if args.screenshot:
            raise ScheduleError("--screenshot needs the window (drop --headless; with no display "
                                "set SDL_VIDEODRIVER=dummy)")
        from ..viz.live_display import HeadlessDisplay
        return HeadlessDisplay(args.status_every)
    from ..viz.shadow_window import ShadowWindow  # pygame (the 'viewer' extra)
    return ShadowWindow(params)


def run(args) -> int:
    from ..device.wire import format_pulse
    from ..errors import require
    from ..rig.link import SerialLink, StreamRecorder
    from ..rig.live_report import print_report
    from ..rig.session import LiveSession, watch
    from ..rig.shadow import ShadowTwin
    from ..sim.param_file import load_params
    from ..sim.schedule import parse_keys

    require("serial", "rig")
    from ..device.firmware import protocol
    if args.firmware == "ours-sil" and not args.virtual:
        raise LinkError("--firmware ours-sil runs the ours firmware's C++ core in a virtual rig: give "
                        "--virtual (a board flashed with it is --firmware ours)")
    variant, args.firmware = args.firmware, protocol(args.firmware)  # the protocol from here on
    if args.record and Path(args.record).exists() and not args.overwrite:
        # a recording of a lab session cannot be made again: never replace one silently
        raise OutputError(f"--record {args.record}: the file exists; a recording is not overwritten "
                          "(give another name, or --overwrite)")
    check_rig_truth_options(args, virtual=args.virtual)
    from ..outputs import CSV_SUFFIXES, JSON_SUFFIXES, SCREENSHOT_SUFFIXES, check_outputs
    from ._options import inputs_of
    # every output writable, of its format, none an input nor another output
    check_outputs([("record", args.record, CSV_SUFFIXES), ("report", args.report, JSON_SUFFIXES),
                   ("screenshot", args.screenshot, SCREENSHOT_SUFFIXES), ("truth", args.truth, CSV_SUFFIXES),
                   ("save_params", args.save_params, (".toml",))], inputs_of(args))
    if args.save_params:
        if not args.control or args.no_learn:
            raise ScheduleError("--save-params writes what --control learns: give --control (without --no-learn)")
        check_output(args.save_params, "save_params", suffixes=(".toml",))
        if Path(args.save_params).exists() and not args.overwrite:
            raise OutputError(f"--save-params {args.save_params}: the file exists (give another name, or --overwrite)")
    for flag, v, allow_zero in (("--duration", args.duration, False), ("--silence", args.silence, False),
                                ("--reconnect-timeout", args.reconnect_timeout, True),
                                ("--status-every", args.status_every, True)):
        if v is not None:
            positive(flag, v, unit="s", allow_zero=allow_zero, error=ScheduleError)
    params = params_from_args(args)
    if args.control:
        from ..physics.param_checks import check_swing
        check_swing(params, f"--control {args.control}")
    schedule = parse_keys(args.keys) if args.keys is not None else None  # '' refused as ',,,' is
    key_queue = list(schedule.pulses) if schedule else []  # (time [s], signed ms)
    for _, ms in key_queue:  # a key the firmware cannot send fails before the port opens
        format_pulse(ms, args.firmware)
    controller = _make_controller(args, params)
    display = _make_display(args, params)
    twin = ShadowTwin(params, track=args.track)
    twin.warm_up()
    if controller is not None:
        controller.warm_up()

    rig = None
    port = args.port
    if args.virtual:
        from ..device.rig import RigModel
        from ..rig.virtual import VirtualRig, start_in_thread
        rig_params = load_params(args.rig_params) if args.rig_params else params
        rig = VirtualRig(RigModel(rig_params, firmware=args.firmware, glitch_rate=args.glitch_rate,
                                  noise_rate=args.noise_rate, seed=args.seed, disturbance=args.disturbance,
                                  accel_noise=args.accel_noise),
                         speed=args.speed, latency=args.link_latency, truth=args.truth, overwrite=args.overwrite,
                         variant=variant)
        start_in_thread(rig)
        port = rig.port

    def on_event(ev):
        print(f"live: {ev.t:7.2f} s  {ev.message}", file=sys.stderr, flush=True)

    link = SerialLink(port, args.baud, silence=args.silence, reconnect_timeout=args.reconnect_timeout,
                      on_event=on_event)
    try:
        link.open()
        recorder = StreamRecorder(args.record) if args.record else None
    except LinkError:
        link.close()
        if rig is not None:
            rig.close()
        raise
    stop = {"flag": False}

    def _terminate(signum, frame):
        stop["flag"] = True

    old_term = signal.signal(signal.SIGTERM, _terminate)
    exit_code, why = 0, "duration reached"
    session = None
    loop = None
    try:
        session = LiveSession(link, args.firmware, twin, recorder, time_scale=args.speed if args.virtual else 1.0)
        if controller is not None:
            loop = _attach_loop(args, session, controller, params, link)
        session.start()  # the port read, and --control decided, on a thread of its own
        if args.firmware == "ours":
            # its version and settings: the board printed them at power-on, maybe before the port opened
            link.send(b"?\n")
        print(f"live: connected to {port} at {args.baud} baud ({args.firmware} firmware)"
              + (f", recording to {args.record}" if recorder else ""), file=sys.stderr, flush=True)
        while not stop["flag"]:
            now = link.now()
            if args.duration is not None and now >= args.duration:
                break
            while key_queue and key_queue[0][0] <= now:
                session.send_pulse(key_queue.pop(0)[1])
            session.poll()
            if loop is not None:
                watch(loop, session, args.firmware, args.silence, port)
            for key in display.update(session.status):
                session.press(key)
            if display.closed:
                why = "window closed"
                break
        if stop["flag"]:
            why = "stopped by a signal"
        if args.screenshot:
            print(f"live: wrote {display.screenshot(args.screenshot, session.status)}", file=sys.stderr)
    except KeyboardInterrupt:
        why = "stopped by Ctrl-C"
    except (LinkError, ControllerError) as exc:
        why = str(exc)
        exit_code = 1
    finally:
        if loop is not None:
            loop.stop(why)  # nothing more is sent: the firmware brakes
        signal.signal(signal.SIGTERM, old_term)
        if session is not None:
            session.close()
        link.close()
        display.close()
        if rig is not None:
            rig.close()
    if exit_code == 0 and (session is None or session.status.samples == 0):
        # a session that received nothing did not do its job: say so, exit non-zero
        got = (f"{link.bytes_in} bytes but not one line of the {args.firmware} firmware (wrong --firmware "
               "or --baud?)" if link.bytes_in else "no data at all (is the board powered and its firmware "
               "running, is it the right port?)")
        why, exit_code = f"{why}; received {got} from {port}", 1
    print_report(why, exit_code, session, link, twin, loop, firmware=args.firmware, tracked=args.track,
                 control_mode=args.control, dry_run=args.dry_run, path=args.report,
                 learner=getattr(controller, "learner", None))
    learner = getattr(controller, "learner", None)
    if learner is not None:
        if args.save_params:
            source = (f"live --control {args.control} on {args.port or 'a virtual rig'} ({args.firmware}): "
                      f"learned from {learner.pulses} pulses")
            from ..physics.param_files import to_toml
            write_text(args.save_params, to_toml(learner.learned_params(source)), "save_params")
            print(f"live: wrote {args.save_params}", file=sys.stderr)
    return exit_code


def _make_controller(args, params):
    """The --control controller, or None; its firmware's lengths checked before any port opens."""
    if args.dry_run and not args.control:
        raise ScheduleError("--dry-run goes with --control")
    if not args.control:
        return None
    from ..control.base import Actuation
    from ..control.pulse_mpc import PulseSwingUp
    lengths = ()
    if args.pulse_lengths:
        try:
            lengths = tuple(int(v) for v in args.pulse_lengths.split(","))
        except ValueError:
            raise ScheduleError(f"--pulse-lengths {args.pulse_lengths!r}: expected whole milliseconds "
                                "separated by commas, e.g. 50,100") from None
    actuation = Actuation(args.firmware, lengths, args.latency)
    return PulseSwingUp(params, actuation, mode=args.control, learn=not args.no_learn, identify=args.identify)


def _attach_loop(args, session, controller, params, link):
    """--control: the closed loop on the session (``rig.session.attach_loop``); --dry-run
    sends nothing and says what it would send."""
    from ..rig.session import attach_loop

    def dry_run(ms: int) -> bool:
        print(f"live: {link.now():7.2f} s  would send a {ms:+d} ms pulse (--dry-run)", flush=True)
        return True

    return attach_loop(session, controller, params, send=dry_run if args.dry_run else None)

"""``pendulum-twin virtual-rig``: the twin's physics behind the ESP32's protocol on a pty or a socket.

Prints the port to open as the rig's serial port: a pseudo-terminal's path (POSIX, the
default there; ``pendulum-twin live --port PATH``, the course software, ``screen PATH
115200``) or, with ``--transport socket`` (the default where there are no
pseudo-terminals: Windows), a pyserial URL ``socket://127.0.0.1:PORT`` (``pendulum-twin
live --port socket://127.0.0.1:PORT``, any pyserial program).  Runs until Ctrl-C, SIGTERM
or ``--duration``.
"""

from __future__ import annotations

import math
import signal
import sys

from ..checks import positive
from ..errors import LinkError
from ._options import add_param_options, add_rig_truth_options, check_rig_truth_options, params_from_args


def add_arguments(parser) -> None:
    add_param_options(parser)
    parser.add_argument("--firmware", choices=("letters", "millis", "ours", "ours-sil"), default="letters",
                        help="letters: one byte per key, lines x,y,z,enc,micros (the recordings' "
                             "firmware, default); millis: the course firmware, signed ms as text, "
                             "lines x,y,z,enc,; ours: this project's firmware (docs/firmware.md; its "
                             "Python model), command lines such as P-200, lines x,y,z,enc,micros,"
                             "command,start,seq; ours-sil: the same firmware's C++ core compiled for "
                             "this machine (needs a C++ compiler; built once, cached)")
    parser.add_argument("--glitch-rate", type=float, default=0.0, metavar="R",
                        help="probability per sample of an I2C read failure (xAccl garbage such as "
                             "67110626, y and z stale; default 0)")
    parser.add_argument("--noise-rate", type=float, default=0.0, metavar="R",
                        help="probability per sample of a line corrupted on the wire (default 0)")
    parser.add_argument("--seed", type=int, default=None, help="seed of the sensor noise and faults")
    parser.add_argument("--init", default="",
                        help='initial state by name, the rest zero (default hanging at rest), e.g. "theta=0.5"')
    parser.add_argument("--speed", type=float, default=1.0, metavar="F",
                        help="rig time runs F times faster than the wall clock (default 1: real time)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after S seconds of wall time (default: run until Ctrl-C)")
    parser.add_argument("--reboot-every", type=float, default=None, metavar="S",
                        help="reboot the board every S seconds of wall time (tests a client's "
                             "handling of resets)")
    parser.add_argument("--transport", choices=("pty", "socket"), default=None,
                        help="pty: a pseudo-terminal, opened by its path (POSIX only; the default "
                             "there); socket: a TCP server, opened as socket://HOST:PORT (the "
                             "default where there are no pseudo-terminals: Windows)")
    parser.add_argument("--listen", default=None, metavar="[HOST:]PORT",
                        help="socket: the address to listen on (implies --transport socket; default "
                             "127.0.0.1 and a free port; 0.0.0.0:PORT lets other machines in)")
    parser.add_argument("--link", default=None, metavar="PATH",
                        help="pty: also make a symlink PATH -> the pty, a stable port name (e.g. /tmp/rig)")
    parser.add_argument("--y-offset", type=float, default=0.0, metavar="COUNTS",
                        help="yAccl reading (across the swing; the planar model has none; default 0)")
    add_rig_truth_options(parser)
    parser.add_argument("--overwrite", action="store_true", help="let --truth replace an existing file")


def run(args) -> int:
    from ..device.firmware import protocol
    from ..device.rig import RigModel
    from ..rig.virtual import VirtualRig
    from ..sim.rollout import parse_state

    params = params_from_args(args)
    for name in ("duration", "reboot_every"):
        if getattr(args, name) is not None:
            positive(f"--{name.replace('_', '-')}", getattr(args, name), unit="s", error=LinkError)
    if not math.isfinite(args.y_offset):
        raise LinkError(f"--y-offset {args.y_offset}: expected a finite number of counts")
    check_rig_truth_options(args)
    from ..outputs import check_distinct
    from ._options import inputs_of
    check_distinct([("truth", args.truth)], inputs_of(args))
    model = RigModel(params, firmware=protocol(args.firmware), glitch_rate=args.glitch_rate,
                     noise_rate=args.noise_rate, seed=args.seed, state=parse_state(args.init, params),
                     accel_y_offset=args.y_offset, disturbance=args.disturbance, accel_noise=args.accel_noise)
    rig = VirtualRig(model, speed=args.speed, link=args.link, address=args.listen,
                     transport=args.transport or ("socket" if args.listen else "auto"),
                     truth=args.truth, overwrite=args.overwrite, variant=args.firmware)

    def _terminate(signum, frame):  # SIGTERM ends the loop like Ctrl-C
        rig.stop()

    signal.signal(signal.SIGTERM, _terminate)
    # stdout: the port alone (for scripts); stderr: what it is
    print(rig.port, flush=True)
    print(f"virtual rig ({args.firmware} firmware, {args.speed:g}x real time"
          + (f", a {args.disturbance:g} N m rms disturbance" if args.disturbance else "")
          + f") on {rig.transport.describe()}" + (f", truth to {args.truth}" if args.truth else "")
          + "; Ctrl-C to stop", file=sys.stderr, flush=True)
    if getattr(rig.transport, "public", False):
        host, port = rig.transport.address[:2]
        print(f"virtual-rig: warning: --listen {args.listen}: listening on {host}:{port}, reachable from "
              "other machines on the network; anyone who reaches it can drive the rig (no authentication): "
              "give 127.0.0.1:PORT to keep it on this machine", file=sys.stderr, flush=True)
    try:
        if args.reboot_every:
            import time
            end = None if args.duration is None else time.monotonic() + args.duration
            while not rig.stopped and (end is None or time.monotonic() < end):
                left = args.reboot_every if end is None else min(args.reboot_every, end - time.monotonic())
                rig.serve(duration=left)
                if end is None or time.monotonic() < end:
                    rig.request_reboot()
        else:
            rig.serve(duration=args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        rig.close()
    c = rig.counts
    pulses = rig.model.pulses
    print(f"virtual rig stopped after {rig.model.tick / 1000:.2f} s of rig time: {c['sample']} lines, "
          + (f"{c['event']} event lines, " if c['event'] else "")
          + f"{c['glitch']} with I2C garbage, {c['noise']} corrupted, {rig.dropped} dropped (no reader); "
          + (f"{rig.firmware.dropped_input} command bytes dropped (the board's receive buffer was full); "
             if getattr(rig.firmware, "dropped_input", 0) else "")
          + f"{len(pulses)} pulses driven" + (f" ({', '.join(f'{ms:+d} ms' for _, ms in pulses[:12])}"
                                            f"{' ...' if len(pulses) > 12 else ''})" if pulses else ""),
          file=sys.stderr)
    return 0

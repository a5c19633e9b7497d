"""``pendulum-twin simulate``: one run from the command line -> CSV and figures."""

from __future__ import annotations

import math
from pathlib import Path

from ..errors import ScheduleError
from ._options import add_param_options, params_from_args


def add_input_options(parser) -> None:
    """--keys / --actions / --voltage / --sequence and --idle (shared with play)."""
    g = parser.add_argument_group("inputs (one of)")
    src = g.add_mutually_exclusive_group()
    src.add_argument("--keys", help='key presses at times [s], e.g. "0.5:a,1.2:l" (a s d f left, ; l k j right)')
    src.add_argument("--actions", help='Lab action indices, one per --action-period, e.g. "0,3,0,7"')
    src.add_argument("--voltage", help='volts from each time on, e.g. "0:6,0.5:0" (brake/coast allowed)')
    src.add_argument("--sequence", metavar="SEQ.json",
                     help='key sequence file {"keys": [[t, key], ...], "x0": {...}}; its x0 (the state the '
                          'sequence was found from) is the initial state unless --init is given')
    g.add_argument("--action-period", type=float, default=0.2, metavar="S", help="seconds per action (default 0.2)")
    g.add_argument("--idle", choices=("brake", "coast"), default="brake",
                   help="driver between pulses and before the schedule (default brake, as the firmware)")


def schedule_from_args(args):
    """The Schedule of --keys / --actions / --voltage / --sequence.

    --sequence: when the file has an ``x0`` and no --init was given (None or ""), it is
    written to ``args.init`` (as ``"x=...,theta=..."``), so that simulate and play, which
    both read ``args.init`` after this call, start from the state the sequence was found
    from."""
    from ..sim import schedule as sch
    if args.keys:
        return sch.parse_keys(args.keys, args.idle)
    if args.actions:
        return sch.parse_actions(args.actions, args.action_period, args.idle)
    if args.voltage:
        return sch.parse_voltage(args.voltage, args.idle)
    if args.sequence:
        sched, x0 = sch.load_sequence(args.sequence, args.idle, with_x0=True)
        if x0 is not None and not getattr(args, "init", None):
            from ..physics.layout import STATE_NAMES
            args.init = ",".join(f"{n}={float(v)!r}" for n, v in zip(STATE_NAMES, x0))
        return sched
    return sch.Schedule(idle=args.idle)


def add_arguments(parser) -> None:
    add_param_options(parser)
    add_input_options(parser)
    parser.add_argument("--controller", default=None, metavar="NAME",
                        help="drive the twin with a controller instead of an input schedule: energy-pump, lqr, "
                             "swingup-balance (sampled as the firmware samples; see --control-period)")
    parser.add_argument("--control-period", type=float, default=0.025, metavar="S",
                        help="the controller's sample period (default 0.025, the firmware's)")
    parser.add_argument("--init", default=None, metavar="STATE",
                        help='initial state by name, the rest zero (default: at rest, hanging; with --sequence '
                             'the file\'s "x0" if it has one), e.g. "theta=3.0,theta_dot=0.1"')
    parser.add_argument("--duration", type=float, default=10.0, metavar="S", help="seconds (default 10)")
    parser.add_argument("--dt", type=float, default=1e-3, metavar="S", help="physics step (default 0.001)")
    parser.add_argument("--method", choices=("rk4", "euler", "reference"), default="rk4")
    parser.add_argument("--out", default="simulation.csv", metavar="FILE.csv", help="(default simulation.csv)")
    parser.add_argument("--plot", default="simulation.png", metavar="FILE.png",
                        help="Figure 3 here, Figure 2 as FILE_motor.png (default simulation.png; 'none' to skip)")


def run(args) -> int:
    from ..sim.rollout import parse_state, simulate
    params = params_from_args(args)
    sched = schedule_from_args(args)
    x0 = parse_state(args.init)
    if not math.isfinite(args.duration) or args.duration <= 0:
        raise ScheduleError(f"--duration {args.duration}: must be a positive number of seconds")
    if args.controller:
        from ..control.base import run as run_controller
        from ..control.catalog import make_controller
        if args.keys or args.actions or args.voltage or args.sequence:
            raise ScheduleError("--controller drives the twin itself: give no --keys/--actions/--voltage/--sequence")
        tr = run_controller(make_controller(args.controller, params), params, x0, duration=args.duration,
                            dt=args.dt, sample_period=args.control_period, idle=args.idle)
    else:
        tr = simulate(params, x0, sched, duration=args.duration, dt=args.dt, method=args.method, idle=args.idle)
    tr.to_csv(args.out)
    written = [args.out]
    if args.plot and args.plot != "none":
        from ..viz.figures import save_figures
        written += [str(p) for p in save_figures(tr, args.plot)]
    e0, e1 = tr.energy[0], tr.energy[-1]
    print(f"simulated {args.duration:g} s at dt = {args.dt:g} s ({args.method}), {len(tr)} rows; "
          f"final x = {100 * tr.x[-1]:.2f} cm, theta = {math.degrees(tr.theta[-1]):.1f} deg; "
          f"energy {e0:.4f} -> {e1:.4f} J")
    print("wrote " + ", ".join(str(Path(w)) for w in written))
    return 0

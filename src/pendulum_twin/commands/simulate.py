"""``pendulum-twin simulate``: one run from the command line -> CSV and figures."""

from __future__ import annotations

import math
from pathlib import Path

from ..checks import positive
from ..device.clock import SAMPLE_PERIOD
from ..errors import PendulumTwinError, ScheduleError
from ._options import add_param_options, params_from_args


def add_input_options(parser, voltage: bool = True) -> None:
    """--keys / --actions / --voltage / --sequence and --idle (shared with play, which
    sends pulses only: ``voltage=False`` leaves --voltage out of its options and help)."""
    g = parser.add_argument_group("inputs (one of)")
    src = g.add_mutually_exclusive_group()
    src.add_argument("--keys", help='key presses at times [s], e.g. "0.5:a,1.2:l" (a s d f left, ; l k j right)')
    src.add_argument("--actions", help='Lab action indices, one per --action-period, e.g. "0,3,0,7"')
    if voltage:
        src.add_argument("--voltage", help='volts from each time on, e.g. "0:6,0.5:0" (brake/coast allowed)')
    else:
        parser.set_defaults(voltage=None)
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
    # "is not None": an empty --keys '' is refused as ',,,' is, not taken as no input
    if args.keys is not None:
        return sch.parse_keys(args.keys, args.idle)
    if args.actions is not None:
        return sch.parse_actions(args.actions, args.action_period, args.idle)
    if getattr(args, "voltage", None) is not None:
        return sch.parse_voltage(args.voltage, args.idle)
    if args.sequence is not None:
        sched, x0 = sch.load_sequence(args.sequence, args.idle, with_x0=True)
        if x0 is not None and not getattr(args, "init", None):
            from ..physics.layout import STATE_NAMES
            args.init = ",".join(f"{n}={float(v)!r}" for n, v in zip(STATE_NAMES, x0))
        return sched
    return sch.Schedule(idle=args.idle)


def describe_inputs(args) -> str:
    """One line saying what drives the run (the CSV's ``inputs`` metadata line): the
    controller or the schedule option as given, the idle driver and --init."""
    if getattr(args, "controller", None):
        text = f"--controller {args.controller} sampled every {args.control_period:g} s"
    else:
        given = [(flag, getattr(args, flag, None)) for flag in ("keys", "actions", "voltage", "sequence")]
        flag, value = next(((f, v) for f, v in given if v is not None), (None, None))
        text = "no input" if flag is None else f"--{flag} {value}"
        if flag == "actions":
            text += f" every {args.action_period:g} s"
    text += f"; idle {args.idle}"
    return text + (f"; initial state {args.init}" if getattr(args, "init", None) else "; from rest")


def add_arguments(parser) -> None:
    add_param_options(parser)
    add_input_options(parser)
    parser.add_argument("--controller", default=None, metavar="NAME",
                        help="drive the twin with a controller instead of an input schedule: energy-pump, lqr, "
                             "swingup-balance (sampled as the firmware samples; see --control-period)")
    parser.add_argument("--control-period", type=float, default=SAMPLE_PERIOD, metavar="S",
                        help=f"the controller's sample period (default {SAMPLE_PERIOD}, the firmware's)")
    parser.add_argument("--init", default=None, metavar="STATE",
                        help='initial state by name, the rest zero (default: at rest, hanging; with --sequence '
                             'the file\'s "x0" if it has one), e.g. "theta=3.0,theta_dot=0.1"; |x| at most the '
                             'track\'s half length')
    parser.add_argument("--duration", type=float, default=10.0, metavar="S", help="seconds (default 10)")
    parser.add_argument("--dt", type=float, default=1e-3, metavar="S",
                        help="physics step (default 0.001; at most 1/40 of the small-swing period for rk4, "
                             "about 0.025 s, 1/80 for euler)")
    parser.add_argument("--method", choices=("rk4", "euler", "reference"), default="rk4")
    parser.add_argument("--max-rows", type=int, default=MAX_ROWS, metavar="N",
                        help=f"refuse a run of more than N rows (duration / dt + 1; default {MAX_ROWS:,}, "
                             "about 0.5 GB in memory and 0.35 GB of CSV)")
    parser.add_argument("--out", default="simulation.csv", metavar="FILE.csv", help="(default simulation.csv)")
    parser.add_argument("--plot", default=None, metavar="FILE.png",
                        help="Figure 3 here, Figure 2 as FILE_motor.png (default: beside --out, its name with "
                             ".png, simulation.png for the default --out; none with --out -; 'none' to skip)")


#: Default of --max-rows: 2 M rows (200 s at the default 1 ms step).
MAX_ROWS = 2_000_000
#: The largest fixed step of each method, as a fraction of the small-swing period: above
#: it a passive run may gain energy (tests/test_faults.py checks both presets at it).
DT_PER_PERIOD = {"rk4": 1 / 40, "euler": 1 / 80}


def check_run(args, params) -> None:
    """--duration, --dt, --control-period and the run's size, checked before any work."""
    from ..sim.rollout import check_run_size
    for name in ("duration", "dt", "control_period"):
        positive(f"--{name.replace('_', '-')}", getattr(args, name), unit="s", error=ScheduleError)
    if args.duration < args.dt:
        raise ScheduleError(f"--duration {args.duration:g} s is shorter than --dt {args.dt:g} s: not one step "
                            "would be simulated; expected a duration of at least one step")
    if args.method != "reference":
        dt_max = DT_PER_PERIOD[args.method] * params.small_swing_period
        if params.motor.inductance > 0:
            dt_max = min(dt_max, params.motor.inductance / params.motor.resistance)
        if args.dt > dt_max:
            raise ScheduleError(f"--dt {args.dt:g}: above {dt_max:.3g} s (1/{round(1 / DT_PER_PERIOD[args.method])} of the small-swing period"
                                f"{' or L/R' if params.motor.inductance > 0 else ''}) the fixed-step {args.method} "
                                "does not resolve the swing (a passive run gains energy); expected a smaller --dt "
                                "or --method reference")
    steps = round(args.duration / args.dt)
    if abs(steps * args.dt - args.duration) > 1e-9 * args.duration:
        import logging
        logging.getLogger(__name__).warning(
            f"--duration {args.duration:g} s is not a whole number of --dt {args.dt:g} s steps: the run is "
            f"{steps} steps, {steps * args.dt:g} s")
    if args.max_rows < 1:
        raise ScheduleError(f"--max-rows {args.max_rows}: must be >= 1")
    try:
        check_run_size(args.duration / args.dt + 1, args.max_rows, "--duration or --dt")
    except PendulumTwinError as exc:
        rest = str(exc).replace("duration: the run would be", "would be", 1).replace("(or max_rows)", "(or --max-rows)")
        raise ScheduleError(f"--duration {args.duration:g} s at --dt {args.dt:g} s {rest}") from None


def default_plot(args) -> str:
    """--plot when not given: --out's name with ``.png`` (``run.csv`` -> ``run.png``, so a
    run written elsewhere never overwrites another run's ``simulation.png``); ``none``
    when the CSV goes to stdout (``--out -``)."""
    if getattr(args, "_to_stdout", False):
        return "none"
    return str(Path(args.out).with_suffix(".png"))


def check_outputs(args) -> None:
    """--out (a .csv) and --plot (and FILE_motor.png) writable, of the format written, none
    of them an input nor another output, before any work."""
    from ..outputs import CSV_SUFFIXES, FIGURE_SUFFIXES
    from ._options import check_command_outputs
    if args.plot is None:
        args.plot = default_plot(args)
    outputs = [("out", args.out, CSV_SUFFIXES)]
    if args.plot and args.plot != "none":
        outputs += [("plot", args.plot, FIGURE_SUFFIXES), ("plot", motor_path(args.plot), FIGURE_SUFFIXES)]
    check_command_outputs(args, outputs)


def motor_path(plot) -> Path:
    p = Path(plot)
    return p.with_name(f"{p.stem}_motor{p.suffix or '.png'}")


def write_figures(tr, plot, title: str = "") -> list[Path]:
    """viz.figures.save_figures through temporary files: FILE and FILE_motor, both or neither."""
    import matplotlib.pyplot as plt

    from ..outputs import atomic_write
    from ..viz.figures import figure_motor, figure_pendulum
    paths = [Path(plot), motor_path(plot)]
    with atomic_write(paths[0], "plot") as a, atomic_write(paths[1], "plot") as b:
        for fig, p in ((figure_pendulum(tr, title), a), (figure_motor(tr, title), b)):
            try:
                fig.savefig(p, dpi=110)
            finally:
                plt.close(fig)
    return paths


def run(args) -> int:
    import logging
    import time

    from ..outputs import atomic_write
    from ..sim.rollout import parse_state, simulate
    log = logging.getLogger(__name__)
    params = params_from_args(args)
    meta = params.meta
    log.debug("parameters: %s (%s)", args.params or f"preset {args.preset or 'default'}",
              meta.source if meta is not None and meta.source else "no [meta] source")
    sched = schedule_from_args(args)
    x0 = parse_state(args.init, params)
    log.debug("inputs: %s; %d pulses", describe_inputs(args), len(sched.pulses))
    check_run(args, params)
    if args.controller and any(v is not None for v in (args.keys, args.actions, args.voltage, args.sequence)):
        raise ScheduleError("--controller drives the twin itself: give no --keys/--actions/--voltage/--sequence")
    if args.controller:
        from ..physics.param_checks import check_swing
        check_swing(params, f"--controller {args.controller} (it plans with the rod's swing)")
    check_outputs(args)
    log.debug("writing %s and %s", args.out, "no figure" if args.plot == "none" else
              f"{args.plot}, {motor_path(args.plot)}")
    t0 = time.perf_counter()
    if args.controller:
        from ..control.base import run as run_controller
        from ..control.catalog import make_controller
        tr = run_controller(make_controller(args.controller, params), params, x0, duration=args.duration,
                            dt=args.dt, sample_period=args.control_period, idle=args.idle)
    else:
        from ..sim.schedule import check_against
        flag = next((f for f in ("keys", "actions", "voltage", "sequence") if getattr(args, f, None) is not None),
                    "inputs")
        check_against(sched, params.drive.supply_voltage, None, flag)  # before the run: a voltage beyond the supply
        tr = simulate(params, x0, sched, duration=args.duration, dt=args.dt, method=args.method, idle=args.idle)
    log.debug("ran %d steps (%s) in %.3f s", len(tr) - 1, args.controller or args.method, time.perf_counter() - t0)
    with atomic_write(args.out, "out") as tmp:
        tr.to_csv(tmp, inputs=describe_inputs(args))  # '# key: value' lines first: pandas.read_csv(comment='#')
    written = [args.out]
    if args.plot and args.plot != "none":
        written += [str(p) for p in write_figures(tr, args.plot)]
    e0, e1 = tr.energy[0], tr.energy[-1]
    print(f"simulated {float(tr.t[-1]):g} s at dt = {args.dt:g} s ({args.method}), {len(tr)} rows; "
          f"final x = {100 * tr.x[-1]:.2f} cm, theta = {math.degrees(tr.theta[-1]):.1f} deg; "
          f"energy {e0:.4f} -> {e1:.4f} J")
    print("wrote " + ", ".join(str(Path(w)) for w in written))
    return 0

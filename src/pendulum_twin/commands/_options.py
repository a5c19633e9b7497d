"""Options shared by the subcommands that run the twin (--preset, --params, --set).

Imports nothing heavy at module level: every command module is imported to build the
parser, so ``pendulum-twin --help`` stays fast."""

from __future__ import annotations

import argparse
import sys


def add_param_options(parser: argparse.ArgumentParser, default: str | None = None) -> None:
    """--preset / --params / --set, shared by every subcommand that runs the twin.

    default : the command's own default preset (None: :func:`default_preset`, rig)."""
    g = parser.add_argument_group("parameters")
    name = default or "rig, the calibrated real rig, if shipped, else lab1"
    g.add_argument("--preset", default=None,
                   help=f"named parameter set (default: {name}); with --params, the set that completes the file")
    g.add_argument("--params", metavar="FILE.toml",
                   help=f"parameter file; entries it lacks come from --preset (default {default or 'rig'}), "
                        "and are listed")
    g.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one parameter (repeatable), e.g. --set pendulum.length=0.3")


def params_from_args(args: argparse.Namespace, quiet: bool = False, default: str | None = None):
    """The parameter set of --preset / --params / --set.  A --params file that lacks
    entries is completed from --preset (or the default preset) and the completion is
    reported on stderr (one line) unless ``quiet``."""
    from ..physics.param_files import default_preset, parse_assignments, preset
    from ..sim.param_file import load_params_completed
    name = args.preset or default or default_preset()
    if args.params:
        p, missing = load_params_completed(args.params, preset(name))
        if missing and not quiet:
            shown = ", ".join(missing[:6]) + (f" and {len(missing) - 6} more" if len(missing) > 6 else "")
            print(f"--params {args.params}: {len(missing)} parameter(s) not in the file taken from preset "
                  f"{name}{'' if args.preset else ' (the default)'}: {shown}", file=sys.stderr)
    else:
        p = preset(name)
    return p.replace(parse_assignments(args.set)) if args.set else p


#: Attributes of a command's arguments that name a file it reads, and how a message names each.
INPUT_FLAGS = (("params", "the --params file"), ("rig_params", "the --rig-params file"),
               ("sequence", "the --sequence file"), ("recording", "the recording"),
               ("recordings", "a recording"), ("replay", "the --replay file"), ("spec", "the specification"))


def inputs_of(args: argparse.Namespace) -> list[tuple[str, object]]:
    """The files a command reads, from its arguments (:data:`INPUT_FLAGS`), for
    :func:`pendulum_twin.outputs.check_distinct`: no output may be one of them."""
    return [(what, getattr(args, name)) for name, what in INPUT_FLAGS if getattr(args, name, None)]


def check_command_outputs(args: argparse.Namespace, outputs) -> None:
    """Every output of the command (``(argument, path, suffixes)``) checked before any work
    and against its inputs (:func:`pendulum_twin.outputs.check_outputs`)."""
    from ..outputs import check_outputs
    check_outputs(outputs, inputs_of(args))


def add_progress_option(parser: argparse.ArgumentParser) -> None:
    """--no-progress, for a subcommand with a long run (its bar is on stderr, see
    :mod:`pendulum_twin.progress`)."""
    parser.add_argument("--no-progress", action="store_true",
                        help="no progress bar (there is none either with -q, when stderr is not a terminal "
                             "or without tqdm, the extra 'progress')")


def progress_wanted(args: argparse.Namespace) -> bool:
    """Whether the command shows progress bars: not with ``-q``, nor with ``--no-progress``
    before or after the subcommand (tqdm itself leaves them out when stderr is no terminal)."""
    return not (getattr(args, "quiet", False) or getattr(args, "no_progress", False)
                or getattr(args, "no_progress_global", False))


def add_rig_truth_options(group) -> None:
    """--disturbance, --accel-noise, --truth: the virtual rig's vibration, its accelerometer's
    noise and its true state (``virtual-rig`` and ``live --virtual``)."""
    group.add_argument("--disturbance", type=float, default=0.0, metavar="NM",
                       help="rms [N m] of a random torque on the rod at the pivot, band-limited to "
                            "3 Hz: the rig's vibration, so that a rod is kept up by control, not by "
                            "resting on the pivot's dry friction (default 0: none; the rig preset's "
                            "pivot friction is 0.0016 N m)")
    group.add_argument("--accel-noise", type=float, default=None, metavar="COUNTS",
                       help="the accelerometer's noise [counts rms] (default: the parameters' "
                            "sensors.accel_noise)")
    group.add_argument("--truth", metavar="FILE.csv",
                       help="write the rig's true state at each line it emits (t [s, the board's "
                            "clock], x, x_dot, theta, theta_dot); an existing file is refused "
                            "unless --overwrite")


def check_rig_truth_options(args, virtual: bool = True) -> None:
    """The flags of :func:`add_rig_truth_options` checked before anything starts (a clear
    error naming the flag); ``virtual`` False: a real rig, where none of them applies."""
    from ..checks import positive
    from ..errors import ParameterError
    from ..rig.virtual import check_truth_path

    if not virtual:
        given = [flag for flag, v in (("--disturbance", args.disturbance != 0.0),
                                      ("--accel-noise", args.accel_noise is not None),
                                      ("--truth", args.truth is not None)) if v]
        if given:
            raise ParameterError(f"{', '.join(given)}: {'is' if len(given) == 1 else 'are'} for a virtual "
                                 "rig (--virtual); a real rig's vibration, noise and true state are its own")
        return
    positive("--disturbance", args.disturbance, unit="N m", allow_zero=True, error=ParameterError)
    if args.accel_noise is not None:
        positive("--accel-noise", args.accel_noise, unit="counts", allow_zero=True, error=ParameterError)
    if args.truth is not None:
        check_truth_path(args.truth, args.overwrite)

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

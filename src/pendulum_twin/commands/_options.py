"""Options shared by the subcommands that run the twin (--preset, --params, --set)."""

from __future__ import annotations

import argparse

from ..physics.params import default_preset, load_params, parse_assignments, preset


def add_param_options(parser: argparse.ArgumentParser) -> None:
    """--preset / --params / --set, shared by every subcommand that runs the twin."""
    g = parser.add_argument_group("parameters")
    src = g.add_mutually_exclusive_group()
    src.add_argument("--preset", default=None, help="named parameter set (default: rig if shipped, else lab1)")
    src.add_argument("--params", metavar="FILE.toml", help="parameter file (missing entries from lab1)")
    g.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one parameter (repeatable), e.g. --set pendulum.length=0.3")


def params_from_args(args: argparse.Namespace):
    p = load_params(args.params) if args.params else preset(args.preset or default_preset())
    return p.replace(parse_assignments(args.set)) if args.set else p

"""The ``pendulum-twin`` command.  Each subcommand is a thin shell over the library.

Subcommands register themselves in :data:`COMMANDS` (name -> (module, help)); a module
provides ``add_arguments(parser)`` and ``run(args) -> int``.  Modules are imported only
when their subcommand runs, so ``pendulum-twin simulate`` never imports pygame.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from .errors import PendulumTwinError

#: subcommand -> (module implementing it, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "play": ("pendulum_twin.commands.play", "the interactive twin: a window with the rig's keys, live plots, recording, replay"),
    "simulate": ("pendulum_twin.commands.simulate", "simulate a run and write its CSV and figures"),
    "params": ("pendulum_twin.commands.params", "print a parameter set as TOML"),
    "fit": ("pendulum_twin.commands.fit", "fit the twin's parameters to rig recordings"),
    "replay": ("pendulum_twin.commands.replay", "simulate a rig recording from its pulses and compare"),
    "validate": ("pendulum_twin.commands.validate", "check the twin against theory; write report.md and report.html"),
    "virtual-rig": ("pendulum_twin.commands.virtual_rig", "a virtual ESP32 rig on a pseudo-terminal"),
    "live": ("pendulum_twin.commands.live", "connect to the rig: send keys, record, shadow twin"),
    "control": ("pendulum_twin.commands.control", "swing-up key sequences, LQR and pulse balance"),
}


#: Library argument names whose command-line flag is not ``--`` + the name with dashes.
FLAGS = {"x0": "--init", "assignments": "--set", "free": "--free"}


def flag_message(exc: PendulumTwinError) -> str:
    """The error's message with the library's argument name replaced by its flag
    (``"keys: token 2 ..."`` -> ``"--keys: token 2 ..."``)."""
    text = str(exc)
    arg = getattr(exc, "argument", None)
    if arg and text.startswith(arg):
        text = FLAGS.get(arg, "--" + arg.replace("_", "-")) + text[len(arg):]
    return text


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pendulum-twin",
                                     description="A digital twin of the Lab-1 cart-pendulum rig. "
                                                 "Run `pendulum-twin COMMAND -h` for a command's options.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_) in COMMANDS.items():
        sp = sub.add_parser(name, help=help_, description=help_)
        sp.set_defaults(_module=module)
        importlib.import_module(module).add_arguments(sp)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not args.command:
        parser.print_help()
        return 2
    try:
        return int(importlib.import_module(args._module).run(args) or 0)
    except PendulumTwinError as exc:
        print(f"pendulum-twin {args.command}: error: {flag_message(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())

"""``pendulum-twin params``: print a parameter set as TOML (the names --set takes)."""

from ._options import add_param_options, params_from_args


def add_arguments(parser) -> None:
    add_param_options(parser)


def run(args) -> int:
    p = params_from_args(args)
    print(p.to_toml("pendulum-twin parameters (SI units); each line is section.key for --set"), end="")
    return 0

"""``pendulum-twin params``: print a parameter set as TOML (the names --set takes).

Each value's comment ends with "(fitted, +/- sigma)" for a value the set's ``[meta]``
lists as fitted, "(a guess)" for a built-in guess the set did not change
(``physics.param_files.mark``); the ``[meta]`` table (where the set came from) is printed first.
"""

from ._options import add_param_options, params_from_args


def add_arguments(parser) -> None:
    add_param_options(parser)


def run(args) -> int:
    from ..physics.param_files import to_toml
    p = params_from_args(args)
    print(to_toml(p, "pendulum-twin parameters (SI units); each line of the parameter tables is section.key "
                  "for --set"), end="")
    return 0

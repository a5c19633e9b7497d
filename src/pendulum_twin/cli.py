"""The ``pendulum-twin`` command.  Each subcommand is a thin shell over the library.

Subcommands register themselves in :data:`COMMANDS` (name -> (module, help)); a module
provides ``add_arguments(parser)`` and ``run(args) -> int``.  Modules are imported only
when their subcommand runs, so ``pendulum-twin simulate`` never imports pygame.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import os
import shutil
import sys
import tempfile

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
    "sweep": ("pendulum_twin.commands.sweep", "parameter studies and robustness runs, in-process or on a Dask cluster"),
    "serve": ("pendulum_twin.commands.serve", "the remote lab: the twin and the rig in a browser, for a whole class"),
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
    return one_line(text)


def one_line(text: str) -> str:
    """``text`` on one line: a newline or another control character quoted from the
    user's input is shown escaped (``\\n``), so an error is always one line."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in text)


#: the shells ``--print-completion`` writes a script for (shtab's)
COMPLETION_SHELLS = ("bash", "zsh", "tcsh")


class _PrintCompletion(argparse.Action):
    """``--print-completion SHELL``: shtab's script for the whole parser, printed; shtab
    is imported only here (the parser is built without it)."""

    def __init__(self, option_strings, dest, **kwargs):
        super().__init__(option_strings, dest, nargs=None, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        from .errors import MissingExtraError, require
        try:
            shtab = require("shtab", "completion")
        except MissingExtraError as exc:
            parser.exit(2, f"pendulum-twin: error: {exc}\n")
        _mark_paths(parser, shtab)
        sys.stdout.write(shtab.complete(parser, shell=values))
        parser.exit(0)


def _mark_paths(parser: argparse.ArgumentParser, shtab) -> None:
    """Options and arguments that name a file (metavar ``FILE...``, ``X.csv``, ``SPEC.toml``)
    or a folder (``DIR``) complete paths."""
    for action in parser._actions:
        meta = str(action.metavar or "")
        if meta == "DIR":
            action.complete = shtab.DIRECTORY  # type: ignore[attr-defined]
        elif "FILE" in meta or os.path.splitext(meta)[1] in (".csv", ".toml", ".json", ".png", ".parquet"):
            action.complete = shtab.FILE  # type: ignore[attr-defined]
        if isinstance(action, argparse._SubParsersAction):
            for sp in action.choices.values():
                _mark_paths(sp, shtab)


def build_parser() -> argparse.ArgumentParser:
    from ._version import __version__
    parser = argparse.ArgumentParser(prog="pendulum-twin",
                                     description="A digital twin of the Lab-1 cart-pendulum rig. "
                                                 "Run `pendulum-twin COMMAND -h` for a command's options.")
    parser.add_argument("--version", action="version", version=f"pendulum-twin {__version__}")
    parser.add_argument("--print-completion", action=_PrintCompletion, choices=COMPLETION_SHELLS, metavar="SHELL",
                        help="print a tab-completion script for bash, zsh or tcsh and exit (the extra "
                             "'completion'; e.g. pendulum-twin --print-completion bash > "
                             "~/.local/share/bash-completion/completions/pendulum-twin)")
    noise = parser.add_mutually_exclusive_group()
    noise.add_argument("-q", "--quiet", action="store_true",
                       help="only errors: no summaries, no messages, no progress bars (what a command "
                            "writes to stdout as its output, `params` or `--out -`, still goes there)")
    noise.add_argument("-v", "--verbose", action="store_true",
                       help="progress detail: the library's debug messages on stderr (logger 'pendulum_twin')")
    # its own dest: a subcommand's --no-progress default would overwrite this one's value
    parser.add_argument("--no-progress", dest="no_progress_global", action="store_true",
                        help="no progress bars on stderr (-q leaves them out too; so does a stderr that is "
                             "not a terminal)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_) in COMMANDS.items():
        sp = sub.add_parser(name, help=help_, description=help_)
        sp.set_defaults(_module=module)
        importlib.import_module(module).add_arguments(sp)
    _mark_out_suffixes(parser)
    return parser


def _mark_out_suffixes(parser: argparse.ArgumentParser) -> None:
    """Each (sub)parser with an ``--out`` option remembers the suffix of its metavar
    (``FILE.csv`` -> ``.csv``) as the default ``_out_suffix``: the format ``--out -``
    writes to stdout.  An ``--out`` of a folder (``DIR``) or of any format (``FILE``)
    gets none, and ``--out -`` is refused there."""
    for action in parser._actions:
        if "--out" in action.option_strings:
            suffix = os.path.splitext(str(action.metavar or ""))[1]
            parser.set_defaults(_out_suffix=suffix)
        if isinstance(action, argparse._SubParsersAction):
            for sp in action.choices.values():
                _mark_out_suffixes(sp)


#: the library's logger: commands and library modules log through its children
LOGGER = "pendulum_twin"


class _StderrHandler(logging.StreamHandler):
    """A handler writing to the ``sys.stderr`` of when the command started (a test's
    capture included; not the null stream ``-q`` puts in its place for the command)."""

    def __init__(self):
        super().__init__()
        self._target = sys.stderr

    @property
    def stream(self):
        return self._target

    @stream.setter
    def stream(self, value):
        pass


#: Commands whose stdout is their output (a TOML, a port to connect to), kept under -q.
STDOUT_IS_OUTPUT = ("params", "virtual-rig")


@contextlib.contextmanager
def _quiet(on: bool, keep_stdout: bool):
    """``-q``: the command's own messages (stdout, unless it is the command's output, and
    stderr) go nowhere; errors are printed by :func:`main` after, on the real stderr, and
    the logger's handler keeps the real stderr for ERROR records."""
    if not on:
        yield
        return
    with open(os.devnull, "w") as null, contextlib.redirect_stderr(null):
        if keep_stdout:
            yield
        else:
            with contextlib.redirect_stdout(null):
                yield


@contextlib.contextmanager
def _logging_level(quiet: bool, verbose: bool):
    """The ``pendulum_twin`` logger at ERROR (-q), DEBUG (-v) or INFO, printing
    ``pendulum-twin: message`` on stderr, for the duration of one command (restored after:
    ``main`` may be called in-process, by a test or a notebook)."""
    log = logging.getLogger(LOGGER)
    before, handler = log.level, _StderrHandler()
    handler.setFormatter(logging.Formatter("pendulum-twin: %(message)s"))
    log.setLevel(logging.ERROR if quiet else logging.DEBUG if verbose else logging.INFO)
    log.addHandler(handler)
    try:
        yield
    finally:
        log.removeHandler(handler)
        log.setLevel(before)


class _Renamed:
    """stderr with the temporary file of ``--out -`` shown as ``-`` (the command's "wrote ...")."""

    def __init__(self, stream, old: str):
        self._stream, self._old = stream, old

    def write(self, text: str) -> int:
        return self._stream.write(text.replace(self._old, "-"))

    def flush(self) -> None:
        self._stream.flush()

    def __getattr__(self, name: str):  # isatty, encoding, ...: the stream's
        return getattr(self._stream, name)


def _run_to_stdout(args, run, stdout=None) -> int:
    """``--out -``: run the command with ``--out`` a temporary file of its format, its own
    messages on stderr, then copy the file to ``stdout`` (default ``sys.stdout``; nothing
    when the command failed).  ``args._to_stdout`` tells the command (its other outputs'
    defaults do not follow the temporary name)."""
    from .errors import OutputError
    suffix = getattr(args, "_out_suffix", "")
    if not suffix:
        raise OutputError(f"out -: {args.command} does not write its output as one file to stdout; "
                          "expected a file name", argument="out")
    with tempfile.TemporaryDirectory(prefix="pendulum-twin-") as folder:
        tmp = os.path.join(folder, "stdout" + suffix)
        args.out, args._to_stdout = tmp, True
        with contextlib.redirect_stdout(_Renamed(sys.stderr, tmp)):
            code = int(run(args) or 0)
        if code == 0 and os.path.exists(tmp):
            out = stdout or sys.stdout
            with open(tmp, encoding="utf-8") as f:
                shutil.copyfileobj(f, out)
            out.flush()
    return code


def _options(parser: argparse.ArgumentParser, taking: set, every: set) -> None:
    for action in parser._actions:
        every.update(action.option_strings)
        if action.option_strings and action.nargs is None:
            taking.update(action.option_strings)
        if isinstance(action, argparse._SubParsersAction):
            for sp in action.choices.values():
                _options(sp, taking, every)


def join_dash_values(parser: argparse.ArgumentParser, argv: list[str]) -> list[str]:
    """``--keys -1:a`` as ``--keys=-1:a``: a value that starts with a dash (and is no
    option) given to an option that takes one, so that argparse hands it to the option's
    own check (which names what is wrong with it) instead of reading it as a flag."""
    taking: set[str] = set()
    every: set[str] = set()
    _options(parser, taking, every)
    out, i = [], 0
    while i < len(argv):
        tok = argv[i]
        if tok == "--":
            out += argv[i:]
            break
        nxt = argv[i + 1] if i + 1 < len(argv) else None
        if tok in taking and nxt is not None and nxt.startswith("-") and nxt != "-" \
                and nxt.split("=", 1)[0] not in every:
            out.append(f"{tok}={nxt}")
            i += 2
            continue
        out.append(tok)
        i += 1
    return out


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    argv = join_dash_values(parser, list(sys.argv[1:] if argv is None else argv))
    args = parser.parse_args(argv)
    if not args.command:
        parser.print_help()
        return 2
    stdout = sys.stdout
    try:
        with _logging_level(args.quiet, args.verbose), _quiet(args.quiet, args.command in STDOUT_IS_OUTPUT):
            run = importlib.import_module(args._module).run
            if getattr(args, "out", None) == "-":
                code = _run_to_stdout(args, run, stdout)
            else:
                code = int(run(args) or 0)
            sys.stdout.flush()  # here, where a closed pipe is caught, not at the interpreter's exit
            stdout.flush()
            return code
    except PendulumTwinError as exc:
        print(f"pendulum-twin {args.command}: error: {flag_message(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # stdout closed early (``--out - | head``): not an error of ours, no traceback
        _silence_stdout()
        return 128 + 13  # as a shell reports a process ended by SIGPIPE


def _silence_stdout() -> None:
    """Point stdout at the null device, so that the interpreter's flush at exit does not
    raise on the closed pipe again (the Python documentation's recipe for SIGPIPE)."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
    finally:
        os.close(devnull)


if __name__ == "__main__":
    sys.exit(main())

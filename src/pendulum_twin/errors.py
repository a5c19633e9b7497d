"""The project's exceptions: each names the bad thing, its value and what was expected."""


class PendulumTwinError(Exception):
    """Base class of every error this package raises on purpose.

    ``argument``: the library's name of the argument at fault, when there is one; the
    message then starts with it (``"keys: token 2 ..."``) and the command line replaces
    it with its flag (``"--keys: token 2 ..."``, :func:`pendulum_twin.cli.flag_message`).
    """

    def __init__(self, *args, argument: str | None = None):
        super().__init__(*args)
        self.argument = argument


class ParameterError(PendulumTwinError, ValueError):
    """A parameter name is unknown or its value is non-finite or non-physical."""


class ScheduleError(PendulumTwinError, ValueError):
    """A --keys / --actions / --voltage schedule or an input array is malformed."""


class SimulationError(PendulumTwinError, RuntimeError):
    """A run turned non-finite; the message names the time and the state."""


class ControllerError(PendulumTwinError, RuntimeError):
    """A controller raised or returned a bad command; the message names the sample."""


class RecordingError(PendulumTwinError, ValueError):
    """A recording file cannot be read or is unusable (names the file and the reason)."""


class InputError(PendulumTwinError, ValueError):
    """An input file is not what it should be: a folder, a device or a pipe, too large, UTF-16 or
    binary (names the file, what is wrong and what was expected; :mod:`pendulum_twin.inputs`)."""


class LinkError(PendulumTwinError, OSError):
    """The serial link to the rig failed (names the port and the reason)."""


class OutputError(PendulumTwinError, OSError):
    """An output path cannot be written (names the path and why, e.g. a file where a folder is needed)."""


class FirmwareBuildError(PendulumTwinError, RuntimeError):
    """The rig firmware's core cannot be compiled for the PC (no C++ compiler, or the build
    failed; the message says which and what to do)."""


class MissingExtraError(PendulumTwinError, ImportError):
    """An optional dependency is missing; the message names the extra to install."""


def require(module: str, extra: str):
    """Import an optional dependency or raise MissingExtraError naming the pip extra."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise MissingExtraError(
            f"'{module}' is not installed; install it with: pip install 'pendulum-twin[{extra}]'"
        ) from exc


class WebError(PendulumTwinError, ValueError):
    """A message of the remote lab's websocket is malformed, unknown, too large or too
    frequent, or a client may not do what it asked (names the field, the value and what
    was expected; :mod:`pendulum_twin.web.protocol`)."""

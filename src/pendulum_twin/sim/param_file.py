"""A user's parameter file: read through the checked reader, parsed by physics/.

The physics layer turns TOML text into :class:`~pendulum_twin.physics.params.Params`
(:func:`~pendulum_twin.physics.param_files.from_toml`); reading a file a user names is
done here, through :func:`pendulum_twin.inputs.read_text` (a regular UTF-8 file of at most
1 MiB, not a folder, a device, a pipe, UTF-16 or binary; a byte-order mark and CRLF
tolerated), so that physics/ imports nothing but itself and the errors.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import ParameterError
from ..inputs import MAX_SMALL_BYTES, read_text
from ..physics.param_files import from_toml
from ..physics.params import Params


def load_params(path: str | Path, base: Params | None = None) -> Params:
    """Read a TOML parameter file; missing entries come from ``base`` (the lab1 preset).

    Its ``[meta]`` table (optional) becomes ``.meta``; a bad field or an unknown schema
    version is a :class:`~pendulum_twin.errors.ParameterError` naming the file and the
    field.  :func:`load_params_completed` also says which entries came from ``base``."""
    return load_params_completed(path, base)[0]


def load_params_completed(path: str | Path, base: Params | None = None) -> tuple[Params, list[str]]:
    """:func:`load_params`, and the ``section.key`` names the file did not give (taken from
    ``base``), in file order."""
    path = Path(path)
    text = read_text(path, "a TOML parameter file", max_bytes=MAX_SMALL_BYTES, error=ParameterError)
    return from_toml(text, base, str(path))

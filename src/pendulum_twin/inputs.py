"""Input files: every file a user names is checked here before it is read (the read side of outputs.py).

A recording, a parameter file, a key-sequence file, a sweep specification: each is opened
through :func:`open_text` (a stream, for files read in chunks) or :func:`read_text` (the
whole text, for small files), which refuse, naming the file, what is wrong and what was
expected:

* a path that is not a regular file: a folder, a named pipe (a FIFO would block the
  read until a writer came), a device (``/dev/zero`` never ends, ``/dev/random`` neither),
  a socket.  The file is examined with ``stat`` first and opened non-blocking, then
  examined again through the open descriptor, so a path swapped between the two is
  caught too;
* a file larger than ``max_bytes`` (:data:`MAX_RECORDING_BYTES` for recordings,
  :data:`MAX_SMALL_BYTES` for the small text files): the message gives its size and the
  limit, so nothing reads without bound;
* a UTF-16 or UTF-32 text file (a byte-order mark, or NUL bytes in every other position):
  "looks like a UTF-16 text file: save it as UTF-8";
* a binary file (a NUL byte, or many bytes that are neither UTF-8 nor text in the first
  :data:`SNIFF_BYTES`): "is a binary file, not a text file".

Tolerated: a UTF-8 byte-order mark (stripped: spreadsheet programs write one) and CRLF or
CR line ends (read as ``\\n``).  No message quotes the file's content raw: where one
quotes content, it goes through :func:`quote` (at most :data:`QUOTE_CHARS` characters,
``repr`` of ASCII-safe text).

The error class is the caller's (``error=RecordingError``, ``ParameterError``, ...; by
default :class:`~pendulum_twin.errors.InputError`), with ``argument`` set to the library
name of the option when there is one, so the command line names the flag.  This module is
layer 0: it imports only :mod:`pendulum_twin.errors`.
"""

from __future__ import annotations

import codecs
import io
import os
import stat
from pathlib import Path
from typing import TextIO

from .errors import InputError, PendulumTwinError

#: Largest recording read by default [bytes] (512 MiB: about 12 million rows, 80 h at 25 ms).
MAX_RECORDING_BYTES = 512 * 2 ** 20
#: Largest parameter, sequence or sweep-specification file read by default [bytes] (1 MiB;
#: the shipped ones are a few kB).
MAX_SMALL_BYTES = 2 ** 20
#: Bytes examined at the start of a file to tell text from UTF-16 or binary.
SNIFF_BYTES = 8192
#: Most characters of a file's content a message quotes.
QUOTE_CHARS = 40

_KINDS = (
    (stat.S_ISDIR, "is a folder"),
    (stat.S_ISFIFO, "is a named pipe (FIFO), not a regular file"),
    (stat.S_ISCHR, "is a character device (like /dev/zero), not a regular file"),
    (stat.S_ISBLK, "is a block device, not a regular file"),
    (stat.S_ISSOCK, "is a socket, not a regular file"),
)


def quote(text: str, limit: int = QUOTE_CHARS) -> str:
    """``text`` as a message may show it: at most ``limit`` characters, non-ASCII and
    control characters escaped (``repr`` of ASCII-safe text), '...' when cut."""
    cut = text[:limit]
    shown = repr(cut.encode("ascii", "backslashreplace").decode("ascii"))
    return shown + ("..." if len(text) > limit else "")


def _size(n: int) -> str:
    """A byte count for a message: exact, and in KiB/MiB/GiB when large."""
    for unit, k in (("GiB", 3), ("MiB", 2), ("KiB", 1)):
        if n >= 1024 ** k:
            return f"{n} bytes ({n / 1024 ** k:.1f} {unit})"
    return f"{n} bytes"


def _fail(error: type[PendulumTwinError], argument: str | None, path, message: str) -> PendulumTwinError:
    return error(f"{path}: {message}", argument=argument)


def _check_stat(st: os.stat_result, path, what: str, max_bytes: int, error, argument) -> None:
    """Refuse anything but a regular file of at most ``max_bytes``."""
    mode = st.st_mode
    if not stat.S_ISREG(mode):
        why = next((text for test, text in _KINDS if test(mode)), "is not a regular file")
        raise _fail(error, argument, path, f"{why}; expected {what}")
    if st.st_size > max_bytes:
        raise _fail(error, argument, path, f"is {_size(st.st_size)}, larger than the {_size(max_bytes)} "
                                           f"allowed for {what}")


def check_input(path: str | os.PathLike, what: str = "a file", *, max_bytes: int = MAX_SMALL_BYTES,
                error: type[PendulumTwinError] = InputError, argument: str | None = None) -> Path:
    """Check, without opening it, that ``path`` is a regular file of at most ``max_bytes``.

    what : what the file should be, with its article ("a recording", "a TOML parameter
        file"); the messages say "expected <what>" and "<what> not found".
    Returns the path as a Path; raises ``error`` naming the file otherwise.
    """
    p = Path(os.fspath(path))
    try:
        st = os.stat(p)
    except (FileNotFoundError, NotADirectoryError):
        raise _fail(error, argument, p, f"not found; expected {what}") from None
    except OSError as exc:
        raise _fail(error, argument, p, f"cannot be examined ({exc.strerror or exc}); expected {what}") from None
    _check_stat(st, p, what, max_bytes, error, argument)
    return p


def _sniff(head: bytes, path, what: str, error, argument) -> None:
    """Refuse a UTF-16/UTF-32 or binary file from its first bytes ``head``."""
    def refuse(message):
        raise _fail(error, argument, path, message)

    if head.startswith((codecs.BOM_UTF32_LE, codecs.BOM_UTF32_BE)):
        refuse(f"looks like a UTF-32 text file (it starts with a UTF-32 byte-order mark); expected {what} "
               "in UTF-8: save it as UTF-8")
    if head.startswith((codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE)):
        refuse(f"looks like a UTF-16 text file (it starts with a UTF-16 byte-order mark); expected {what} "
               "in UTF-8: save it as UTF-8")
    nul = head.count(0)
    if nul:
        # UTF-16 text without a mark: ASCII characters are a NUL and a byte, so the NULs
        # fill about every other position and fall on one parity
        even = head[0::2].count(0)
        if len(head) >= 4 and nul >= len(head) // 4 and max(even, nul - even) >= 0.9 * nul:
            refuse(f"looks like a UTF-16 text file ({nul} of its first {len(head)} bytes are NUL, in every "
                   f"other position); expected {what} in UTF-8: save it as UTF-8")
        refuse(f"is a binary file, not a text file (a NUL byte at offset {head.index(0)}); expected {what}")
    # no NUL: still binary when many bytes are not UTF-8 or are control characters
    text = codecs.getincrementaldecoder("utf-8")(errors="replace").decode(head, final=False)
    bad = sum(1 for c in text if c == "\ufffd" or (c < " " and c not in "\t\n\r\f\v"))
    if text and bad > max(8, 0.1 * len(text)):
        refuse(f"is a binary file, not a text file ({bad} of its first {len(text)} characters are not "
               f"UTF-8 text); expected {what}")


def _open_checked(path, what: str, max_bytes: int, error, argument):
    """The file opened for binary reading after every check, at its start."""
    p = check_input(path, what, max_bytes=max_bytes, error=error, argument=argument)
    # non-blocking, so that a FIFO put in the file's place since the stat cannot hang the
    # open; the descriptor is examined again before anything is read
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0)
    try:
        fd = os.open(p, flags)
    except FileNotFoundError:
        raise _fail(error, argument, p, f"not found; expected {what}") from None
    except OSError as exc:
        raise _fail(error, argument, p, f"cannot be read ({exc.strerror or exc}); expected {what}") from None
    try:
        _check_stat(os.fstat(fd), p, what, max_bytes, error, argument)
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        raw = os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise
    try:
        _sniff(raw.read(SNIFF_BYTES), p, what, error, argument)
        raw.seek(0)
    except BaseException:
        raw.close()
        raise
    return p, raw


def open_text(path: str | os.PathLike, what: str = "a text file", *, max_bytes: int = MAX_RECORDING_BYTES,
              error: type[PendulumTwinError] = InputError, argument: str | None = None,
              errors: str = "replace") -> TextIO:
    """A checked file (see the module docstring) as a text stream, for reading in chunks.

    The stream decodes UTF-8 with a byte-order mark stripped and every line end read as
    ``\\n``; it reads lazily (memory as the caller's chunks).  ``errors``: what a byte
    that is not UTF-8 becomes past the checked start ("replace": U+FFFD, which a parser
    then refuses as it would any other bad field; "strict": UnicodeDecodeError).
    Use it as a context manager.  Raises ``error`` naming the file.
    """
    _, raw = _open_checked(path, what, max_bytes, error, argument)
    return io.TextIOWrapper(raw, encoding="utf-8-sig", errors=errors, newline=None)


def read_text(path: str | os.PathLike, what: str = "a text file", *, max_bytes: int = MAX_SMALL_BYTES,
              error: type[PendulumTwinError] = InputError, argument: str | None = None) -> str:
    """The whole text of a checked file (see the module docstring), UTF-8 with a byte-order
    mark stripped and every line end ``\\n``; at most ``max_bytes`` are read, even from a
    file that grows while it is read.  Raises ``error`` naming the file; a byte that is not
    UTF-8 is named by its offset and value."""
    p, raw = _open_checked(path, what, max_bytes, error, argument)
    with raw:
        try:
            data = raw.read(max_bytes + 1)
        except OSError as exc:
            raise _fail(error, argument, p, f"cannot be read ({exc.strerror or exc}); expected {what}") from None
    if len(data) > max_bytes:
        raise _fail(error, argument, p, f"grew past the {_size(max_bytes)} allowed for {what} while it was read")
    bom = len(codecs.BOM_UTF8) if data.startswith(codecs.BOM_UTF8) else 0
    try:
        text = data[bom:].decode("utf-8")
    except UnicodeDecodeError as exc:
        at = bom + exc.start  # the offset in the file
        raise _fail(error, argument, p, f"not a UTF-8 text file (byte {at} is 0x{data[at]:02x}, "
                                        f"not UTF-8); expected {what} in UTF-8: save it as UTF-8") from None
    return text.replace("\r\n", "\n").replace("\r", "\n")


__all__ = ["MAX_RECORDING_BYTES", "MAX_SMALL_BYTES", "check_input", "open_text", "read_text", "quote"]

"""Output files: checked before the work, written through a temporary file renamed at the end.

Every command that writes a file calls :func:`check_output` on each output before it
starts working (the folder exists and can be written, the path is not a folder nor a
device, the suffix is one the writer can write), and writes it inside
:func:`atomic_write`, which hands out a temporary path in the same folder (with the same
suffix, so matplotlib picks the same format) and renames it onto the final name only
when the writer returned: a run that is killed or fails leaves the old file, or none.

Errors are :class:`~pendulum_twin.errors.OutputError` with ``argument`` set to the
library name of the option (``"out"``, ``"plot"``), so the command line names the flag.
"""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from pathlib import Path
from typing import Iterable, Iterator, Mapping

from .errors import OutputError

#: Figure formats matplotlib's Agg/PDF/SVG/PS backends write (with pillow for jpg/tif/webp).
FIGURE_SUFFIXES: tuple[str, ...] = (".png", ".pdf", ".svg", ".svgz", ".jpg", ".jpeg", ".eps", ".ps",
                                    ".tif", ".tiff", ".webp")
CSV_SUFFIXES: tuple[str, ...] = (".csv",)
TOML_SUFFIXES: tuple[str, ...] = (".toml",)
JSON_SUFFIXES: tuple[str, ...] = (".json",)
#: What pygame saves a window's frame as (``play``/``live --screenshot``).
SCREENSHOT_SUFFIXES: tuple[str, ...] = (".png", ".jpg", ".jpeg", ".bmp", ".tga")


def _error(argument: str, path, message: str) -> OutputError:
    return OutputError(f"{argument} {path}: {message}", argument=argument)


def check_output(path: str | os.PathLike, argument: str = "out",
                 suffixes: Iterable[str] | None = None) -> Path:
    """Check that ``path`` can be written, before any work; return it as a Path.

    argument : the library name of the option (``"out"`` -> ``--out`` on the command line).
    suffixes : the suffixes the writer can write (case-insensitive), None for any.

    Raises OutputError naming the option, the path and what was expected when the path
    is a folder or a device, the suffix is not one of ``suffixes``, the folder does not
    exist, is not a folder or cannot be written (a temporary file is created there and
    removed, so the check holds for root and read-only file systems alike).
    """
    p = Path(os.fspath(path))
    if not str(p) or str(p).endswith(os.sep):
        raise _error(argument, path, "expected a file name, not a folder")
    try:
        st = os.stat(p)
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise _error(argument, path, f"cannot be examined ({exc.strerror or exc})") from None
    if st is not None:
        if stat.S_ISDIR(st.st_mode):
            raise _error(argument, path, "is a folder; expected a file name")
        if not stat.S_ISREG(st.st_mode):
            raise _error(argument, path, "is not a regular file (a device or a pipe); expected a file name")
    folder = p.parent
    if not folder.exists():
        raise _error(argument, path, f"the folder {folder} does not exist")
    if not folder.is_dir():
        raise _error(argument, path, f"{folder} is not a folder")
    if suffixes is not None:
        suffixes = tuple(suffixes)
        if p.suffix.lower() not in suffixes:
            raise _error(argument, path, f"unsupported file type '{p.suffix or '(none)'}'; expected one of "
                                         f"{', '.join(suffixes)}")
    remove_stale(p)
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=_temp_prefix(p), suffix=PROBE_SUFFIX)
    except OSError as exc:
        raise _error(argument, path, f"the folder {folder} cannot be written ({exc.strerror or exc})") from None
    os.close(fd)
    os.unlink(probe)
    return p


def check_outputs(outputs: Iterable[tuple[str, str | os.PathLike | None, Iterable[str] | None]],
                  inputs=()) -> list[Path]:
    """Every output of a command checked before any work, in one call: each by
    :func:`check_output` (argument, path, the suffixes its writer writes), then all of them
    by :func:`check_distinct` against each other and against the run's ``inputs``.
    An output of None, "" or "none" is skipped.  Returns the checked paths."""
    given = [(arg, path, sfx) for arg, path, sfx in outputs if path not in (None, "", "none")]
    checked = [check_output(path, arg, sfx) for arg, path, sfx in given]
    check_distinct([(arg, path) for arg, path, _ in given], inputs)
    return checked


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, argument: str = "out") -> Iterator[Path]:
    """Context manager: a temporary path beside ``path`` to write; renamed onto ``path``
    when the block ends without an exception, removed otherwise.

    The temporary file is ``.<name>.<pid>.<random>.tmp<suffix>`` in the same folder (the
    rename is atomic on one file system; the suffix kept, so matplotlib writes the same
    format); one left by a killed run is removed by the next write of the same output
    (:func:`remove_stale`).  An OSError while writing or renaming (a full disk) is an
    OutputError naming the option and the path; the old file is left as it was.
    """
    p = Path(os.fspath(path))
    remove_stale(p)
    try:
        fd, tmp = tempfile.mkstemp(dir=p.parent, prefix=_temp_prefix(p), suffix=_temp_suffix(p))
    except OSError as exc:
        raise _error(argument, path, f"cannot be written ({exc.strerror or exc})") from None
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.chmod(tmp_path, 0o666 & ~_umask())
        os.replace(tmp_path, p)
    except OSError as exc:
        _remove(tmp_path)
        if isinstance(exc, OutputError):
            raise
        raise _error(argument, path, f"writing failed ({exc.strerror or exc}); the old file, if any, "
                                     "is unchanged") from None
    except BaseException:
        _remove(tmp_path)
        raise


#: The suffix of the probe file :func:`check_output` creates and removes.
PROBE_SUFFIX = ".probe"
#: A temporary file whose writer's process id cannot be asked (Windows) is stale after this [s].
STALE_AFTER = 24 * 3600.0


def _temp_prefix(p: Path) -> str:
    """The start of every temporary name of output ``p``: ``.<name>.<pid>.``; the process id
    says whether the writer still runs."""
    return f".{p.name}.{os.getpid()}."


def _temp_suffix(p: Path) -> str:
    return f".tmp{p.suffix}"


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a process of another user counts as running)."""
    if pid == os.getpid():
        return True
    if os.name == "nt":  # os.kill(pid, 0) would end the process there; judged by age instead
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True
    return True


def stale_temporaries(path: str | os.PathLike) -> list[Path]:
    """The temporary files of output ``path`` (``.<name>.<pid>.<random>.tmp<suffix>`` and
    the check's ``.probe``) left by a writer that no longer runs: a run killed (``kill -9``,
    a power cut) while it wrote.  A file of a running writer is never listed."""
    p = Path(os.fspath(path))
    folder = p.parent if str(p.parent) else Path(".")
    start = f".{p.name}."
    out = []
    try:
        names = os.listdir(folder)
    except OSError:
        return out
    for name in names:
        if not name.startswith(start) or not name.endswith((_temp_suffix(p), PROBE_SUFFIX)):
            continue
        pid_text = name[len(start):].split(".", 1)[0]
        if not pid_text.isdigit():
            continue
        f = folder / name
        if os.name == "nt":
            try:
                old = (__import__("time").time() - f.stat().st_mtime) > STALE_AFTER
            except OSError:
                continue
            if old:
                out.append(f)
        elif not _alive(int(pid_text)):
            out.append(f)
    return out


def remove_stale(path: str | os.PathLike) -> list[Path]:
    """Remove the temporary files :func:`stale_temporaries` lists for output ``path``;
    returns them.  Called by :func:`check_output` and :func:`atomic_write`, so the next
    run of the same output cleans up after a killed one."""
    gone = stale_temporaries(path)
    for f in gone:
        _remove(f)
    return gone


def same_file(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """Whether ``a`` and ``b`` name one file: the same inode on the same device
    (:func:`os.path.samefile`: through links, ``..`` and hard links) when both exist, else
    the same resolved path."""
    try:
        return os.path.samefile(a, b)
    except (OSError, ValueError):
        return os.path.realpath(os.fspath(a)) == os.path.realpath(os.fspath(b))


def _pairs(items) -> list[tuple[str, Path]]:
    out = []
    for label, value in (items.items() if isinstance(items, Mapping) else items):
        if value is None or value == "" or value == "-" or value == "none":
            continue
        values = value if isinstance(value, (list, tuple)) else [value]
        out += [(label, Path(os.fspath(v))) for v in values if v not in (None, "", "-", "none")]
    return out


def check_distinct(outputs, inputs=()) -> None:
    """No output of a run is one of its inputs, nor another of its outputs.

    outputs : (argument, path) pairs or a mapping argument -> path (None, "", "-" and
        "none" skipped): ``{"out": args.out, "plot": args.plot}``.
    inputs : (what, path) pairs or a mapping, ``what`` as a message says it ("the recording",
        "--params"); a value may be a list of paths.
    Raises OutputError naming the output's argument, both paths and what to do: writing
    would overwrite the input (``replay in.csv --out in.csv``) or one output would land
    on another (``--out x.png --plot x.png``).  Compared by :func:`same_file` (inode and
    device, else the resolved path).
    """
    outs, ins = _pairs(outputs), _pairs(inputs)
    for i, (arg, path) in enumerate(outs):
        for what, src in ins:
            if same_file(path, src):
                shown = f"{what} {src}" if str(src) != str(path) else what
                raise _error(arg, path, f"is {shown}, an input of this run: writing it would overwrite the "
                                        "input; expected another file name")
        for arg2, other in outs[:i]:
            if same_file(path, other):
                raise _error(arg, path, f"is the same file as {arg2} {other}: each output needs a file of its "
                                        "own; expected another file name")


def _remove(path: Path) -> None:
    with contextlib.suppress(OSError):
        path.unlink()


def write_text(path: str | os.PathLike, text: str, argument: str = "out") -> None:
    """Write ``text`` to ``path`` through :func:`atomic_write`."""
    with atomic_write(path, argument) as tmp:
        tmp.write_text(text)


# -- CSV metadata: the '# key: value' lines every CSV of the twin starts with ------------

#: The first character of a metadata line; ``pandas.read_csv(path, comment="#")`` skips them.
COMMENT = "#"


def one_line(text) -> str:
    """``text`` with every run of white space (newlines included) one space."""
    return " ".join(str(text).split())


def metadata_text(meta: dict[str, str]) -> str:
    """``# key: value`` lines (each ending with a newline) of a metadata dict."""
    return "".join(f"{COMMENT} {k}: {one_line(v)}\n" for k, v in meta.items())


def parse_metadata(lines) -> dict[str, str]:
    """The ``# key: value`` lines at the start of ``lines`` (stops at the first other line)."""
    out = {}
    for line in lines:
        if not line.startswith(COMMENT):
            break
        key, sep, value = line[1:].strip().partition(":")
        if sep:
            out[key.strip()] = value.strip()
    return out


def float_text(v: float) -> str:
    """``v`` with 9 significant digits, always spelt as a float (``0.0``, never ``0``), so
    that a column of whole numbers still reads as float64 in pandas."""
    s = f"{v:.9g}"
    return s if ("." in s or "e" in s or "n" in s) else s + ".0"  # 'n': nan, inf



def dataframe(columns: dict, units: dict[str, str], **attrs):
    """A ``pandas.DataFrame`` of ``columns`` (name -> (n,) array, in order; a time stamp
    in integer microseconds stays int64, every other number float64), ``df.attrs``
    holding ``units`` (column -> unit) and ``attrs``.  Needs pandas (the extra ``pandas``)."""
    import numpy as np

    from .errors import require
    pd = require("pandas", "pandas")
    df = pd.DataFrame({c: np.asarray(v, dtype=np.int64 if c == "time_us" else np.float64)
                       for c, v in columns.items()})
    df.attrs.update(units={c: units[c] for c in columns}, **attrs)
    return df

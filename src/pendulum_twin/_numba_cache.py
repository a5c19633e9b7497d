"""Where numba caches the compiled core: a folder keyed by a hash of this package's source.

(:func:`cache_folder` is the project's one cache location, also for the rig firmware's
core compiled for the PC.)

numba's own cache (``cache=True``, in ``__pycache__``) is invalidated only by a change of
the file that defines the cached function, not of the files it calls into: after an edit
or a ``git pull`` that changes ``physics/engine.py`` alone, the environments', the
estimator's and the fitter's kernels (other files, with the engine inlined) would load
stale machine code and silently run the old equations (numba issue #1833).  Keying the
cache folder by the whole package's source makes any change start a fresh cache.

Two checkouts or two virtual environments of different versions each have their own
folder and never touch the other's: folders are removed only when no process has used
them for :data:`STALE_DAYS` days (every import touches its own).

``NUMBA_CACHE_DIR``, if the user sets it, wins (numba reads it itself).  When numba is
not imported yet, the folder is handed to it the same way (so that ``--help`` need not
import numba); :data:`MARK` tells that value from a user's, so that a child process of
another checkout recomputes its own.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import time
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent
#: A cache folder no import has used for this long is removed (another version's).
STALE_DAYS = 30
#: The environment variable that holds the NUMBA_CACHE_DIR this module set itself.
MARK = "PENDULUM_TWIN_NUMBA_CACHE_DIR"


def source_key() -> str:
    """A short hash of every .py file of the package (paths and contents)."""
    h = hashlib.sha1()
    for f in sorted(PACKAGE.rglob("*.py")):
        h.update(str(f.relative_to(PACKAGE)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def cache_folder(kind: str, key: str) -> Path:
    """``$XDG_CACHE_HOME/pendulum-twin/<kind>-<key>`` (default ``~/.cache``), made if need be;
    on making it, the other ``<kind>-*`` folders unused for STALE_DAYS are removed, and a
    folder in use is touched.  Raises OSError (or RuntimeError: no home) where it cannot be
    made.  numba's cache is one (:func:`configure`), the compiled rig firmware's another
    (:mod:`pendulum_twin.device.sil`)."""
    root = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "pendulum-twin"
    folder = root / f"{kind}-{key}"
    if not folder.is_dir():
        folder.mkdir(parents=True, exist_ok=True)
        cutoff = time.time() - STALE_DAYS * 86400
        for old in root.glob(f"{kind}-*"):
            if old != folder and old.stat().st_mtime < cutoff:
                shutil.rmtree(old, ignore_errors=True)
    else:
        os.utime(folder)  # in use: keeps it from looking stale to other versions
    return folder


def configure() -> None:
    """Point numba's cache at ``$XDG_CACHE_HOME/pendulum-twin/numba-<key>`` (before any
    cached function of the package is defined); folders unused for STALE_DAYS are removed."""
    own = os.environ.get(MARK)
    if os.environ.get("NUMBA_CACHE_DIR") and os.environ.get("NUMBA_CACHE_DIR") != own:
        return  # the user's
    import sys

    try:
        folder = cache_folder("numba", source_key())
    except (OSError, RuntimeError):
        return  # no home, or not writable: numba's default (__pycache__) stays
    if "numba" in sys.modules:
        sys.modules["numba"].config.CACHE_DIR = str(folder)
    else:  # numba reads it when first imported
        os.environ["NUMBA_CACHE_DIR"] = os.environ[MARK] = str(folder)

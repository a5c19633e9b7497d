"""Progress bars of long runs: one helper for the sweeps, the searches and ``validate``.

A bar is a ``tqdm`` bar on stderr when the optional extra ``progress`` (or ``sweep``) is
installed, else :data:`NO_BAR`, which takes the same calls and shows nothing: no extra,
no bar and no error.  As tqdm users expect, a bar shows only when stderr is a terminal
(``disable=None``: a log file or a pipe gets no carriage-return lines); the command line
turns it off with ``-q`` or ``--no-progress``.
"""

from __future__ import annotations

import sys


class _NoBar:
    """What :func:`progress_bar` returns when no bar is shown: every call does nothing."""

    n = 0
    total = None

    def update(self, n: int = 1) -> None:
        pass

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self) -> _NoBar:
        return self

    def __exit__(self, *exc) -> None:
        pass


#: The bar that shows nothing.
NO_BAR = _NoBar()


def progress_bar(total: int, desc: str, enabled: bool = True, unit: str = "run"):
    """A progress bar of ``total`` steps (``unit``) named ``desc`` on stderr.

    enabled : False gives :data:`NO_BAR`; so does a missing tqdm.  The bar is a context
        manager and has ``update(n)`` and ``close()``; when stderr is not a terminal tqdm
        draws nothing.
    """
    if not enabled:
        return NO_BAR
    try:
        from tqdm import tqdm
    except ImportError:  # tqdm is the optional extra 'progress'
        return NO_BAR
    # k / M prefixes for the sweeps' millions of runs; a dozen checks read "7/13", not "7.00/13.0"
    return tqdm(total=int(total), desc=desc, unit=unit, unit_scale=total >= 10_000, file=sys.stderr,
                smoothing=0.1, disable=None, dynamic_ncols=True)

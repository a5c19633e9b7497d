"""Keep BLAS to one thread while fitting, and give the threads back after.

The fit alternates parallel numba batches with small dense linear algebra (the trust
region's SVD of a ~10^4 x 20 Jacobian).  On a small machine a multi-threaded OpenBLAS
then fights numba's worker threads: the SVD takes 0.5 s instead of 9 ms.
:func:`blas_threads` limits every BLAS loaded (numpy's and scipy's OpenBLAS, MKL, ...)
through :mod:`threadpoolctl` for the duration of a ``with`` block, or of a function it
decorates, and restores each library's own count when it ends, so a fit run in a
notebook or a larger program leaves that program's BLAS as it was.
"""

from __future__ import annotations

import contextlib
import logging
from typing import Iterator

from ..errors import ParameterError

log = logging.getLogger(__name__)


@contextlib.contextmanager
def blas_threads(n: int = 1) -> Iterator[None]:
    """Context manager (and decorator): every loaded BLAS at ``n`` threads inside, its
    previous count restored on exit (on an exception too).

    scipy.linalg is imported first so that scipy's own OpenBLAS is loaded, and limited,
    before the block runs.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ParameterError(f"n = {n!r}: expected a whole number of BLAS threads >= 1", argument="n")
    import scipy.linalg  # noqa: F401  (loads scipy's BLAS, so that it is limited too)
    from threadpoolctl import threadpool_limits
    with threadpool_limits(limits=n, user_api="blas"):
        log.debug("BLAS limited to %d thread(s)", n)
        yield

"""Keep OpenBLAS to one thread while fitting.

The fit alternates parallel numba batches with small dense linear algebra (the trust
region's SVD of a ~10^4 x 20 Jacobian).  On a small machine a multi-threaded OpenBLAS
then fights numba's worker threads: the SVD takes 0.5 s instead of 9 ms.  This sets the
thread count of the OpenBLAS copies bundled with numpy and scipy through their C API
(``*_set_num_threads``); it is a no-op where they are not found.
"""

from __future__ import annotations

import ctypes
import glob
import os

_SYMBOLS = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads", "openblas_set_num_threads64_",
            "openblas_set_num_threads")


def limit_blas_threads(n: int = 1) -> int:
    """Set every bundled OpenBLAS to ``n`` threads; returns how many libraries were set."""
    import numpy
    import scipy
    done = 0
    for pkg in (numpy, scipy):
        libdir = os.path.join(os.path.dirname(os.path.dirname(pkg.__file__)), pkg.__name__ + ".libs")
        for path in glob.glob(os.path.join(libdir, "*openblas*.so*")):
            try:
                lib = ctypes.CDLL(path)
            except OSError:
                continue
            for sym in _SYMBOLS:
                fn = getattr(lib, sym, None)
                if fn is not None:
                    fn(ctypes.c_int(n))
                    done += 1
                    break
    return done

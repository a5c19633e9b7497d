"""sin and cos of the rod angle, in a form the SIMD lanes can vectorise.

Every RK4 step needs sin and cos of theta once (its stages rotate them:
:func:`pendulum_twin.integrate.fixed_step._rotate`).  libm's are calls, so the loop over
the rigs that makes them in :mod:`pendulum_twin.integrate.simd` cannot be vectorised.
:func:`sincos_poly` is the same functions without a call or a branch (every choice a
select), which that loop vectorises (2.8 ns a lane against libm's 9.8 in a loop of
their own, ``python benchmarks/bench_trig.py`` at load 0.4): the quadrant from n = round(theta / (pi/2)); the reduction r + y = theta - n pi/2
of fdlibm's ``e_rem_pio2.c`` (pi/2 in parts of 33 bits, so every n * part is exact for |n| < 2^20;
its second and third rounds always taken); fdlibm's minimax polynomials of sin and cos
on |r| <= pi/4 with the tail y (``k_sin.c``, ``k_cos.c``).  Against sin and cos in long
double it is within 0.75 ulp for |theta| < :data:`POLY_MAX`, 0.5 next to the multiples
of pi/2 (libm: 0.51; tests/test_simd.py).

The scalar step (:func:`sincos`) and the SIMD lanes both take these values, so the two
stay bit-identical; above POLY_MAX (a rod spun round 16,000 times), and for inf and nan,
both call libm.  Measured side by side on a quiet machine (benchmarks/bench_engine.py,
this and the libm version): the SIMD batch 7 % faster (22.4-22.8 -> 24.0-24.4 M RK4
steps/s a thread), the scalar step 8 % slower (in a dependent chain a call takes 30 ns
against libm's 27, bench_trig.py: the reduction's rounds and two polynomials are a
longer chain).  The
friction modes' and the events' equations keep libm's: taking these there too made both
engines 25-35 % slower.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

#: |theta| [rad] below which the polynomial is used (its reduction is exact to 2^20 pi/2).
POLY_MAX = 1.0e5

_INV_PIO2 = 6.36619772367581382433e-01  # 2 / pi
# pi/2 = _PIO2_1 + _PIO2_2 + _PIO2_3 + _PIO2_3T, each of the first three 33 bits long (so
# n * _PIO2_k is exact for |n| < 2^20; fdlibm's values)
_PIO2_1 = 1.57079632673412561417e+00
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_3 = 2.02226624871116645580e-21
_PIO2_3T = 8.47842766036889956997e-32
# fdlibm's k_sin.c and k_cos.c
_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11


# inline="always": numba inlines it into the lane loop, where LLVM would leave a call
@nb.njit(inline="always", cache=True, fastmath=False, error_model="numpy")
def sincos_poly(th):
    """(sin theta, cos theta) for |theta| < POLY_MAX, branch-free (vectorisable)."""
    n = np.floor(th * _INV_PIO2 + 0.5)
    # r + y = theta - n pi/2 (fdlibm's e_rem_pio2.c, medium case, with its second and
    # third rounds always taken, so no branch, each keeping what its subtraction rounded
    # off: e2, e3): r1 exact; r1 - n P2 = r2 + e2; r2 - n P3 = r3 + e3
    r1 = th - n * _PIO2_1
    w = n * _PIO2_2
    r2 = r1 - w
    e2 = (r1 - r2) - w
    w = n * _PIO2_3
    r3 = r2 - w
    e3 = (r2 - r3) - w
    w = n * _PIO2_3T - e3 - e2  # theta - n pi/2 = r3 - w
    r = r3 - w
    y = (r3 - r) - w
    z = r * r
    v = z * r
    p = _S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))
    s = r - ((z * (0.5 * y - v * p) - y) - v * _S1)  # k_sin.c
    hz = 0.5 * z
    w = 1.0 - hz  # k_cos.c, in its order of operations
    co = w + (((1.0 - w) - hz) + (z * z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * _C6)))))
                                  - r * y))
    q = n - 4.0 * np.floor(0.25 * n)  # the quadrant, 0..3, as a float (no int conversion)
    odd = (q == 1.0) | (q == 3.0)
    sin_th = co if odd else s
    cos_th = s if odd else co
    sin_th = -sin_th if q >= 2.0 else sin_th
    cos_th = -cos_th if (q == 1.0) | (q == 2.0) else cos_th
    return sin_th, cos_th


@nb.njit(cache=True, fastmath=False, error_model="numpy")
def sincos(th):
    """(sin theta, cos theta): :func:`sincos_poly` below POLY_MAX, libm above (and for
    inf and nan), as the SIMD lanes do."""
    if abs(th) < POLY_MAX:
        return sincos_poly(th)
    return math.sin(th), math.cos(th)


__all__ = ["POLY_MAX", "sincos", "sincos_poly"]

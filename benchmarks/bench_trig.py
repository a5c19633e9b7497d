"""physics.trig against libm, in one run: accuracy (ulp against long double), the cost a
lane in a loop the compiler can vectorise (the SIMD engine's first pass), and the cost a
call in a dependent chain (the scalar step).  ``python benchmarks/bench_trig.py``."""

from __future__ import annotations

import math
import os
import time

import numba as nb
import numpy as np

from pendulum_twin.physics.trig import POLY_MAX, sincos, sincos_poly


@nb.njit(error_model="numpy", boundscheck=False)
def lanes_poly(th, S, C, reps):
    for _ in range(reps):
        for j in range(th.size):
            S[j], C[j] = sincos_poly(th[j])
        th[0] += 1e-300  # keeps the loop from being hoisted


@nb.njit(error_model="numpy", boundscheck=False)
def lanes_libm(th, S, C, reps):
    for _ in range(reps):
        for j in range(th.size):
            S[j], C[j] = math.sin(th[j]), math.cos(th[j])
        th[0] += 1e-300


@nb.njit
def chain_poly(x, n):
    acc = 0.0
    for _ in range(n):
        s, c = sincos(x)
        acc += s * c
        x = x + 1e-3 + 1e-9 * acc  # each call waits for the last: latency, not throughput
    return acc


@nb.njit
def chain_libm(x, n):
    acc = 0.0
    for _ in range(n):
        s, c = math.sin(x), math.cos(x)
        acc += s * c
        x = x + 1e-3 + 1e-9 * acc
    return acc


def ulps(value, exact):
    return np.abs(value - exact) / np.spacing(np.maximum(np.abs(exact.astype(float)), np.finfo(float).tiny))


def main() -> None:
    rng = np.random.default_rng(0)
    print(f"load average {os.getloadavg()[0]:.2f}")
    k = rng.integers(-60000, 60000, 4000).astype(float)
    groups = {"|theta| < 4": rng.uniform(-4, 4, 20000), "|theta| < POLY_MAX": rng.uniform(-POLY_MAX, POLY_MAX, 20000),
              "next to k pi/2": k * (np.pi / 2) + rng.normal(0, 1e-6, k.size)}
    print("max error [ulp] against long double     sin poly  sin libm   cos poly  cos libm")
    for name, th in groups.items():
        got = np.array([sincos(t) for t in th])
        exact = th.astype(np.longdouble)
        row = []
        for j, f in enumerate((np.sin, np.cos)):
            row += [float(ulps(got[:, j], f(exact)).max()), float(ulps(f(th), f(exact)).max())]
        print(f"  {name:36s} {row[0]:9.3f} {row[1]:9.3f}  {row[2]:9.3f} {row[3]:9.3f}")
    th, S, C = rng.uniform(-20, 20, 64), np.empty(64), np.empty(64)
    reps = 200_000
    for f in (lanes_poly, lanes_libm):
        f(th, S, C, 1)
    print("a lane of 64 in a vectorisable loop [ns]", end="")
    for f in (lanes_poly, lanes_libm, lanes_poly, lanes_libm):
        t0 = time.perf_counter()
        f(th, S, C, reps)
        print(f"  {f.__name__[6:]} {(time.perf_counter() - t0) / reps / 64 * 1e9:.2f}", end="")
    print("\na call in a dependent chain [ns]        ", end="")
    n = 5_000_000
    for f in (chain_poly, chain_libm):
        f(0.1, 10)
    for f in (chain_poly, chain_libm, chain_poly, chain_libm):
        t0 = time.perf_counter()
        f(0.1, n)
        print(f"  {f.__name__[6:]} {(time.perf_counter() - t0) / n * 1e9:.1f}", end="")
    print(f"\nload average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()

"""Engine speed, side by side in one run: the compiled core against a numpy-vectorised RK4.

    python benchmarks/bench_engine.py [--rigs 4096] [--steps 2000]

Reports RK4 steps per second of the full model for (a) one long trajectory, 30 s at
dt = 1 ms, (b) a batch of rigs with different parameters, against (c) a plain numpy
RK4 of the same equations vectorised over the batch (the baseline the issue asks for;
it leaves out the stick-slip logic, which only makes it faster), and (d) the compile
time with a cold cache and the load time of a second process with the cache warm.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numba as nb
import numpy as np

from pendulum_twin import preset
from pendulum_twin.integrate import batch, fixed_step
from pendulum_twin.physics.layout import (
    P_B,
    P_CD,
    P_CTH,
    P_CX,
    P_FC,
    P_G,
    P_I,
    P_J,
    P_K,
    P_L,
    P_M,
    P_MP,
    P_R,
    P_RP,
    P_TAUC,
    P_VD,
    P_VS,
    P_XMAX,
)
from pendulum_twin.physics.params import stack


def numpy_rk4(p, s, u, steps, dt, full=False):
    """Baseline: the same equations as RK4 in numpy, vectorised over the batch.

    full=False: the smooth part only (reduced motor, viscous friction and drag).
    full=True: also the dry friction with the sign frozen over each step and the end
    stops (clamp + impact), as masks; still no stiction break-away logic, so it does
    less than the engine.
    """
    P = {k: p[:, k] for k in (P_M, P_CX, P_MP, P_L, P_I, P_CTH, P_CD, P_K, P_R, P_J, P_B, P_VS, P_VD, P_RP,
                              P_G, P_FC, P_TAUC, P_XMAX)}
    r = P[P_RP]
    ml = P[P_MP] * P[P_L]
    a11 = P[P_M] + P[P_MP] + P[P_J] / r ** 2
    a22 = P[P_I] + ml * P[P_L]
    v = np.clip(u / P[P_VS], -1, 1) * (P[P_VS] - P[P_VD])

    def f(y, dry_x, dry_th):
        x, xd, th, thd = y
        sn, cs = np.sin(th), np.cos(th)
        i = (v - P[P_K] * xd / r) / P[P_R]
        b1 = P[P_K] * i / r - (P[P_CX] + P[P_B] / r ** 2) * xd + ml * sn * thd ** 2 - dry_x
        b2 = -ml * P[P_G] * sn - P[P_CTH] * thd - P[P_CD] * thd * np.abs(thd) - dry_th
        a12 = ml * cs
        det = a11 * a22 - a12 ** 2
        return np.stack([xd, (a22 * b1 - a12 * b2) / det, thd, (a11 * b2 - a12 * b1) / det])

    y = s[:, :4].T.copy()
    for _ in range(steps):
        dry_x = P[P_FC] * np.sign(y[1]) if full else 0.0
        dry_th = P[P_TAUC] * np.sign(y[3]) if full else 0.0
        k1 = f(y, dry_x, dry_th)
        k2 = f(y + 0.5 * dt * k1, dry_x, dry_th)
        k3 = f(y + 0.5 * dt * k2, dry_x, dry_th)
        k4 = f(y + dt * k3, dry_x, dry_th)
        y = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if full:
            hit = np.abs(y[0]) > P[P_XMAX]
            y[0] = np.clip(y[0], -P[P_XMAX], P[P_XMAX])
            into = hit & (y[1] * y[0] > 0)
            dxd = np.where(into, -y[1], 0.0)
            y[3] -= ml * np.cos(y[2]) / a22 * dxd
            y[1] += dxd
    return y.T


def best_of(fn, repeat=5):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def compile_times() -> tuple[float, float]:
    """(cold, warm) seconds for import + first rollout in a fresh process."""
    code = ("import time; t0 = time.perf_counter(); import numpy as np; "
            "from pendulum_twin import preset, simulate; "
            "simulate(preset('lab1'), [0, 0, 1, 0, 0], None, duration=0.01); "
            "from pendulum_twin.sim.rollout import simulate_batch; "
            "simulate_batch(preset('lab1'), [0, 0, 1, 0, 0], np.zeros((2, 3)), record=False); "
            "print(time.perf_counter() - t0)")
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        run = lambda: float(subprocess.check_output([sys.executable, "-c", code], env=env).decode().split()[-1])
        return run(), run()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rigs", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=2000)
    args = ap.parse_args()
    dt = 1e-3
    # the full model: dry friction on both bodies and the end stops in play
    base = preset("lab1").replace({"drive.pulley_radius": 0.01, "cart.dry": 0.05, "pendulum.dry": 1e-3})
    rng = np.random.default_rng(1)
    n = args.rigs
    sets = [base.replace({"pendulum.length": 0.3 + 0.1 * rng.random(),
                          "cart.viscous": 0.05 + 0.1 * rng.random(),
                          "motor.resistance": 6 + 4 * rng.random()}) for _ in range(n)]
    p = stack(sets)
    s0 = np.zeros((n, 5))
    s0[:, 2] = rng.uniform(-1, 1, n)
    u = np.full((n, 1), 6.0)

    cold, warm = compile_times()

    # (a) one long trajectory: 30 s at 1 ms, recorded every step
    n_long = 30000
    out = np.empty((n_long + 1, 5))
    u_long = np.full(n_long, 6.0)
    batch.rollout_one(p[0], s0[0], u_long, 1, dt, fixed_step.RK4, out)  # compiled already; warm call
    t_long = best_of(lambda: batch.rollout_one(p[0], s0[0], u_long, 1, dt, fixed_step.RK4, out), 5)

    # (b) the batch through the compiled engine
    s = s0.copy()
    batch.advance_batch(p, s, u, 1, dt, fixed_step.RK4)
    t_batch = best_of(lambda: batch.advance_batch(p, s0.copy(), u, args.steps, dt, fixed_step.RK4))

    # (c) the numpy baseline on the same batch (fewer steps: it is slow), and agreement
    np_steps = max(50, args.steps // 10)
    t_np = best_of(lambda: numpy_rk4(p, s0, u[:, 0], np_steps, dt))
    t_np_full = best_of(lambda: numpy_rk4(p, s0, u[:, 0], np_steps, dt, full=True))
    smooth = p.copy()  # agreement is checked where both do the same: no dry friction, no stops
    smooth[:, [P_FC, P_TAUC]] = 0.0
    smooth[:, P_XMAX] = 1e3
    s_nb = s0.copy()
    batch.advance_batch(smooth, s_nb, u, np_steps, dt, fixed_step.RK4)
    agree = np.max(np.abs(numpy_rk4(smooth, s0, u[:, 0], np_steps, dt) - s_nb[:, :4]))

    rate_batch = n * args.steps / t_batch
    rate_np = n * np_steps / t_np
    rate_np_full = n * np_steps / t_np_full
    print(f"threads: {nb.get_num_threads()}  rigs: {n}  dt: {dt} s")
    print(f"{'what':44s} {'value':>14s}")
    print(f"{'single trajectory 30 s @ 1 ms (30000 steps)':44s} {t_long * 1e3:11.2f} ms  "
          f"({n_long / t_long / 1e6:.2f} M steps/s)")
    print(f"{'batch, compiled engine':44s} {rate_batch / 1e6:11.2f} M RK4 steps/s")
    print(f"{'batch, numpy RK4, smooth part only':44s} {rate_np / 1e6:11.2f} M RK4 steps/s")
    print(f"{'batch, numpy RK4, with dry friction + stops':44s} {rate_np_full / 1e6:11.2f} M RK4 steps/s")
    print(f"{'speed-up over numpy (smooth / with stops)':44s} {rate_batch / rate_np:11.1f} x / "
          f"{rate_batch / rate_np_full:.1f} x")
    print(f"{'max |numpy - engine| after ' + str(np_steps) + ' steps':44s} {agree:14.2e}")
    # numpy's per-call overhead is amortised over the batch: at 4096 rigs it is near its
    # best, at a small batch (a search's population) the compiled engine is far ahead
    k = 64
    t_small = best_of(lambda: batch.advance_batch(p[:k], s0[:k].copy(), u[:k], args.steps, dt, fixed_step.RK4))
    t_small_np = best_of(lambda: numpy_rk4(p[:k], s0[:k], u[:k, 0], np_steps, dt, full=True))
    print(f"{'batch of 64: engine / numpy with stops':44s} {k * args.steps / t_small / 1e6:11.2f} / "
          f"{k * np_steps / t_small_np / 1e6:.2f} M RK4 steps/s "
          f"({(k * args.steps / t_small) / (k * np_steps / t_small_np):.0f} x)")
    print(f"{'compile (cold cache, fresh process)':44s} {cold:11.2f} s")
    print(f"{'second process (cache warm)':44s} {warm:11.2f} s")


if __name__ == "__main__":
    main()

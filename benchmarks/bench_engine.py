"""Engine speed, side by side in one run: the compiled core against a numpy-vectorised RK4.

    python benchmarks/bench_engine.py [--rigs 4096] [--steps 2000] [--no-compile]

Reports RK4 steps per second of the full model for (a) one long trajectory, 30 s at
dt = 1 ms, (b) a batch of rigs with different parameters: the SIMD engine
(integrate/simd.py, what ``simulate_batch`` runs) on 1 and 2 threads, and on 2 threads
with a busy process on one core (started here), against the scalar engine of before
issue 14 (step_c rig by rig, kept here as a row, serial and as numba's prange on 2
threads) and (c) a plain numpy RK4 of the same equations vectorised over the batch (the
baseline the issue asks for; it leaves out the stick-slip logic, which only makes it
faster), and (d) the compile time with a cold cache and the load time of a second
process with the cache warm.  Rows are measured interleaved, best of 5.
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
from pendulum_twin.physics.equations import constants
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


@nb.njit(error_model="numpy")
def _advance_rig(p, s, u, n, substeps, dt, method):
    """Rig n through all its commands with step_c, in place."""
    c = constants(p[n])
    x, xd, th, thd, i = s[n, 0], s[n, 1], s[n, 2], s[n, 3], s[n, 4]
    for k in range(u.shape[1]):
        for _ in range(substeps):
            x, xd, th, thd, i = fixed_step.step_c(x, xd, th, thd, i, u[n, k], c, dt, method)
    s[n, 0], s[n, 1], s[n, 2], s[n, 3], s[n, 4] = x, xd, th, thd, i


@nb.njit(error_model="numpy")
def scalar_advance(p, s, u, substeps, dt, method):
    """The scalar engine of before issue 14: step_c rig by rig (one thread)."""
    for n in range(p.shape[0]):
        _advance_rig(p, s, u, n, substeps, dt, method)


@nb.njit(error_model="numpy", parallel=True)
def prange_advance(p, s, u, substeps, dt, method):
    """The same with numba's prange (the batch kernel of before issue 14)."""
    for n in nb.prange(p.shape[0]):
        _advance_rig(p, s, u, n, substeps, dt, method)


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
    ap.add_argument("--no-compile", action="store_true", help="skip the cold / warm compile timing")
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

    cold, warm = compile_times() if not args.no_compile else (float("nan"), float("nan"))
    load = os.getloadavg()[0]

    # (a) one long trajectory: 30 s at 1 ms, recorded every step
    n_long = 30000
    out = np.empty((n_long + 1, 5))
    u_long = np.full(n_long, 6.0)
    batch.rollout_one(p[0], s0[0], u_long, 1, dt, fixed_step.RK4, out)  # compiled already; warm call
    t_long = best_of(lambda: batch.rollout_one(p[0], s0[0], u_long, 1, dt, fixed_step.RK4, out), 5)

    # (b) the batch: the SIMD engine against the scalar one, interleaved
    rows = {
        "SIMD engine, 1 thread": lambda: batch.advance_batch(p, s0.copy(), u, args.steps, dt, fixed_step.RK4, 1),
        "SIMD engine, 2 threads": lambda: batch.advance_batch(p, s0.copy(), u, args.steps, dt, fixed_step.RK4, 2),
        "scalar engine (before), 1 thread": lambda: scalar_advance(p, s0.copy(), u, args.steps, dt, fixed_step.RK4),
        "scalar engine (before), numba prange 2 thr.": lambda: prange_advance(p, s0.copy(), u, args.steps, dt,
                                                                               fixed_step.RK4),
    }
    s = s0.copy()  # compile / warm
    batch.advance_batch(p, s, u, 1, dt, fixed_step.RK4)
    scalar_advance(p, s, u, 1, dt, fixed_step.RK4)
    prange_advance(p, s, u, 1, dt, fixed_step.RK4)
    s_simd, s_scal = s0.copy(), s0.copy()
    batch.advance_batch(p, s_simd, u, 200, dt, fixed_step.RK4)
    scalar_advance(p, s_scal, u, 200, dt, fixed_step.RK4)
    identical = np.array_equal(s_simd, s_scal)
    times = {k: [] for k in rows}
    for _ in range(5):
        for k, fn in rows.items():
            t0 = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t0)
    t_rows = {k: min(v) for k, v in times.items()}
    busy = subprocess.Popen([sys.executable, "-c", "import os; os.sched_setaffinity(0, {max(os.sched_getaffinity(0))}); "
                             "parent = os.getppid()\nwhile os.getppid() == parent:\n    for _ in range(1000000): pass"],
                            start_new_session=True)  # its own autogroup, as another user's process; dies with us
    time.sleep(0.3)
    try:
        busy_rows = {"SIMD engine, 1 thread, busy core": rows["SIMD engine, 1 thread"],
                     "SIMD engine, 2 threads, busy core": rows["SIMD engine, 2 threads"],
                     "scalar engine (before), prange 2 thr., busy": rows["scalar engine (before), numba prange 2 thr."]}
        btimes = {k: [] for k in busy_rows}
        for _ in range(3):
            for k, fn in busy_rows.items():
                t0 = time.perf_counter()
                fn()
                btimes[k].append(time.perf_counter() - t0)
    finally:
        busy.kill()
        busy.wait()
    t_rows.update({k: min(v) for k, v in btimes.items()})
    t_batch = min(t_rows["SIMD engine, 1 thread"], t_rows["SIMD engine, 2 threads"])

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
    print(f"cores: {os.cpu_count()}  rigs: {n}  steps: {args.steps}  dt: {dt} s  load average {load:.2f} "
          f"(before the busy rows)")
    print(f"{'what':48s} {'value':>14s}")
    print(f"{'single trajectory 30 s @ 1 ms (30000 steps)':48s} {t_long * 1e3:11.2f} ms  "
          f"({n_long / t_long / 1e6:.2f} M steps/s)")
    scal = n * args.steps / t_rows["scalar engine (before), 1 thread"]
    for k, tk in t_rows.items():
        r = n * args.steps / tk
        print(f"{'batch, ' + k:48s} {r / 1e6:11.2f} M RK4 steps/s  {r / scal:5.2f}x scalar 1 thread")
    print(f"{'SIMD batch == scalar engine, bit for bit':48s} {str(identical):>14s}")
    print(f"{'batch, numpy RK4, smooth part only':48s} {rate_np / 1e6:11.2f} M RK4 steps/s")
    print(f"{'batch, numpy RK4, with dry friction + stops':48s} {rate_np_full / 1e6:11.2f} M RK4 steps/s")
    print(f"{'speed-up over numpy (smooth / with stops)':48s} {rate_batch / rate_np:11.1f} x / "
          f"{rate_batch / rate_np_full:.1f} x   (best SIMD row; target >= 10 x with stops)")
    print(f"{'max |numpy - engine| after ' + str(np_steps) + ' steps':48s} {agree:14.2e}")
    # numpy's per-call overhead is amortised over the batch: at 4096 rigs it is near its
    # best, at a small batch (a search's population) the compiled engine is far ahead
    k = 64
    t_small = best_of(lambda: batch.advance_batch(p[:k], s0[:k].copy(), u[:k], args.steps, dt, fixed_step.RK4))
    t_small_np = best_of(lambda: numpy_rk4(p[:k], s0[:k], u[:k, 0], np_steps, dt, full=True))
    print(f"{'batch of 64: engine / numpy with stops':48s} {k * args.steps / t_small / 1e6:11.2f} / "
          f"{k * np_steps / t_small_np / 1e6:.2f} M RK4 steps/s "
          f"({(k * args.steps / t_small) / (k * np_steps / t_small_np):.0f} x)")
    print(f"{'compile (cold cache, fresh process)':48s} {cold:11.2f} s")
    print(f"{'second process (cache warm)':48s} {warm:11.2f} s")


if __name__ == "__main__":
    main()

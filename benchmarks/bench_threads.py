"""Threading policy, side by side in one run: 2 threads against 1, with a busy core.

    python benchmarks/bench_threads.py [--quick] [--no-busy] [--kernels voltage,rig,batch]

The benchmark starts a busy process itself (a Python spin loop pinned to the last core
this process may use), then for every batch size N = 1, 2, 4, ..., 16384 it times, in
alternation so that load changes hit all of them alike:

* ``1 thread``: ``num_threads=1``;
* ``2 threads``: ``num_threads=2`` with the policy (serial below the measured size);
* ``2 forced``: 2 threads even below that size (how the serial threshold was measured);
* ``numba prange``: the previous kernel (numba ``parallel=True``, its default threading
  layer), 2 threads, on the same per-environment functions (Voltage only; timed after
  the others, since its OpenMP workers spin on after each call).

Kernels: ``voltage`` (VoltageVectorEnv.step), ``rig`` (RigPulsesVectorEnv.step, random
Lab actions), ``batch`` (``simulate_batch(record=False)``, 20 command periods of 5 RK4
steps per call, the searches' pattern).  Rates are env-steps (or RK4 steps) per wall
second, from the median time per call over ``--rounds`` samples taken in alternation (mode
by mode, the order reversed every other round); the ratios are the medians of the
paired ratios (each sample against the 1-thread sample next to it), so that the load
swings of a shared machine cancel; the target is ``2 threads >= 0.9 x 1 thread``
at every N.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

import numba as nb
import numpy as np

from pendulum_twin.envs import _kernels as K
from pendulum_twin.envs.vector import RigPulsesVectorEnv, VoltageVectorEnv
from pendulum_twin.integrate import batch, parallel
from pendulum_twin.physics.param_files import preset
from pendulum_twin.sim.rollout import simulate_batch


@nb.njit(parallel=True, error_model="numpy")
def _prange_vector_step(rig, pnom, P, S, sa, cfg, RK, TT, autoreset, actions, obs, rew, term, trunc, status):
    """The kernel before issue 14 (numba's prange), kept here as the benchmark's row."""
    for n in nb.prange(P.shape[0]):
        if autoreset[n]:
            RK[n, K.RK_EPISODE] += np.uint64(1)
            K.reset_one(pnom, P[n], S[n], sa, cfg, RK[n], TT[n], obs[n])
            rew[n], term[n], trunc[n], status[n] = 0.0, False, False, K.OK
        else:
            r, te, tr, st = K.voltage_step(P[n], S[n], sa, cfg, RK[n], TT[n], float(actions[n]), obs[n])
            rew[n], term[n], trunc[n], status[n] = r, te, tr, st
        autoreset[n] = term[n] or trunc[n]


def start_busy():
    """A spinning process pinned to the last core we may use."""
    cores = sorted(os.sched_getaffinity(0))
    code = (f"import os; os.sched_setaffinity(0, {{{cores[-1]}}}); parent = os.getppid()\n"
            "while os.getppid() == parent:\n    for _ in range(1000000): pass")  # dies with us
    # its own session, hence its own scheduler autogroup: "another process", not one of ours
    proc = subprocess.Popen([sys.executable, "-c", code], start_new_session=True)
    time.sleep(0.3)
    return proc


class Case:
    """One (kernel, N, mode): ``call()`` does one step of the batch; ``work`` its units."""

    def __init__(self, kernel: str, n: int, mode: str):
        self.kernel, self.n, self.mode = kernel, n, mode
        threads = 1 if mode == "1 thread" else 2
        rng = np.random.default_rng(0)
        if kernel in ("voltage", "rig"):
            cls = VoltageVectorEnv if kernel == "voltage" else RigPulsesVectorEnv
            env = cls(n, num_threads=threads)
            env.reset(seed=0)
            if kernel == "voltage":
                acts = [rng.uniform(-12, 12, (n, 1)) for _ in range(16)]
            else:
                acts = [rng.integers(0, 9, n) for _ in range(16)]
            self.env, self.acts, self.k = env, acts, 0
            if mode == "numba prange":
                e = env
                a64 = [np.ascontiguousarray(a.reshape(n), dtype=np.float64) for a in acts]

                def call():
                    self.k = (self.k + 1) % 16
                    _prange_vector_step(False, e._pnom, e._P, e._S, e._sa, e._cfg, e._RK, e._TT, e._autoreset,
                                        a64[self.k], e._obs, e._rew, e._term, e._trunc, e._status)
            else:
                def call():
                    self.k = (self.k + 1) % 16
                    env.step(acts[self.k])
            self.work = n
        else:
            p = preset("lab1").replace({"drive.pulley_radius": 0.01, "cart.dry": 0.05, "pendulum.dry": 1e-3})
            pa = np.tile(p.to_array(), (n, 1))
            x0 = np.zeros((n, 5))
            x0[:, 2] = rng.uniform(-1, 1, n)
            u = rng.uniform(-6, 6, (n, 20))

            def call():
                simulate_batch(pa, x0, u, dt=1e-3, substeps=5, record=False, num_threads=threads)
            self.work = n * 100
        self.call = call
        self.forced = mode == "2 forced"

    def _forced(self):
        saved = (batch.SERIAL_BELOW_STEPS, K.SERIAL_BELOW_STEPS)
        if self.forced:
            batch.SERIAL_BELOW_STEPS = K.SERIAL_BELOW_STEPS = 0
        return saved

    def calibrate(self, target: float) -> None:
        """Calls per sample so that a sample lasts about ``target`` seconds."""
        saved = self._forced()
        try:
            self.call()
            t0 = time.perf_counter()
            self.call()
            one = max(time.perf_counter() - t0, 1e-7)
        finally:
            batch.SERIAL_BELOW_STEPS, K.SERIAL_BELOW_STEPS = saved
        self.group = max(1, int(target / one))
        self.samples: list[float] = []

    def sample(self) -> None:
        """Time one group of calls; keep the time per call."""
        saved = self._forced()
        try:
            t0 = time.perf_counter()
            for _ in range(self.group):
                self.call()
            self.samples.append((time.perf_counter() - t0) / self.group)
        finally:
            batch.SERIAL_BELOW_STEPS, K.SERIAL_BELOW_STEPS = saved

    def rate(self) -> float:
        """Work per second from the median time per call."""
        return self.work / statistics.median(self.samples)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="N = 1, 16, 256, 4096 only, shorter timings")
    ap.add_argument("--no-busy", action="store_true", help="do not start the busy process")
    ap.add_argument("--kernels", default="voltage,rig,batch")
    ap.add_argument("--rounds", type=int, default=60, help="samples per mode (alternating)")
    ap.add_argument("--sample", type=float, default=0.002, help="seconds per sample")
    args = ap.parse_args(argv)
    if parallel.cores() < 2:
        print("needs 2 cores")
        return 1
    nb.set_num_threads(2)
    sizes = [1, 16, 256, 4096] if args.quick else [2 ** k for k in range(15)]
    kernels = args.kernels.split(",")
    busy = None if args.no_busy else start_busy()
    try:
        print(f"numba {nb.__version__}, {parallel.cores()} cores, load average before the busy process "
              f"{os.getloadavg()[0]:.2f}; busy process: {'none' if busy is None else 'pid %d' % busy.pid}; "
              f"serial below {batch.SERIAL_BELOW_STEPS} RK4 steps per call (batch), "
              f"{K.SERIAL_BELOW_STEPS} (envs)")
        worst = {}
        for kernel in kernels:
            modes = ["1 thread", "2 threads", "2 forced"] + (["numba prange"] if kernel == "voltage" else [])
            unit = "RK4 steps/s" if kernel == "batch" else "env-steps/s"
            print(f"\n{kernel}: {unit} (from the median time per call over {args.rounds} alternating samples "
                  f"of ~{args.sample * 1e3:g} ms); ratios against 1 thread")
            print(f"{'N':>6s} " + " ".join(f"{m:>14s}" for m in modes) + "   2t/1t  forced/1t (paired medians)"
                  + ("  prange/1t" if "numba prange" in modes else ""))
            for n in sizes:
                cases = [Case(kernel, n, m) for m in modes]
                for c in cases:
                    c.calibrate(args.sample)
                # alternate the modes sample by sample; numba's prange last and apart (its
                # OpenMP workers keep spinning after a call and would slow the next mode)
                ours = [c for c in cases if c.mode != "numba prange"]
                for r in range(args.rounds):  # the order reversed every other round (no position bias)
                    for c in (ours if r % 2 == 0 else ours[::-1]):
                        c.sample()
                for c in cases:
                    if c.mode == "numba prange":
                        for _ in range(args.rounds):
                            c.sample()
                res = {c.mode: [c.rate()] for c in cases}
                by = {c.mode: np.array(c.samples) for c in cases}
                # paired: each 2-thread sample against the 1-thread sample taken next to it,
                # so that the shared machine's load swings (other users) cancel
                paired = float(np.median(by["1 thread"] / by["2 threads"]))
                paired_forced = float(np.median(by["1 thread"] / by["2 forced"]))
                med = {m: statistics.median(v) for m, v in res.items()}
                r2 = paired
                worst[kernel] = min(worst.get(kernel, 9.9), r2)
                line = (f"{n:6d} " + " ".join(f"{med[m]:14,.0f}" for m in modes)
                        + f"   {r2:5.2f}  {paired_forced:9.2f}")
                if "numba prange" in modes:
                    line += f"  {med['numba prange'] / med['1 thread']:9.3f}"
                line += f"   (medians: 2t/1t {med['2 threads'] / med['1 thread']:5.2f})"
                print(line + ("" if r2 >= 0.9 else "   < 0.9"), flush=True)
        print("\nworst 2-thread / 1-thread ratio over N (target >= 0.9): "
              + ", ".join(f"{k} {v:.2f}" for k, v in worst.items()))
        print(f"load average at the end {os.getloadavg()[0]:.2f}")
    finally:
        if busy is not None:
            busy.kill()
            busy.wait()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Sweep scaling (issue 16): the same sweep in-process, on a local cluster of worker
processes and on a scheduler and workers started as separate processes, side by side.

    .venv/bin/python benchmarks/sweep_scaling.py --runs 100000 --workers 2

The sweep: N runs of a 6 s swing-up replay (the rig preset and the key sequence `control
swingup` found for it), pendulum.length, motor.k and cart.dry drawn around the preset.
Measured, in one run of this script:

* the in-process batched engine: every run in ONE compiled batch on every core, no
  chunks (the baseline);
* ``sweep.run(spec)`` in-process (the chunks one after the other, each on every core);
* ``sweep.run(spec, client)`` on a ``LocalCluster`` of W processes, one thread each;
* the same on ``dask scheduler`` + W ``dask worker --nthreads 1`` processes.

Worker start-up (and their load of the compiled kernel from numba's cache) is timed
apart: each cluster runs a small warm-up sweep first.  The Dask overhead is the wall time
(and the processor time, which the other jobs of a shared machine do not count in)
against the baseline's; the scheduler overhead per chunk is the workers' idle time,
``(wall * W - sum of chunk compute times) / chunks``, and the round trip of an empty task.
Every table is checked identical to the in-process one.  The machine load (1-minute load
average) is printed before and after each measurement: the machine is shared.

``--engine-only --repeat K`` times only the first row (the compiled batch) K times and
prints one ``ENGINE`` line of the times (no cluster started): the comparison of two
versions of the engine, run alternately from two checkouts (issue 22)::

    for i in 1 2 3; do for src in /tmp/sweep-old/src src; do
        PYTHONPATH=$src .venv/bin/python benchmarks/sweep_scaling.py --runs 20000 --engine-only --repeat 3
    done; done
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path


SWINGUP = "0:s,0.34:l,0.49:l,0.64:l,0.79:s,0.94:a,1.14:l"


def spec(runs: int, duration: float) -> dict:
    return {"preset": "rig", "duration": duration, "keys": SWINGUP, "samples": runs, "seed": 1,
            "vary": {"pendulum.length": {"dist": "normal", "rel": 0.03},
                     "motor.k": {"dist": "normal", "rel": 0.03},
                     "cart.dry": {"dist": "normal", "rel": 0.05}}}


def load() -> float:
    return os.getloadavg()[0]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _empty(x):
    return x


def round_trip(client, n: int = 200) -> float:
    """Seconds per empty task, submitted all at once and gathered (the scheduler's cost)."""
    from distributed import wait
    t0 = time.perf_counter()
    futs = client.map(_empty, range(n), pure=False)
    wait(futs)
    client.gather(futs)
    return (time.perf_counter() - t0) / n


def _cpu():
    return time.process_time()


def cpu_seconds(client=None) -> float:
    """Processor time [s] used so far by this process, or by all the client's workers."""
    if client is None:
        return time.process_time()
    return float(sum(client.run(_cpu).values()))


def measure(name, fn, rows, ref=None, client=None):
    import pandas as pd
    l0 = load()
    c0 = cpu_seconds(client)
    t0 = time.perf_counter()
    df = fn()
    wall = time.perf_counter() - t0
    cpu = cpu_seconds(client) - c0
    l1 = load()
    if ref is not None:
        pd.testing.assert_frame_equal(df, ref)
    info = df.attrs.get("sweep", {})
    rows.append(dict(name=name, wall=wall, cpu=cpu, load=(l0, l1), **{k: info.get(k) for k in
                                                               ("chunks", "chunk_size", "compute_seconds")}))
    print(f"  {name}: {wall:.2f} s wall, {cpu:.2f} s CPU (load {l0:.2f} -> {l1:.2f})", flush=True)
    return df


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=100_000)
    ap.add_argument("--duration", type=float, default=6.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--chunk-size", type=int, default=None)
    ap.add_argument("--out", default=None, help="write the numbers as JSON here")
    ap.add_argument("--engine-only", action="store_true", help="time only the compiled batch (no Dask)")
    ap.add_argument("--repeat", type=int, default=3, help="with --engine-only: how many times")
    args = ap.parse_args()

    import numba
    import pandas as pd
    from distributed import Client

    from pendulum_twin import sweep
    from pendulum_twin.sweep.evaluate import compute_chunk

    s = sweep.from_mapping(spec(args.runs, args.duration))
    warm = sweep.from_mapping(spec(64, 0.2))
    print(f"{os.cpu_count()} cores, numba threads {numba.get_num_threads()}; {args.runs} runs of "
          f"{args.duration:g} s ({s.n_steps} RK4 steps of 1 ms each); load {load():.2f}", flush=True)
    sweep.run(warm)  # compile / load the kernel in this process
    rows: list[dict] = []
    if args.engine_only:
        import pendulum_twin.sweep.kernel as kernel
        times = []
        for _ in range(args.repeat):
            l0 = load()
            t0 = time.perf_counter()
            compute_chunk(s, 0, s.n_runs)
            times.append(time.perf_counter() - t0)
            print(f"  engine: {times[-1]:.3f} s (load {l0:.2f} -> {load():.2f})", flush=True)
        print(f"ENGINE {kernel.__file__} runs {args.runs} min {min(times):.3f} s median "
              f"{sorted(times)[len(times) // 2]:.3f} s rig-steps/s {args.runs * s.n_steps / min(times):.3e} "
              f"load {load():.2f}", flush=True)
        return 0

    # the baseline: every run in one compiled batch, no chunks, no Dask
    def engine():
        cols = compute_chunk(s, 0, s.n_runs)
        return pd.DataFrame(cols)
    ref = measure("in-process batched engine, one batch", engine, rows)
    measure("sweep.run in-process (chunks)", lambda: sweep.run(s, chunk_size=args.chunk_size), rows, ref)

    extra = {}
    t0 = time.perf_counter()
    with sweep.cluster(workers=args.workers) as client:
        sweep.run(warm, client)
        extra["local_startup_s"] = time.perf_counter() - t0
        extra["local_empty_task_s"] = round_trip(client)
        measure(f"LocalCluster, {args.workers} worker processes", lambda: sweep.run(s, client, chunk_size=args.chunk_size),
                rows, ref, client)

    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    dask = str(Path(sys.executable).with_name("dask"))
    log = open(os.devnull, "w")
    t0 = time.perf_counter()
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              stdout=log, stderr=log)]
    try:
        procs += [subprocess.Popen([dask, "worker", address, "--nthreads", "1", "--no-dashboard"],
                                   stdout=log, stderr=log) for _ in range(args.workers)]
        with Client(address, timeout="30s") as client:
            client.wait_for_workers(args.workers, timeout=120)
            sweep.run(warm, client)
            extra["separate_startup_s"] = time.perf_counter() - t0
            extra["separate_empty_task_s"] = round_trip(client)
            measure(f"dask scheduler + {args.workers} dask worker processes",
                    lambda: sweep.run(s, client, chunk_size=args.chunk_size), rows, ref, client)
    finally:  # the workers first, then the scheduler
        for group in (procs[1:], procs[:1]):
            for p in group:
                p.terminate()
            for p in group:
                try:
                    p.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()

    base, base_cpu = rows[0]["wall"], rows[0]["cpu"]
    print(f"\n{'path':48s} {'wall s':>8s} {'runs/s':>8s} {'wall vs':>8s} {'CPU s':>8s} {'CPU vs':>8s} "
          f"{'chunks':>6s} {'chunk':>6s} {'idle/chunk ms':>13s}  load")
    for r in rows:
        idle = ""
        if r["chunks"] and "worker" in r["name"]:
            idle = f"{1000 * (r['wall'] * args.workers - r['compute_seconds']) / r['chunks']:.1f}"
        print(f"{r['name']:48s} {r['wall']:8.2f} {args.runs / r['wall']:8.0f} {100 * (r['wall'] / base - 1):+7.1f}% "
              f"{r['cpu']:8.2f} {100 * (r['cpu'] / base_cpu - 1):+7.1f}% "
              f"{r['chunks'] or 1:6d} {r['chunk_size'] or args.runs:6d} {idle:>13s}  "
              f"{r['load'][0]:.2f}->{r['load'][1]:.2f}")
    print(f"\nworker start-up (processes up, kernel loaded, a warm-up sweep): local {extra['local_startup_s']:.1f} s, "
          f"separate processes {extra['separate_startup_s']:.1f} s; empty-task round trip "
          f"{1000 * extra['local_empty_task_s']:.2f} ms (local), {1000 * extra['separate_empty_task_s']:.2f} ms (separate)")
    per_run = base_cpu / args.runs
    print(f"one run: {1000 * per_run:.2f} ms of CPU; 10^6 runs: {per_run * 1e6 / 3600:.2f} CPU-hours, "
          f"{per_run * 1e6 / numba.get_num_threads() / 60:.1f} min on this machine's {numba.get_num_threads()} cores "
          f"unloaded (extrapolated)")
    if args.out:
        Path(args.out).write_text(json.dumps({"runs": args.runs, "duration": args.duration, "workers": args.workers,
                                              "rows": rows, **extra}, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())

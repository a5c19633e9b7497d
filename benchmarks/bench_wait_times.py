"""What users wait for (issue 14): the commands' wall times against their targets, in one run.

    python benchmarks/bench_wait_times.py [--data DIR] [--repeat N] [--baseline SRC] [--only NAMES]

Times, through the command line as a user runs them (a fresh process each time, so
Python's start-up and the imports are in), after one untimed warm-up run of each
(numba's cache is keyed by the package's source: the first run after any edit compiles
for 20-30 s):

* ``fit``: ``pendulum-twin fit DIR/* --out ...`` on every recording (target < 8 s);
* ``release``: ``pendulum-twin fit DIR/swing_90deg_b.csv`` on one free-swing release
  (target < 1.5 s, issue 24; the library's own time, printed by the fit, is shown beside it);
* ``swingup``: ``pendulum-twin control swingup`` with its default budget (target < 10 s).

Each row: the median and the range of ``--repeat`` runs [s wall], the CPU seconds of the
median run (user + system, all threads), the time the command itself reports (the fit's
``fit converged: ... (..., T s)``, the search's ``... rollouts in T s``), the target and
whether the median meets it, and the load average (1 min) around the runs.  The machine
is shared (2 cores): timings move by 2-3x with the load, so ``--baseline SRC`` (a
``src`` folder of another checkout, e.g. an unmodified copy) runs every command from it
too, alternating with this checkout run by run, and prints the ratio: the comparison
that survives the load.  Exit status 0 (it measures).
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: name -> (the command's arguments after ``pendulum-twin``, target [s]); {data}, {out}
#: and {release} are filled in.
COMMANDS = {
    "fit": (["fit", "{data}/*", "--out", "{out}/all.toml", "--no-progress"], 8.0),
    "release": (["fit", "{release}", "--out", "{out}/release.toml", "--no-progress"], 1.5),
    "swingup": (["control", "swingup", "--out", "{out}/seq.json"], 10.0),
}
#: What each command prints about its own time [s] (the library's, without start-up).
OWN_TIME = {"fit": r"fit (?:converged|FAILED): .*?, ([0-9.]+) s\)",
            "release": r"fit (?:converged|FAILED): .*?, ([0-9.]+) s\)",
            "swingup": r"rollouts in ([0-9.]+) s"}


def default_data() -> Path:
    for d in (ROOT.parent.parent / "shared" / "data" / "rig", Path("/work/shared/data/rig")):
        if d.is_dir():
            return d
    return Path("shared/data/rig")


def expand(args: list[str], data: Path, out: Path, release: Path) -> list[str]:
    words = []
    for a in args:
        a = a.format(data=data, out=out, release=release)
        words += sorted(str(p) for p in data.glob("*")) if a == f"{data}/*" else [a]
    return words


def run_once(src: Path, words: list[str]) -> tuple[float, float, str, int]:
    """(wall [s], CPU of the child [s], its output, exit status) of one command run from
    the package in ``src``."""
    env = dict(os.environ, PYTHONPATH=str(src), MPLBACKEND="Agg")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "pendulum_twin", *words], env=env, capture_output=True,
                          text=True, check=False)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, proc.stdout + proc.stderr, proc.returncode


def own_time(name: str, text: str) -> float:
    m = re.search(OWN_TIME[name], text)
    return float(m.group(1)) if m else float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=default_data(), help="the recordings (default shared/data/rig)")
    ap.add_argument("--release", default="swing_90deg_b.csv", help="the free-swing file in --data (default %(default)s)")
    ap.add_argument("--repeat", type=int, default=3, help="timed runs of each command (default %(default)s)")
    ap.add_argument("--baseline", type=Path, default=None, metavar="SRC",
                    help="also run every command from this src folder (alternating) and print the ratio")
    ap.add_argument("--only", default=",".join(COMMANDS), help="commands to time (default %(default)s)")
    args = ap.parse_args(argv)
    names = [n for n in args.only.split(",") if n]
    unknown = [n for n in names if n not in COMMANDS]
    if unknown or args.repeat < 1:
        ap.error(f"--only: unknown {', '.join(unknown)} (one of {', '.join(COMMANDS)})" if unknown
                 else "--repeat must be >= 1")
    srcs = {"this": ROOT / "src"}
    if args.baseline is not None:
        srcs["baseline"] = args.baseline.resolve()
    print(f"{os.cpu_count()} cores; load average at the start {os.getloadavg()[0]:.2f} "
          f"{os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}; {args.repeat} timed run(s) each after a warm-up")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        for name in names:
            words = expand(COMMANDS[name][0], args.data, out, args.data / args.release)
            for src in srcs.values():  # warm-up: numba's cache for this source
                _, _, text, code = run_once(src, words)
                if code not in (0, 1):
                    print(f"{name} from {src}: exit {code}\n{text[-2000:]}", file=sys.stderr)
            runs = {label: [] for label in srcs}
            loads = [os.getloadavg()[0]]
            for _ in range(args.repeat):
                for label, src in srcs.items():
                    wall, cpu, text, code = run_once(src, words)
                    runs[label].append((wall, cpu, own_time(name, text), code))
                    loads.append(os.getloadavg()[0])
            rows.append((name, runs, (min(loads), max(loads))))
    target_of = {n: t for n, (_, t) in COMMANDS.items()}
    print(f"\n{'command':9s} {'from':9s} {'wall median [s]':>16s} {'range':>13s} {'CPU':>6s} {'own':>6s} "
          f"{'target':>6s} {'met':>4s} {'load 1 min':>11s}")
    for name, runs, (lo, hi) in rows:
        for label, rs in runs.items():
            walls = [r[0] for r in rs]
            med = statistics.median(walls)
            mid = min(rs, key=lambda r: abs(r[0] - med))
            ok = all(r[3] in (0, 1) for r in rs)
            print(f"{name:9s} {label:9s} {med:16.2f} {min(walls):6.2f}-{max(walls):<6.2f} {mid[1]:6.2f} "
                  f"{mid[2]:6.2f} {target_of[name]:6.1f} {('yes' if med < target_of[name] else 'NO') if ok else 'ERR':>4s} "
                  f"{lo:5.2f}-{hi:<5.2f}")
        if "baseline" in runs:
            ratio = statistics.median(r[0] for r in runs["baseline"]) / statistics.median(r[0] for r in runs["this"])
            cpu = statistics.median(r[1] for r in runs["baseline"]) / statistics.median(r[1] for r in runs["this"])
            print(f"{'':9s} baseline / this: wall x{ratio:.2f}, CPU x{cpu:.2f}")
    print(f"load average at the end {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

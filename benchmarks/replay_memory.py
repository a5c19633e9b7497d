"""Peak memory (and time) of reading and replaying a large recording (issue 17's target:
a 200 MB recording replayed within 1 GB).

The recording is generated (never committed): copies of a fixture recording one after
another on the board's micros() clock (wrapping at 2^32 as the firmware's does), each
after a 2 s break in the stream, until the file reaches --mb megabytes.  Each stage runs
in a fresh process, measured by its peak resident set (ru_maxrss):

    PYTHONPATH=src python benchmarks/replay_memory.py --mb 200            # read + replay
    PYTHONPATH=src python benchmarks/replay_memory.py --mb 20 --stage read

Prints one line per stage: file size, rows, seconds, peak RSS.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

FIXTURE = Path(__file__).resolve().parent.parent / "tests" / "fixtures" / "rig" / "swing_90deg_b.csv"


def generate(path: Path, megabytes: float, fixture: Path = FIXTURE, break_s: float = 2.0) -> int:
    """Write copies of ``fixture`` to ``path`` until it has ``megabytes`` MB; returns rows."""
    lines = fixture.read_text().splitlines()
    header, body = lines[0], [ln.split(",") for ln in lines[1:] if ln.strip()]
    cols = [h.strip() for h in header.split(",")]
    ti = cols.index("time")
    t0 = int(body[0][ti])
    span = int(body[-1][ti]) - t0
    target = int(megabytes * 1e6)
    rows = 0
    offset = 0
    with open(path, "w") as fh:
        fh.write(header + "\n")
        while fh.tell() < target:
            out = []
            for f in body:
                g = list(f)
                g[ti] = str((int(f[ti]) - t0 + offset + 1_000_000) % 2 ** 32)
                out.append(",".join(g[:ti + 1]))  # the board's columns (no pcTime)
            fh.write("\n".join(out) + "\n")
            rows += len(out)
            offset += span + int(break_s * 1e6)
    return rows


def stage(name: str, path: str) -> None:
    """Run one stage in this process and print its numbers."""
    t0 = time.perf_counter()
    from pendulum_twin.data.recording import load_recording
    rec = load_recording(path)
    info = f"{len(rec)} samples kept"
    if name == "replay":
        from pendulum_twin.identify.replay import replay
        from pendulum_twin.physics.param_files import preset
        res = replay(preset("rig"), rec)
        info += f", {len(res.experiments)} segments simulated, angle rms {res.angle_rms:.4f} rad"
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # kB -> MB on Linux
    print(f"{name}: {os.path.getsize(path) / 1e6:.0f} MB file; {info}; {time.perf_counter() - t0:.1f} s; "
          f"peak RSS {peak:.0f} MB", flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mb", type=float, default=200.0, help="size of the generated recording (default 200)")
    ap.add_argument("--stage", choices=("read", "replay", "both"), default="both")
    ap.add_argument("--keep", metavar="FILE.csv", help="write the recording here and keep it")
    ap.add_argument("--_run", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args._run:
        stage(*args._run)
        return 0
    with tempfile.TemporaryDirectory() as d:
        path = Path(args.keep) if args.keep else Path(d) / "large.csv"
        t0 = time.perf_counter()
        rows = generate(path, args.mb)
        print(f"generated {path} ({os.path.getsize(path) / 1e6:.0f} MB, {rows} rows) in "
              f"{time.perf_counter() - t0:.1f} s", flush=True)
        stages = ("read", "replay") if args.stage == "both" else (args.stage,)
        for name in stages:
            rc = subprocess.call([sys.executable, __file__, "--_run", name, str(path)])
            if rc:
                return rc
    return 0


if __name__ == "__main__":
    sys.exit(main())

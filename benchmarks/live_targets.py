"""Issue 23's live target: ``live --virtual --control swingup-balance`` over a real pty,
judged from the virtual rig's true state (``--truth``), with busy processes beside it.

Each run draws a virtual rig within +/- ``--spread`` of the twin's ``rig`` preset (the
parameters of :func:`pendulum_twin.rig.robustness.true_rig`), a link latency in 0-60 ms,
1 % I2C glitches and 1 % garbled lines, and a pivot disturbance of twice the pivot's dry
friction (the rod cannot rest upright on it), and runs ``pendulum-twin live`` on it in a
subprocess for 41 s of wall time while ``--busy`` processes spin on the machine's cores.
Success: a stretch within 0.3 rad of upright (the truth's theta) that begins by 10 s and
lasts 30 s (:func:`pendulum_twin.sim.metrics.held_stretch`), the cart never at a stop.

    python benchmarks/live_targets.py --runs 10 --busy 2

Prints one line a run (when upright, how long held, the decision latency the report
gives) and the success count, with the load average.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from pendulum_twin.physics import param_files
from pendulum_twin.physics.param_files import preset
from pendulum_twin.rig.robustness import true_rig
from pendulum_twin.rig.virtual import read_truth
from pendulum_twin.sim.metrics import held_stretch, hit_stop, in_upright_band


def one_run(k: int, twin, spread: float, folder: Path, firmware: str, up_by: float, hold: float) -> dict:
    rng = np.random.default_rng(1000 + k)
    rig = true_rig(twin, spread, rng)
    latency = rng.uniform(0.0, 0.06)
    rig_file, truth, report = folder / f"rig{k}.toml", folder / f"truth{k}.csv", folder / f"report{k}.json"
    rig_file.write_text(param_files.to_toml(rig))
    cmd = [sys.executable, "-m", "pendulum_twin", "live", "--virtual", "--rig-params", str(rig_file),
           "--seed", str(k), "--link-latency", f"{latency:.4f}", "--glitch-rate", "0.01", "--noise-rate", "0.01",
           "--disturbance", f"{2 * twin.pendulum.dry:.6f}", "--truth", str(truth), "--firmware", firmware,
           "--control", "swingup-balance", "--latency", "0.03", "--headless", "--status-every", "0",
           "--duration", f"{up_by + hold + 1:.0f}", "--report", str(report), "--preset", "rig"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    tr = read_truth(truth)
    up = in_upright_band(tr["theta"])
    start = held_stretch(tr["t"], up, up_by, hold)
    hit = bool(hit_stop(np.max(np.abs(tr["x"])), twin.track.half_length, sampled=True))
    rep = json.loads(report.read_text()) if report.exists() else {}
    return {"ok": start is not None and not hit, "start": start, "hit": hit, "latency": latency,
            "exit": proc.returncode, "control": rep.get("control", {}), "stderr": proc.stderr[-300:]}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--busy", type=int, default=2, help="busy processes beside the runs")
    ap.add_argument("--spread", type=float, default=0.05)
    ap.add_argument("--firmware", default="letters")
    ap.add_argument("--up-by", type=float, default=10.0)
    ap.add_argument("--hold", type=float, default=30.0)
    args = ap.parse_args()
    twin = preset("rig")
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.busy)]
    ok = 0
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for k in range(args.runs):
                r = one_run(k, twin, args.spread, Path(tmp), args.firmware, args.up_by, args.hold)
                ok += r["ok"]
                d = r["control"].get("decision") or {}
                upright = "-" if r["start"] is None else f"{r['start']:.2f} s"
                print(f"run {k}: {'held' if r['ok'] else 'FAILED'}  upright from {upright}"
                      f"  stop hit {r['hit']}  link latency {1000 * r['latency']:.0f} ms  exit {r['exit']}"
                      f"  decisions p50/p99 {d.get('p50_ms', math.nan):.1f}/{d.get('p99_ms', math.nan):.1f} ms"
                      f"  late {d.get('late', '-')}  load {os.getloadavg()[0]:.1f}", flush=True)
                if r["exit"] not in (0,):
                    print("   ", r["stderr"].strip().splitlines()[-1] if r["stderr"].strip() else "")
    finally:
        for p in busy:
            p.kill()
    print(f"{ok} of {args.runs} held ({args.firmware}, spread {100 * args.spread:.0f} %, {args.busy} busy processes)")


if __name__ == "__main__":
    main()

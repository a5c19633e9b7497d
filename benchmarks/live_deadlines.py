"""``live --control`` idle and under load, side by side: decision times and late decisions (issue 23).

For each condition of ``--busy`` (default ``0,2``: none, then two busy processes,
``python -c "while True: pass"``, started before and killed after the condition's runs)
runs ``pendulum-twin live --virtual --control swingup-balance --headless --duration D``
``--runs`` times, one after the other, and prints per run the report's "upright at"
(board clock) and "held", and the decision times measured the same way on any version
of the code (``--src`` picks the checkout): for each sample the loop decided on, from the
virtual rig's write of its line (the board's ``Serial.println``) to the end of the
loop's ``on_sample`` (the decision, sent or not), late when beyond the sample period less
the 5 ms margin (``rig.realtime.DEADLINE_MARGIN``; written out here so that a checkout
without it can be measured).  Where the report has its own ``decision`` figures (the
loop's bookkeeping, from the line's arrival as the reading thread stamped it) they are
printed too.  Then a table: per condition p50, p99 and largest [ms] over all its runs'
decisions, late of decided, pulses dropped, the shortest hold.

    python benchmarks/live_deadlines.py --runs 3                          # this checkout
    python benchmarks/live_deadlines.py --src /tmp/base/src --runs 3      # another one
    python benchmarks/live_deadlines.py --runs 3 --drop-nice              # no right to raise priority

The child (``--child``) is this file run by the parent: it times the rig's writes and
the loop's decisions by wrapping ``VirtualRig._write`` and ``ClosedLoop.on_sample`` (in
this benchmark only), runs ``live`` in process and writes what it timed as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PERIOD = 0.025
MARGIN = 0.005


def child(argv: list[str], out: str) -> int:
    """Run ``live`` in this process, timing the rig's line writes and the loop's decisions."""
    from pendulum_twin.cli import main
    from pendulum_twin.rig import closed_loop, virtual

    written: dict[int, float] = {}  # micros -> monotonic time of the rig's write
    decided: list[tuple[int, float]] = []  # (micros, monotonic time on_sample returned)
    write = virtual.VirtualRig._write

    def timed_write(self, line, kind):
        t = time.monotonic()  # before the write: the line may be read before it returns
        write(self, line, kind)
        if kind == "sample":
            try:
                written[int(line.rstrip().split(b",")[-1])] = t
            except ValueError:
                pass

    on_sample = closed_loop.ClosedLoop.on_sample

    def timed_on_sample(self, sample, *args, **kwargs):
        r = on_sample(self, sample, *args, **kwargs)
        decided.append((sample.micros, time.monotonic()))
        return r

    virtual.VirtualRig._write = timed_write
    closed_loop.ClosedLoop.on_sample = timed_on_sample
    code = main(argv)
    delays = [t - written[m] for m, t in decided if m in written]
    Path(out).write_text(json.dumps({"code": code, "delays": delays}))
    return code


def pct(values, q):
    v = sorted(values)
    return v[min(len(v) - 1, int(round(q / 100 * (len(v) - 1))))] if v else float("nan")


def one_run(args) -> dict:
    """One ``live`` run in a child process: the report's control part and the timed delays."""
    env = dict(os.environ, PYTHONPATH=str(Path(args.src).resolve()))
    with tempfile.TemporaryDirectory() as tmp:
        rep, timed = Path(tmp) / "r.json", Path(tmp) / "t.json"
        argv = ["live", "--virtual", "--control", "swingup-balance", "--headless", "--status-every", "0",
                "--duration", str(args.duration), "--report", str(rep)] + args.extra
        cmd = [sys.executable, __file__, "--child", str(timed), "--"] + argv
        if args.drop_nice:
            cmd = ["setpriv", "--inh-caps=-sys_nice", "--bounding-set=-sys_nice"] + cmd
        subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=300)
        return {"control": json.loads(rep.read_text())["control"], "delays": json.loads(timed.read_text())["delays"]}


def condition(args, n_busy: int) -> list[dict]:
    """``--runs`` runs beside ``n_busy`` busy processes (killed at the end); one line each."""
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n_busy)]
    runs = []
    try:
        time.sleep(1.0 if n_busy else 0.0)
        for k in range(args.runs):
            r = one_run(args)
            c, d = r["control"], r["delays"]
            r["late"] = sum(x > PERIOD - MARGIN for x in d)
            up = c.get("upright_at_board", c["time_to_upright"])
            own = ""
            if c.get("decision"):
                dd = c["decision"]
                own = (f"; loop's own: p50 {dd['p50_ms']:.1f} p99 {dd['p99_ms']:.1f} max {dd['max_ms']:.1f} ms, "
                       f"late {dd['late']}, dropped {dd['dropped']} ({dd['priority']})")
            print(f"  busy {n_busy} run {k + 1}: upright {'never' if up is None else f'at {up:5.2f} s'}, "
                  f"held {c['hold']:4.1f} s, pulses {c['pulses_sent']}; rig write -> decision "
                  f"p50 {pct(d, 50) * 1e3:5.1f} p99 {pct(d, 99) * 1e3:6.1f} ms, late {r['late']} of {len(d)}"
                  f"{own}; load {os.getloadavg()[0]:.1f}", flush=True)
            runs.append(r)
    finally:
        for p in busy:
            p.kill()
        for p in busy:
            p.wait()
    return runs


def parent(args) -> None:
    print(f"# src {args.src}, {args.runs} runs of {args.duration:g} s per condition"
          + (", without CAP_SYS_NICE" if args.drop_nice else ""), flush=True)
    table = []
    for n_busy in args.busy:
        runs = condition(args, n_busy)
        d = [x for r in runs for x in r["delays"]]
        held = [r["control"]["hold"] for r in runs]
        table.append((n_busy, pct(d, 50) * 1e3, pct(d, 99) * 1e3, max(d) * 1e3, sum(r["late"] for r in runs), len(d),
                      sum(r["control"]["pulses_dropped"] if "pulses_dropped" in r["control"] else 0 for r in runs),
                      min(held)))
    print("\nbusy  p50 ms  p99 ms  max ms  late/decided  dropped  shortest hold [s]")
    for n_busy, p50, p99, mx, late, n, dropped, held in table:
        print(f"{n_busy:4d}  {p50:6.1f}  {p99:6.1f}  {mx:6.1f}  {late:5d}/{n:<6d}  {dropped:7d}  {held:5.1f}")


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--child":
        sys.exit(child(sys.argv[4:], sys.argv[2]))
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--src", default=str(Path(__file__).resolve().parents[1] / "src"),
                    help="the package's source folder to run (default: this checkout's)")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--busy", type=lambda v: [int(n) for n in v.split(",")], default=[0, 2],
                    help="the conditions: busy processes beside the runs, e.g. 0,2 (the default)")
    ap.add_argument("--duration", type=float, default=12.0)
    ap.add_argument("--drop-nice", action="store_true",
                    help="run live without CAP_SYS_NICE (setpriv): as a user without the right to raise priority")
    ap.add_argument("extra", nargs="*", help="more live flags (after --)")
    parent(ap.parse_args())

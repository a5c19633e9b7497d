"""Side-by-side comparison of the swing-up searches (one run, same budget for every method).

For both encodings (at most 10 presses at free times; a Lab-4 action list) and for each
method (the Lab's GA scoring max |theta|, the GA with the time-to-upright cost, the
cross-entropy method, scipy's differential evolution) and seed: best time to upright,
rollouts to the first upright sequence, wall and CPU seconds, and success of the found
sequence on 100 parameter sets sampled around the preset.  Then a robust refinement of
the best press sequence and its success against the spread of the parameter sets.
Writes the convergence figure and a JSON of all numbers.

Run::

    PYTHONPATH=src python benchmarks/control_search.py [--preset rig | --set ...] \\
        [--evaluations 20000] [--seeds 2] [--out-dir docs/figures]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from pendulum_twin.cli import add_param_options, params_from_args
from pendulum_twin.control import search as S
from pendulum_twin.physics.params import stack

POP = {"lab-ga": 100, "ga": 100, "cem": 50, "de": 100}


def first_success(res, horizon):
    ok = res.history[:, 1] < horizon
    return float(res.history[np.argmax(ok), 0]) if ok.any() else math.inf


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_param_options(ap)
    ap.add_argument("--evaluations", type=int, default=20000)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--methods", default="lab-ga,ga,cem,de")
    ap.add_argument("--spread", type=float, default=0.03)
    ap.add_argument("--robust", type=int, default=16)
    ap.add_argument("--robust-evaluations", type=int, default=2000)
    ap.add_argument("--out-dir", default="docs/figures")
    args = ap.parse_args(argv)
    params = params_from_args(args)
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    test = S.sample_params(params, 100, args.spread, seed=10_000)
    numbers: dict = {"evaluations": args.evaluations, "spread": args.spread, "rows": []}
    best_presses = None
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.8), constrained_layout=True)
    for ax, encoding in zip(axes, ("presses", "actions")):
        curves = {}
        for method in args.methods.split(","):
            runs = []
            for seed in range(args.seeds):
                prob = S.PulseProblem(params, encoding=encoding)
                res = S.search(prob, method, seed=seed, evaluations=args.evaluations, pop_size=POP[method])
                nominal = S.replay(prob, res.genome, [params])
                t_up = float(nominal.time_to_upright[0])
                rep = S.replay(prob, res.genome, test)
                presses = len(prob.pulses(res.genome, t_up if math.isfinite(t_up) else None))
                row = dict(encoding=encoding, method=method, seed=seed, time_to_upright=t_up, presses=presses,
                           first_upright_after=first_success(res, prob.horizon) if method != "lab-ga" else None, rollouts=int(res.history[-1, 0]),
                           wall_s=round(res.seconds, 2), cpu_s=round(res.cpu_seconds, 2), robust_success=rep.rate)
                numbers["rows"].append(row)
                print(" ".join(f"{k}={v}" for k, v in row.items()), flush=True)
                if method == "lab-ga":
                    res.history = res.history.copy()
                    # plot the Lab GA's pick on the common cost scale
                    res.history[:, 1] = np.nan
                    res.history[-1, 1] = res.cost = float(nominal.cost[0])
                runs.append(res)
                if encoding == "presses" and math.isfinite(t_up) and (best_presses is None or t_up < best_presses[1]):
                    best_presses = (res.genome, t_up, method, seed)
            curves[method] = runs
        _panel(ax, curves, S.PulseProblem(params, encoding=encoding).horizon,
               f"{'at most 10 presses, free times' if encoding == 'presses' else 'Lab-4 actions every 0.2 s'}")
    fig.suptitle(f"swing-up search from rest: best time to upright vs rollouts ({args.seeds} seeds, "
                 f"median and range)")
    fig.savefig(out / "control_convergence.png", dpi=110)
    print(f"wrote {out / 'control_convergence.png'}")

    if best_presses is not None and args.robust:
        genome, t_up, method, seed = best_presses
        train = S.sample_params(params, args.robust, args.spread, seed=20_000)
        rprob = S.PulseProblem(params, param_sets=stack(train))
        rob = S.search(rprob, "cem", seed=0, evaluations=args.robust_evaluations, pop_size=100, init=genome)
        prob = S.PulseProblem(params)
        t_rob = float(S.replay(prob, rob.genome, [params]).time_to_upright[0])
        spreads = [0.005, 0.01, 0.02, 0.03, 0.05]
        curve = {"spread": spreads, "plain": [], "robust": []}
        for sp in spreads:
            sets = S.sample_params(params, 100, sp, seed=10_000)
            curve["plain"].append(S.replay(prob, genome, sets).rate)
            curve["robust"].append(S.replay(prob, rob.genome, sets).rate)
        numbers["robust"] = dict(from_method=method, from_seed=seed, plain_time=t_up, robust_time=t_rob,
                                 robust_wall_s=round(rob.seconds, 2), robust_cpu_s=round(rob.cpu_seconds, 2),
                                 train_sets=args.robust, candidates=args.robust_evaluations, **curve)
        print("robust refinement:", numbers["robust"], flush=True)
    (out / "control_search.json").write_text(json.dumps(numbers, indent=1))
    print(f"wrote {out / 'control_search.json'}")
    return 0


def _panel(ax, curves, horizon, title):
    for label, runs in curves.items():
        finite = [r for r in runs if r.history.size]
        grid = np.unique(np.concatenate([r.history[:, 0] for r in finite]))
        ys = np.array([np.interp(grid, r.history[:, 0], r.history[:, 1], left=np.nan) for r in finite])
        if label == "lab-ga":
            for r in finite:
                ax.plot(r.history[-1, 0], r.history[-1, 1], "k*", ms=12)
            ax.plot([], [], "k*", ms=12, label=f"lab-ga: stops at max|theta| = pi (cost of its pick, "
                                                  f"{min(r.cost for r in finite):.2f})")
            continue
        best = min(r.cost for r in finite)
        line, = ax.plot(grid, np.nanmedian(ys, axis=0), lw=2, label=f"{label} (best {best:.3f} s)")
        ax.fill_between(grid, np.nanmin(ys, axis=0), np.nanmax(ys, axis=0), color=line.get_color(), alpha=0.2)
    ax.axhline(horizon, color="k", lw=0.8, ls="--")
    ax.text(0, horizon + 0.1, " above: no upright within the horizon", fontsize=9)
    ax.set_ylim(1.0, 12.0)
    ax.set_xlabel("rollouts evaluated")
    ax.set_ylabel("best cost: time to upright [s]")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=9)


if __name__ == "__main__":
    sys.exit(main())

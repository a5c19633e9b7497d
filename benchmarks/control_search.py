"""Side-by-side comparison of the swing-up searches (one run, same budget for every method).

For both encodings (at most 10 presses at free times; a Lab-4 action list) and for each
method (the Lab's GA scoring max |theta|, the GA with the time-to-upright cost, the
cross-entropy method, scipy's differential evolution) and seed: best time to upright,
rollouts to the first upright sequence, wall and CPU seconds, and success of the found
sequence on 100 parameter sets sampled around the preset.  Then a robust search (mean
cost over the nominal and 31 sampled sets: from scratch, and as a refinement started at
the best plain press sequence) and the success against the spread of the parameter sets; the
voltage swing-up + LQR from rest (35 s) and the largest kick it rejects; the pulse
balance at 25 ms on the nominal and the sampled sets.  Ends with one line per target of
issue 6 with the measured number.  Writes the convergence figure and a JSON of all
numbers.

Run::

    PYTHONPATH=src python benchmarks/control_search.py [--preset rig | --set ...] \\
        [--evaluations 20000] [--seeds 2] [--out-dir docs/figures] [--tag NAME]

Wall times are of a machine shared with other jobs (2 cores): CPU seconds are printed too.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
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
    ap.add_argument("--robust", type=int, default=31, help="sampled training sets of the robust search (plus the nominal)")
    ap.add_argument("--robust-evaluations", type=int, default=3000)
    ap.add_argument("--out-dir", default="docs/figures")
    ap.add_argument("--tag", default="", help="suffix of the output files, e.g. lab1")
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
                if encoding == "presses" and method != "lab-ga" and math.isfinite(t_up) and (best_presses is None or t_up < best_presses[1]):
                    best_presses = (res.genome, t_up, method, seed)
            curves[method] = runs
        _panel(ax, curves, S.PulseProblem(params, encoding=encoding).horizon,
               f"{'at most 10 presses, free times' if encoding == 'presses' else 'Lab-4 actions every 0.2 s'}")
    fig.suptitle(f"swing-up search from rest: best time to upright vs rollouts ({args.seeds} seeds, "
                 f"median and range)")
    tag = f"_{args.tag}" if args.tag else ""
    fig.savefig(out / f"control_convergence{tag}.png", dpi=110)
    print(f"wrote {out / f'control_convergence{tag}.png'}")

    if best_presses is not None and args.robust:
        genome, t_up, method, seed = best_presses
        train = S.sample_params(params, args.robust, args.spread, seed=20_000)
        rprob = S.PulseProblem(params, param_sets=stack([params] + train))  # the nominal set too: the pick must work there
        refined = S.search(rprob, "cem", seed=0, evaluations=args.robust_evaluations, pop_size=100, init=genome)
        rob = S.search(rprob, "cem", seed=0, evaluations=args.robust_evaluations, pop_size=100)  # from scratch
        prob = S.PulseProblem(params)
        t_rob = float(S.replay(prob, rob.genome, [params]).time_to_upright[0])
        spreads = [0.005, 0.01, 0.02, 0.03, 0.05]
        curve = {"spread": spreads, "plain": [], "robust": [], "refined": []}
        for sp in spreads:
            sets = S.sample_params(params, 100, sp, seed=10_000)
            curve["plain"].append(S.replay(prob, genome, sets).rate)
            curve["robust"].append(S.replay(prob, rob.genome, sets).rate)
            curve["refined"].append(S.replay(prob, refined.genome, sets).rate)
        numbers["robust"] = dict(from_method=method, from_seed=seed, plain_time=t_up, robust_time=t_rob,
                                 robust_wall_s=round(rob.seconds, 2), robust_cpu_s=round(rob.cpu_seconds, 2),
                                 refined_time=float(S.replay(prob, refined.genome, [params]).time_to_upright[0]),
                                 train_sets=args.robust, candidates=args.robust_evaluations, **curve)
        print("robust search:", numbers["robust"], flush=True)
        fig, ax = plt.subplots(figsize=(6.5, 4), constrained_layout=True)
        for key, label in (("plain", f"plain optimum ({method}, upright {t_up:.2f} s)"),
                           ("refined", "robust refinement of it"),
                           ("robust", f"robust search from scratch (upright {t_rob:.2f} s)")):
            ax.plot(100 * np.array(spreads), 100 * np.array(curve[key]), "o-", label=label)
        ax.axhline(90, color="k", lw=0.8, ls="--")
        ax.set_xlabel("relative spread of length, friction, drive [%] (1 sigma)")
        ax.set_ylabel("success on 100 sampled sets [%]")
        ax.set_ylim(0, 100)
        ax.set_title("open-loop press sequence: robustness", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.savefig(out / f"control_robustness{tag}.png", dpi=110)
    numbers["balance"] = _balance(params, args.spread)
    numbers["pulse_balance"] = _pulse_balance(params, args.spread)
    (out / f"control_search{tag}.json").write_text(json.dumps(numbers, indent=1, default=float))
    print(f"wrote {out / f'control_search{tag}.json'}")
    _targets(numbers, args.spread)
    return 0


def _balance(params, spread: float) -> dict:
    """Energy swing-up + LQR from rest for 35 s, the largest theta_dot kick rejected, and the
    closed loop (designed on the nominal set) on the 100 sampled sets of the search."""
    from pendulum_twin.control.kick import largest_kick
    from pendulum_twin.control.lqr import LQRBalance, SwingUpBalance, design_lqr
    from pendulum_twin.sim.metrics import track_clearance, upright_for_good
    from pendulum_twin.sim.rollout import simulate
    design = design_lqr(params)
    print(design.summary())
    ctrl = SwingUpBalance(params, design, u_max=12.0)
    tr = simulate(params, None, ctrl, duration=35.0, dt=1e-3, control_dt=0.005)
    t_in, held = upright_for_good(tr.t, tr.states)
    row = dict(upright_from=t_in, held=held, duration=35.0, clearance_m=track_clearance(tr.states, params),
               max_abs_command=float(np.abs(tr.commands).max()), max_theta=float(np.abs(tr.theta).max()),
               lqr_stable=design.stable, riccati_residual=design.residual,
               poles=[complex(z) for z in design.poles])
    row["kick_lqr"] = largest_kick(params, lambda: LQRBalance(params, design, 12.0), 0.005)
    row["kick_swingup_lqr"] = largest_kick(params, lambda: SwingUpBalance(params, design, u_max=12.0), 0.005,
                                           duration=12.0, allow_fall=True)
    wins = []
    for i, plant in enumerate(S.sample_params(params, 100, spread, seed=10_000)):
        trq = simulate(plant, None, SwingUpBalance(params, design, u_max=12.0), duration=15.0, dt=1e-3,
                       control_dt=0.005)
        t_q, held_q = upright_for_good(trq.t, trq.states)
        wins.append(t_q <= 5.0 and track_clearance(trq.states, plant) > 0.0)
    row["sampled_rate_upright_5s_held_to_15s"] = float(np.mean(wins))
    print("balance:", {k: v for k, v in row.items() if k != "poles"}, flush=True)
    row["poles"] = [[z.real, z.imag] for z in row["poles"]]
    return row


def _pulse_balance(params, spread: float) -> dict:
    """Pulse balance at 25 ms from 0.05 rad off upright, 30 s, nominal and 100 sampled sets."""
    from pendulum_twin.sim.metrics import balanced
    from pendulum_twin.control.pulse_feedback import PulseBalance
    from pendulum_twin.errors import SimulationError
    from pendulum_twin.sim.rollout import simulate
    x0 = [0.0, 0.0, math.pi + 0.05, 0.0]
    row = {}
    for sensing in ("true", "ideal", "accelerometer", "estimator"):
        wins = []
        for i, plant in enumerate([params] + S.sample_params(params, 100, spread, seed=30_000)):
            try:
                tr = simulate(plant, x0, PulseBalance(params, sensing=sensing, seed=i), duration=30.0, dt=1e-3,
                              control_dt=1e-3)
                wins.append(balanced(tr.t, tr.states, plant))
            except SimulationError:
                wins.append(False)
        row[sensing] = dict(nominal=wins[0], sampled_rate=float(np.mean(wins[1:])))
    print("pulse balance (30 s from 0.05 rad):", row, flush=True)
    return row


def _targets(n: dict, spread: float) -> None:
    """One line per target of issue 6, the measured number and whether it is met."""
    rows = [r for r in n["rows"] if r["encoding"] == "presses" and r["method"] != "lab-ga"]
    ok = [r for r in rows if math.isfinite(r["time_to_upright"]) and r["presses"] <= 10]
    best = min(ok, key=lambda r: r["time_to_upright"]) if ok else min(rows, key=lambda r: r["time_to_upright"])
    t = best["time_to_upright"]
    line = lambda good, text: print(f"TARGET {'MET ' if good else 'MISS'} {text}")
    print("== targets of issue 6 ==")
    line(bool(ok) and t <= 4.0, f"<= 10 presses, upright within 4 s: best {best['presses']} presses, upright at "
         f"{t:.3f} s ({best['method']} seed {best['seed']})")
    line(best["wall_s"] < 60, f"search < 60 s wall: that search {best['wall_s']:.1f} s wall, {best['cpu_s']:.1f} s CPU "
         f"({best['rollouts']} rollouts); slowest search of the table {max(r['wall_s'] for r in n['rows']):.1f} s")
    plain = best["robust_success"]
    rob = n.get("robust")
    i = rob["spread"].index(spread) if rob and spread in rob["spread"] else None
    robust_rate = rob["robust"][i] if i is not None else math.nan
    refined_rate = rob["refined"][i] if i is not None else math.nan
    line(max(plain, robust_rate if i is not None else 0) >= 0.9,
         f"robust success >= 90 % on 100 sets (spread {100 * spread:g} %): plain optimum {100 * plain:.0f} %"
         + (f", robust search {100 * robust_rate:.0f} % (upright at {rob['robust_time']:.3f} s nominal, "
            f"{rob['robust_wall_s']:.1f} s wall, {rob['robust_cpu_s']:.1f} s CPU), refinement of the plain optimum "
            f"{100 * refined_rate:.0f} %" if i is not None else ""))
    b = n["balance"]
    line(b["upright_from"] <= 5.0 and b["held"] >= 30.0,
         f"voltage swing-up + LQR (|u| <= 12 V): upright for good from {b['upright_from']:.3f} s, held "
         f"{b['held']:.1f} s of 35 s, max |command| {b['max_abs_command']:.2f}, closest to a stop "
         f"{100 * b['clearance_m']:.1f} cm")
    print(f"REPORT largest theta_dot kick at upright rejected: LQR alone {b['kick_lqr']:.2f} rad/s, "
          f"swing-up + LQR {'>= ' if b['kick_swingup_lqr'] >= 20 else ''}{b['kick_swingup_lqr']:.2f} rad/s "
          f"(both signs, 2 cm off the stops; 20 is the top of the bisection)")
    print(f"REPORT voltage swing-up + LQR designed on the nominal set, on the 100 sampled sets: upright within 5 s "
          f"and held to 15 s on {100 * b['sampled_rate_upright_5s_held_to_15s']:.0f} %")
    pb = n["pulse_balance"]
    print("REPORT pulse balance at 25 ms, 30 s from 0.05 rad, balanced on nominal / 100 sampled sets: "
          + "; ".join(f"{k}: {'yes' if v['nominal'] else 'no'} / {100 * v['sampled_rate']:.0f} %" for k, v in pb.items()))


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

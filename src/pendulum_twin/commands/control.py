"""``pendulum-twin control``: swing-up sequences for the rig's keys, LQR balance, pulse balance.

Subcommands:

* ``swingup``: search a key sequence (at most N presses, or a Lab-4 action list) that
  takes the pendulum from rest to upright as early as possible; check it on sampled
  parameter sets, search again for robustness if asked; write ``{"keys": [[t, key], ...],
  "x0": {"x": ..., "theta": ...}, "time_to_upright": ...}`` for ``simulate --sequence``
  (``x0``: the state the search started from, rest; replays start there).
* ``balance``: energy swing-up with a switch to LQR, continuous voltage (PWM).
* ``pulse-balance``: LQR-derived pulse at each 25 ms sample with blocked sampling, as the
  rig's firmware allows.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

from ..checks import positive
from ..device.clock import SAMPLE_PERIOD
from ..errors import ScheduleError
from ..outputs import CSV_SUFFIXES, JSON_SUFFIXES
from ._options import (
    add_param_options,
    add_progress_option,
    params_from_args,
    progress_wanted,
)


def _check_swing(params, args) -> None:
    from ..physics.param_checks import check_swing  # here: the parser is built without numpy
    check_swing(params, f"control {args.control_command}")


def _check_outputs(args, suffixes) -> None:
    """--out (of ``suffixes``) and --plot (a figure format) writable, neither an input nor
    the other, before any work."""
    from ..outputs import FIGURE_SUFFIXES
    from ._options import check_command_outputs
    check_command_outputs(args, [("out", args.out, suffixes), ("plot", getattr(args, "plot", None), FIGURE_SUFFIXES)])


def _write(path, argument: str, writer) -> None:
    """``writer(tmp)`` through a temporary file renamed onto ``path`` at the end."""
    from ..outputs import atomic_write
    with atomic_write(path, argument) as tmp:
        writer(tmp)


def add_arguments(parser) -> None:
    sub = parser.add_subparsers(dest="control_command", metavar="WHAT", required=True)

    s = sub.add_parser("swingup", help="search a key sequence from rest to upright",
                       description="Search the rig's key pulses (or a Lab-4 action list) that swing the "
                                   "pendulum from rest to upright as early as possible.")
    add_param_options(s)
    s.add_argument("--encoding", choices=("presses", "actions"), default="presses",
                   help="presses: at most --max-presses keys at free times (Lab 1); actions: one Lab "
                        "action every --action-period (Lab 4) (default presses)")
    s.add_argument("--max-presses", type=int, default=10, metavar="N", help="(default 10)")
    s.add_argument("--action-period", type=float, default=0.2, metavar="S", help="(default 0.2)")
    s.add_argument("--method", choices=("cem", "ga", "de", "lab-ga"), default="cem",
                   help="cross-entropy, genetic algorithm, differential evolution, or the Lab's GA "
                        "(scores max |theta|, stops at pi) (default cem)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--evaluations", type=int, default=20000, metavar="N",
                   help="search budget in rollouts of one candidate (default 20000)")
    s.add_argument("--pop-size", type=int, default=None, metavar="N",
                   help="population per generation (default: the method's, see docs/control.md)")
    s.add_argument("--horizon", type=float, default=4.0, metavar="S",
                   help="upright must be reached before this simulated time (default 4)")
    s.add_argument("--robust", type=int, default=0, metavar="K",
                   help="then search again for robustness: mean cost over the nominal set and K sampled "
                        "parameter sets, from scratch (default 0: off)")
    s.add_argument("--robust-evaluations", type=int, default=3000, metavar="N",
                   help="candidates of the robust search, each run K + 1 times (default 3000)")
    s.add_argument("--spread", type=float, default=0.03,
                   help="relative standard deviation of the sampled parameter sets (default 0.03)")
    s.add_argument("--test-sets", type=int, default=100, metavar="N",
                   help="parameter sets the result is checked on (default 100, seeded)")
    s.add_argument("--out", default="seq.json", metavar="SEQ.json", help="(default seq.json)")
    s.add_argument("--plot", default="none", metavar="FILE.png", help="convergence figure (default none)")
    where = s.add_mutually_exclusive_group()
    where.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786",
                       help="run the robustness checks on this Dask cluster (as `pendulum-twin sweep`)")
    where.add_argument("--workers", type=int, default=0, metavar="N",
                       help="run the robustness checks on a local cluster of N worker processes "
                            "(default 0: in this process)")
    add_progress_option(s)

    b = sub.add_parser("balance", help="energy swing-up + LQR balance with continuous voltage",
                       description="Energy-based swing-up with a switch to LQR balance, voltage within the "
                                   "supply (PWM), from rest (or --init); reports the LQR design.")
    add_param_options(b)
    b.add_argument("--init", default="", help='initial state by name (default rest), e.g. "theta=3.1"')
    b.add_argument("--duration", type=float, default=35.0, metavar="S", help="(default 35)")
    b.add_argument("--control-dt", type=float, default=0.005, metavar="S", help="controller period (default 0.005)")
    b.add_argument("--u-max", type=float, default=12.0, metavar="V", help="voltage bound (default 12)")
    b.add_argument("--disturbance", action="store_true",
                   help="also find the largest theta_dot kick at upright the balance rejects")
    b.add_argument("--out", default="none", metavar="FILE.csv", help="trajectory CSV (default none)")
    b.add_argument("--plot", default="none", metavar="FILE.png", help="figure (default none)")

    p = sub.add_parser("pulse-balance", help="balance with signed pulses at each 25 ms sample (the rig's actuator)",
                       description="Balance upright with the firmware's actuator: a signed pulse chosen at "
                                   "each sample, sampling blocked during the pulse.")
    add_param_options(p)
    p.add_argument("--init", default="theta=3.19", help='initial state (default "theta=3.19", 0.05 rad off)')
    p.add_argument("--duration", type=float, default=30.0, metavar="S", help="(default 30)")
    p.add_argument("--sample-period", type=float, default=SAMPLE_PERIOD, metavar="S", help=f"(default {SAMPLE_PERIOD})")
    p.add_argument("--max-pulse", type=float, default=0.025, metavar="S", help="longest pulse (default 0.025)")
    p.add_argument("--latency", type=float, default=0.0, metavar="S",
                   help="delay from sample to pulse, e.g. the PC link (default 0)")
    # the choices of control.pulse_feedback.SENSING (not imported: the CLI starts without scipy)
    p.add_argument("--sensing", choices=("true", "ideal", "accelerometer", "estimator"), default="true",
                   help="true state; ideal: encoder counts + true angle with the accelerometer's noise, "
                        "differenced velocities; accelerometer: the angle as atan2 of the modelled "
                        "accelerometer counts; estimator: encoder and accelerometer counts through the "
                        "calibration's EKF (default true)")
    p.add_argument("--robust", type=int, default=0, metavar="N",
                   help="also run on N parameter sets sampled around the preset (default 0)")
    p.add_argument("--spread", type=float, default=0.03, help="(default 0.03)")
    p.add_argument("--seed", type=int, default=0)
    where = p.add_mutually_exclusive_group()
    where.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786",
                       help="run the --robust sets on this Dask cluster (as `pendulum-twin sweep`)")
    where.add_argument("--workers", type=int, default=0, metavar="N",
                       help="run the --robust sets on a local cluster of N worker processes (default 0: here)")
    add_progress_option(p)
    p.add_argument("--out", default="none", metavar="FILE.csv", help="trajectory CSV (default none)")
    p.add_argument("--plot", default="none", metavar="FILE.png",
                   help="figure of the run: angle from upright, cart, the pulses (default none)")


def run(args) -> int:
    return {"swingup": run_swingup, "balance": run_balance, "pulse-balance": run_pulse_balance}[
        args.control_command](args)


def _dump(data: dict) -> str:
    """JSON with one key press per line."""
    body = json.dumps({k: v for k, v in data.items() if k != "keys"}, indent=1)[1:]
    keys = ",\n  ".join(json.dumps(k) for k in data["keys"])
    return "{\n " + f'"keys": [\n  {keys}\n ],' + body + "\n"


def _source(args) -> str:
    from ..physics.param_files import default_preset
    src = args.params or f"preset {args.preset or default_preset()}"
    return src + "".join(f" --set {a}" for a in args.set)


# -- swingup ----------------------------------------------------------------------------

def run_swingup(args) -> int:

    from ..control import search as S
    from ..sweep.execute import cluster, executor

    params = params_from_args(args)
    _check_swing(params, args)
    if args.evaluations < 1 or args.test_sets < 1 or args.robust < 0:
        raise ScheduleError("--evaluations and --test-sets must be >= 1, --robust >= 0")
    positive("--horizon", args.horizon, error=ScheduleError)
    problem = S.PulseProblem(params, encoding=args.encoding, max_presses=args.max_presses,
                             horizon=args.horizon, action_period=args.action_period)
    options = {} if args.pop_size is None else {"pop_size": args.pop_size}
    if args.pop_size is not None and args.pop_size < 4:
        raise ScheduleError(f"--pop-size {args.pop_size}: must be >= 4")
    _check_outputs(args, JSON_SUFFIXES)
    with cluster(args.scheduler, args.workers) as client:
        return _swingup(args, S, params, problem, options,
                        executor(client, progress=progress_wanted(args), name="robustness check"))


def _swingup(args, S, params, problem, options, check) -> int:
    """The search, its robustness checks through ``check`` (a sweep executor: the replay on
    the test sets in chunks, in-process or on a cluster) and the sequence file."""
    from ..physics.params import stack
    from ..sim.rollout import simulate

    progress = progress_wanted(args)
    result = S.search(problem, args.method, seed=args.seed, evaluations=args.evaluations, progress=progress,
                      **options)
    results = [result]
    test = S.sample_params(params, args.test_sets, args.spread, seed=10_000 + args.seed)
    plain = S.replay(problem, result.genome, test, executor=check)
    print(f"{result.method}: {result.history[-1, 0]:.0f} rollouts in {result.seconds:.1f} s "
          f"({result.cpu_seconds:.1f} s CPU); "
          f"cost {result.cost:.3f}; robust success {100 * plain.rate:.0f} % on {len(test)} sets "
          f"(spread {100 * args.spread:g} %)")
    chosen, chosen_rep = result, plain
    if args.robust:
        train = S.sample_params(params, args.robust, args.spread, seed=20_000 + args.seed)
        rproblem = S.PulseProblem(params, encoding=args.encoding, max_presses=args.max_presses,
                                  horizon=args.horizon, action_period=args.action_period,
                                  param_sets=stack([params] + train))  # the nominal set too: the pick must work there
        method = "cem" if args.method in ("lab-ga", "de") else args.method
        # from scratch: started at the plain optimum, the search stays at its fragile edge
        # (docs/control.md: refinement 23 %, fresh search 46 % on the held-out sets)
        robust = S.search(rproblem, method, seed=args.seed, evaluations=args.robust_evaluations, pop_size=100,
                          progress=progress)
        robust.method = f"{method} robust (K={args.robust})"
        results.append(robust)
        rep = S.replay(problem, robust.genome, test, executor=check)
        print(f"{robust.method}: {robust.history[-1, 0]:.0f} candidates x {args.robust + 1} sets in "
              f"{robust.seconds:.1f} s; robust success {100 * rep.rate:.0f} % on {len(test)} held-out sets")
        if rep.rate >= plain.rate and math.isfinite(S.replay(problem, robust.genome, [params]).time_to_upright[0]):
            chosen, chosen_rep = robust, rep
    seconds = sum(r.seconds for r in results)
    cpu = sum(r.cpu_seconds for r in results)
    # the nominal prediction and its check through the ordinary simulate path
    nominal = S.replay(problem, chosen.genome, [params])
    t_up = float(nominal.time_to_upright[0])
    pulses = problem.pulses(chosen.genome, until=t_up if math.isfinite(t_up) else None)
    from ..physics.layout import STATE_NAMES
    from ..sim.rollout import as_state
    x0 = as_state(None)  # the search's rollouts start at rest (PulseProblem.rollouts)
    tr = simulate(params, x0, S.schedule_of(pulses), duration=args.horizon, dt=1e-3)
    from ..sim.metrics import first_upright
    t_check = first_upright(tr.t, tr.states)
    data = {
        "keys": S.keys_of(pulses),
        "x0": {n: float(v) for n, v in zip(STATE_NAMES, x0)},  # simulate/play --sequence start here
        "time_to_upright": t_up if math.isfinite(t_up) else None,
        "time_to_upright_simulate": t_check if math.isfinite(t_check) else None,
        "presses": len(pulses),
        "encoding": args.encoding,
        "method": chosen.method,
        "seed": args.seed,
        "params": _source(args),
        "robust_success": chosen_rep.rate,
        "robust_sets": len(test),
        "spread": args.spread,
        "search_seconds": round(seconds, 2),
        "search_cpu_seconds": round(cpu, 2),
    }
    if args.encoding == "actions":
        data["action_period"] = args.action_period
        actions = S.action_indices(problem, chosen.genome)
        n_used = sum(1 for j in range(len(actions)) if j * args.action_period < (t_up if math.isfinite(t_up) else math.inf))
        data["actions"] = ",".join(str(a) for a in actions[:n_used])  # for simulate --actions
    _write(args.out, "out", lambda tmp: Path(tmp).write_text(_dump(data)))
    if args.plot and args.plot != "none":
        from ..viz.control_figures import convergence_figure
        _write(args.plot, "plot", lambda tmp: convergence_figure(
            {r.method: r for r in results}, tmp, title=f"swing-up search ({args.encoding}), {_source(args)}"))
    if math.isfinite(t_up):
        print(f"upright at {t_up:.3f} s with {len(pulses)} presses (simulate: {t_check:.3f} s); "
              f"search {seconds:.1f} s wall, {cpu:.1f} s CPU; robust success {100 * chosen_rep.rate:.0f} %")
    else:
        print(f"no sequence reached upright within {args.horizon:g} s (best cost {chosen.cost:.3f}); "
              f"the best one found is written")
    keys = " ".join(f"{t:g}:{k}" for t, k in data["keys"])
    print(f"keys: {keys}\nwrote {args.out}" + (f", {args.plot}" if args.plot != "none" else ""))
    return 0 if math.isfinite(t_up) else 1


# -- balance ------------------------------------------------------------------------------

def run_balance(args) -> int:
    import numpy as np

    from ..control.kick import largest_kick
    from ..control.lqr import LQRBalance, SwingUpBalance, design_lqr
    from ..sim.metrics import STOP_MARGIN, UPRIGHT_ANGLE, UPRIGHT_RATE, track_clearance, upright_for_good
    from ..sim.rollout import parse_state, simulate

    params = params_from_args(args)
    _check_swing(params, args)
    positive("--duration", args.duration, error=ScheduleError)
    positive("--control-dt", args.control_dt, error=ScheduleError)
    positive("--u-max", args.u_max, error=ScheduleError)
    if args.u_max > params.drive.supply_voltage:
        raise ScheduleError(f"--u-max {args.u_max:g}: above the supply; expected at most "
                            f"drive.supply_voltage = {params.drive.supply_voltage:g} V")
    x0 = parse_state(args.init, params)
    _check_outputs(args, CSV_SUFFIXES)
    design = design_lqr(params)
    print(design.summary())
    if not design.stable:
        print("warning: the LQR closed loop of the linear model is not stable")
    ctrl = SwingUpBalance(params, design, u_max=args.u_max)
    t0 = time.perf_counter()
    tr = simulate(params, x0, ctrl, duration=args.duration, dt=1e-3, control_dt=args.control_dt)
    t_in, held = upright_for_good(tr.t, tr.states)
    clear = track_clearance(tr.states, params)
    vmax = float(np.nanmax(np.abs(np.clip(tr.commands, -args.u_max, args.u_max))))
    catch = next((t for t, m in ctrl.switches if m == "balance"), math.inf)
    print(f"switch to LQR at {catch:.3f} s; upright (|theta - pi| < {UPRIGHT_ANGLE:g} rad, |theta_dot| < {UPRIGHT_RATE:g} rad/s) for good "
          f"from {t_in:.3f} s, held {held:.2f} s of {args.duration:g} s; closest to a stop {100 * clear:.1f} cm; "
          f"max |u| {vmax:.2f} V; ({time.perf_counter() - t0:.1f} s wall)")
    if args.disturbance:
        lqr_only = largest_kick(params, lambda: LQRBalance(params, design, args.u_max), args.control_dt)
        full = largest_kick(params, lambda: SwingUpBalance(params, design, u_max=args.u_max), args.control_dt,
                            duration=12.0, allow_fall=True)
        print(f"largest theta_dot kick at upright rejected (both signs, cart never within {100 * STOP_MARGIN:g} cm of a stop): "
              f"LQR alone {lqr_only:.2f} rad/s (back in the box within 6 s, never 0.8 rad off); "
              f"swing-up + LQR {'>= ' if full >= 20.0 else ''}{full:.2f} rad/s (may fall and swing up again, upright for good within 10 s)")
    if args.out != "none":
        inputs = (f"energy swing-up + LQR (control balance), every {args.control_dt:g} s, |u| <= {args.u_max:g} V; "
                  f"initial state {args.init or 'rest'}")
        _write(args.out, "out", lambda tmp: tr.to_csv(tmp, inputs=inputs))
        print(f"wrote {args.out}")
    if args.plot != "none":
        from ..viz.control_figures import control_figure
        _write(args.plot, "plot", lambda tmp: control_figure(tr, tmp, title=f"energy swing-up + LQR, {_source(args)}"))
        print(f"wrote {args.plot}")
    return 0 if math.isfinite(t_in) else 1


# -- pulse-balance ------------------------------------------------------------------------

#: The longest pulse pulse-balance may choose [s]: the rig's longest key (a, ;).
MAX_PULSE = 0.2


def _pulse_balance_inputs(args) -> str:
    """The ``inputs`` metadata line of pulse-balance's CSV."""
    return (f"pulse balance (control pulse-balance): a pulse of at most {args.max_pulse:g} s at each "
            f"{args.sample_period:g} s sample, latency {args.latency:g} s, sensing {args.sensing}, seed {args.seed}; "
            f"initial state {args.init}")


def run_pulse_balance(args) -> int:
    import numpy as np

    from ..control import search as S
    from ..control.pulse_feedback import PulseBalance, PulseBalanceTask
    from ..errors import SimulationError
    from ..sim.metrics import BALANCE_SETTLE, BALANCED_ANGLE, balanced, from_upright, upright_box
    from ..sim.rollout import parse_state, simulate

    params = params_from_args(args)
    _check_swing(params, args)
    positive("--duration", args.duration, error=ScheduleError)
    positive("--sample-period", args.sample_period, error=ScheduleError)
    positive("--max-pulse", args.max_pulse, error=ScheduleError)
    if args.max_pulse > MAX_PULSE:
        raise ScheduleError(f"--max-pulse {args.max_pulse:g}: longer than the rig's longest pulse; expected at most "
                            f"{MAX_PULSE:g} s (the 200 ms keys a and ;)")
    if not (math.isfinite(args.latency) and args.latency >= 0):
        raise ScheduleError(f"--latency {args.latency}: expected a number of seconds >= 0")
    if args.robust < 0:
        raise ScheduleError(f"--robust {args.robust}: expected a number of parameter sets >= 0")
    if not (math.isfinite(args.spread) and 0 <= args.spread < 1):
        raise ScheduleError(f"--spread {args.spread}: expected a relative standard deviation in [0, 1)")
    x0 = parse_state(args.init, params)
    _check_outputs(args, CSV_SUFFIXES)

    def one(model, plant, seed):
        ctrl = PulseBalance(model, args.sample_period, args.max_pulse, args.latency, args.sensing, seed)
        try:
            tr = simulate(plant, x0, ctrl, duration=args.duration, dt=1e-3, control_dt=1e-3)
        except SimulationError:
            return ctrl, None, False
        return ctrl, tr, balanced(tr.t, tr.states, plant)

    ctrl, tr, ok = one(params, params, args.seed)
    print(f"discrete LQR at {1000 * args.sample_period:g} ms: gains {np.round(ctrl.K[0], 3).tolist()}, "
          f"largest |pole| {np.abs(ctrl.poles).max():.3f}, Riccati residual {ctrl.residual:.1e}")
    if tr is not None:
        err = from_upright(tr.theta)
        late = tr.t >= BALANCE_SETTLE  # the judged stretch (a run of 2 s or less: its last row)
        late[-1] = True
        box = upright_box(tr.states)[late].mean()
        print(f"{'balanced' if ok else 'NOT balanced'} (after {BALANCE_SETTLE:g} s |theta - pi| < {BALANCED_ANGLE} rad throughout, "
              f"cart off the stops): max |theta - pi| after {BALANCE_SETTLE:g} s {err[late].max():.3f} rad; "
              f"{100 * box:.0f} % of the time in the upright box; cart within {100 * np.abs(tr.x).max():.1f} cm "
              f"of centre; {len(ctrl.pulses)} pulses")
    else:
        print("NOT balanced: the run diverged")
    if args.robust:
        from ..sweep.execute import cluster, executor
        sets = S.sample_params(params, args.robust, args.spread, seed=30_000 + args.seed)
        task = PulseBalanceTask(params, tuple(sets), x0, args.duration, args.sample_period, args.max_pulse,
                                args.latency, args.sensing, args.seed)
        with cluster(args.scheduler, args.workers) as client:  # the sweep machinery (docs/sweeps.md)
            run_sets = executor(client, chunk_size=1, progress=progress_wanted(args), name="robustness")
            wins = int(run_sets(task, len(sets))["balanced"].sum())
        print(f"robust: balanced on {wins} of {len(sets)} parameter sets (spread {100 * args.spread:g} %), "
              "controller designed on the nominal set")
    if args.out != "none" and tr is not None:
        _write(args.out, "out", lambda tmp: tr.to_csv(tmp, inputs=_pulse_balance_inputs(args)))
        print(f"wrote {args.out}")
    if args.plot != "none" and tr is not None:
        from ..viz.control_figures import control_figure
        title = (f"pulse balance: {len(ctrl.pulses)} pulses of at most {1000 * args.max_pulse:g} ms, one per "
                 f"{1000 * args.sample_period:g} ms sample, sensing {args.sensing}; "
                 f"{'balanced' if ok else 'NOT balanced'}; {_source(args)}")
        _write(args.plot, "plot", lambda tmp: control_figure(tr, tmp, title=title))
        print(f"wrote {args.plot}")
    return 0 if ok else 1

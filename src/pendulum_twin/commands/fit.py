"""``pendulum-twin fit``: identify the twin's parameters from rig recordings -> TOML."""

from __future__ import annotations

import sys
from pathlib import Path

from ._options import (
    add_param_options,
    add_progress_option,
    params_from_args,
    progress_wanted,
)


def add_arguments(parser) -> None:
    parser.add_argument("recordings", nargs="+", metavar="REC.csv",
                        help="recordings of the rig (ESP32 stream); hand-rotation files calibrate the "
                             "accelerometer, a manifest.csv beside them with tape readings the encoder")
    parser.add_argument("--out", required=True, metavar="FILE.toml", help="parameter file to write")
    parser.add_argument("--plot", default="none", metavar="FILE.png",
                        help="the fitted twin's replay of each recording against its measured angle and cart "
                             "(default none)")
    parser.add_argument("--free", default=None, metavar="NAMES",
                        help="comma-separated parameters to fit (default: the identifiable set, "
                             "pendulum.equivalent_length,pendulum.dry,pendulum.drag,sensors.accel_radius,"
                             "motor.k,cart.mass,cart.dry; pulse-free recordings drop the drive; pendulum.viscous too where "
                             "--params/--preset has one); with --params/--preset every value not named "
                             "here is kept as given")
    parser.add_argument("--start", choices=("guess", "params"), default="guess",
                        help="guess (default): the free values start from the recordings' own guesses (the "
                             "swing's period and decay, the pulses' travel and stop), a drive fit also from the given "
                             "drive and one twice and half as strong, the best kept; params: start from "
                             "--params/--preset as given, one start")
    parser.add_argument("--strict", action="store_true",
                        help="an unusable recording is an error (default: skip it and say why)")
    parser.add_argument("--write-failed", action="store_true",
                        help="write the parameter file even if the fit failed (did not converge, or is degenerate)")
    parser.add_argument("--drift", action="store_true",
                        help="fit a drive and a cart-friction factor per recording with pulses beside the shared "
                             "values (the rig changes between lab sessions; the factors are printed)")
    add_progress_option(parser)
    parser.add_argument("--max-nfev", type=int, default=25, metavar="N",
                        help="most least-squares evaluations per stage (default 25; at least 1); a last "
                             "stage stopped by it is a failed fit, whose message says so")
    add_param_options(parser)


def _base_label(args) -> str:
    from ..physics.param_files import default_preset
    label = (f"--params {args.params}" if args.params else
             f"--preset {args.preset}" if args.preset else f"--preset {default_preset()} (the default)")
    if args.set:
        label += " with --set " + " ".join(args.set)
    return label


def run(args) -> int:
    from ..identify import fit as F
    from ..identify.free import check_free
    from ..outputs import FIGURE_SUFFIXES, TOML_SUFFIXES, atomic_write
    from ._options import check_command_outputs
    from ..physics.param_files import save
    F._check_max_nfev(args.max_nfev)
    free = check_free(args.free.split(",")) if args.free is not None else None
    # before the fit: a bad --out must not cost a minute's work, nor overwrite a recording
    check_command_outputs(args, [("out", args.out, TOML_SUFFIXES), ("plot", args.plot, FIGURE_SUFFIXES)])
    recordings = args.recordings  # fit_paths reads a file named twice once (and says so)
    base = label = None
    if args.params or args.preset or args.set:
        base = params_from_args(args)
        from ..physics.param_checks import check_swing
        check_swing(base, "a fit to recordings (their swing periods)")
        label = _base_label(args)
    res = F.fit_paths(recordings, free=free, base=base, strict=args.strict,
                      progress=progress_wanted(args), max_nfev=args.max_nfev, base_label=label,
                      guess=args.start == "guess", drift=args.drift)
    print(res.summary())
    if res.success or args.write_failed:
        with atomic_write(args.out, "out") as tmp:
            save(res.params, tmp, header=res.header(), fitted=res.fitted_names())
        print(f"wrote {Path(args.out)}" + ("" if res.success else " (the fit FAILED: --write-failed)"))
    else:
        print(f"no parameter file written (the fit failed: {res.message}); --write-failed writes it anyway",
              file=sys.stderr)
    if args.plot != "none":  # a failed fit too: the figure shows where it misses
        write_fit_figure(res, recordings, args.plot)
        print(f"wrote {Path(args.plot)}")
    return 0 if res.success else 1


def write_fit_figure(res, paths, plot) -> None:
    """--plot: the fitted parameters replayed on each recording the fit used (in the
    order given, each file once), through a temporary file renamed onto ``plot``."""
    from ..errors import PendulumTwinError
    from ..identify.replay import replay
    from ..outputs import atomic_write
    from ..viz.replay import fit_figure
    used = {r.name.split("[")[0] for r in res.per_recording}  # an experiment's name: FILE[kind t0-t1 s]
    replays, skipped, seen = [], [], set()
    for p in map(Path, paths):
        if p.name not in used or p.name in seen:
            continue
        seen.add(p.name)
        try:
            replays.append(replay(res.params, p))
        except PendulumTwinError as exc:  # fitted from, yet not replayable: say so in the figure
            skipped.append(f"{p.name}: not replayed ({exc})")
    title = (f"pendulum-twin fit ({'converged' if res.success else 'FAILED'}): the fitted twin replayed on "
             f"{len(replays)} recording(s); pulses shaded")
    with atomic_write(plot, "plot") as tmp:
        fit_figure(replays, tmp, title=title, skipped=skipped)

"""``pendulum-twin fit``: identify the twin's parameters from rig recordings -> TOML."""

from __future__ import annotations

import sys
from pathlib import Path

from ._options import add_param_options, params_from_args


def add_arguments(parser) -> None:
    parser.add_argument("recordings", nargs="+", metavar="REC.csv",
                        help="recordings of the rig (ESP32 stream); hand-rotation files calibrate the "
                             "accelerometer, a manifest.csv beside them with tape readings the encoder")
    parser.add_argument("--out", required=True, metavar="FILE.toml", help="parameter file to write")
    parser.add_argument("--free", default=None, metavar="NAMES",
                        help="comma-separated parameters to fit (default: the identifiable set, "
                             "pendulum.equivalent_length,pendulum.dry,pendulum.drag,sensors.accel_radius,"
                             "motor.k,cart.mass,cart.dry; pulse-free recordings drop the drive)")
    parser.add_argument("--strict", action="store_true",
                        help="an unusable recording is an error (default: skip it and say why)")
    parser.add_argument("--write-failed", action="store_true",
                        help="write the parameter file even if the fit did not converge")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--max-nfev", type=int, default=25, metavar="N",
                        help="most Jacobian evaluations per stage (default 25)")
    add_param_options(parser)


def run(args) -> int:
    from ..identify import fit as F
    base = None
    if args.params or args.preset or args.set:
        base = params_from_args(args)
    free = args.free.split(",") if args.free else None
    res = F.fit_paths(args.recordings, free=free, base=base, strict=args.strict,
                      progress=not args.no_progress, max_nfev=args.max_nfev)
    print(res.summary())
    if res.success or args.write_failed:
        res.params.save(args.out, header=res.header(), fitted=res.fitted_names())
        print(f"wrote {Path(args.out)}")
    else:
        print(f"no parameter file written (the fit did not converge: {res.message}); "
              "--write-failed writes it anyway", file=sys.stderr)
    return 0 if res.success else 1

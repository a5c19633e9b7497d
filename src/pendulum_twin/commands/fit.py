"""``pendulum-twin fit``: identify the twin's parameters from rig recordings -> TOML."""

from __future__ import annotations

import sys
from pathlib import Path

from ..cli import add_param_options


def add_arguments(parser) -> None:
    parser.add_argument("recordings", nargs="+", metavar="REC.csv",
                        help="recordings of the rig (ESP32 stream); hand-rotation files calibrate the "
                             "accelerometer, a manifest.csv beside them with tape readings the encoder")
    parser.add_argument("--out", required=True, metavar="FILE.toml", help="parameter file to write")
    parser.add_argument("--free", default=None, metavar="NAMES",
                        help="comma-separated parameters to fit (default: the identifiable set, "
                             "pendulum.equivalent_length,pendulum.dry,pendulum.drag,sensors.accel_radius,"
                             "motor.k,drive.bridge_drop,cart.dry; pulse-free recordings drop the drive)")
    parser.add_argument("--strict", action="store_true",
                        help="an unusable recording is an error (default: skip it and say why)")
    parser.add_argument("--write-failed", action="store_true",
                        help="write the parameter file even if the fit did not converge")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--max-nfev", type=int, default=25, metavar="N",
                        help="most Jacobian evaluations per stage (default 25)")
    add_param_options(parser)


def run(args) -> int:
    from ..errors import RecordingError
    from ..identify import fit as F
    from ..identify.guess import guess_params, kind_of
    from ..rig.recording import load_recording
    recs, dyn = [], []
    for path in args.recordings:
        try:
            rec = load_recording(path)
        except RecordingError as exc:
            if args.strict:
                raise
            print(f"skipped {exc}", file=sys.stderr)
            continue
        kind = kind_of(rec)
        recs.append(rec)
        if kind in ("swing", "pulses"):
            dyn.append(rec)
        elif kind == "course":
            print(f"skipped {rec.path}: the course format (no z axis, PC time) is not fitted", file=sys.stderr)
        elif kind == "rest":
            print(f"skipped {rec.path}: the rod never moves (only its rest angle would be fitted)", file=sys.stderr)
    if not dyn:
        raise RecordingError("no usable swing or pulse recording among " + ", ".join(args.recordings))
    base = None
    if args.params or args.preset or args.set:
        from ..cli import params_from_args
        base = params_from_args(args)
    base = guess_params(recs, base)
    if args.free:
        free = F.check_free(args.free.split(","))
    else:
        free = F.DEFAULT_FREE if any(r.pulses for r in dyn) else F.PENDULUM_FREE
    print(f"fitting {len(free)} parameters to {len(dyn)} recordings: " + ", ".join(r.name for r in dyn))
    res = F.fit(dyn, free=free, base=base, progress=not args.no_progress, max_nfev=args.max_nfev)
    print(res.summary())
    if res.success or args.write_failed:
        res.params.save(args.out, header=res.header())
        print(f"wrote {Path(args.out)}")
    else:
        print(f"no parameter file written (the fit did not converge: {res.message}); "
              "--write-failed writes it anyway", file=sys.stderr)
    return 0 if res.success else 1

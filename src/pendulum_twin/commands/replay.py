"""``pendulum-twin replay``: simulate a recording from its recovered pulses -> pred.csv."""

from __future__ import annotations

from pathlib import Path

from ._options import add_param_options, params_from_args


def add_arguments(parser) -> None:
    parser.add_argument("recording", metavar="REC.csv", help="a recording of the rig (ESP32 stream)")
    parser.add_argument("--out", default="pred.csv", metavar="FILE.csv",
                        help="per-sample prediction: time_us, theta_meas, theta_pred, encoder_meas, encoder_pred, "
                             "x_pred (default pred.csv)")
    parser.add_argument("--plot", default=None, metavar="FILE.png", help="overlay of measured and predicted (default none: no figure)")
    parser.add_argument("--adapt", default=None, metavar="N|Ts",
                        help="refit the drive (motor.k) and the cart's dry friction on the first N pulses "
                             "(or T seconds, e.g. 5s) and predict the rest, scored on the rest only")
    add_param_options(parser)


def run(args) -> int:
    from ..data.recording import load_recording
    from ..data.swing import MIN_PERIODS, RECORDING_BANDS
    from ..identify.replay import replay
    from ..outputs import CSV_SUFFIXES, FIGURE_SUFFIXES, atomic_write
    from ._options import check_command_outputs
    from ..physics.param_checks import check_swing
    params = params_from_args(args)
    check_swing(params, "replay (a recording's segments: their swing periods)")
    if args.plot == "none":  # as simulate's: no figure
        args.plot = None
    check_command_outputs(args, [("out", args.out, CSV_SUFFIXES), ("plot", args.plot, FIGURE_SUFFIXES)])
    rec = load_recording(args.recording)
    for note in rec.report:
        print(f"{rec.name}: {note}")
    res = replay(params, rec, adapt=args.adapt)
    with atomic_write(args.out, "out") as tmp:
        res.to_csv(tmp)
    print(res.summary())
    fits = res.swing_fits()
    if fits:
        meas, pred = fits
        print(f"  small-swing frequency: measured {meas.small_swing_frequency:.4f} Hz, predicted "
              f"{pred.small_swing_frequency:.4f} Hz ({100 * (pred.small_swing_frequency / meas.small_swing_frequency - 1):+.2f} %)")
        print(f"    (damped-sinusoid fits, both over t = {meas.t0:.2f}-{meas.t1:.2f} s, where the measured "
              f"amplitude falls from {meas.amplitude[0]:.2f} to {meas.amplitude[1]:.2f} rad)")
    else:
        print(f"  small-swing frequency: not estimated (no free swing of {MIN_PERIODS:g} periods or more with "
              f"amplitude {RECORDING_BANDS[0][0]:g}-{RECORDING_BANDS[-1][1]:g} rad after the last pulse)")
    written = [args.out]
    if args.plot:
        from ..viz.replay import replay_figure
        with atomic_write(args.plot, "plot") as tmp:
            replay_figure(res, tmp)
        written.append(args.plot)
    print("wrote " + ", ".join(str(Path(w)) for w in written))
    return 0

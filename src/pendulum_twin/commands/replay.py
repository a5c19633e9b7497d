"""``pendulum-twin replay``: simulate a recording from its recovered pulses -> pred.csv."""

from __future__ import annotations

from pathlib import Path

from ._options import add_param_options, params_from_args


def add_arguments(parser) -> None:
    parser.add_argument("recording", metavar="REC.csv", help="a recording of the rig (ESP32 stream)")
    parser.add_argument("--out", default="pred.csv", metavar="FILE.csv",
                        help="per-sample prediction: time_us, theta_meas, theta_pred, encoder_meas, encoder_pred, "
                             "x_pred (default pred.csv)")
    parser.add_argument("--plot", default=None, metavar="FILE.png", help="overlay of measured and predicted")
    add_param_options(parser)


def run(args) -> int:
    from ..data.recording import load_recording
    from ..identify.replay import replay
    params = params_from_args(args)
    rec = load_recording(args.recording)
    for note in rec.report:
        print(f"{rec.name}: {note}")
    res = replay(params, rec)
    res.to_csv(args.out)
    print(res.summary())
    freq = res.frequencies()
    if freq:
        print(f"  small-swing frequency: measured {freq[0]:.4f} Hz, predicted {freq[1]:.4f} Hz "
              f"({100 * (freq[1] / freq[0] - 1):+.2f} %)")
    written = [args.out]
    if args.plot:
        from ..viz.replay import replay_figure
        replay_figure(res, args.plot)
        written.append(args.plot)
    print("wrote " + ", ".join(str(Path(w)) for w in written))
    return 0

"""``pendulum-twin sweep SPEC.toml --out results.parquet``: a parameter study or robustness
run, in-process, on local worker processes or on a Dask cluster (docs/sweeps.md)."""

from __future__ import annotations

import math
import sys

from ._options import add_progress_option, progress_wanted


def add_arguments(parser) -> None:
    parser.add_argument("spec", metavar="SPEC.toml", help="the sweep's specification (docs/sweeps.md)")
    parser.add_argument("--out", default="results.parquet", metavar="FILE",
                        help="the table, Parquet or CSV by the suffix (default results.parquet); a sweep "
                             "stopped and started again computes only the chunks missing there")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786",
                       help="an existing Dask cluster's scheduler (dask scheduler / dask worker)")
    where.add_argument("--workers", type=int, default=0, metavar="N",
                       help="a local cluster of N worker processes (default 0: in this process, on every core)")
    parser.add_argument("--dashboard", action="store_true",
                        help="print the address of the Dask dashboard (a local cluster opens one on a free "
                             "port; needs --workers N or --scheduler)")
    parser.add_argument("--chunk-size", type=int, default=None, metavar="RUNS",
                        help="runs per chunk (default: about 2 s of one core each)")
    add_progress_option(parser)
    parser.add_argument("--plot", default="none", metavar="FILE.png",
                        help="the success rate against two varied parameters as a map (default none)")
    parser.add_argument("--map", default=None, metavar="X,Y",
                        help="the map's two parameters (default the first two varied)")
    parser.add_argument("--max-runs", type=int, default=None, metavar="N",
                        help="refuse a sweep of more than N runs (default 10,000,000: a table of about 0.7 GB); "
                             "the refusal states the sweep's size and compute")


def run(args) -> int:
    # dask is imported only here (and only for --workers N / --scheduler)
    from ..sweep import cluster, load_spec, run as run_sweep

    from ..outputs import FIGURE_SUFFIXES, check_distinct, check_output
    from ..sweep.spec import MAX_RUNS
    from ..sweep.store import check_table_output

    spec = load_spec(args.spec)
    # before a cluster starts: the size, the table and the figure
    spec.check_size(MAX_RUNS if args.max_runs is None else args.max_runs, argument="max_runs")
    check_table_output(args.out, spec)
    if args.plot and args.plot != "none":
        check_output(args.plot, "plot", FIGURE_SUFFIXES)
        check_distinct([("out", args.out), ("plot", args.plot)],
                       [("a file of the specification", f) for f in spec.files])
    print(f"sweep: {spec.estimate()}", file=sys.stderr, flush=True)
    with cluster(args.scheduler, args.workers, dashboard=args.dashboard) as client:
        if args.dashboard:
            print(f"dashboard: {client.dashboard_link}", flush=True)
        df = run_sweep(spec, client, out=args.out, chunk_size=args.chunk_size, progress=progress_wanted(args),
                       max_runs=args.max_runs)
    info = df.attrs["sweep"]
    where = args.scheduler or (f"{args.workers} local workers" if args.workers else "in-process")
    line = (f"{info['runs']} runs in {info['chunks']} chunks of {info['chunk_size']} ({info['computed']} computed "
            f"now, {where}) in {info['seconds']:.1f} s")
    if "success" in df:
        line += f"; success {100 * df['success'].mean():.1f} %"
    if "time_to_upright" in df:
        t = df["time_to_upright"].to_numpy()
        t = t[[math.isfinite(v) for v in t]]
        if t.size:
            line += f", median time to upright {float(sorted(t)[t.size // 2]):.3f} s"
    print(line)
    written = [args.out]
    if args.plot and args.plot != "none":
        from ..errors import ParameterError
        from ..sweep.figures import success_map
        axes = args.map.split(",") if args.map else [v.name for v in spec.vary][:2]
        if len(axes) != 2:
            raise ParameterError(f"map: {args.map or ','.join(axes)!r}: expected two columns X,Y "
                                 "(the map needs two varied parameters)", argument="map")
        written.append(str(success_map(df, axes[0].strip(), axes[1].strip(), args.plot)))
    print("wrote " + ", ".join(written))
    return 0

"""``pendulum-twin validate``: every check against theory -> DIR/report.md and report.html."""

from __future__ import annotations

import time

from ._options import (
    add_param_options,
    add_progress_option,
    params_from_args,
    progress_wanted,
)


def add_arguments(parser) -> None:
    add_param_options(parser, default="lab1, the Lab-1 document's values")
    parser.add_argument("--out", default="validation", metavar="DIR",
                        help="folder for report.md, report.html and the figures (default ./validation)")
    parser.add_argument("--quick", action="store_true",
                        help="shorter runs, fewer step sizes, no Lab-1 Table 1 (for CI)")
    add_progress_option(parser)


def run(args) -> int:
    # here, not at the top: every command module is imported to build the parser, and the
    # checks pull in the simulator; called as validation.run_checks so a test can patch it
    from .. import validation
    from ..physics.param_files import preset
    out = validation.prepare_out_dir(args.out)  # a bad --out fails before any work
    params = params_from_args(args, default="lab1")
    t0 = time.perf_counter()
    progress = progress_wanted(args)
    rows, figures = validation.run_checks(params, quick=args.quick, progress=progress)
    table1_rows, key_figures = None, {}
    if not args.quick:
        import matplotlib.pyplot as plt

        from ..lab import compare
        from ..progress import progress_bar
        from ..viz.figures import save_figures
        # one step for Table 1, one for the trajectories, one per key's figures
        with progress_bar(2 + len(compare.KEYS), "validate: Lab-1 table and figures", progress, unit="step") as bar:
            table1_rows = compare.table1(params)
            bar.update(1)
            trajectories = compare.key_trajectories(params)
            bar.update(1)
            for key, tr in trajectories.items():
                stem = "semicolon" if key == ";" else key
                ms = dict(compare.KEYS)[key]
                paths = save_figures(tr, out / f"lab1_key_{stem}.png", title=f"Refined model, key '{key}' ({ms} ms)")
                fig = compare.figure_profiles(params, key, ms)
                prof = out / f"lab1_key_{stem}_models.png"
                fig.savefig(prof, dpi=100)
                plt.close(fig)
                key_figures[key] = [str(paths[1]), str(paths[0]), str(prof)]
                bar.update(1)
    note = (f"parameters: {'lab1 preset' if params == preset('lab1') else 'as given on the command line'}; "
            f"{'--quick; ' if args.quick else ''}{time.perf_counter() - t0:.1f} s")
    md, html = validation.write_report(out, rows, figures, table1_rows, key_figures, note)
    width = max(len(r.name) for r in rows)
    for r in rows:
        print(f"{'PASS' if r.passed else 'FAIL'}  {r.name:<{width}}  error {r.error:.2e}  tolerance {r.tolerance:g}")
    failed = [r for r in rows if not r.passed]
    print(f"{len(rows) - len(failed)} of {len(rows)} checks pass; wrote {md} and {html}")
    return 1 if failed else 0

"""``spoofbench sweep``: a suite's whole grid, resumable, on local processes or Dask."""

from __future__ import annotations

import argparse
import sys

from spoofbench.commands.common import add_cache_dir_option, positive_int


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "sweep",
        help="run a suite's grid of scenarios, attacks, rates and detectors (resumable)",
        description="Run every cell of a suite (suites/NAME.toml or a .toml path): scenarios "
        "x sensor profiles x attacks x rates x velocity models x seed blocks x detectors. "
        "Thresholds are frozen on clean calibration drives before any test cell runs; each "
        "finished cell is written to OUT/cells/ at once, and a rerun computes only the "
        "missing ones (a cell keys on its coordinates, the suite's settings and the code "
        "fingerprint). Writes OUT/curves.csv, OUT/mdr.csv and the figures. See "
        "docs/sweeps.md.",
    )
    parser.add_argument(
        "--suite", required=True, metavar="NAME|FILE", help="a packaged suite or a .toml path"
    )
    parser.add_argument(
        "--out",
        default=None,
        metavar="DIR",
        help="results folder (default: results/sweeps/SUITE; figures then go to "
        "results/figures/SUITE, else to DIR/figures)",
    )
    parser.add_argument(
        "--executor",
        choices=("local", "dask"),
        default="local",
        help="local worker processes (default) or a Dask cluster",
    )
    parser.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="Dask scheduler address, e.g. tcp://host:8786 (default: a LocalCluster of "
        "--workers processes)",
    )
    parser.add_argument(
        "--workers",
        type=positive_int,
        default=None,
        metavar="N",
        help="worker processes (default: every core)",
    )
    add_cache_dir_option(parser)
    parser.add_argument(
        "--report",
        action="store_true",
        help="compute nothing: write curves.csv, mdr.csv and the figures from the cells",
    )
    parser.add_argument(
        "--plan", action="store_true", help="print the grid's size and exit (computes nothing)"
    )
    parser.add_argument("--no-figures", action="store_true", help="skip the figures")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from spoofbench.sweep import load_suite, run_sweep

    suite = load_suite(args.suite)
    if args.plan:
        size = suite.plan().size()
        for key, value in size.items():
            print(f"{key:>21}: {value:,}")
        return 0
    result = run_sweep(
        suite,
        out=args.out,
        figures=not args.no_figures,
        executor=args.executor,
        scheduler=args.scheduler,
        workers=args.workers,
        cache_dir=args.cache_dir,
        progress=not args.no_progress,
        report_only=args.report,
        log=None if args.no_progress else (lambda m: print(m, file=sys.stderr)),
    )
    report = result.report
    lines = [
        f"sweep {suite.name}: {result.cells_computed} cell(s) computed, "
        f"{result.cells_reused} reused, {result.missing} missing; "
        f"{result.calibrations_computed} calibration(s) computed, "
        f"{result.calibrations_reused} reused",
        f"wrote {report['curves']} ({report['rows']} rows) and {report['mdr']}"
        + (
            f"; {len(report['figures'])} figures under {result.figures}"
            if report["figures"]
            else ""
        ),
    ]
    mdr = report["mdr_rows"]
    if len(mdr):
        shown = mdr.assign(mdr=[("-" if v is None or v != v else f"{v:g}") for v in mdr["mdr"]])
        lines.append(
            f"minimum detectable rate (p >= {suite.mdr_probability:g} within "
            f"{suite.horizon_s:g} s of onset):"
        )
        lines.append(
            shown.pivot_table(
                index="detector",
                columns=["family", "velocity"],
                values="mdr",
                aggfunc="first",
                sort=False,
            ).to_string()
        )
    print("\n".join(lines))
    return 0 if result.missing == 0 else 1

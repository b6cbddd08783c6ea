"""``spoofbench ablate``: the paper's ablation tables of liquid-HO, on the data at hand."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from spoofbench.commands.common import positive_int
from spoofbench.commands.train import add_job_options, job_from_args


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "ablate",
        help="reproduce the paper's ablation tables (inputs, encoder, sensitivity)",
        description="Train liquid-HO once per cell of the paper's ablations — input sets "
        "(auxiliary evidence only, residual level only, level + first order, "
        "full), LSTM / GRU encoders, and L ∈ {5, 10, 20, 30}, d_h ∈ {32, 64, "
        "128}, τ_min ∈ {0.05, 0.1, 0.5, 1.0}, one factor at a time around the "
        "adopted setting — and score each on held-out test data at γ = 0.5 "
        "(synthetic: test traffic seeds 0…; av-gps-2: Dataset 3; av-gps-1: "
        "its test segments). Finished cells are kept in OUT/cells/ and reused "
        "by a rerun of the same spoofbench code; OUT/README.md and "
        "OUT/results.json hold the tables.",
    )
    parser.add_argument(
        "--table",
        action="append",
        default=None,
        metavar="NAME",
        help="table to build: inputs, encoder, sensitivity or all (repeatable; default: all)",
    )
    add_job_options(parser)
    parser.add_argument(
        "--test-episodes",
        type=positive_int,
        default=None,
        metavar="N",
        help="synthetic data: held-out test traffic seeds 0..N-1, sensor "
        "seeds 4000000.. (default: 10)",
    )
    parser.add_argument(
        "--blind",
        action="store_true",
        help="quality-blind input sets (no HDOP, satellite count or fix "
        "flag), the blind track of the evaluation",
    )
    parser.add_argument(
        "--out",
        default="results/ablation",
        metavar="DIR",
        help="output folder: cells/, README.md, results.json (default: results/ablation)",
    )
    parser.add_argument(
        "--json", action="store_true", help="print results.json instead of the tables"
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from spoofbench.atomic import dumps_json
    from spoofbench.learned import ablation
    from spoofbench.runner import check_writable

    tables = ablation.parse_tables(args.table)
    base = job_from_args(args, ablation.ARCH)
    test_episodes = args.test_episodes or ablation.TEST_EPISODES
    out = Path(args.out)
    check_writable(out)
    command = ablation.command_text(
        base, tables, test_episodes=test_episodes, blind=args.blind, out=out
    )
    progress = not args.no_progress and not args.json
    say = (lambda _m: None) if args.json else (lambda m: print(m, file=sys.stderr))
    say(f"spoofbench ablate: {command}")
    result = ablation.run_ablation(
        base,
        tables,
        out=out,
        test_episodes=test_episodes,
        blind=args.blind,
        data_dir=args.data_dir,
        cache_dir=args.cache_dir,
        progress=progress,
        threads=args.threads,
        say=say,
    )
    summary = ablation.write_outputs(result, out, command)
    if args.json:
        print(dumps_json(summary))
        return 0
    print(ablation.render_markdown(result), end="")
    print(
        f"\n{result.trained} cell(s) trained, {result.reused} reused"
        f"{f', {len(result.recomputed)} corrupt recomputed' if result.recomputed else ''}"
        f"{f', {len(result.failed)} failed (see above)' if result.failed else ''}; "
        f"wrote {out / 'README.md'} and {out / 'results.json'}"
    )
    return 0

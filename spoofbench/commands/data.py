"""``spoofbench data``: download the AV-GPS recordings (verified) and audit their shortcuts."""

from __future__ import annotations

import argparse
import json
import math

from spoofbench.commands.common import add_data_dir_option, positive_int


def _gap_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if math.isnan(value) or value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 1 (one sample period), or inf")
    return value


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "data",
        help="download and audit the AV-GPS recordings",
        description="Real data: fetch the AV-GPS CSVs at a pinned commit, verified against "
        "their git blob ids, and audit which columns give the attack away.",
    )
    actions = parser.add_subparsers(title="actions", metavar="ACTION", parser_class=type(parser))
    parser.set_defaults(func=lambda args: parser.print_help() or 2)

    fetch = actions.add_parser(
        "fetch",
        help="download the AV-GPS CSVs (verified, atomic)",
        description="Download the four AV-GPS CSVs from github mehrab-abrar/AV-GPS-Dataset "
        "at the pinned commit. Each file is checked against its git blob id; a "
        "verified file is skipped, a failed or corrupted download is deleted.",
    )
    fetch.add_argument("source", choices=("av-gps",), help="the dataset to fetch")
    fetch.add_argument(
        "--dest",
        default=None,
        metavar="DIR",
        help="folder to put the CSVs in (default: <data folder>/av-gps)",
    )
    add_data_dir_option(fetch)
    fetch.add_argument(
        "--only",
        default=None,
        metavar="KEYS",
        help="comma-separated subset of 1, d1-normal, 2, 3 (default: all)",
    )
    fetch.add_argument(
        "--base-url",
        default=None,
        metavar="URL",
        help="mirror to download from: http(s):// or file:// URL or a folder "
        "(default: $SPOOFBENCH_AVGPS_URL or raw.githubusercontent.com)",
    )
    fetch.add_argument(
        "--timeout",
        type=positive_int,
        default=60,
        metavar="SECONDS",
        help="network timeout per request (default: 60)",
    )
    fetch.set_defaults(func=run_fetch)

    audit = actions.add_parser(
        "audit",
        help="ROC-AUC of every AV-GPS column used alone as a detector",
        description="Score every column of an AV-GPS file alone as a detector on the "
        "paper's window endpoints, flag shortcut columns (AUC >= 0.95), and "
        "score the 'GPS HDOP >= 99' rule and the recorded EKF Detector.",
    )
    audit.add_argument(
        "dataset",
        metavar="DATASET",
        help="av-gps-1, av-gps-d1-normal, av-gps-2, av-gps-3, or a CSV path",
    )
    add_data_dir_option(audit)
    audit.add_argument(
        "--window",
        type=positive_int,
        default=None,
        metavar="L",
        help="window length in rows; windows are scored at their endpoints "
        "(default: the paper's, 10)",
    )
    audit.add_argument(
        "--max-gap",
        type=_gap_seconds,
        default=None,
        metavar="SECONDS",
        help="a clock gap longer than this starts a new segment; inf "
        "disables the rule (default: 5, see docs/avgps.md)",
    )
    audit.add_argument(
        "--no-date-split",
        action="store_true",
        help="do not start a segment where Clock Date changes",
    )
    audit.add_argument(
        "--no-run-reset-split",
        action="store_true",
        help="do not start a segment where Run Time resets",
    )
    audit.add_argument("--json", action="store_true", help="print the report as JSON")
    audit.set_defaults(func=run_audit)


def run_fetch(args: argparse.Namespace) -> int:
    from spoofbench.datasets.fetch import fetch_avgps

    only = None if args.only is None else [k for k in args.only.split(",") if k.strip()]
    fetch_avgps(
        args.dest,
        data_dir=args.data_dir,
        only=only,
        base_url=args.base_url,
        timeout=float(args.timeout),
        echo=print,
    )
    return 0


def run_audit(args: argparse.Namespace) -> int:
    from spoofbench.datasets.audit import audit_avgps
    from spoofbench.datasets.avgps import PAPER_WINDOW, SegmentRules

    gap = {} if args.max_gap is None else {"max_gap_s": args.max_gap}
    rules = SegmentRules(
        **gap,
        split_on_date_change=not args.no_date_split,
        split_on_run_reset=not args.no_run_reset_split,
    )
    report = audit_avgps(
        args.dataset, args.data_dir, window=args.window or PAPER_WINDOW, segment_rules=rules
    )
    print(json.dumps(report.to_dict(), indent=2) if args.json else report.format())
    return 0

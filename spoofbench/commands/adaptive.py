"""``spoofbench adaptive``: every detector against the white-box adaptive attacker.

The attacker (:mod:`spoofbench.adaptive`, docs/attacks.md, 'Adaptive attacker') holds a
copy of each calibrated detector and grows the offset as fast as the declared budget and
the detector's threshold allow. The command prints one row per detector and writes the
whole report as JSON (atomically) into ``--out``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from spoofbench.commands.common import (
    add_plugin_option,
    add_scenario_options,
    finite_float,
    nonnegative_float,
    onset_fraction,
    onset_seconds,
    positive_float,
    positive_int,
)

#: The file the report is written to inside ``--out``, and the printed table beside it.
REPORT_NAME = "adaptive.json"
TABLE_NAME = "table.txt"


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "adaptive",
        help="score detectors against a white-box attacker that keeps their statistic "
        "under the threshold",
        description="Calibrate every detector as 'spoofbench run' does, then attack each "
        "clean test episode with an adaptive spoofer that holds a copy of the detector and, "
        "frame by frame, grows the offset as fast as the budget allows while the detector's "
        "score stays under margin x threshold; once even holding still crosses, it holds "
        "the offset. Scores the attacked episodes with the evaluation core (frozen "
        "threshold, clean twins) beside the ramp at the budget's rate. The bound is only a "
        "reference here (its model assumes a known attack shape).",
    )
    add_scenario_options(parser)
    parser.add_argument(
        "--detector",
        action="append",
        default=[],
        metavar="[+]NAME",
        help="detector to attack (repeatable; default: every built-in; +NAME adds NAME to "
        "the default set)",
    )
    add_plugin_option(parser)
    parser.add_argument(
        "--episodes",
        type=positive_int,
        default=10,
        help="number of test episodes (seeds SEED..SEED+N-1; default: 10)",
    )
    budget = parser.add_argument_group("budget")
    budget.add_argument(
        "--max-rate",
        type=nonnegative_float,
        default=2.0,
        metavar="M_PER_S",
        help="fastest the offset may grow, m/s (default: 2; 0: no attack)",
    )
    budget.add_argument(
        "--max-offset",
        type=nonnegative_float,
        default=50.0,
        metavar="M",
        help="largest offset, m (default: 50)",
    )
    budget.add_argument(
        "--direction",
        default="lateral",
        help="lateral (default), longitudinal, bearing (with --bearing), random",
    )
    budget.add_argument(
        "--bearing",
        type=finite_float,
        default=None,
        metavar="DEG",
        help="bearing in degrees clockwise from north (with --direction bearing)",
    )
    budget.add_argument(
        "--velocity",
        default="consistent",
        choices=("consistent", "truthful"),
        help="consistent (default): the Doppler velocity carries the offset's derivative; "
        "truthful: it stays on the true track",
    )
    budget.add_argument(
        "--margin",
        type=positive_float,
        default=None,
        help="the score is kept <= margin x threshold, in (0, 1]: 1 rides the threshold, "
        "lower leaves headroom against the detector's noise (default: 0.5)",
    )
    onset = budget.add_mutually_exclusive_group()
    onset.add_argument(
        "--onset",
        type=onset_seconds,
        default=None,
        metavar="SECONDS",
        help="attack onset in seconds, or a range LOW,HIGH drawn per episode",
    )
    onset.add_argument(
        "--onset-fraction",
        type=onset_fraction,
        default=None,
        metavar="F",
        help="onset as a fraction of the episode, or a range LOW,HIGH (default: 0.2,0.5)",
    )
    cal = parser.add_argument_group("calibration")
    cal.add_argument(
        "--target-far",
        type=positive_float,
        default=1.0,
        metavar="PER_HOUR",
        help="false alarms per hour of clean driving thresholds are set to (default: 1)",
    )
    cal.add_argument(
        "--calibration-hours",
        type=positive_float,
        default=2.0,
        metavar="HOURS",
        help="hours of clean calibration driving (default: 2)",
    )
    parser.add_argument(
        "--out",
        default=None,
        metavar="DIR",
        help=f"folder to write {REPORT_NAME} and {TABLE_NAME} into (default: "
        "results/adaptive/<env>-r<max rate>-m<max offset>-<direction>-<velocity>-seed<seed>)",
    )
    parser.add_argument(
        "--workers",
        type=positive_int,
        default=2,
        help="processes attacking detectors in parallel (default: 2; the numbers do not "
        "depend on it)",
    )
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")
    parser.set_defaults(func=run)


def default_out(args: argparse.Namespace) -> Path:
    """``results/adaptive/<env>-r<rate>-m<offset>-<direction>-<velocity>-seed<seed>``."""
    return (
        Path("results")
        / "adaptive"
        / (
            f"{Path(args.env).stem}-r{args.max_rate:g}-m{args.max_offset:g}-{args.direction}"
            f"-{args.velocity}-seed{args.seed}"
        )
    )


def run(args: argparse.Namespace) -> int:
    from spoofbench import atomic
    from spoofbench.adaptive import (
        DEFAULT_MARGIN,
        AdaptiveBudget,
        adaptive_report,
        format_report,
    )
    from spoofbench.run_config import expand_detectors
    from spoofbench.runner import check_writable

    budget = AdaptiveBudget(
        max_rate_mps=args.max_rate,
        max_offset_m=args.max_offset,
        direction=args.direction,
        velocity=args.velocity,
        margin=DEFAULT_MARGIN if args.margin is None else args.margin,
        bearing_deg=args.bearing,
    )
    out = Path(args.out) if args.out else default_out(args)
    check_writable(out)  # before minutes of simulation, not after
    report = adaptive_report(
        expand_detectors(tuple(args.detector)),
        args.env,
        args.profile,
        range(args.seed, args.seed + args.episodes),
        budget,
        onset_s=_onset(args.onset),
        onset_fraction=_onset(args.onset_fraction),
        calibration_hours=args.calibration_hours,
        target_far_per_hour=args.target_far,
        cache_dir=args.cache_dir,
        workers=args.workers,
        progress=not args.no_progress,
    )
    text = format_report(report)
    atomic.write_json(out / REPORT_NAME, report.to_json())
    atomic.write_text(out / TABLE_NAME, text + "\n")
    print(text)
    print(f"wrote {out / REPORT_NAME}")
    return 0


def _onset(value: float | list[float] | None) -> float | tuple[float, float] | None:
    return tuple(value) if isinstance(value, list) else value

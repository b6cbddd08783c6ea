"""``spoofbench run``: the main job — every detector on one attack, at a calibrated FAR."""

from __future__ import annotations

import argparse
import sys

from spoofbench.atomic import dumps_json
from spoofbench.commands.common import (
    add_attack_options,
    add_scenario_options,
    attack_options,
    positive_float,
    positive_int,
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "run",
        help="score detectors on attacked synthetic episodes (the main job)",
        description="Build paired attacked/clean episodes, calibrate every detector's "
        "threshold on clean episodes with fresh sensor seeds, score all "
        "detectors on identical frames, print a table and write a run folder "
        "under results/runs/.",
    )
    add_scenario_options(parser)
    parser.add_argument(
        "--episodes",
        type=positive_int,
        default=20,
        help="number of test episodes (seeds SEED..SEED+N-1; default: 20)",
    )
    parser.add_argument(
        "--detector",
        action="append",
        default=[],
        metavar="NAME",
        help="detector to score (repeatable; default: every built-in; see 'spoofbench detectors')",
    )
    add_attack_options(parser, default="ramp")
    cal = parser.add_argument_group("calibration")
    cal.add_argument(
        "--target-far",
        type=positive_float,
        default=1.0,
        metavar="PER_HOUR",
        help="false alarms per hour of clean driving that statistic "
        "thresholds are set to (default: 1)",
    )
    cal.add_argument(
        "--calibration-hours",
        type=positive_float,
        default=2.0,
        metavar="HOURS",
        help="hours of clean calibration driving (default: 2, enough to "
        "resolve 1 false alarm per hour; more give a steadier threshold)",
    )
    parser.add_argument(
        "--out",
        default=None,
        metavar="DIR",
        help="run folder to write (default: results/runs/<name>)",
    )
    parser.add_argument(
        "--stream",
        action="store_true",
        help="score by stepping every detector as a stacked gymnasium "
        "wrapper on the replayed episode, one frame at a time (slower; "
        "the same numbers as the default batch path)",
    )
    parser.add_argument(
        "--workers",
        type=positive_int,
        default=2,
        help="processes that calibrate and score detectors in parallel "
        "(default: 2; the numbers do not depend on it)",
    )
    parser.add_argument(
        "--json",
        action="store_true",
        help="print the metrics as JSON on stdout instead of the table",
    )
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from spoofbench.runner import RunConfig, format_table
    from spoofbench.runner import run as run_job

    options = {k: v for k, v in attack_options(args).items() if v is not None}
    config = RunConfig(
        env=args.env,
        profile=args.profile,
        attack=args.attack,
        attack_options=options,
        episodes=args.episodes,
        detectors=tuple(args.detector),
        seed=args.seed,
        target_far_per_hour=args.target_far,
        calibration_hours=args.calibration_hours,
        out=args.out,
        cache_dir=args.cache_dir,
        stream=args.stream,
        workers=args.workers,
    )
    progress = not args.no_progress and not args.json
    result = run_job(
        config, progress=progress, log=None if args.json else lambda m: print(m, file=sys.stderr)
    )
    if args.json:
        print(dumps_json(result.to_json()))
        return 0
    print(
        f"spoofbench run: {config.run_name} — {config.episodes} episodes, thresholds "
        f"calibrated on {result.calibration_hours:.1f} h of clean driving to "
        f"{config.target_far_per_hour:g} false alarm/h"
    )
    print(format_table(result.table()))
    over = [
        d.name
        for d in result.detectors
        if not d.is_bound and not d.false_alarms_per_hour <= result.over_budget_far
    ]
    if over:
        print(
            f"ranked last, over {result.over_budget_far:g} false alarms/h on the clean "
            f"twins: {', '.join(over)}"
        )
    print(f"run folder: {result.folder}")
    for det in result.detectors:
        if det.error:
            print(f"warning: {det.error}", file=sys.stderr)
    return 0

"""``spoofbench episode``: build one synthetic episode and write it as CSV."""

from __future__ import annotations

import argparse
from pathlib import Path

from spoofbench.commands.common import (
    add_attack_options,
    add_plugin_option,
    add_scenario_options,
    attack_from_args,
    nonnegative_int,
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "episode",
        help="write one (attacked) synthetic episode to CSV",
        description="Simulate (or load from cache) one drive, emulate its sensors, apply an "
        "attack, and write observation and truth columns to CSV, with the "
        "episode metadata in a .json file beside it.",
    )
    add_scenario_options(parser)
    parser.add_argument(
        "--sensor-seed",
        type=nonnegative_int,
        default=None,
        help="sensor-noise seed (default: --seed)",
    )
    add_attack_options(parser, default=None)
    add_plugin_option(parser)
    parser.add_argument("--out", required=True, type=Path, help="CSV file to write")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from spoofbench.episode import check_csv_target
    from spoofbench.recipes import make_episode

    check_csv_target(args.out)  # before the simulation, not after
    episode = make_episode(
        args.env,
        args.seed,
        sensor_seed=args.sensor_seed,
        profile=args.profile,
        attack=attack_from_args(args),
        cache_dir=args.cache_dir,
    )
    episode.to_csv(args.out)
    labels = episode.labels
    print(
        f"wrote {args.out}: {len(episode)} frames at {episode.rate_hz:g} Hz, "
        f"{int(labels.sum())} attacked"
    )
    return 0

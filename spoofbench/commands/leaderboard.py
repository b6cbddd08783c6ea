"""``spoofbench leaderboard``: rank every detector of a sweep and render the board;
``spoofbench leaderboard submit``: score a user's detector on the sweep's grid and rank it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from spoofbench.commands.common import (
    add_cache_dir_option,
    add_detector_param_option,
    add_plugin_option,
    positive_int,
)

_VELOCITIES = ("consistent", "truthful")
_AV_GPS_TRACKS = ("normal", "quality-blind")


def _add_board_options(parser: argparse.ArgumentParser, *, suppress: bool) -> None:
    """The board's options; ``suppress`` (a subcommand's copy) leaves an option the user
    did not give unset, so one given before the subcommand is not overwritten."""

    def default(value: object) -> object:
        return argparse.SUPPRESS if suppress else value

    parser.add_argument(
        "--sweep",
        default=default(None),
        metavar="DIR",
        help="a finished sweep's folder (default: results/sweeps/default)",
    )
    parser.add_argument(
        "--out",
        default=default(None),
        metavar="DIR",
        help="the results folder: writes DIR/leaderboard.md, DIR/leaderboard/index.html and "
        "DIR/leaderboard/entries/, reads DIR/av-gps/results.json (default: results)",
    )
    parser.add_argument(
        "--velocity",
        choices=_VELOCITIES,
        default=default(None),
        help="the GNSS-velocity track to rank (default: consistent where the sweep has it)",
    )
    parser.add_argument(
        "--av-gps-track",
        choices=_AV_GPS_TRACKS,
        default=default(None),
        help="the AV-GPS track whose metrics the entries show (default: normal)",
    )
    parser.add_argument(
        "--av-gps",
        default=default(None),
        metavar="FILE",
        help="AV-GPS results (default: OUT/av-gps/results.json; absent: no AV-GPS metrics)",
    )
    add_plugin_option(parser)
    if suppress:
        for action in parser._actions:
            if action.dest == "plugin":
                action.default = argparse.SUPPRESS


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "leaderboard",
        help="rank the detectors of a sweep and render the leaderboard",
        description="Build one JSON entry per detector of a finished sweep (its minimum "
        "detectable rate and delays per attack family, AV-GPS metrics, false alarms per "
        "hour, per-step latency, the conformance check, whether it beat the bound), rank "
        "them (docs/leaderboard.md) and write OUT/leaderboard.md and the static page "
        "OUT/leaderboard/index.html. 'spoofbench leaderboard submit --detector NAME' "
        "scores a detector of your own on the sweep's grid first.",
    )
    _add_board_options(parser, suppress=False)
    parser.add_argument(
        "--rebuild",
        action="store_true",
        help="rerun every entry's check and latency (default: reused while the detector, "
        "its parameters and spoofbench's code are unchanged)",
    )
    parser.set_defaults(func=run_board)
    actions = parser.add_subparsers(title="actions", metavar="ACTION", dest="action")
    submit = actions.add_parser(
        "submit",
        help="score your detector on the sweep's grid and rank it",
        description="Score a detector on the sweep's grid (the same episodes, calibration "
        "and thresholds rule as the sweep's detectors), write its entry beside theirs and "
        "re-render the board, so you see it ranked. A detector already in the sweep is "
        "not rescored; its entry is rebuilt.",
    )
    submit.add_argument(
        "--detector",
        required=True,
        metavar="NAME|module:Class",
        help="a registered detector name (--plugin FILE.py registers yours), or "
        "module:Class / path/to/file.py:Class naming a Detector subclass",
    )
    add_detector_param_option(submit, example="k=0.5")
    submit.add_argument(
        "--training-protocol",
        choices=("paper", "deployment"),
        default=None,
        help="how the detector was trained, if it was (docs/leaderboard.md, 'Entries')",
    )
    submit.add_argument(
        "--workers",
        type=positive_int,
        default=None,
        metavar="N",
        help="processes for the detector's cells (default: every core)",
    )
    add_cache_dir_option(submit)
    submit.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_board_options(submit, suppress=True)
    submit.set_defaults(func=run_submit)


def _board_args(args: argparse.Namespace) -> dict:
    from spoofbench.leaderboard.board import DEFAULT_OUT, DEFAULT_SWEEP

    return {
        "sweep_dir": Path(args.sweep) if getattr(args, "sweep", None) else DEFAULT_SWEEP,
        "out": Path(args.out) if getattr(args, "out", None) else DEFAULT_OUT,
        "velocity": getattr(args, "velocity", None),
        "av_gps_track": getattr(args, "av_gps_track", None) or "normal",
        "av_gps_path": getattr(args, "av_gps", None),
        "plugins": tuple(getattr(args, "plugin", None) or ()),
    }


def _report(published, highlight: str | None = None) -> None:  # noqa: ANN001
    board = published.board
    for line in published.left_off:
        print(f"left off the board: {line}")
    for row in [*board.bounds, *board.ranked, *board.flagged]:
        rank = "bound" if row.rank is None else f"{row.rank:>5}"
        flags = f"  [{'; '.join(row.flags)}]" if row.flags else ""
        mark = "  <- yours" if row.name == highlight else ""
        print(f"{rank:>5}  {row.name:<16} grid missed {100 * row.missed_share:3.0f} %{flags}{mark}")
    print(f"wrote {published.markdown} and {published.page}")


def run_board(args: argparse.Namespace) -> int:
    from spoofbench.leaderboard.board import refresh

    published = refresh(**_board_args(args), rebuild=args.rebuild)
    _report(published)
    return 0


def run_submit(args: argparse.Namespace) -> int:
    from spoofbench.leaderboard.submit import submit

    published, name = submit(
        args.detector,
        **_board_args(args),
        params=dict(args.param),
        training_protocol=args.training_protocol,
        workers=args.workers,
        progress=not args.no_progress,
        cache_dir=args.cache_dir,
    )
    _report(published, highlight=name)
    row = published.board.rank_of(name)
    if row is not None and row.rank is not None:
        total = len(published.board.ranked) + len(published.board.flagged)
        verdict = f"flagged ({'; '.join(row.flags)})" if row.flags else "honest"
        print(f"{name}: rank {row.rank} of {total}, {verdict}")
    return 0

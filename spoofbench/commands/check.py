"""``spoofbench check NAME``: run the detector conformance check and print its report."""

from __future__ import annotations

import argparse

from spoofbench.commands.common import (
    add_detector_param_option,
    add_plugin_option,
    nonnegative_int,
    positive_float,
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "check",
        help="check that a detector is causal, deterministic and blind to truth",
        description="Run the conformance check on a registered detector: causality, "
        "determinism under a seed, reset between episodes and segments, "
        "blindness to info['truth'], batch equal to streaming, declared "
        "columns, inputs left unchanged, numeric scores, and a per-step latency "
        "budget. Exits 1 when a check fails.",
    )
    parser.add_argument(
        "name",
        help="registered detector name (see 'spoofbench detectors'; one a script registers "
        "needs --plugin FILE.py)",
    )
    parser.add_argument(
        "--seed",
        type=nonnegative_int,
        default=0,
        help="seed of the check episodes and perturbations (default 0)",
    )
    add_detector_param_option(parser, example="rate=0.5")
    parser.add_argument(
        "--max-step-us",
        type=positive_float,
        default=None,
        metavar="US",
        help="latency budget: the most the median step may take, in µs (default 2000); "
        "a slower detector fails the check",
    )
    add_plugin_option(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from spoofbench.detectors.check import DEFAULT_MAX_STEP_US, check_detector

    budget = DEFAULT_MAX_STEP_US if args.max_step_us is None else args.max_step_us
    report = check_detector(args.name, seed=args.seed, max_step_us=budget, **dict(args.param))
    print(report)
    return 0 if report.passed else 1

"""Streaming latency of every shipped learned checkpoint against the conformance budget.

The unit tests check that each shipped checkpoint is conformant but do not judge its
speed (a timing on a busy CI machine is not a behaviour). This script does: for each
registered learned detector at each shipped rate (and the quality-blind variants at
1 Hz), the conformance check's own latency measurement (the median ``observe`` over
:data:`spoofbench.detectors.check.LATENCY_STEPS` steps), best of ``--rounds``, beside the
budget ``spoofbench check`` applies (:data:`~spoofbench.detectors.check.DEFAULT_MAX_STEP_US`).
Exit status 1 if any checkpoint is over it. Run on a quiet machine.

Machines differ by up to 3x, so the ``nn.LSTM`` reference rate of
``benchmarks/bench_liquid.py`` is printed first, measured in the same sitting.

Run: ``python benchmarks/bench_learned_latency.py [--rounds R]``
"""

from __future__ import annotations

import argparse
import os
import sys

from bench_liquid import reference_line

from spoofbench.detectors.check import DEFAULT_MAX_STEP_US, check_detector
from spoofbench.detectors.curvy_road import handmade_episode
from spoofbench.detectors.learned import SHIPPED_CHECKPOINTS


def latency_us(name: str, params: dict, rate_hz: float, rounds: int) -> float:
    """Best of ``rounds`` conformance-check latencies (µs) on a clean hand-made episode."""
    duration = 30.0 if rate_hz == 1.0 else 25.0
    episode = handmade_episode(0, duration_s=duration, rate_hz=rate_hz)
    fit = [handmade_episode(2, duration_s=2 * duration, rate_hz=rate_hz).observations()]
    best = float("inf")
    for _ in range(rounds):
        report = check_detector(name, episodes=[episode], fit_on=fit, max_step_us=None, **params)
        if report.latency_us is None:
            raise SystemExit(f"{name}: the check did not reach its latency step:\n{report}")
        best = min(best, report.latency_us)
    return best


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=3, help="best of this many checks")
    args = parser.parse_args()
    print(f"cores: {os.cpu_count()}; load: {os.getloadavg()[0]:.2f}; {reference_line()}")
    print(f"{'checkpoint':<30} {'median µs/step':>15}  budget {DEFAULT_MAX_STEP_US:g} µs")
    over = 0
    for name, params, rate in SHIPPED_CHECKPOINTS:
        label = f"{name}{'-' + params['inputs'] if params else ''} @{rate:g} Hz"
        us = latency_us(name, params, rate, args.rounds)
        ok = us <= DEFAULT_MAX_STEP_US
        over += not ok
        print(f"{label:<30} {us:>15,.1f}  {'ok' if ok else 'OVER'}")
    return 1 if over else 0


if __name__ == "__main__":
    sys.exit(main())

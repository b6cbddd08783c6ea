"""Wall time of the main job, ``spoofbench run --attack ramp --rate 0.2``, warm (and cold).

*Warm*: the trajectory cache already holds every highway drive (what a user sees from the
second run on). *Cold* (``--cold``): an empty cache, so every drive is simulated first;
the warm runs then reuse that cache. Without ``--cold`` the warm runs use ``--cache``
(default: ``$SPOOFBENCH_CACHE`` or spoofbench's user cache) and one untimed run fills it
first unless ``--no-prime``. Each run is a fresh ``spoofbench`` process with the embedded
defaults (20 episodes, every built-in detector, 2 h of calibration), so start-up is
included; the run's own phase timings (``metrics.json``) are printed too.

Goals (issue 9, on 2 cores where the ``nn.LSTM`` rate of ``benchmarks/bench_liquid.py`` is
~90k windows/s at batch 1024; that rate is measured first, in the same sitting, to scale
by): warm <= 15 s, cold <= 90 s.

Usage: ``python benchmarks/bench_run.py [--cold] [--warm-repeats N] [-- extra run options]``
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench_liquid import lstm_reference_rate

COMMAND = ["run", "--attack", "ramp", "--rate", "0.2", "--no-progress"]


def timed_run(cache: Path | None, out: Path, extra: list[str]) -> tuple[float, dict[str, float]]:
    """Wall seconds of one ``spoofbench run`` process, and its phase timings."""
    env = dict(os.environ)
    if cache is not None:
        env["SPOOFBENCH_CACHE"] = str(cache)
    start = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "spoofbench.cli", *COMMAND, *extra, "--out", str(out)],
        env=env,
        check=True,
        stdout=subprocess.DEVNULL,
    )
    wall = time.perf_counter() - start
    return wall, json.loads((out / "metrics.json").read_text())["timings_s"]


def show(label: str, wall: float, phases: dict[str, float]) -> None:
    print(
        f"{label:<6} {wall:6.1f} s   phases: "
        + ", ".join(f"{k} {v:.1f} s" for k, v in phases.items())
    )


#: Issue 9's goals, on a 2-core machine where the reference runs at REFERENCE_RATE.
WARM_GOAL_S, COLD_GOAL_S, REFERENCE_RATE = 15.0, 90.0, 90_000.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cold", action="store_true", help="time a run on an empty cache first")
    parser.add_argument("--warm-repeats", type=int, default=2, help="warm runs (best is shown)")
    parser.add_argument("--cache", type=Path, help="trajectory cache of the warm runs")
    parser.add_argument("--no-prime", action="store_true", help="the cache is known to be full")
    parser.add_argument("extra", nargs="*", help="more `spoofbench run` options (after --)")
    args = parser.parse_args()
    default, one = lstm_reference_rate(1024), lstm_reference_rate(1024, threads=1)
    print(
        f"cores: {os.cpu_count()}; nn.LSTM reference (benchmarks/bench_liquid.py, batch "
        f"1024): {default:,.0f} windows/s ({one:,.0f} on 1 thread)"
    )
    # Issue 9's goals hold where that reference is REFERENCE_RATE: scale them by it.
    scale = REFERENCE_RATE / default
    print(f"command: spoofbench {' '.join(COMMAND + args.extra)}")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cache = args.cache
        if args.cold:
            cache = Path(tmp) / "cache"
            show("cold", *timed_run(cache, out, args.extra))
            print(f"cold goal here: <= {COLD_GOAL_S * scale:.1f} s ({COLD_GOAL_S:g} s scaled)")
        elif not args.no_prime:
            timed_run(cache, out, args.extra)  # fill the cache; not timed
        runs = [timed_run(cache, out, args.extra) for _ in range(args.warm_repeats)]
        for wall, phases in runs:
            show("warm", wall, phases)
        print(
            f"warm best {min(r[0] for r in runs):.1f} s; goal here: <= {WARM_GOAL_S * scale:.1f} s "
            f"({WARM_GOAL_S:g} s scaled by the reference)"
        )


if __name__ == "__main__":
    main()

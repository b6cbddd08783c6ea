"""Wall time of the main job, ``spoofbench run --attack ramp --rate 0.2``, cold and warm.

*Cold*: an empty trajectory cache, so every highway drive is simulated first. *Warm*: the
same command again on that cache (what a user sees from the second run on). Each run is a
fresh ``spoofbench`` process with the embedded defaults (20 episodes, every built-in
detector, 2 h of calibration), so import time is included. The run's own phase timings
(``metrics.json``) are printed too. Goal: warm ≤ 15 s on 2 cores.

Usage: ``python benchmarks/bench_run.py [--warm-repeats N] [-- extra spoofbench run options]``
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

COMMAND = ["run", "--attack", "ramp", "--rate", "0.2", "--no-progress"]


def timed_run(cache: Path, out: Path, extra: list[str]) -> tuple[float, dict[str, float]]:
    env = {**os.environ, "SPOOFBENCH_CACHE": str(cache)}
    start = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "spoofbench.cli", *COMMAND, *extra, "--out", str(out)],
        env=env,
        check=True,
        stdout=subprocess.DEVNULL,
    )
    wall = time.perf_counter() - start
    return wall, json.loads((out / "metrics.json").read_text())["timings_s"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--warm-repeats", type=int, default=2, help="warm runs (best is shown)")
    parser.add_argument("extra", nargs="*", help="more `spoofbench run` options (after --)")
    args = parser.parse_args()
    print(f"cores: {os.cpu_count()}; command: spoofbench {' '.join(COMMAND + args.extra)}")
    with tempfile.TemporaryDirectory() as tmp:
        cache, out = Path(tmp) / "cache", Path(tmp) / "run"
        wall, phases = timed_run(cache, out, args.extra)
        print(
            f"cold  {wall:6.1f} s   phases: "
            + ", ".join(f"{k} {v:.1f} s" for k, v in phases.items())
        )
        best = min(
            (timed_run(cache, out, args.extra) for _ in range(args.warm_repeats)),
            key=lambda r: r[0],
        )
        print(
            f"warm  {best[0]:6.1f} s   phases: "
            + ", ".join(f"{k} {v:.1f} s" for k, v in best[1].items())
        )


if __name__ == "__main__":
    main()

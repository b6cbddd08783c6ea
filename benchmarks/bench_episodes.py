"""Wall time of the main job's ``episodes`` phase, warm: building the 20 attacked + 20 clean
test episodes and the 80 clean calibration episodes of ``spoofbench run --attack ramp
--rate 0.2`` from a full trajectory cache.

Prints the ``nn.LSTM`` reference line of ``benchmarks/bench_liquid.py`` first (timings
scale with it), then, for each of ``--repeats`` fresh ``spoofbench run`` processes (the
embedded defaults, ``--detector cusum`` so the rest of the run is short), the phase as the
run books it (``metrics.json``, ``timings_s.episodes``), and, in as many fresh processes,
its two parts as the runner runs them: the libraries an older runner imported once for its
forked workers (``runner._preload``, gone since the sensors need no filterpy; 0 here) and
``recipes.build_many`` over the run's recipes.

Goal (issue 9's warm main job, the episodes phase): <= 1.5 s on a 2-core machine where the
reference runs 230k windows/s, scaled by the reference measured here (with torch's default
threads, as ``bench_run.py`` scales; the 1-thread scaling is printed too, since a
neighbour's load on a shared machine drags the 2-thread rate down far more).

Usage: ``python benchmarks/bench_episodes.py [--repeats N] [--cache DIR] [--no-prime]``;
``PYTHONPATH=OTHER_CHECKOUT`` times another checkout with the same venv.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench_liquid import lstm_reference_rate, reference_line

COMMAND = ["run", "--attack", "ramp", "--rate", "0.2", "--no-progress", "--detector", "cusum"]
#: The brief's goal for the phase, on a 2-core machine where the reference runs REFERENCE_RATE.
GOAL_S, REFERENCE_RATE = 1.5, 230_000.0

#: One fresh process: the runner's episode block, part by part (printed as JSON).
PARTS = """
import json, time
t0 = time.perf_counter()
from spoofbench import runner
from spoofbench.recipes import as_attack, build_many, recipe
from spoofbench.run_config import RunConfig, attack_options_at, calibration_seeds
from spoofbench.world import load_scenario
config = RunConfig(attack_options={"rate": 0.2})
sc = load_scenario(config.env)
attack = as_attack(config.attack, **attack_options_at(config, None))
seeds = range(config.seed, config.seed + config.episodes)
recs = [recipe(sc, s, profile=config.profile, attack=attack) for s in seeds]
recs += [recipe(sc, s, profile=config.profile) for s in seeds]
recs += [
    recipe(sc, traffic, sensor_seed=sensor, profile=config.profile)
    for traffic, sensor in calibration_seeds(
        config.seed, config.episodes, config.calibration_hours, sc.duration_s
    )
]
t1 = time.perf_counter()
if hasattr(runner, "_preload"):  # an older checkout's import of filterpy for the workers
    runner._preload()
t2 = time.perf_counter()
built = build_many(recs, cache_dir=config.cache_dir, workers=config.workers)
t3 = time.perf_counter()
frames = sum(len(e) for e in built)
print(json.dumps({
    "setup": t1 - t0, "preload": t2 - t1, "build": t3 - t2, "frames": frames,
    "where": runner.__file__.rsplit("/", 1)[0],
}))
"""


def run_phase(cache: Path | None, out: Path) -> dict[str, float]:
    """The phase timings of one fresh ``spoofbench run`` process."""
    env = dict(os.environ)
    if cache is not None:
        env["SPOOFBENCH_CACHE"] = str(cache)
    done = subprocess.run(
        [sys.executable, "-m", "spoofbench.cli", *COMMAND, "--out", str(out)],
        env=env,
        capture_output=True,
        text=True,
        cwd=out.parent,  # not a checkout: ``-m`` puts the working folder before PYTHONPATH
    )
    if done.returncode:
        sys.exit(f"spoofbench run failed ({done.returncode}):\n{done.stderr}")
    return json.loads((out / "metrics.json").read_text())["timings_s"]


def run_parts(cache: Path | None) -> dict[str, float]:
    """The preload and build_many seconds of the runner's episode block, in a fresh process."""
    env = dict(os.environ)
    if cache is not None:
        env["SPOOFBENCH_CACHE"] = str(cache)
    done = subprocess.run(
        [sys.executable, "-c", PARTS],
        env=env,
        check=True,
        capture_output=True,
        text=True,
        cwd=tempfile.gettempdir(),  # ``-c`` too puts the working folder first
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


def summary(values: list[float]) -> str:
    return f"best {min(values):.2f} s, median {statistics.median(values):.2f} s"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="fresh processes of each kind")
    parser.add_argument("--cache", type=Path, help="the (warm) trajectory cache to read")
    parser.add_argument("--no-prime", action="store_true", help="the cache is known to be full")
    args = parser.parse_args()
    print(reference_line())
    rate, one = lstm_reference_rate(1024), lstm_reference_rate(1024, threads=1)
    print(f"cores: {os.cpu_count()}; spoofbench from {run_parts(args.cache)['where']}")
    print("(timings under a neighbour's load are noisy, the reference's too: compare best-of)")
    print(f"command: spoofbench {' '.join(COMMAND)}")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        if not args.no_prime:
            run_phase(args.cache, out)  # fill the cache; not timed
        phases, parts = [], []
        for _ in range(args.repeats):  # interleaved, so a neighbour's load hits both alike
            start = time.perf_counter()
            phases.append(run_phase(args.cache, out)["episodes"])
            wall = time.perf_counter() - start
            parts.append(run_parts(args.cache))
            p = parts[-1]
            print(
                f"episodes phase {phases[-1]:5.2f} s (run wall {wall:4.1f} s)   parts: preload "
                f"{p['preload']:.2f} s + build_many {p['build']:.2f} s ({p['frames']:,} frames)"
            )
    print(f"episodes phase: {summary(phases)}")
    print(f"  preload:      {summary([p['preload'] for p in parts])}")
    print(f"  build_many:   {summary([p['build'] for p in parts])}")
    print(
        f"goal here: <= {GOAL_S * REFERENCE_RATE / rate:.2f} s ({GOAL_S:g} s where the reference "
        f"runs {REFERENCE_RATE:,.0f}; {rate:,.0f} now); by the 1-thread rate, which a "
        f"neighbour's load disturbs less ({one:,.0f}): <= {GOAL_S * REFERENCE_RATE / one:.2f} s"
    )


if __name__ == "__main__":
    main()

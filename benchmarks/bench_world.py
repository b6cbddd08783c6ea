"""World speed: seconds per highway-env drive for each scenario, fast traffic against stock.

Prints the ``nn.LSTM`` reference line of ``benchmarks/bench_liquid.py`` first (machines
differ by up to 3×; issue 9 scales its goals by that rate), then for each scenario the
seconds one whole drive takes (``spoofbench.world.simulate``: reset and every step, as the
trajectory cache builds it) with spoofbench's fast traffic classes and, with
``--reference``, with highway-env's own classes, interleaved seed by seed so a
neighbour's load biases both alike. CPU seconds of this process are printed beside wall
seconds: on a shared machine they are the steadier figure. With ``--reference`` each pair
of drives is also compared bit for bit (docs/sensors.md, 'Fast traffic'). ``--pool``
also times the main job's cold episodes build: ``load_trajectories`` of highway seeds
0–19 and 10⁶ + 0–79 into a fresh cache on two workers, with the CPU seconds of every
process (the parent and its workers).

    python benchmarks/bench_world.py --reference --seeds 3
    python benchmarks/bench_world.py --scenario highway --pool
"""

from __future__ import annotations

import argparse
import resource
import statistics
import tempfile
import time

from bench_liquid import reference_line

from spoofbench.world import load_scenario, load_trajectories, scenario_names, simulate

#: The main job's seeds: 20 test episodes and 80 calibration episodes.
MAIN_JOB_SEEDS = list(range(20)) + [1_000_000 + i for i in range(80)]


def timed_drive(scenario, seed: int, reference: bool) -> tuple[float, float, bytes]:
    """Wall and CPU seconds of one whole drive, and its trajectory's bytes."""
    wall, cpu = time.perf_counter(), time.process_time()
    frame = simulate(scenario, seed, reference=reference)
    return time.perf_counter() - wall, time.process_time() - cpu, frame.to_numpy().tobytes()


def _cpu_seconds() -> float:
    """User + system CPU seconds of this process and its waited-for children."""
    own, children = (
        resource.getrusage(resource.RUSAGE_SELF),
        resource.getrusage(resource.RUSAGE_CHILDREN),
    )
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def timed_pool(workers: int = 2) -> tuple[float, float]:
    """Wall and CPU seconds (all processes) of the main job's cold trajectory build."""
    with tempfile.TemporaryDirectory() as cache:
        wall, cpu = time.perf_counter(), _cpu_seconds()
        load_trajectories(load_scenario("highway"), MAIN_JOB_SEEDS, cache, workers=workers)
        return time.perf_counter() - wall, _cpu_seconds() - cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", action="append", help="scenario name (default: all)")
    parser.add_argument("--seeds", type=int, default=3, help="drives timed per scenario")
    parser.add_argument("--first-seed", type=int, default=1000, help="seed of the first drive")
    parser.add_argument(
        "--reference", action="store_true", help="also time highway-env's own classes"
    )
    parser.add_argument(
        "--pool", action="store_true", help="time the main job's cold build of 100 drives first"
    )
    args = parser.parse_args()
    print(reference_line())
    if args.pool:
        wall, cpu = timed_pool()
        print(
            f"main job's 100 highway drives, empty cache, 2 workers: {wall:.1f} s wall, "
            f"{cpu:.1f} s CPU (all processes)",
            flush=True,
        )
    kinds = [("fast", False)] + ([("stock", True)] if args.reference else [])
    print(f"seconds per drive, median of {args.seeds} seeds (wall / CPU of this process):")
    for name in args.scenario or scenario_names():
        scenario = load_scenario(name)
        simulate(scenario, args.first_seed - 1)  # imports and first-call costs, untimed
        times: dict[str, list[tuple[float, float]]] = {kind: [] for kind, _ in kinds}
        identical = True
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            outputs = []
            for kind, reference in kinds:
                wall, cpu, data = timed_drive(scenario, seed, reference)
                times[kind].append((wall, cpu))
                outputs.append(data)
            identical &= len(set(outputs)) == 1
        line = f"  {name:12s} {scenario.duration_s:5.0f} s drive"
        median = {k: [statistics.median(t[i] for t in v) for i in (0, 1)] for k, v in times.items()}
        for kind, (wall, cpu) in median.items():
            line += f"  {kind} {wall:6.3f} / {cpu:6.3f}"
        if args.reference:
            speedup = median["stock"][1] / median["fast"][1]
            line += f"  speed-up {speedup:4.2f}× (CPU)  bit-identical: {identical}"
        print(line, flush=True)


if __name__ == "__main__":
    main()

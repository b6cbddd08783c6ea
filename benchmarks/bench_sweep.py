"""Seconds per sweep cell: scaling from 1 to 2 workers, and cost against grid size.

Prints, in one process, after the ``nn.LSTM`` reference line of
``benchmarks/bench_liquid.py`` (the yardstick of this machine's speed right now):

1. the seconds per cell of one grid on 1 worker and on 2 local workers, and the parallel
   efficiency t1 / (2 · t2) (issue 12's goal: >= 80 %);
2. the seconds per cell of that grid and of one twice its size (twice the rates) on 2
   workers: a ratio near 1 means the cost grows linearly with the grid.

A cell's cost is the whole sweep's (clean-episode emulation, calibration, cells, curves)
divided by its cells, with a warm trajectory cache (one untimed sweep fills it) and no
figures; every timed sweep writes into a fresh folder, so it computes everything. Each
configuration runs ``--repeats`` times, interleaved, and the best is kept (a neighbour's
load on a shared machine only ever slows a run down).

``--estimate SUITE`` instead estimates a suite's runtime on this machine: each of its
detectors is calibrated and judged on a few of its own episodes, timed per frame, and
those costs are multiplied by the frames the suite's plan calibrates and scores (plus the
emulation of its episodes), then divided by ``--workers`` (as if perfectly parallel; the
efficiency measured above says how far off that is).

Usage: ``python benchmarks/bench_sweep.py [--episodes 4] [--repeats 2] [--cache DIR]``
       ``python benchmarks/bench_sweep.py --estimate default [--workers 2] [--cache DIR]``
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time
from pathlib import Path
from typing import Any

from bench_liquid import reference_line

from spoofbench.sweep import cells, load_suite, run_sweep

#: The benchmark grid: the 90 s highway, four cheap detectors and the bound, both velocity
#: models, ``--episodes`` per rate, 0.25 h of calibration; ramp and drift at the first
#: ``rates`` rates of these (the large grid has twice the small one's rates, so twice its
#: cells and bound calibrations, of the same kind).
DETECTORS = ["residual", "cusum", "nis", "ekf-gate", "bound"]
ATTACKS = [
    ("ramp", [0.2, 2.0, 0.5, 1.0]),
    ("drift", [0.005, 0.05, 0.01, 0.02]),
]


def suite_file(folder: Path, rates: int, episodes: int) -> Path:
    lines = [
        'description = "bench_sweep grid"',
        'scenarios = ["highway"]',
        'velocities = ["consistent", "truthful"]',
        f"episodes = {episodes}",
        f"detectors = {DETECTORS!r}".replace("'", '"'),
        "calibration_hours = 0.25",
        "target_far_per_hour = 4.0",
    ]
    for name, values in ATTACKS:
        lines += ["[[attacks]]", f'attack = "{name}"', f"rates = {values[:rates]!r}"]
    path = folder / f"bench-{rates}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def _cpu() -> float:
    """CPU seconds of this process and of its finished children so far."""
    me, kids = (
        resource.getrusage(resource.RUSAGE_SELF),
        resource.getrusage(resource.RUSAGE_CHILDREN),
    )
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def timed(suite: Any, workers: int, cache: str | None, folder: Path) -> dict[str, Any]:
    """Wall and CPU seconds of one whole sweep into a fresh folder, its cells and phases."""
    out = folder / f"out-{time.monotonic_ns()}"
    cells._EPISODES.clear()  # as in a fresh process: the clean episodes are emulated again
    cpu, start = _cpu(), time.perf_counter()
    result = run_sweep(
        suite, out=out, figures=False, workers=workers, cache_dir=cache, progress=False
    )
    return {
        "wall": time.perf_counter() - start,
        "cpu": _cpu() - cpu,
        "cells": result.cells_computed,
        "phases": result.timings_s,
        "tasks": result.task_seconds,
    }


def scheduled(run: dict[str, Any], workers: int) -> float:
    """Wall seconds a one-worker ``run`` would take on ``workers`` idle cores: each phase's
    tasks (their measured durations, in the order they ran) handed to the first free
    worker, everything else (emulation, bookkeeping, curves) kept serial."""
    total = run["wall"]
    for durations in run["tasks"].values():
        free = [0.0] * workers
        for d in durations:
            i = free.index(min(free))
            free[i] += d
        total += max(free) - sum(durations)
    return total


def estimate(name: str, workers: int, cache: str | None) -> None:
    """Per-frame costs of the suite's detectors on its own drives, times its plan."""
    from spoofbench.detectors import DETECTORS, make_detector
    from spoofbench.evaluation import (
        CalibrationSet,
        FrozenThreshold,
        TestSet,
        calibrate,
        judge_grid,
        run_rule,
    )
    from spoofbench.recipes import build_many, recipe

    suite = load_suite(name)
    plan = suite.plan()
    sc, profile = suite.scenario_profiles()[0]
    pairs = suite.calibration_pairs(sc)[:2]
    start = time.perf_counter()
    cal = build_many(
        [recipe(sc, t, sensor_seed=s, profile=profile) for t, s in pairs], cache_dir=cache
    )
    clean = build_many([recipe(sc, s, profile=profile) for s in (0, 1)], cache_dir=cache)
    emulate_s = (time.perf_counter() - start) / sum(len(e) for e in cal + clean)
    spec = suite.attacks[0]
    attack = spec.build(spec.rates[len(spec.rates) // 2], suite.velocities[0])
    start = time.perf_counter()
    test = TestSet([attack.apply(ep) for ep in clean], clean=clean)
    apply_s = (time.perf_counter() - start) / sum(len(e) for e in clean)
    rule = run_rule(suite.threshold_rule, suite.target_far_per_hour)
    cal_frames = sum(len(e) for e in cal)
    test_frames = sum(len(e) for e in test.all_episodes)
    costs: dict[str, tuple[float, float]] = {}
    for det_name in suite.detectors:
        det = make_detector(det_name, **suite.detector_params(det_name, attack, sc, profile))
        t0 = time.perf_counter()
        result = calibrate(det, CalibrationSet(fit=cal), rule)
        t1 = time.perf_counter()
        judge_grid([det], None, [test], FrozenThreshold.of(result))
        t2 = time.perf_counter()
        costs[det_name] = ((t1 - t0) / cal_frames, (t2 - t1) / test_frames)
    n_cal = len(suite.calibration_pairs(sc)) * (round(sc.duration_s * sc.gnss_hz) + 1)
    seconds: dict[str, float] = {}
    for job in plan.jobs:
        seconds[job.detector] = seconds.get(job.detector, 0.0) + n_cal * costs[job.detector][0]
    per_episode = round(sc.duration_s * sc.gnss_hz) + 1
    for task in plan.tasks:
        frames = suite.episodes * per_episode * (len(task.cells) + 1)
        seconds[task.detector] = seconds.get(task.detector, 0.0) + frames * costs[task.detector][1]
    size = plan.size()
    clean_frames = per_episode * (
        len(suite.scenario_profiles()) * suite.episodes * len(suite.seeds)
    ) + n_cal * len(suite.scenario_profiles())
    attacked_frames = size["episode_frames"] - clean_frames
    # each worker applies an attack to its own copies of the episodes
    emulation = emulate_s * clean_frames + apply_s * attacked_frames * workers
    total = sum(seconds.values()) + emulation
    print(f"suite {name}: {size['cells']} cells, {size['scored_frames']:,} frames scored")
    print(f"  {'detector':<12} {'calibrate':>12} {'judge':>12} {'seconds':>10}")
    for det_name in suite.detectors:
        cal_us, test_us = (1e6 * c for c in costs[det_name])
        print(
            f"  {det_name:<12} {cal_us:9.1f} us {test_us:9.1f} us {seconds.get(det_name, 0):10.0f}"
            + ("  (bound: per attack, rate, velocity)" if DETECTORS.get(det_name).is_bound else "")
        )
    print(
        f"  {'episodes':<12} {1e6 * emulate_s:9.1f} us {1e6 * apply_s:9.1f} us {emulation:10.0f}"
        "  (emulating the clean ones, applying the attacks)"
    )
    print(
        f"  total {total:,.0f} s of work: about {total / workers / 60:.0f} min on {workers} "
        "workers (warm trajectory cache; a cold one first simulates the drives)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=4, help="episodes per rate")
    parser.add_argument("--repeats", type=int, default=2, help="runs per configuration")
    parser.add_argument("--cache", default=None, help="trajectory cache (default: the user's)")
    parser.add_argument("--estimate", metavar="SUITE", help="estimate SUITE's runtime instead")
    parser.add_argument("--workers", type=int, default=2, help="workers of the estimate")
    args = parser.parse_args()
    print(f"cores: {os.cpu_count()}; {reference_line()}")
    if args.estimate:
        estimate(args.estimate, args.workers, args.cache)
        return
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        small = load_suite(suite_file(folder, 2, args.episodes))
        large = load_suite(suite_file(folder, 4, args.episodes))
        run_sweep(large, out=folder / "prime", figures=False, cache_dir=args.cache, progress=False)
        best: dict[str, dict[str, Any]] = {}
        for _ in range(args.repeats):
            for label, suite, workers in (
                ("small, 1 worker", small, 1),
                ("small, 2 workers", small, 2),
                ("large, 2 workers", large, 2),
            ):
                run = timed(suite, workers, args.cache, folder)
                if label not in best or run["wall"] < best[label]["wall"]:
                    best[label] = run
    print(
        f"grid: highway 90 s, {args.episodes} episodes per rate, detectors "
        f"{', '.join(DETECTORS)}, both velocity models, ramp and drift; small = "
        f"{best['small, 1 worker']['cells']} cells (2 rates each), large = "
        f"{best['large, 2 workers']['cells']} cells (4 rates each); best of "
        f"{args.repeats}; load average before: {os.getloadavg()[0]:.1f}"
    )
    per_cell = {k: v["wall"] / v["cells"] for k, v in best.items()}
    for label, run in best.items():
        phases = ", ".join(f"{k} {v:.1f}" for k, v in run["phases"].items())
        print(
            f"  {label:<17} {run['wall']:7.1f} s wall  {per_cell[label]:6.3f} s/cell  "
            f"cpu {run['cpu']:6.1f} s = {run['cpu'] / run['wall']:.2f} cores  ({phases})"
        )
    one, two = best["small, 1 worker"], best["small, 2 workers"]
    efficiency = one["wall"] / (2 * two["wall"])
    print(f"  parallel efficiency 1 -> 2 workers: {efficiency:.0%} (goal >= 80 %)")
    bound = one["wall"] / (2 * scheduled(one, 2))
    print(
        f"  the same tasks scheduled on 2 idle cores: {bound:.0%} (the 1-worker tasks' own "
        "durations; what contention for the cores costs is the difference)"
    )
    ratio = per_cell["large, 2 workers"] / per_cell["small, 2 workers"]
    print(f"  cost per cell, large / small grid: {ratio:.2f} (1.00 = linear in grid size)")


if __name__ == "__main__":
    main()

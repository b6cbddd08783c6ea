"""``spoofbench sweep``: a suite's grid run to completion, resumably, on any executor.

The phases (docs/sweeps.md):

1. **check** — the suite is validated (:func:`~spoofbench.sweep.suite.load_suite`), the
   results folder's format checked and the executor reached (an unreachable scheduler
   fails here, in seconds), then the folder is locked;
2. **episodes** — the trajectories are simulated or read from the cache; with local
   workers the clean episodes are emulated here, before the workers fork, so they inherit
   them (Dask workers build their own);
3. **calibration** — every detector is fitted and thresholded on clean calibration
   drives (the bound once per attack configuration), and each frozen threshold written to
   the folder, before any test cell runs;
4. **cells** — every test task scores its detectors with the frozen thresholds; each cell
   is written atomically the moment its task returns, so a sweep killed at any point
   loses only the tasks in flight, and a rerun computes exactly the missing cells;
5. **report** — curves.csv, mdr.csv and the figures, from the cells.

A rerun skips every finished calibration and cell (same key, same code fingerprint) and
recomputes the others.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from spoofbench.errors import ConfigError
from spoofbench.sweep import cells as work
from spoofbench.sweep.executors import make_executor
from spoofbench.sweep.report import missing_cells, write_report
from spoofbench.sweep.store import SweepStore
from spoofbench.sweep.suite import Plan, Suite, load_suite


@dataclass
class SweepResult:
    """What one ``spoofbench sweep`` did."""

    suite: Suite
    folder: Path
    figures: Path | None
    size: dict[str, Any]
    cells_computed: int = 0
    cells_reused: int = 0
    calibrations_computed: int = 0
    calibrations_reused: int = 0
    missing: int = 0
    executor: str = ""
    workers: int = 0
    timings_s: dict[str, float] = field(default_factory=dict)
    #: Per phase, the seconds between one task's result and the next, in the order the
    #: results came: on one worker, each task's own duration (benchmarks/bench_sweep.py
    #: schedules them onto more workers).
    task_seconds: dict[str, list[float]] = field(default_factory=dict)
    report: dict[str, Any] = field(default_factory=dict)


def default_folder(suite: Suite) -> Path:
    return Path("results") / "sweeps" / suite.name


def default_figures(suite: Suite, out: str | Path | None) -> Path:
    """``results/figures/<suite>/`` for the default folder, ``<out>/figures`` beside a
    folder of the user's."""
    return Path(out) / "figures" if out else Path("results") / "figures" / suite.name


def run_sweep(
    suite: Suite | str | Path,
    *,
    out: str | Path | None = None,
    figures: str | Path | None | bool = True,
    executor: str = "local",
    scheduler: str | None = None,
    workers: int | None = None,
    cache_dir: str | None = None,
    progress: bool = True,
    report_only: bool = False,
    log: Callable[[str], None] | None = None,
) -> SweepResult:
    """Run (or resume) the sweep of ``suite`` into ``out`` (default
    ``results/sweeps/<suite>``); ``figures=False`` skips the figures, a path puts them
    there. ``report_only`` computes nothing: it writes curves, MDR and figures from the
    cells that exist."""
    from spoofbench.provenance import code_fingerprint

    say = log or (lambda _msg: None)
    if not isinstance(suite, Suite):
        suite = load_suite(suite)
    folder = Path(out) if out else default_folder(suite)
    figures_dir = (
        None
        if figures is False
        else (default_figures(suite, out) if figures is True or figures is None else Path(figures))
    )
    if cache_dir is not None and Path(cache_dir).exists() and not Path(cache_dir).is_dir():
        raise ConfigError(f"--cache-dir {cache_dir}: is a file; give a folder for the cache")
    store = SweepStore(folder)
    store.check_format()
    plan = suite.plan()
    fingerprint = code_fingerprint()
    result = SweepResult(suite, folder, figures_dir, plan.size())
    if report_only:
        if not (folder / "sweep.json").is_file():
            raise ConfigError(
                f"--report: {folder} holds no sweep (no sweep.json); run the sweep first, "
                "or give its folder with --out"
            )
        records = {c.key: store.read_cell(c.key, fingerprint) for c in plan.cells}
        result.missing = len(missing_cells(plan, records))
        if result.missing == len(plan.cells):
            stale = sum(store.cell_path(c.key).is_file() for c in plan.cells)
            why = (
                f"its {stale} cell file(s) were computed by other spoofbench code (code "
                f"fingerprint {fingerprint} now)"
                if stale
                else "it holds no cell of this suite"
            )
            raise ConfigError(
                f"--report: {folder}: {why}; rerun the sweep without --report to compute "
                "them (its curves, MDR and figures are left as they are)"
            )
        result.report = write_report(plan, records, folder, figures_dir)
        return result

    runner = make_executor(executor, workers, scheduler)  # an unreachable scheduler: here
    result.executor, result.workers = runner.name, runner.workers
    try:
        store.lock()
        try:
            _run(plan, store, runner, fingerprint, cache_dir, progress, say, result)
            records = {c.key: store.read_cell(c.key, fingerprint) for c in plan.cells}
            result.missing = len(missing_cells(plan, records))
            clock = time.perf_counter()
            result.report = write_report(plan, records, folder, figures_dir)
            result.timings_s["report"] = time.perf_counter() - clock
        finally:
            store.release()
    finally:
        runner.close()
    return result


def _run(
    plan: Plan,
    store: SweepStore,
    runner: Any,
    fingerprint: str,
    cache_dir: str | None,
    progress: bool,
    say: Callable[[str], None],
    result: SweepResult,
) -> None:
    suite = plan.suite
    store.write_header(suite.table, fingerprint)
    calibrations: dict[str, dict[str, Any]] = {}
    jobs = []
    for job in plan.jobs:
        found = store.read_calibration(job.key, fingerprint)
        if found is None:
            jobs.append(job)
        else:
            calibrations[job.key] = found
    # The costliest calibrations first: every one must finish before any cell starts.
    jobs.sort(key=lambda j: -_relative_cost(j.detector))
    todo = {c.key for c in plan.cells if store.read_cell(c.key, fingerprint) is None}
    tasks = [t for t in plan.tasks if any(c.key in todo for c in t.cells)]
    result.calibrations_reused = len(plan.jobs) - len(jobs)
    result.cells_reused = len(plan.cells) - len(todo)
    size = plan.size()
    say(
        f"sweep {suite.name}: {size['cells']} cells in {size['tasks']} tasks "
        f"({len(todo)} to compute, {result.cells_reused} finished), "
        f"{size['calibrations']} calibrations ({len(jobs)} to compute); "
        f"{runner.name} executor, {runner.workers} worker(s); folder {store.folder}"
    )
    if not jobs and not tasks:
        return

    clock = time.perf_counter()
    _episodes(plan, jobs, tasks, calibrations, runner, cache_dir, progress)
    result.timings_s["episodes"] = time.perf_counter() - clock

    clock = time.perf_counter()
    pairs = {sc.spec_hash: suite.calibration_pairs(sc) for sc in suite.scenarios}
    rule = _rule(suite)
    payloads = [
        {
            "job": job,
            "pairs": pairs[job.scenario.spec_hash],
            "rule": rule,
            "cache_dir": cache_dir,
            "fingerprint": fingerprint,
        }
        for job in jobs
    ]
    with tqdm(
        total=len(payloads), desc="calibrating", unit="detector", disable=not progress
    ) as bar:
        last = time.perf_counter()
        for i, done in runner.run(work.calibrate_job, payloads):
            now = time.perf_counter()
            result.task_seconds.setdefault("calibration", []).append(now - last)
            last = now
            store.write_calibration(done["record"], done["blob"])
            calibrations[jobs[i].key] = {"record": done["record"], "blob": done["blob"]}
            bar.update(1)
    result.calibrations_computed = len(jobs)
    result.timings_s["calibration"] = time.perf_counter() - clock

    clock = time.perf_counter()
    # Tasks that share episodes run together (a worker's cache keeps them); within such a
    # group the costliest start first, so that no worker starts the longest task last.
    groups: dict[tuple, int] = {}
    for task in tasks:
        groups.setdefault(task.group, len(groups))
    ordered = sorted(tasks, key=lambda t: (groups[t.group], -_cost(t)))
    payloads = [
        task_payload(plan, task, todo, calibrations, cache_dir, fingerprint) for task in ordered
    ]
    with tqdm(total=len(todo), desc="cells", unit="cell", disable=not progress) as bar:
        last = time.perf_counter()
        for _, records in runner.run(work.score_task, payloads):
            now = time.perf_counter()
            result.task_seconds.setdefault("cells", []).append(now - last)
            last = now
            for record in records:
                store.write_cell(record)
                result.cells_computed += 1
            bar.update(len(records))
    result.timings_s["cells"] = time.perf_counter() - clock


def task_payload(
    plan: Plan,
    task: Any,
    todo: set[str],
    calibrations: dict[str, dict[str, Any]],
    cache_dir: str | None,
    fingerprint: str,
) -> dict[str, Any]:
    """What :func:`spoofbench.sweep.cells.score_task` gets for ``task``: the task, its
    cells still to do, its frozen calibration (record, pickled detector, and what a refit
    would need), and the settings its records carry."""
    suite = plan.suite
    jobs = {job.key: job for job in plan.jobs}
    used = {c.calibration for c in task.cells}
    return {
        "task": task,
        "wanted": sorted(c.key for c in task.cells if c.key in todo),
        "calibrations": {
            k: {
                **calibrations[k],
                "detector": jobs[k].detector,
                "params": jobs[k].params,
                "scenario": jobs[k].scenario,
                "profile": jobs[k].profile,
                "pairs": suite.calibration_pairs(jobs[k].scenario),
            }
            for k in used
        },
        "episodes": suite.episodes,
        "cache_dir": cache_dir,
        "fingerprint": fingerprint,
        "settings": suite.settings(),
    }


def _rule(suite: Suite) -> Any:
    from spoofbench.evaluation import run_rule

    return run_rule(suite.threshold_rule, suite.target_far_per_hour)


def _relative_cost(detector: str) -> float:
    from spoofbench.detectors import DETECTORS

    cost = getattr(DETECTORS.get(detector), "relative_cost", 1.0)
    return float(cost) if isinstance(cost, int | float) else 1.0


def _cost(task: Any) -> float:
    """Frames a task scores (its attacked episodes and the clean twins), weighted by its
    detector's relative cost: the costliest tasks of a group start first."""
    frames = task.scenario.duration_s * task.scenario.gnss_hz * (len(task.cells) + 1)
    return frames * _relative_cost(task.detector)


def _episodes(
    plan: Plan,
    jobs: list[Any],
    tasks: list[Any],
    calibrations: dict[str, dict[str, Any]],
    runner: Any,
    cache_dir: str | None,
    progress: bool,
) -> None:
    """Simulate the trajectories the pending work needs; with local workers, also build
    the clean episodes here so that the forked workers inherit them (the calibration
    drives too where a pending calibration, or a finished one whose detector is refitted
    in its tasks, needs them)."""
    suite = plan.suite
    wanted: dict[tuple[str, str], tuple[Any, str, list[tuple[int, int]]]] = {}

    def need(scenario: Any, profile: str, pairs: list[tuple[int, int]]) -> None:
        entry = wanted.setdefault((scenario.spec_hash, profile), (scenario, profile, []))
        entry[2].extend(p for p in pairs if p not in entry[2])

    for job in jobs:
        need(job.scenario, job.profile, suite.calibration_pairs(job.scenario))
    for task in tasks:
        need(task.scenario, task.profile, [(s, s) for s in suite.test_seeds(task.seed)])
        found = calibrations.get(task.calibration)
        if found is not None and found["blob"] is None and found["record"]["error"] is None:
            need(task.scenario, task.profile, suite.calibration_pairs(task.scenario))
    if runner.shares_memory:
        for scenario, profile, pairs in wanted.values():
            work.clean_episodes(
                scenario, profile, pairs, cache_dir, workers=runner.workers, progress=progress
            )
        return
    seeds: dict[str, tuple[Any, set[int]]] = {}
    for scenario, _profile, pairs in wanted.values():
        seeds.setdefault(scenario.spec_hash, (scenario, set()))[1].update(s for s, _ in pairs)
    payloads = [
        {"scenario": scenario, "seeds": [s], "cache_dir": cache_dir}
        for scenario, found in seeds.values()
        for s in sorted(found)
    ]
    with tqdm(total=len(payloads), desc="simulating", unit="drive", disable=not progress) as bar:
        for _ in runner.run(work.simulate, payloads):
            bar.update(1)

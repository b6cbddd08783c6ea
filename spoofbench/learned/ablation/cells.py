"""Running the ablation cells: the test split, scoring through the core, and resuming.

Each cell trains one :class:`~spoofbench.learned.jobs.TrainJob`
(:func:`~spoofbench.learned.jobs.train_model`, the code path of ``spoofbench train``) and
is scored by :func:`score_cell`: the model's probabilities at the endpoints of full
windows, measured by the evaluation core (:func:`spoofbench.evaluation.judge_scores`) at
γ = 0.5. A cell that fails to train or to score is reported by name and step and left
out; the other cells go on (docs/evaluation.md, 'Failure isolation').

Resuming: each finished cell is written atomically to ``cells/<key>.json``; its key hashes
the job, the test split, the scoring rule, the spoofbench version and its code
(:func:`~spoofbench.provenance.code_fingerprint`). A failed cell is not written, so a
rerun tries it again.
"""

from __future__ import annotations

import functools
import hashlib
import json
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from spoofbench import __version__, atomic
from spoofbench.datasets.avgps import endpoint_mask, load_avgps
from spoofbench.datasets.selection import select_segments, split_segments
from spoofbench.episode import Episode
from spoofbench.errors import DataError
from spoofbench.evaluation import FixedThreshold, TestSet, judge_scores
from spoofbench.learned.ablation.grid import TEST_EPISODES, Row, grid, unique_jobs
from spoofbench.learned.inference import predict_proba, torch_threads
from spoofbench.learned.jobs import (
    TrainedModel,
    TrainJob,
    command_line,
    load_data,
    train_model,
)
from spoofbench.learned.train import GAMMA
from spoofbench.learned.training_data import (
    LabelledData,
    observed_table,
    prepare_windows,
    synthetic_split,
    table_windows,
)
from spoofbench.provenance import code_fingerprint
from spoofbench.scoring import STEP_METRICS

#: Version of the cell record layout (part of the key).
SCHEMA = 1
#: The cells' threshold rule: the paper's γ on the probability (no threshold is fitted).
CELL_RULE = FixedThreshold(GAMMA, "gamma")


def split_config(base: TrainJob, test_episodes: int = TEST_EPISODES) -> dict[str, Any]:
    """What a cell is scored on (part of its key); see the module docstring."""
    if base.on == "synthetic":
        split = {"split": "synthetic test", "episodes": test_episodes}
    elif base.on == "av-gps-2":
        split = {"split": "av-gps-3", "rows": "whole file"}
    else:
        split = {"split": "av-gps-1 test segments", "rule": "paper 21/5/3 segment split"}
    return {**split, "endpoints": "full windows", "gamma": GAMMA}


def load_test(
    job: TrainJob,
    config: dict[str, Any],
    *,
    data_dir: str | Path | None = None,
    cache_dir: str | Path | None = None,
    progress: bool = False,
) -> tuple[list[pd.DataFrame], dict[str, Any]]:
    """The labelled test tables of ``job``'s data source and their description."""
    blind = job.spec.quality_blind
    if job.on == "synthetic":
        tables, _, info = synthetic_split(
            job.env,
            "test",
            config["episodes"],
            profile=job.profile,
            attacked_per_seed=job.attacked_per_seed,
            seed=job.seed,
            blind=blind,
            cache_dir=cache_dir,
            progress=progress,
        )
        return tables, {"source": "synthetic", **info}
    if job.on == "av-gps-2":
        episode = load_avgps("3", data_dir)
        return [observed_table(episode, blind)], {
            "source": "av-gps-3",
            "rows": len(episode),
            "blob": episode.meta.get("blob"),
        }
    episode = load_avgps("1", data_dir)
    split = split_segments(episode, job.seed)
    test = select_segments(episode, split.test)
    return [observed_table(test, blind)], {
        "source": "av-gps-1",
        "segments": list(split.test),
        "rows": len(test),
        "blob": episode.meta.get("blob"),
    }


def cell_key(job: TrainJob, test: dict[str, Any]) -> str:
    """A short hash of everything that determines a cell's numbers."""
    ident = {
        "schema": SCHEMA,
        "spoofbench": __version__,
        "code": code_fingerprint(),
        "job": asdict(job),
        "test": test,
    }
    return hashlib.sha256(atomic.dumps_json(ident).encode()).hexdigest()[:16]


class CellStore:
    """Finished cells as ``DIR/cells/<key>.json`` (atomic writes, checked on reading)."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder) / "cells"

    def path(self, key: str) -> Path:
        return self.folder / f"{key}.json"

    def load(self, key: str, job: TrainJob) -> tuple[dict[str, Any] | None, str]:
        """``(record, state)`` with state ``done``, ``missing`` or ``corrupt``."""
        path = self.path(key)
        if not path.is_file():
            return None, "missing"
        try:
            record = json.loads(path.read_text(encoding="utf-8"))
            metrics = record["test"]["metrics"]
            valid = (
                record["key"] == key
                and record["job"] == asdict(job)
                and set(STEP_METRICS) <= set(metrics)
                and all(v is None or isinstance(v, int | float) for v in metrics.values())
            )
        except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError):
            valid = False
        return (record, "done") if valid else (None, "corrupt")

    def save(self, record: dict[str, Any]) -> None:
        atomic.write_json(self.path(record["key"]), record)


def score_cell(
    trained: TrainedModel, test_tables: Sequence[pd.DataFrame], *, threads: int | None = 1
) -> dict[str, Any]:
    """Metrics of a trained model on the test tables: the endpoints of full windows
    (t − L + 1 ≥ segment start), alarm at γ, measured by the evaluation core.

    Raises :class:`~spoofbench.errors.DataError` with the core's message when the scores
    are unusable (e.g. non-finite).
    """
    job = trained.job
    prepared = table_windows(
        test_tables, job.spec, job.window, trained.normalizer, trained.scaler, full_only=True
    )
    with torch_threads(threads):
        p = predict_proba(trained.model, prepared)
    episodes = [Episode(t, source=f"test table {i}") for i, t in enumerate(test_tables)]
    full = functools.partial(endpoint_mask, window=job.window)
    scores, start = [], 0
    for ep in episodes:  # the windows are the full-window endpoints of each table, in order
        rows = full(ep)
        s = np.zeros(len(ep))
        s[rows] = p[start : start + int(rows.sum())]
        start += int(rows.sum())
        scores.append(s)
    result = judge_scores(
        _short(job),
        scores,
        TestSet(episodes, scored=full),
        CELL_RULE.value,
        score_kind="probability",
        threshold_rule=CELL_RULE.describe(),
    )
    if result.error is not None:
        raise DataError(result.error)
    return {"windows": len(prepared), "metrics": result.step}


@dataclass
class Ablation:
    """The rows of the requested tables, the record of every finished cell behind them,
    and the error of every cell that failed (by key)."""

    rows: list[Row]
    keys: dict[TrainJob, str]
    records: dict[str, dict[str, Any]]
    test: dict[str, Any]
    trained: int = 0
    reused: int = 0
    recomputed: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)

    @property
    def tables(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(r.table for r in self.rows))

    def record(self, row: Row) -> dict[str, Any]:
        return self.records[self.keys[row.job]]

    def metrics(self, row: Row) -> dict[str, Any] | None:
        """The test metrics of ``row``'s cell (None: the cell failed)."""
        record = self.records.get(self.keys[row.job])
        return None if record is None else record["test"]["metrics"]

    def error(self, row: Row) -> str | None:
        return self.failed.get(self.keys[row.job])

    def adopted(self) -> dict[str, Any]:
        """The adopted cell's record (the first finished one if it failed)."""
        key = self.keys[next(r for r in self.rows if r.adopted).job]
        if key in self.records:
            return self.records[key]
        if self.records:
            return next(iter(self.records.values()))
        raise DataError(
            "every ablation cell failed; the first: " + next(iter(self.failed.values()), "?")
        )


def run_ablation(
    base: TrainJob,
    tables: Iterable[str],
    *,
    out: str | Path,
    test_episodes: int = TEST_EPISODES,
    blind: bool = False,
    data_dir: str | Path | None = None,
    cache_dir: str | Path | None = None,
    progress: bool = False,
    threads: int | None = 1,
    say: Callable[[str], None] = lambda _m: None,
) -> Ablation:
    """Train and score every unfinished cell of ``tables``; finished cells are reused.

    A cell that fails (its windows, its training or its scoring) is reported through
    ``say`` and in :attr:`Ablation.failed`, by key, job and step; the others go on.
    """
    rows = grid(base, tables, blind=blind)
    test = split_config(base, test_episodes)
    jobs = unique_jobs(rows)
    keys = {job: cell_key(job, test) for job in jobs}
    store = CellStore(out)
    result = Ablation(rows, keys, {}, test)
    todo: dict[tuple[str, int], list[TrainJob]] = {}
    for job in jobs:
        record, state = store.load(keys[job], job)
        if record is not None:
            result.records[keys[job]] = record
            continue
        if state == "corrupt":
            say(
                f"spoofbench ablate: {store.path(keys[job])} is unreadable or does not "
                "match its job; recomputing it"
            )
            result.recomputed.append(keys[job])
        todo.setdefault((job.inputs, job.window), []).append(job)
    result.reused = len(result.records)
    if not todo:
        return result
    data: dict[bool, tuple[LabelledData, list[pd.DataFrame], dict[str, Any]]] = {}
    bar = tqdm(
        total=len(jobs), initial=result.reused, desc="ablate", unit="cell", disable=not progress
    )

    def fail(job: TrainJob, step: str, exc: Exception) -> None:
        message = f"cell {keys[job]} ({_short(job)}) failed {step}: {exc}"
        result.failed[keys[job]] = message
        say(f"spoofbench ablate: {message}")
        bar.update()

    for group in todo.values():
        spec = group[0].spec
        if spec.quality_blind not in data:
            first = group[0]
            data[spec.quality_blind] = (
                load_data(first, data_dir=data_dir, cache_dir=cache_dir, progress=progress),
                *load_test(first, test, data_dir=data_dir, cache_dir=cache_dir, progress=progress),
            )
        train_data, test_tables, test_info = data[spec.quality_blind]
        try:
            windows = prepare_windows(train_data, spec, group[0].window)
        except Exception as exc:  # one bad group must not sink the others
            for job in group:
                fail(job, "to prepare its windows", exc)
            continue
        for job in group:
            bar.set_postfix_str(_short(job))
            start = time.perf_counter()
            try:
                trained = train_model(
                    job, train_data, windows=windows, progress=progress, threads=threads
                )
            except Exception as exc:
                fail(job, "to train", exc)
                continue
            try:
                scored = score_cell(trained, test_tables, threads=threads)
            except Exception as exc:
                fail(job, "to score", exc)
                continue
            record = {
                "schema": SCHEMA,
                "key": keys[job],
                "job": asdict(job),
                "train_command": command_line(job),
                "train": trained.result.to_dict(),
                "test": scored,
                "data": trained.data_info,
                "test_data": test_info,
                "seconds": time.perf_counter() - start,
            }
            store.save(record)
            result.records[keys[job]] = record
            result.trained += 1
            bar.update()
    bar.close()
    return result


def _short(job: TrainJob) -> str:
    return f"{job.inputs} {job.encoder} L={job.window} d_h={job.hidden} τ_min={job.tau_min:g}"

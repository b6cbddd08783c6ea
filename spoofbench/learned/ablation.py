"""The paper's ablations of liquid-HO, one factor at a time, resumable cell by cell.

Three tables, as in the paper (tab:ablation_results, tab:temporal_evolution and
tab:sensitivity_analysis):

- ``inputs``: the nested input sets — auxiliary evidence only, residual level only,
  level + first order, and the full model (:data:`INPUT_VARIANTS`);
- ``encoder``: the three liquid encoders swapped for LSTM or GRU ones, everything else
  kept (:data:`ENCODER_VARIANTS`);
- ``sensitivity``: window length L, hidden width d_h and τ_min (:data:`SENSITIVITY`).

Every row is a *cell*: one :class:`~spoofbench.learned.jobs.TrainJob`, trained by
:func:`~spoofbench.learned.jobs.train_model` (the code path of ``spoofbench train``), then
scored on a held-out test split. Cells differ from the adopted configuration
(:data:`DEFAULTS`) in one factor only, so the adopted cell appears in every table and is
trained once. Windows are prepared once per (input set, L) and shared by the cells that
use them.

Test split (the paper scores held-out data, never the validation split that picks the
epoch): synthetic jobs are tested on traffic seeds 0…N−1 with sensor seeds from
4 000 000 (:func:`~spoofbench.learned.training_data.synthetic_split`, split ``test``), the
same attack mixture; ``av-gps-2`` jobs on the whole of AV-GPS Dataset 3; ``av-gps-1``
jobs on Dataset 1's test segments (the paper's 21/5/3 split). Scores are the endpoints of
full windows (t − L + 1 ≥ segment start, the paper's rule), alarms at γ = 0.5 on the
probability: no threshold is fitted, least of all on test labels.

Resuming: each finished cell is written atomically to ``cells/<key>.json`` under the
output folder, where the key hashes the job, the test split, the scoring rule, the
spoofbench version and its code (:func:`~spoofbench.provenance.code_fingerprint`), so a
code change retrains cells instead of reusing stale ones. A rerun loads finished cells
instead of training them; a cell file that does not parse or does not match its job is
recomputed.
"""

from __future__ import annotations

import hashlib
import json
import math
import shlex
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
from tqdm.auto import tqdm

from spoofbench import __version__, atomic
from spoofbench.datasets.avgps import load_avgps
from spoofbench.datasets.protocol import select_segments, split_segments
from spoofbench.errors import ConfigError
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
from spoofbench.provenance import code_fingerprint, provenance
from spoofbench.scoring import STEP_METRICS, alarms_from_scores, step_metrics

#: The architecture every cell trains.
ARCH = "liquid-ho"
#: Table names, in the order they are run and rendered.
TABLES: tuple[str, ...] = ("inputs", "encoder", "sensitivity")
#: The adopted configuration (the paper's, and liquid-HO's constructor defaults).
DEFAULTS: dict[str, Any] = {
    "inputs": "full",
    "encoder": "liquid",
    "window": 10,
    "hidden": 64,
    "tau_min": 0.1,
}
#: tab:ablation_results: input set → row label.
INPUT_VARIANTS: tuple[tuple[str, str], ...] = (
    ("full", "Proposed"),
    ("aux-only", "Auxiliary Evidence Only"),
    ("level-only", "Residual Level Only"),
    ("level+first", "Level + First Order"),
)
#: tab:temporal_evolution: encoder → row label.
ENCODER_VARIANTS: tuple[tuple[str, str], ...] = (
    ("lstm", "LSTM Replacement"),
    ("gru", "GRU Replacement"),
    ("liquid", "Adaptive Liquid Encoder"),
)
#: tab:sensitivity_analysis: job field, parameter label, values.
SENSITIVITY: tuple[tuple[str, str, tuple[float, ...]], ...] = (
    ("window", "Window length L", (5, 10, 20, 30)),
    ("hidden", "Hidden dimension d_h", (32, 64, 128)),
    ("tau_min", "τ_min", (0.05, 0.1, 0.5, 1.0)),
)
#: Metric columns: key of :func:`~spoofbench.scoring.step_metrics`, header, higher is
#: better, decimals. The first five are the paper's; ROC-AUC is added (it is free).
COLUMNS: tuple[tuple[str, str, bool, int], ...] = (
    ("f1", "F1↑", True, 4),
    ("far", "FAR↓", False, 4),
    ("fnr", "FNR↓", False, 4),
    ("accuracy", "Acc.↑", True, 4),
    ("precision", "Prec.↑", True, 4),
    ("roc_auc", "ROC-AUC↑", True, 5),
)
#: Default number of synthetic test traffic seeds.
TEST_EPISODES = 10
#: Version of the cell record layout (part of the key).
SCHEMA = 1


@dataclass(frozen=True)
class Row:
    """One row of one table: the job behind it and whether it is the adopted setting."""

    table: str
    group: str
    label: str
    job: TrainJob
    adopted: bool


def parse_tables(names: Sequence[str] | None) -> tuple[str, ...]:
    """``--table`` values (repeatable; ``all`` or none means every table), in table order."""
    chosen = set()
    for name in names or ["all"]:
        if name == "all":
            chosen.update(TABLES)
        elif name in TABLES:
            chosen.add(name)
        else:
            raise ConfigError(f"--table {name!r}: give one of {', '.join(TABLES)} or all")
    return tuple(t for t in TABLES if t in chosen)


def _inputs(name: str, blind: bool) -> str:
    """The input set ``name`` on the requested track (``full`` blind is ``blind``)."""
    if not blind:
        return name
    return "blind" if name == "full" else f"{name}-blind"


def adopted_job(base: TrainJob, *, blind: bool = False) -> TrainJob:
    """``base`` (data and training options) at the adopted model configuration."""
    if base.arch != ARCH:
        raise ConfigError(f"the ablations train {ARCH}, not {base.arch}")
    return base.with_options(**{**DEFAULTS, "inputs": _inputs(DEFAULTS["inputs"], blind)})


def grid(base: TrainJob, tables: Iterable[str], *, blind: bool = False) -> list[Row]:
    """Every row of ``tables``: one factor changed at a time around :data:`DEFAULTS`."""
    center = adopted_job(base, blind=blind)
    rows: list[Row] = []
    for table in parse_tables(list(tables)):
        if table == "inputs":
            rows += [
                Row(
                    table,
                    "",
                    label,
                    center.with_options(inputs=_inputs(name, blind)),
                    name == DEFAULTS["inputs"],
                )
                for name, label in INPUT_VARIANTS
            ]
        elif table == "encoder":
            rows += [
                Row(
                    table, "", label, center.with_options(encoder=name), name == DEFAULTS["encoder"]
                )
                for name, label in ENCODER_VARIANTS
            ]
        else:
            rows += [
                Row(
                    table,
                    label,
                    _value_text(param, value),
                    center.with_options(**{param: value}),
                    value == DEFAULTS[param],
                )
                for param, label, values in SENSITIVITY
                for value in values
            ]
    return rows


def _value_text(param: str, value: float) -> str:
    return f"{value:.2f}" if param == "tau_min" else f"{value:g}"


def unique_jobs(rows: Iterable[Row]) -> list[TrainJob]:
    """The distinct jobs of ``rows`` in first-use order (the adopted one appears once)."""
    return list(dict.fromkeys(r.job for r in rows))


# -- the test split ------------------------------------------------------------------------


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


# -- cells ---------------------------------------------------------------------------------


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
    """Metrics of a trained model on the test tables: full windows, alarm at γ."""
    prepared_test = table_windows(
        test_tables,
        trained.job.spec,
        trained.job.window,
        trained.normalizer,
        trained.scaler,
        full_only=True,
    )
    with torch_threads(threads):
        p = predict_proba(trained.model, prepared_test)
    metrics = step_metrics(prepared_test.labels, alarms_from_scores(p, GAMMA), p)
    return {"windows": len(prepared_test), "metrics": metrics}


@dataclass
class Ablation:
    """The rows of the requested tables and the record of every cell behind them."""

    rows: list[Row]
    keys: dict[TrainJob, str]
    records: dict[str, dict[str, Any]]
    test: dict[str, Any]
    trained: int = 0
    reused: int = 0
    recomputed: list[str] = field(default_factory=list)

    @property
    def tables(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(r.table for r in self.rows))

    def record(self, row: Row) -> dict[str, Any]:
        return self.records[self.keys[row.job]]

    def adopted(self) -> dict[str, Any]:
        return self.record(next(r for r in self.rows if r.adopted))

    def to_dict(self) -> dict[str, Any]:
        """results.json: the tables, the cells, the data and protocol, the provenance."""
        adopted = self.adopted()
        tables = {
            t: [
                {
                    "group": r.group,
                    "label": r.label,
                    "adopted": r.adopted,
                    "cell": self.keys[r.job],
                    "metrics": self.record(r)["test"]["metrics"],
                }
                for r in self.rows
                if r.table == t
            ]
            for t in self.tables
        }
        cells = {
            k: {n: rec[n] for n in ("job", "train_command", "train", "test", "seconds")}
            for k, rec in self.records.items()
        }
        return {
            "tables": tables,
            "cells": cells,
            "defaults": DEFAULTS,
            "test": self.test,
            "data": adopted["data"],
            "test_data": adopted["test_data"],
            "protocol": protocol_text(adopted),
            "provenance": provenance(),
        }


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
    """Train and score every unfinished cell of ``tables``; finished cells are reused."""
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
    for group in todo.values():
        spec = group[0].spec
        if spec.quality_blind not in data:
            first = group[0]
            data[spec.quality_blind] = (
                load_data(first, data_dir=data_dir, cache_dir=cache_dir, progress=progress),
                *load_test(first, test, data_dir=data_dir, cache_dir=cache_dir, progress=progress),
            )
        train_data, test_tables, test_info = data[spec.quality_blind]
        windows = prepare_windows(train_data, spec, group[0].window)
        for job in group:
            bar.set_postfix_str(_short(job))
            start = time.perf_counter()
            trained = train_model(
                job, train_data, windows=windows, progress=progress, threads=threads
            )
            record = {
                "schema": SCHEMA,
                "key": keys[job],
                "job": asdict(job),
                "train_command": command_line(job),
                "train": trained.result.to_dict(),
                "test": score_cell(trained, test_tables, threads=threads),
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


# -- rendering -----------------------------------------------------------------------------


def protocol_text(record: dict[str, Any]) -> str:
    """One paragraph: what the cells trained on, what they were scored on, and how."""
    job, data, test = record["job"], record["data"], record["test_data"]
    if data["source"] == "synthetic":
        tr, va = data["train"], data["val"]
        trained_on = (
            f"synthetic `{tr['scenario']}` episodes ({tr['profile']} sensor "
            f"profile): training traffic seeds {_span(tr['traffic_seeds'])} "
            f"({tr['episodes']} episodes, {tr['clean_episodes']} clean), "
            f"validation traffic seeds {_span(va['traffic_seeds'])} "
            f"({va['episodes']} episodes); attack mixture seed "
            f"{data['mixture_seed']}"
        )
        tested_on = (
            f"the held-out synthetic test split, traffic seeds "
            f"{_span(test['traffic_seeds'])} with sensor seeds "
            f"{_span(test['sensor_seeds'])} ({test['episodes']} episodes, "
            f"{test['clean_episodes']} clean, same attack mixture)"
        )
    else:
        dropped = data.get("dropped_rows_in_d3")
        trained_on = (
            f"AV-GPS Dataset {data['source'].removeprefix('av-gps-')} "
            f"(`{data['file']}`; training/validation split: {data['split']}"
            + (f"; {dropped} rows also in Dataset 3 dropped" if dropped else "")
            + ")"
        )
        tested_on = f"AV-GPS Dataset {test['source'].removeprefix('av-gps-')}" + (
            f" test segments {test['segments']}" if "segments" in test else " (whole file)"
        )
    blind = (
        " Quality-blind inputs (no HDOP, satellite count or fix flag)." if data.get("blind") else ""
    )
    return (
        f"Trained on {trained_on}. Each cell is one liquid-HO trained by the code path "
        f"of `spoofbench train` (weighted BCE with w+ = N0/N1, Adam lr {job['lr']:g}, "
        f"batch {job['batch_size']}, at most {job['epochs']} epochs, the epoch with the "
        f"best validation F1 at γ = 0.5 kept, patience {job['patience']}, seed "
        f"{job['seed']}). Scored on {tested_on}: the endpoints of full windows "
        f"(t − L + 1 ≥ segment start), alarm where P(attack) ≥ γ = {GAMMA:g}; no "
        f"threshold is fitted, and no test label is seen before scoring.{blind}"
    )


def _span(pair: Sequence[int]) -> str:
    return f"{pair[0]}–{pair[1]}"


def _cell_text(value: float | None, decimals: int, best: bool) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "n/a"
    text = f"{value:.{decimals}f}"
    return f"**{text}**" if best else text


def _best(values: list[float | None], higher: bool) -> float | None:
    finite = [v for v in values if v is not None and not math.isnan(v)]
    if not finite:
        return None
    return max(finite) if higher else min(finite)


def render_table(ablation: Ablation, table: str, dataset: str) -> str:
    """One table as Markdown, with the paper's rows and columns; the best value of each
    column within a block is bold, the adopted setting marked as in the paper."""
    rows = [r for r in ablation.rows if r.table == table]
    head = {
        "inputs": ["Dataset", "Variant"],
        "encoder": ["Encoder"],
        "sensitivity": ["Parameter", "Value"],
    }[table]
    lines = [
        "| " + " | ".join([*head, *(c[1] for c in COLUMNS)]) + " |",
        "|" + "|".join([":--"] * len(head) + ["--:"] * len(COLUMNS)) + "|",
    ]
    blocks = list(dict.fromkeys(r.group for r in rows))
    for block in blocks:
        members = [r for r in rows if r.group == block]
        metrics = [ablation.record(r)["test"]["metrics"] for r in members]
        best = {key: _best([m[key] for m in metrics], higher) for key, _, higher, _ in COLUMNS}
        for i, (row, m) in enumerate(zip(members, metrics, strict=True)):
            if table == "inputs":
                left = [dataset if i == 0 else "", row.label]
            elif table == "encoder":
                left = [f"**{row.label}**" if row.adopted else row.label]
            else:
                left = [block if i == 0 else "", row.label + ("†" if row.adopted else "")]
            cells = [
                _cell_text(m[key], dec, m[key] is not None and m[key] == best[key])
                for key, _, _, dec in COLUMNS
            ]
            lines.append("| " + " | ".join([*left, *cells]) + " |")
    return "\n".join(lines)


#: Section title of each table, after the paper's captions.
CAPTIONS: dict[str, str] = {
    "inputs": "Ablation of the high-order residual-evidence representation "
    "(paper tab:ablation_results)",
    "encoder": "Controlled comparison of temporal encoders (paper tab:temporal_evolution)",
    "sensitivity": "Sensitivity analysis (paper tab:sensitivity_analysis; † = adopted value)",
}


def dataset_label(ablation: Ablation) -> str:
    """The test data in a few words (the "Dataset" column)."""
    test = ablation.adopted()["test_data"]
    if test["source"] == "synthetic":
        return f"synthetic {test['scenario']} (test)"
    return {"av-gps-3": "AV-GPS Dataset 3", "av-gps-1": "AV-GPS Dataset 1 (test)"}[test["source"]]


def render_cells(ablation: Ablation) -> str:
    """How each cell trained: windows, selected epoch, validation F1, time."""
    lines = [
        "| Cell | Input set | Encoder | L | d_h | τ_min | Train / test windows | "
        "Best epoch / run | Val. F1 | Seconds |",
        "|" + "|".join([":--"] * 3 + ["--:"] * 7) + "|",
    ]
    for key in dict.fromkeys(ablation.keys[r.job] for r in ablation.rows):
        rec = ablation.records[key]
        job, train = rec["job"], rec["train"]
        lines.append(
            f"| `{key}` | {job['inputs']} | {job['encoder']} | {job['window']} | "
            f"{job['hidden']} | {job['tau_min']:g} | {train['n_train']} / "
            f"{rec['test']['windows']} | {train['best_epoch']} / {train['epochs_run']} | "
            f"{train['best_val_f1']:.4f} | {rec['seconds']:.1f} |"
        )
    return "\n".join(lines)


def render_markdown(ablation: Ablation) -> str:
    """The tables (what the command prints and the README holds)."""
    dataset = dataset_label(ablation)
    parts = []
    for table in ablation.tables:
        parts += [
            f"### {CAPTIONS[table]} — {dataset}",
            "",
            render_table(ablation, table, dataset),
            "",
        ]
    return "\n".join(parts).rstrip() + "\n"


def render_readme(ablation: Ablation, command: str) -> str:
    """README.md of the output folder: command, data and protocol, tables, cells."""
    seconds = sum(rec["seconds"] for rec in ablation.records.values())
    return "\n".join(
        [
            "# Ablations of liquid-HO",
            "",
            "Regenerate (finished cells in `cells/` are reused while the code is unchanged; "
            "delete them to retrain):",
            "",
            "```sh",
            command,
            "```",
            "",
            "## Data and protocol",
            "",
            protocol_text(ablation.adopted()),
            "",
            "The paper's Dataset 1 is not available here, so these tables are not the paper's "
            "numbers: they repeat its experiments, rows and columns on the data at hand. "
            "Cells differ from the adopted setting (inputs full, liquid encoder, L = 10, "
            "d_h = 64, τ_min = 0.1) in one factor only; the adopted cell is trained once and "
            "appears in every table. Bold: the best value of a column within a block. "
            "ROC-AUC is not in the paper's ablation tables and is added here. Each cell is one "
            "training seed: differences of a few hundredths can be seed noise (rerun with "
            "another --seed and a new --out to gauge it).",
            "",
            "## Tables",
            "",
            render_markdown(ablation),
            "## Cells",
            "",
            render_cells(ablation),
            "",
            f"Compute time of the cells: {seconds:.0f} s in total (training and scoring, as "
            "recorded by each cell; data generation not included).",
            "",
        ]
    )


def command_text(
    base: TrainJob, tables: Sequence[str], *, test_episodes: int, blind: bool, out: str | Path
) -> str:
    """The ``spoofbench ablate`` command that regenerates a result folder."""
    words = shlex.split(command_line(base))
    words[1:3] = ["ablate"]
    if tuple(tables) != TABLES:
        for t in tables:
            words += ["--table", t]
    if base.on == "synthetic" and test_episodes != TEST_EPISODES:
        words += ["--test-episodes", str(test_episodes)]
    if blind:
        words.append("--blind")
    return shlex.join([*words, "--out", str(out)])


def write_outputs(ablation: Ablation, out: str | Path, command: str) -> dict[str, Any]:
    """Write ``results.json`` and ``README.md`` into ``out``; return the JSON object."""
    out = Path(out)
    summary = {
        "command": command,
        **ablation.to_dict(),
        "run": {
            "trained": ablation.trained,
            "reused": ablation.reused,
            "recomputed": ablation.recomputed,
        },
    }
    atomic.write_json(out / "results.json", summary)
    atomic.write_text(out / "README.md", render_readme(ablation, command))
    return summary

"""Rendering the ablations: the paper's tables as Markdown, the output folder's README and
results.json, and the command that regenerates them.

A failed cell shows ``error`` in every column of its row (and its message in the cells
table and in results.json); the best value of a column is taken over the finished cells.
"""

from __future__ import annotations

import math
import shlex
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from spoofbench import atomic
from spoofbench.learned.ablation.cells import Ablation
from spoofbench.learned.ablation.grid import DEFAULTS, TABLES, TEST_EPISODES
from spoofbench.learned.jobs import TrainJob, command_line
from spoofbench.learned.train import GAMMA
from spoofbench.provenance import provenance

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
        metrics = [ablation.metrics(r) or {} for r in members]  # {}: the cell failed
        best = {key: _best([m.get(key) for m in metrics], higher) for key, _, higher, _ in COLUMNS}
        for i, (row, m) in enumerate(zip(members, metrics, strict=True)):
            if table == "inputs":
                left = [dataset if i == 0 else "", row.label]
            elif table == "encoder":
                left = [f"**{row.label}**" if row.adopted else row.label]
            else:
                left = [block if i == 0 else "", row.label + ("†" if row.adopted else "")]
            cells = [
                _cell_text(m[key], dec, m[key] is not None and m[key] == best[key])
                if m
                else "error"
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
        if key not in ablation.records:
            lines.append(f"| `{key}` | error: {ablation.failed.get(key, 'not run')} |")
            continue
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


def results_json(ablation: Ablation) -> dict[str, Any]:
    """results.json: the tables, the cells, the data and protocol, the provenance."""
    adopted = ablation.adopted()
    tables = {
        t: [
            {
                "group": r.group,
                "label": r.label,
                "adopted": r.adopted,
                "cell": ablation.keys[r.job],
                "metrics": ablation.metrics(r),
                **({"error": ablation.error(r)} if ablation.error(r) else {}),
            }
            for r in ablation.rows
            if r.table == t
        ]
        for t in ablation.tables
    }
    cells = {
        k: {n: rec[n] for n in ("job", "train_command", "train", "test", "seconds")}
        for k, rec in ablation.records.items()
    }
    return {
        "tables": tables,
        "cells": cells,
        "defaults": DEFAULTS,
        "test": ablation.test,
        "data": adopted["data"],
        "test_data": adopted["test_data"],
        "protocol": protocol_text(adopted),
        "provenance": provenance(),
    }


def command_text(
    base: TrainJob, tables: Sequence[str], *, test_episodes: int, blind: bool, out: str | Path
) -> str:
    """The ``spoofbench ablate`` command that regenerates a result folder."""
    words = shlex.split(command_line(base))
    words[1:3] = ["ablate"]
    if "--protocol" in words:  # an ablation always trains under the paper's protocol
        at = words.index("--protocol")
        del words[at : at + 2]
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
        **results_json(ablation),
        "run": {
            "trained": ablation.trained,
            "reused": ablation.reused,
            "recomputed": ablation.recomputed,
            "failed": ablation.failed,
        },
    }
    atomic.write_json(out / "results.json", summary)
    atomic.write_text(out / "README.md", render_readme(ablation, command))
    return summary

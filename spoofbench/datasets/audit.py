"""Shortcut audit: how well does each raw AV-GPS column detect the attack on its own?

Every column of the file is used alone as a detector score on the rows the paper's
protocol scores (window endpoints, :func:`~spoofbench.datasets.avgps.endpoint_mask`).
Its ROC-AUC is orientation-free — max(AUC, 1 − AUC), with the direction that achieves
it — because a detector may alarm on low values as easily as on high ones. A column at
or above :data:`SHORTCUT_AUC` is a shortcut: it separates the classes without any
motion evidence. The audit also scores the one-line rule ``GPS HDOP >= 99`` and, where
the file has it, the autopilot's recorded ``EKF Detector``, with the project's scoring
conventions (:mod:`spoofbench.scoring`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from spoofbench.datasets.avgps import (
    EKF_COLUMN,
    LABEL_COLUMN,
    PAPER_WINDOW,
    SegmentRules,
    avgps_episode,
    endpoint_mask,
    hms_seconds,
    open_avgps,
)
from spoofbench.datasets.shortcuts import SHORTCUT_COLUMNS
from spoofbench.scoring import event_metrics, ranking_metrics, step_metrics

#: A column whose orientation-free ROC-AUC alone reaches this is flagged as a shortcut.
SHORTCUT_AUC = 0.95
#: The one-line quality rule (docs/avgps-facts.md, 'The one-line quality rule'): alarm
#: when HDOP >= this.
HDOP_RULE_THRESHOLD = 99.0
_RULE_METRICS = ("f1", "far", "fnr", "precision", "recall", "accuracy", "tp", "fp", "fn", "tn")


@dataclass(frozen=True)
class ColumnScore:
    """One column used alone as a detector."""

    column: str
    auc: float
    direction: str
    n: int
    shortcut: bool
    listed: bool


@dataclass
class AuditReport:
    """The audit of one file: per-column AUCs, unscored columns, and the recorded rules."""

    info: dict[str, Any]
    columns: list[ColumnScore]
    unscored: dict[str, str]
    rules: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def shortcuts(self) -> list[str]:
        return [c.column for c in self.columns if c.shortcut]

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready data (NaN becomes None, infinity the string "inf")."""
        return _plain(
            {
                "info": self.info,
                "columns": [c.__dict__ for c in self.columns],
                "shortcuts": self.shortcuts,
                "unscored": self.unscored,
                "rules": self.rules,
            }
        )

    def format(self) -> str:
        """The human-readable report ``spoofbench data audit`` prints."""
        info = self.info
        lines = [
            f"AV-GPS shortcut audit: {info['source']} (dataset {info['dataset'] or '-'}, "
            f"git blob {info['blob'][:12]})",
            f"rows {info['rows']} ({info['normal_rows']} normal / {info['attack_rows']} "
            f"attack), {len(info['segments'])} segment(s) with {_rules_text(info['rules'])}",
            f"scored on {info['endpoints']} window endpoints: L = {info['window']}, rows "
            f"{info['window'] - 1}.. of each segment, each labelled by its own row",
            "segments:",
        ]
        for s in info["segments"]:
            lines.append(
                f"  {s['segment']:>3}  rows {s['start_row']}-{s['stop_row'] - 1}"
                f"  ({s['rows']} rows, {s['attack_rows']} attack)  "
                f"{s['clock_start']} .. {s['clock_stop']}"
            )
        width = max(len(c.column) for c in self.columns) if self.columns else 6
        lines += ["", f"{'column':<{width}}  {'AUC':>6}  {'direction':<16}  {'n':>6}  verdict"]
        for c in self.columns:
            verdict = ("SHORTCUT" if c.shortcut else "") + (" (listed)" if c.listed else "")
            lines.append(
                f"{c.column:<{width}}  {c.auc:6.4f}  {c.direction:<16}  {c.n:>6}  {verdict.strip()}"
            )
        if self.unscored:
            lines.append("not scored: " + "; ".join(f"{k} ({v})" for k, v in self.unscored.items()))
        lines += [
            "",
            f"shortcuts (AUC >= {info['shortcut_auc']:g}): "
            + (", ".join(self.shortcuts) or "none"),
            "",
        ]
        for name, rule in self.rules.items():
            events = ", ".join(
                f"onset row {e['onset_row']} -> "
                + (
                    f"row {e['detection_row']} (delay {e['delay_steps']})"
                    if e["detected"]
                    else "missed"
                )
                for e in rule["events"]
            )
            lines.append(
                f"{name}: F1 {_num(rule['f1'])}  FAR {_num(rule['far'])}  FNR "
                f"{_num(rule['fnr'])}  precision {_num(rule['precision'])}  (TP "
                f"{rule['tp']} FP {rule['fp']} FN {rule['fn']} TN {rule['tn']})"
            )
            lines.append(f"  events: {events or 'none'}")
        return "\n".join(lines)


def _num(x: float | None) -> str:
    return "nan" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.4f}"


def _rules_text(rules: dict[str, Any]) -> str:
    parts = [f"max gap {rules['max_gap_s']:g} s"]
    parts += [
        f"split on {what}"
        for key, what in (
            ("split_on_date_change", "date change"),
            ("split_on_run_reset", "Run Time reset"),
        )
        if rules[key]
    ]
    return ", ".join(parts)


def _plain(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None if math.isnan(obj) else str(obj)
    return obj


def column_scores(raw: pd.DataFrame, source: str | Path) -> tuple[pd.DataFrame, dict[str, str]]:
    """Every raw column as a numeric score (times in seconds, the date in days).

    Returns the scores and the columns that cannot be a scalar score, with the reason.
    """
    scores = pd.DataFrame(index=raw.index)
    unscored: dict[str, str] = {}
    for name in raw.columns:
        if name == LABEL_COLUMN:
            continue
        if name in ("Run Time", "Hobbs", "Clock Time"):
            scores[name] = hms_seconds(raw, name, source)
        elif name == "Clock Date":
            parsed = pd.to_datetime(raw[name], format="%m/%d/%Y", errors="coerce")
            scores[name] = (parsed - pd.Timestamp("1970-01-01")).dt.days.astype(float)
        elif name == "GPS MGRS":
            unscored[name] = "text; it restates GPS Latitude/Longitude"
        else:
            scores[name] = raw[name].astype(float)
    return scores, unscored


def score_column(values: np.ndarray, labels: np.ndarray) -> tuple[float, str, int] | None:
    """Orientation-free ROC-AUC, direction and row count; None if not computable."""
    ok = np.isfinite(values)
    y = labels[ok]
    if len(y) == 0 or y.min() == y.max():
        return None
    auc = ranking_metrics(y, values[ok])["roc_auc"]
    direction = (
        "higher in attack" if auc > 0.5 else "lower in attack" if auc < 0.5 else "no difference"
    )
    return max(auc, 1.0 - auc), direction, int(ok.sum())


def score_alarms(
    labels: np.ndarray, alarms: np.ndarray, t: np.ndarray, segment: np.ndarray, rows: np.ndarray
) -> dict[str, Any]:
    """Per-step metrics and per-event delays of 0/1 alarms on the scored rows.

    ``rows`` are the file rows the arrays come from; event rows are reported in them.
    """
    metrics = step_metrics(labels, alarms)
    events = event_metrics(labels, alarms, t, segment)
    out = {k: metrics[k] for k in _RULE_METRICS}
    out["events"] = [
        {
            "onset_row": int(rows[e.onset_row]),
            "detected": bool(e.detected),
            "detection_row": int(rows[e.detection_row]) if e.detected else None,
            "delay_steps": int(e.delay_steps) if e.detected else None,
            "delay_s": float(e.delay_s) if e.detected else None,
        }
        for e in events.itertuples()
    ]
    return out


def audit_avgps(
    dataset: int | str | Path,
    data_dir: str | Path | None = None,
    *,
    window: int = PAPER_WINDOW,
    shortcut_auc: float = SHORTCUT_AUC,
    segment_rules: SegmentRules | None = None,
) -> AuditReport:
    """Audit one AV-GPS file: column AUCs, shortcut flags, the HDOP rule and the EKF."""
    raw, file_info = open_avgps(dataset, data_dir)
    episode = avgps_episode(raw, file_info, segment_rules=segment_rules)
    path = Path(file_info["path"])
    mask = endpoint_mask(episode, window)
    rows = np.flatnonzero(mask)
    labels = episode.labels[mask]
    scores, unscored = column_scores(raw, path)
    results = []
    for name in scores.columns:
        scored = score_column(scores[name].to_numpy()[mask], labels)
        if scored is None:
            unscored[name] = "no values on the scored rows, or only one class"
            continue
        auc, direction, n = scored
        results.append(
            ColumnScore(name, auc, direction, n, auc >= shortcut_auc, name in SHORTCUT_COLUMNS)
        )
    results.sort(key=lambda c: (-c.auc, c.column))
    t = episode.frame["t"].to_numpy()[mask]
    segment = episode.frame["segment"].to_numpy()[mask]
    hdop = raw["GPS HDOP"].to_numpy()[mask]
    rules = {
        f"rule GPS HDOP >= {HDOP_RULE_THRESHOLD:g}": score_alarms(
            labels, hdop >= HDOP_RULE_THRESHOLD, t, segment, rows
        )
    }
    if EKF_COLUMN in raw:
        rules["recorded EKF Detector"] = score_alarms(
            labels, raw[EKF_COLUMN].to_numpy()[mask] > 0, t, segment, rows
        )
    meta = episode.meta
    info = {
        "dataset": meta["dataset"],
        "source": meta["source"],
        "path": meta["path"],
        "blob": meta["blob"],
        "rows": len(episode),
        "normal_rows": int((episode.labels == 0).sum()),
        "attack_rows": int(episode.labels.sum()),
        "segments": meta["segments"],
        "rules": meta["segment_rules"],
        "window": window,
        "endpoints": int(mask.sum()),
        "shortcut_auc": shortcut_auc,
    }
    return AuditReport(info, results, unscored, rules)

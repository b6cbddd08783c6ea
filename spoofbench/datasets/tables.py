"""One AV-GPS table: every detector on one test file and track, judged by the core.

:func:`score_file` fits and thresholds each detector on the clean calibration data and
scores the test file through :func:`spoofbench.evaluation.judge_all` (the one path of
every caller, docs/evaluation.md), on the endpoint rows of full windows only
(:func:`~spoofbench.datasets.avgps.endpoint_mask`). A :class:`TableRow` is the table's
presentation around the core's :class:`~spoofbench.evaluation.DetectorResult`: the
hidden-input note, the paper's window numbering of the events and the recorded EKF
pseudo-row. A detector that fails anywhere gets its error in its row; the other rows are
what they are without it.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from spoofbench.datasets.avgps import NOT_RECORDED, PAPER_WINDOW, endpoint_mask
from spoofbench.datasets.selection import CalibrationData, file_rows
from spoofbench.datasets.shortcuts import blind_episode
from spoofbench.detectors import DETECTORS, Detector, builtin_detectors, make_detector
from spoofbench.episode import Episode
from spoofbench.errors import ConfigError
from spoofbench.evaluation import (
    CalibrationSet,
    DetectorResult,
    Preflight,
    TestSet,
    ThresholdRule,
    judge_all,
    judge_scores,
)

__all__ = [
    "RECORDED_EKF",
    "DatasetResult",
    "DetectorSpec",
    "TableRow",
    "check_detectors",
    "default_detectors",
    "row_name",
    "score_file",
    "window_index",
]

#: The pseudo-detector that reads the recorded ``EKF Detector`` column (D3 only).
RECORDED_EKF = "ekf-recorded"
#: A table row: a registered detector's name, or a configured (unfitted) Detector whose
#: ``info_key`` names the row (it is cloned, so the caller's object is never fitted).
DetectorSpec = str | Detector


def window_index(row: int, window: int = PAPER_WINDOW) -> int:
    """The paper's index of the window that ends at file row ``row`` (its first row)."""
    return int(row) - (window - 1)


def default_detectors() -> list[str]:
    """The AV-GPS table rows: the recorded EKF, then every built-in that is not a bound and
    reads no column AV-GPS lacks.

    Bounds are told a synthetic attack's shape; AV-GPS attacks have none. ``doppler``
    needs the GNSS speed, which AV-GPS does not record (its rows would be all zeros).
    """
    return [RECORDED_EKF] + [
        n
        for n in builtin_detectors()
        if not DETECTORS.get(n).is_bound and not set(DETECTORS.get(n).uses) & NOT_RECORDED
    ]


def row_name(spec: DetectorSpec) -> str:
    return spec if isinstance(spec, str) else spec.info_key


def check_detectors(specs: Sequence[DetectorSpec]) -> list[DetectorSpec]:
    """The rows to evaluate: ``specs`` with the recorded EKF first (it is always a row).

    Unknown names and bounds are a one-line :class:`ConfigError`.
    """
    out: list[DetectorSpec] = [RECORDED_EKF]
    for spec in specs:
        name = row_name(spec)
        if name in {row_name(s) for s in out}:
            continue
        cls = DETECTORS.get(spec) if isinstance(spec, str) else type(spec)
        if cls.is_bound:
            raise ConfigError(
                f"detector {name!r} is a bound told the synthetic attack's "
                "shape; AV-GPS attacks have no such description, so it is not "
                f"evaluated on AV-GPS (drop --detector {name})"
            )
        out.append(spec)
    return out


def _instantiate(spec: DetectorSpec) -> Detector:
    return make_detector(spec) if isinstance(spec, str) else spec.clone()


@dataclass
class TableRow:
    """One table row: the core's result for a detector, and how the table shows it.

    ``result`` holds every measured number (None: nothing could be measured, e.g. the
    recorded EKF on a file without that column); ``events`` are its attack events in file
    rows and the paper's window numbers.
    """

    detector: str
    kind: str
    result: DetectorResult | None = None
    available: bool = True
    hidden_inputs: list[str] = field(default_factory=list)
    note: str = ""
    events: list[dict[str, Any]] = field(default_factory=list)
    #: How the threshold is set, for a row with nothing measured (``result`` None).
    rule: str = ""

    @property
    def threshold(self) -> float:
        return math.nan if self.result is None else self.result.threshold

    @property
    def threshold_rule(self) -> str:
        return self.rule if self.result is None else self.result.threshold_rule

    @property
    def calibration(self) -> dict[str, Any] | None:
        return None if self.result is None else self.result.calibration

    @property
    def metrics(self) -> dict[str, float]:
        return {} if self.result is None else self.result.step

    @property
    def test_false_alarms_per_hour(self) -> float:
        return math.nan if self.result is None else self.result.false_alarms_per_hour

    @property
    def error(self) -> str | None:
        return None if self.result is None else self.result.error

    def to_dict(self) -> dict[str, Any]:
        """The row in ``results.json``."""
        return {
            "detector": self.detector,
            "kind": self.kind,
            "available": self.available,
            "threshold": self.threshold,
            "threshold_rule": self.threshold_rule,
            "calibration": self.calibration,
            "metrics": self.metrics,
            "events": self.events,
            "test_false_alarms_per_hour": self.test_false_alarms_per_hour,
            "hidden_inputs": self.hidden_inputs,
            "note": self.note,
            "error": self.error,
        }


#: Onset-table columns, from each observed event.
ONSET_KEYS: tuple[str, ...] = (
    "onset_window",
    "onset_row",
    "detected",
    "detection_window",
    "detection_row",
    "delay_steps",
    "delay_s",
    "score_at_detection",
)


@dataclass
class DatasetResult:
    """All rows of one test set on one track, with what they were measured on."""

    dataset: str
    track: str
    info: dict[str, Any]
    calibration: dict[str, Any]
    detectors: list[TableRow]

    def onsets(self) -> list[dict[str, Any]]:
        """The onset table: every observed onset of every detector, in row order."""
        return [
            {"detector": row.detector, **{k: ev[k] for k in ONSET_KEYS}}
            for row in self.detectors
            for ev in row.events
            if ev["onset_observed"]
        ]

    def to_dict(self) -> dict[str, Any]:
        return {
            "dataset": self.dataset,
            "track": self.track,
            "info": self.info,
            "calibration": self.calibration,
            "detectors": [d.to_dict() for d in self.detectors],
            "onsets": self.onsets(),
        }


def _paper_events(result: DetectorResult, test: Episode, window: int) -> list[dict[str, Any]]:
    """The core's events of one file in file rows, with the paper's window indices."""
    rows = file_rows(test)
    out = []
    for ev in result.event_records:
        det = ev["detection_row"]
        onset = int(rows[ev["onset_row"]])
        found = None if det is None else int(rows[det])
        out.append(
            {
                "onset_row": onset,
                "detected": ev["detected"],
                "detection_row": found,
                "delay_steps": ev["delay_steps"],
                "delay_s": ev["delay_s"],
                "onset_observed": ev["onset_observed"],
                "onset_window": window_index(onset, window),
                "detection_window": None if found is None else window_index(found, window),
                "score_at_detection": ev["score_at_detection"],
            }
        )
    return out


def _recorded_ekf(test: Episode, scored: Any, gamma: float, window: int) -> TableRow:
    row = TableRow(RECORDED_EKF, "recorded", rule="flag (0/1)")
    if "ekf_flag" not in test.frame:
        row.available = False
        row.note = "n/a: no EKF Detector column in this file"
        return row
    row.note = "recorded by the autopilot (full track; a recording, not a model)"
    flag = test.frame["ekf_flag"].to_numpy(dtype=float)
    row.result = judge_scores(
        RECORDED_EKF,
        [flag],
        TestSet((test,), scored=scored),
        gamma,
        score_kind="recorded",
        threshold_rule=row.rule,
    )
    row.events = _paper_events(row.result, test, window)
    return row


def score_file(
    test: Episode,
    detectors: Sequence[DetectorSpec],
    calibration: CalibrationData,
    rule: ThresholdRule,
    *,
    window: int = PAPER_WINDOW,
    gamma: float = 0.5,
    blind: bool = False,
    preflight: Preflight | None = None,
) -> list[TableRow]:
    """Every row of one table: ``detectors`` on one test file (full track Episode).

    Detectors are fitted and thresholded by ``rule`` on ``calibration`` (shown the same
    track), then scored over each segment of ``test``; metrics and events use the
    endpoint rows only. The recorded EKF row reads ``ekf_flag`` of the full track and
    alarms where it is ≥ ``gamma``.
    """
    shown = blind_episode(test) if blind else test
    scored = functools.partial(endpoint_mask, window=window)
    fit, threshold = calibration.episodes(blind)
    hidden = set(shown.meta.get("hidden_columns", []))
    specs = check_detectors(detectors)
    dets = [_instantiate(s) for s in specs if not (isinstance(s, str) and s == RECORDED_EKF)]
    judged = judge_all(
        dets,
        CalibrationSet((fit,), threshold=(threshold,), scored=scored),
        TestSet((shown,), scored=scored),
        rule,
        preflight=preflight,
    )
    rows = [_recorded_ekf(test, scored, gamma, window)]
    for det, result in zip(dets, judged, strict=True):
        row = TableRow(
            result.name,
            det.score_kind,
            result,
            hidden_inputs=sorted(c for c in det.uses if c in hidden),
        )
        if row.hidden_inputs:
            row.note = "reads hidden column(s) " + ", ".join(row.hidden_inputs)
        if result.error is None:
            row.events = _paper_events(result, shown, window)
        rows.append(row)
    return rows

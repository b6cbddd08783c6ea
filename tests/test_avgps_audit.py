"""Shortcut audit on the real D2/D3: column AUCs, the HDOP rule, the EKF row, the CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
from avgps_support import D2, D3, needs_data
from sklearn.metrics import roc_auc_score

from spoofbench.cli import main
from spoofbench.datasets.audit import SHORTCUT_AUC, AuditReport, audit_avgps, score_column
from spoofbench.datasets.avgps import SegmentRules
from spoofbench.datasets.shortcuts import SHORTCUT_COLUMNS

pytestmark = needs_data

#: D2 segment starts with the default rules (asserted from the loader in test_avgps_load).
D2_STARTS = [0, 171, 178, 389, 1706, 3964, 6890]


@pytest.fixture(scope="module")
def audit3() -> AuditReport:
    return audit_avgps(D3)


@pytest.fixture(scope="module")
def audit2() -> AuditReport:
    return audit_avgps(D2)


def _rule_scores(path, starts: list[int], window: int = 10) -> tuple[float, float]:
    """F1 and FAR of HDOP >= 99 on window endpoints, computed here from the raw CSV."""
    raw = pd.read_csv(path)
    keep = np.zeros(len(raw), dtype=bool)
    for a, b in zip(starts[:-1], starts[1:], strict=True):
        keep[a + window - 1 : b] = True
    y = raw["Data Type"].to_numpy()[keep] == 1
    a = raw["GPS HDOP"].to_numpy()[keep] >= 99
    tp, fp, fn, tn = (y & a).sum(), (~y & a).sum(), (y & ~a).sum(), (~y & ~a).sum()
    return 2 * tp / (2 * tp + fp + fn), fp / (fp + tn)


def test_hdop_is_flagged(audit2: AuditReport, audit3: AuditReport) -> None:
    for report in (audit2, audit3):
        assert "GPS HDOP" in report.shortcuts
        hdop = next(c for c in report.columns if c.column == "GPS HDOP")
        assert hdop.auc >= SHORTCUT_AUC and hdop.direction == "higher in attack"
        assert hdop.listed and hdop.shortcut
        assert set(report.shortcuts) == {c.column for c in report.columns if c.auc >= SHORTCUT_AUC}


def test_columns_sorted_and_orientation_free(audit3: AuditReport) -> None:
    aucs = [c.auc for c in audit3.columns]
    assert aucs == sorted(aucs, reverse=True) and min(aucs) >= 0.5
    sats = next(c for c in audit3.columns if c.column == "Satellite Count")
    assert sats.direction == "lower in attack" and sats.shortcut
    assert "GPS MGRS" in audit3.unscored and "Distance To GCS (m)" in audit3.unscored
    assert "Data Type" not in {c.column for c in audit3.columns}


def test_auc_matches_an_independent_computation(audit3: AuditReport) -> None:
    raw = pd.read_csv(D3).iloc[9:]  # D3 is one segment: endpoints are rows 9..
    for c in audit3.columns:
        if raw[c.column].dtype.kind not in "if":
            continue
        ok = raw[c.column].notna()
        auc = roc_auc_score(raw["Data Type"][ok], raw[c.column][ok])
        assert c.auc == pytest.approx(max(auc, 1 - auc), abs=1e-12)
        assert c.n == ok.sum()


def test_hdop_rule_on_d3(audit3: AuditReport) -> None:
    rule = audit3.rules["rule GPS HDOP >= 99"]
    f1, far = _rule_scores(D3, [0, 636])
    assert rule["f1"] == pytest.approx(f1) and rule["far"] == far == 0
    assert round(rule["f1"], 4) == 0.9721  # docs/avgps-facts.md, 'The one-line quality rule'
    assert (rule["tp"], rule["fp"], rule["fn"]) == (383, 0, 22)


def test_hdop_rule_on_d2(audit2: AuditReport) -> None:
    """Default segments drop the rule's 7 misses into segment starts: F1 0.9997."""
    rule = audit2.rules["rule GPS HDOP >= 99"]
    f1, far = _rule_scores(D2, D2_STARTS)
    assert rule["f1"] == pytest.approx(f1) and rule["far"] == pytest.approx(far)
    assert (rule["tp"], rule["fp"], rule["fn"]) == (1672, 1, 0)
    assert round(rule["far"], 4) == 0.0002


def test_reference_figure_for_d2_needs_no_gap_split() -> None:
    """The reference D2 figure, F1 0.9976 / FAR 0.0002, is the rule on rows 9.. with no gap
    splitting (docs/avgps-facts.md, 'The one-line quality rule')."""
    report = audit_avgps(D2, segment_rules=SegmentRules(max_gap_s=math.inf))
    rule = report.rules["rule GPS HDOP >= 99"]
    f1, far = _rule_scores(D2, [0, 1706, 3964, 6890])
    assert rule["f1"] == pytest.approx(f1)
    assert (round(rule["f1"], 4), round(rule["far"], 4)) == (0.9976, 0.0002)
    whole_file, _ = _rule_scores(D2, [0, 6890])
    assert round(whole_file, 4) == 0.9976


def test_recorded_ekf_in_the_audit(audit3: AuditReport, audit2: AuditReport) -> None:
    ekf = audit3.rules["recorded EKF Detector"]
    assert round(ekf["f1"], 4) == 0.9342 and ekf["far"] == 0
    assert [(e["onset_row"], e["detection_row"], e["delay_steps"]) for e in ekf["events"]] == [
        (142, 164, 22),
        (412, 440, 28),
    ]
    assert "recorded EKF Detector" not in audit2.rules  # D2 has no EKF column


def test_shortcut_list_constant() -> None:
    assert {
        "GPS HDOP",
        "GPS VDOP",
        "Satellite Locks",
        "Satellite Count",
        "Clock Date",
        "Clock Time",
        "GPS MGRS",
        "Distance To Home (m)",
        "EKF Detector",
    } <= set(SHORTCUT_COLUMNS)


def test_score_column_edge_cases() -> None:
    y = np.array([0, 0, 1, 1])
    assert score_column(np.array([4.0, 3, 2, 1]), y) == (1.0, "lower in attack", 4)
    assert score_column(np.full(4, np.nan), y) is None
    assert score_column(np.array([1.0, 2, np.nan, np.nan]), y) is None
    assert score_column(np.ones(4), y) == (0.5, "no difference", 4)


def test_cli_text(capsys) -> None:
    assert main(["data", "audit", str(D3)]) == 0
    out = capsys.readouterr().out
    assert "scored on 627 window endpoints" in out
    assert "rule GPS HDOP >= 99: F1 0.9721  FAR 0.0000" in out
    assert "recorded EKF Detector: F1 0.9342  FAR 0.0000" in out
    assert "onset row 142 -> row 164 (delay 22), onset row 412 -> row 440 (delay 28)" in out
    line = next(ln for ln in out.splitlines() if ln.startswith("GPS HDOP "))
    assert "SHORTCUT (listed)" in line


def test_cli_json_and_segment_options(capsys) -> None:
    assert main(["data", "audit", str(D2), "--json", "--max-gap", "inf"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert "GPS HDOP" in report["shortcuts"]
    assert report["info"]["rules"]["max_gap_s"] == "inf"
    assert [s["start_row"] for s in report["info"]["segments"]] == [0, 1706, 3964]
    assert round(report["rules"]["rule GPS HDOP >= 99"]["f1"], 4) == 0.9976
    assert (
        main(
            [
                "data",
                "audit",
                str(D2),
                "--json",
                "--no-date-split",
                "--no-run-reset-split",
                "--window",
                "5",
                "--max-gap",
                "inf",
            ]
        )
        == 0
    )
    report = json.loads(capsys.readouterr().out)
    assert report["info"]["window"] == 5
    # Only the clock going backwards (5/24 -> 5/21) still splits.
    assert [s["start_row"] for s in report["info"]["segments"]] == [0, 1706]


def test_cli_option_errors(capsys) -> None:
    with pytest.raises(SystemExit) as info:
        main(["data", "audit", str(D3), "--max-gap", "0.2"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--max-gap" in err
    assert main(["data", "audit", "av-gps-9"]) == 2
    assert "unknown AV-GPS dataset" in capsys.readouterr().err

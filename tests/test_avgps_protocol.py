"""The paper's AV-GPS protocol on the real D2/D3 (and a stand-in D1): rows, onsets,
thresholds without test labels, data selection, and protocol (a)'s seeded split."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from avgps_d1_standin import write_standin_d1
from avgps_support import D2, D3, needs_data

from spoofbench.datasets.avgps import endpoint_mask, load_avgps
from spoofbench.datasets.protocol import (
    TRACKS,
    AvgpsEvaluation,
    ProtocolConfig,
    calibration_data,
    evaluate_dataset,
    evaluate_sources,
)
from spoofbench.datasets.selection import PAPER_SPLIT, clean_stretches, split_segments
from spoofbench.datasets.tables import (
    RECORDED_EKF,
    DatasetResult,
    TableRow,
    check_detectors,
    default_detectors,
    window_index,
)
from spoofbench.detectors import Nis, NisWindow, Quality, make_detector
from spoofbench.detectors.curvy_road import handmade_episode
from spoofbench.episode import Episode
from spoofbench.errors import ConfigError, DataError
from spoofbench.evaluation import stretches
from spoofbench.scoring import alarms_from_scores, false_alarms_per_hour

pytestmark = needs_data

#: The stand-in D1's layout (tests/avgps_d1_standin.py defaults): 29 segments of 60 normal
#: rows then 30 attack rows.
STANDIN_ROWS, STANDIN_NORMAL = 90, 60


@pytest.fixture(scope="module")
def sources() -> dict[str, Episode]:
    return {"2": load_avgps(D2), "3": load_avgps(D3)}


@pytest.fixture(scope="module")
def evaluation(sources) -> AvgpsEvaluation:
    return evaluate_sources(sources)


@pytest.fixture(scope="module")
def standin(tmp_path_factory) -> Episode:
    return load_avgps(write_standin_d1(tmp_path_factory.mktemp("d1") / "standin-d1.csv"))


def _result(evaluation: AvgpsEvaluation, dataset: str, track: str) -> DatasetResult:
    return next(r for r in evaluation.results if (r.dataset, r.track) == (dataset, track))


def _row(evaluation: AvgpsEvaluation, dataset: str, track: str, name: str) -> TableRow:
    return next(d for d in _result(evaluation, dataset, track).detectors if d.detector == name)


def _raw_endpoint_f1_far(column: str, alarm) -> tuple[float, float, int]:
    """F1, FAR and FP of a rule on D3's endpoints (rows 9..), read here from the raw CSV."""
    raw = pd.read_csv(D3).iloc[9:]
    y = raw["Data Type"].to_numpy() == 1
    a = alarm(raw)
    tp, fp, fn, tn = (y & a).sum(), (~y & a).sum(), (y & ~a).sum(), (~y & ~a).sum()
    return 2 * tp / (2 * tp + fp + fn), fp / (fp + tn), int(fp)


def test_every_table_has_the_expected_rows(evaluation: AvgpsEvaluation) -> None:
    assert [(r.dataset, r.track) for r in evaluation.results] == [
        ("2", "normal"),
        ("2", "blind"),
        ("3", "normal"),
        ("3", "blind"),
    ]
    names = [
        "ekf-recorded",
        "null",
        "random",
        "quality",
        "residual",
        "cusum",
        "nis",
        "nis-window",
        "ekf-gate",
        "liquid-ho",
    ]
    assert default_detectors() == names  # the bound is left out
    for result in evaluation.results:
        assert [d.detector for d in result.detectors] == names
        assert all(d.error is None for d in result.detectors)
    assert _result(evaluation, "3", "normal").info["endpoints"] == 627
    assert _result(evaluation, "2", "blind").info["endpoints"] == 6838


def test_recorded_ekf_row_on_d3(evaluation: AvgpsEvaluation) -> None:
    f1, far, _ = _raw_endpoint_f1_far("EKF Detector", lambda r: r["EKF Detector"] == 1)
    for track in TRACKS:  # a recording: the same on both tracks
        row = _row(evaluation, "3", track, RECORDED_EKF)
        m = row.metrics
        assert (m["tp"], m["fp"], m["fn"], m["tn"]) == (355, 0, 50, 222)
        assert round(m["f1"], 4) == 0.9342 and m["f1"] == pytest.approx(f1)
        assert m["far"] == far == 0
        assert [(e["onset_row"], e["detection_row"], e["delay_steps"]) for e in row.events] == [
            (142, 164, 22),
            (412, 440, 28),
        ]


def test_recorded_ekf_is_na_on_d2(evaluation: AvgpsEvaluation) -> None:
    row = _row(evaluation, "2", "normal", RECORDED_EKF)
    assert not row.available and row.metrics == {} and row.note.startswith("n/a")


def test_onset_table_in_paper_windows_and_rows(evaluation: AvgpsEvaluation) -> None:
    assert (window_index(142), window_index(412)) == (133, 403)
    onsets = _result(evaluation, "3", "normal").onsets()
    ekf = [o for o in onsets if o["detector"] == RECORDED_EKF]
    assert [(o["onset_window"], o["onset_row"]) for o in ekf] == [(133, 142), (403, 412)]
    assert [(o["detection_window"], o["detection_row"]) for o in ekf] == [(155, 164), (431, 440)]
    assert [o["delay_steps"] for o in ekf] == [22, 28]
    assert [o["score_at_detection"] for o in ekf] == [1.0, 1.0]
    assert len(onsets) == 2 * len(default_detectors())  # every row, detected or missed
    nis = [o for o in onsets if o["detector"] == "nis"]
    assert nis[1]["detected"] is False and nis[1]["detection_window"] is None


def test_d2_attacks_start_at_segment_starts_so_no_onset_is_observed(
    evaluation: AvgpsEvaluation,
) -> None:
    result = _result(evaluation, "2", "normal")
    quality = next(d for d in result.detectors if d.detector == "quality")
    # Segments 0, 2 and 3 are attack from their first row; segment 1 has no full window.
    assert [e["onset_row"] for e in quality.events] == [9, 187, 398]
    assert not any(e["onset_observed"] for e in quality.events)
    assert result.onsets() == []


def test_quality_gives_the_hdop_rule_and_collapses_when_blind(sources, evaluation) -> None:
    hdop_f1, hdop_far, _ = _raw_endpoint_f1_far("GPS HDOP", lambda r: r["GPS HDOP"] >= 99)
    config = ProtocolConfig()
    cal = calibration_data("3", sources["3"], sources, config)
    hdop_only = Quality(min_sats=0, key="quality-hdop")
    rows = evaluate_dataset(sources["3"], [hdop_only], cal, config)
    m = rows[1].metrics
    assert rows[1].detector == "quality-hdop" and not hasattr(hdop_only, "normalizer_")
    assert round(m["f1"], 4) == 0.9721 and m["f1"] == pytest.approx(hdop_f1)
    assert m["far"] == hdop_far == 0
    # The built-in adds "fewer than 4 satellites": one more hit and one false alarm, at
    # row 411 (3 satellites) — the row D2 labels attack (its row 171).
    f1, far, fp = _raw_endpoint_f1_far(
        "GPS HDOP", lambda r: (r["GPS HDOP"] >= 99) | (r["Satellite Count"] < 4)
    )
    q = _row(evaluation, "3", "normal", "quality")
    assert q.metrics["f1"] == pytest.approx(f1) and q.metrics["far"] == pytest.approx(far)
    assert (q.metrics["fp"], q.metrics["tp"]) == (fp, 384) == (1, 384)
    blind = _row(evaluation, "3", "blind", "quality")
    assert blind.metrics["f1"] == 0 and blind.metrics["roc_auc"] == 0.5
    assert blind.hidden_inputs == ["gnss_hdop", "gnss_sats"]


def test_thresholds_never_depend_on_test_labels(sources) -> None:
    config = ProtocolConfig()
    names = default_detectors()
    for key in ("2", "3"):
        test = sources[key]
        frame = test.frame.copy()
        frame["label"] = np.random.default_rng(7).permutation(frame["label"].to_numpy())
        permuted = Episode(frame, test.meta, source=test.source)
        before = evaluate_dataset(test, names, calibration_data(key, test, sources, config), config)
        after = evaluate_dataset(
            permuted, names, calibration_data(key, permuted, sources, config), config
        )
        assert [r.threshold for r in before] == pytest.approx(
            [r.threshold for r in after], nan_ok=True
        )
        assert [r.calibration for r in before] == [r.calibration for r in after]
        q0, q1 = (next(r for r in rows if r.detector == "quality") for rows in (before, after))
        assert q0.metrics["f1"] != q1.metrics["f1"]  # the labels do reach the metrics


def test_calibration_data_come_from_the_other_file(sources) -> None:
    config = ProtocolConfig()
    for_d3 = calibration_data("3", sources["3"], sources, config)
    assert for_d3.summary["fit"]["stretches"] == [[1706, 3964], [3964, 6890]]
    assert for_d3.summary["dropped_duplicate_rows"] == 0
    t = sources["2"].frame["t"].to_numpy()  # the endpoints' clock span (1 s steps, some 2 s)
    seconds = sum(t[b - 1] - t[a + 9] + 1 for a, b in ((1706, 3964), (3964, 6890)))
    assert for_d3.summary["fit"]["endpoints"] == 5166
    assert for_d3.summary["fit"]["hours"] == pytest.approx(seconds / 3600)
    assert for_d3.fit.labels.max() == 0
    # D2's attack rows are cut from D3's drive: D3's normal row 411 is D2's row 171.
    for_d2 = calibration_data("2", sources["2"], sources, config)
    assert for_d2.summary["fit"]["stretches"] == [[0, 142], [323, 411]]
    assert for_d2.summary["dropped_duplicate_rows"] == 1
    stamps = set(sources["2"].frame["clock_s"])
    assert not stamps & set(for_d2.fit.frame["clock_s"])
    assert set(for_d2.fit.frame["segment"]) == {0, 1}
    assert (for_d2.fit.frame.groupby("segment")["t"].first() == 0).all()


def test_clean_stretches_rules(sources) -> None:
    d3 = sources["3"]
    long_only, _ = clean_stretches(d3, min_rows=100)
    assert [(s["start_row"], s["stop_row"]) for s in long_only.meta["stretches"]] == [(0, 142)]
    none, dropped = clean_stretches(d3, min_rows=10, exclude_stamps=d3.frame["clock_s"])
    assert none is None and dropped == 231


def test_calibrated_thresholds_hold_the_target_on_the_calibration_data(sources, evaluation) -> None:
    clean = calibration_data("3", sources["3"], sources, ProtocolConfig()).fit
    for name in ("random", "residual", "cusum", "nis", "nis-window", "ekf-gate"):
        row = _row(evaluation, "3", "normal", name)
        assert row.threshold_rule.startswith("1 FA/h") and row.calibration["resolved"]
        det = make_detector(name).fit([clean.observations()])
        values, t = det.score_batch(clean.observations()), clean.frame["t"].to_numpy()
        spans = stretches(clean, endpoint_mask(clean, 10))  # the endpoint rows of each stretch
        scores, times = [values[sl] for sl in spans], [t[sl] for sl in spans]
        alarms = [alarms_from_scores(s, row.threshold).astype(int) for s in scores]
        assert false_alarms_per_hour(alarms, times, dt=1.0) <= 1.0
        below = [
            alarms_from_scores(s, np.nextafter(row.threshold, -np.inf)).astype(int) for s in scores
        ]
        assert false_alarms_per_hour(below, times, dt=1.0) > 1.0  # the smallest such one
    # Only 3.5 minutes of D3 are clean: too little to resolve 1 FA/h for the D2 test.
    assert not _row(evaluation, "2", "normal", "cusum").calibration["resolved"]


def test_default_thresholds_and_gamma(sources) -> None:
    config = ProtocolConfig(thresholds="default", gamma=0.9)
    cal = calibration_data("3", sources["3"], sources, config)
    rows = {
        r.detector: r
        for r in evaluate_dataset(sources["3"], ["nis", "nis-window", "quality"], cal, config)
    }
    assert rows["nis"].threshold == Nis.default_threshold
    assert rows["nis-window"].threshold == NisWindow(window=10).default_threshold
    assert rows["nis"].calibration is None and rows["nis"].threshold_rule == "detector default"
    assert rows["quality"].threshold == 0.9


def test_window_length_moves_endpoints_and_indices(sources) -> None:
    ev = evaluate_sources(sources, ["3"], [], config=ProtocolConfig(window=5), tracks=("normal",))
    result = ev.results[0]
    assert result.info["endpoints"] == 632
    assert [(o["onset_window"], o["onset_row"]) for o in result.onsets()] == [
        (138, 142),
        (408, 412),
    ]


def test_split_is_seeded_and_proportional(standin: Episode) -> None:
    split = split_segments(standin, seed=0)
    assert (len(split.train), len(split.validation), len(split.test)) == PAPER_SPLIT
    assert sorted(split.train + split.validation + split.test) == list(range(29))
    assert split_segments(standin, seed=0) == split
    assert split_segments(standin, seed=1) != split
    small = split_segments(handmade_episode(0, duration_s=10, rate_hz=1, segments=3))
    assert (len(small.train), len(small.validation), len(small.test)) == (1, 1, 1)
    with pytest.raises(DataError, match="cannot be split"):
        split_segments(handmade_episode(0, duration_s=10, rate_hz=1, segments=2))


def test_protocol_a_on_a_standin_d1(sources, standin: Episode) -> None:
    config = ProtocolConfig(protocol="a", seed=3)
    all_sources = {"1": standin, **sources}
    ev = evaluate_sources(
        all_sources, None, ["quality", "cusum"], config=config, tracks=("normal",)
    )
    split = split_segments(standin, seed=3)
    report = ev.to_dict()
    assert report["split"] == split.to_dict() and report["protocol"]["protocol"] == "a"
    assert [r.dataset for r in ev.results] == ["1", "2", "3"]
    d1 = ev.results[0]
    assert d1.info["segments"] == list(split.test)
    quality = next(d for d in d1.detectors if d.detector == "quality")
    assert [e["onset_row"] for e in quality.events] == [
        STANDIN_ROWS * k + STANDIN_NORMAL for k in split.test
    ]
    assert all(e["onset_observed"] for e in quality.events)
    for part, segments in (("fit", split.train), ("threshold", split.validation)):
        spans = d1.calibration[part]["stretches"]
        assert [a // STANDIN_ROWS for a, _ in spans] == list(segments)
        assert all(b - a == STANDIN_NORMAL for a, b in spans)
    assert (
        evaluate_sources(
            all_sources, None, ["quality", "cusum"], config=config, tracks=("normal",)
        ).to_dict()
        == report
    )
    other = evaluate_sources(
        all_sources,
        ["1"],
        ["cusum"],
        config=ProtocolConfig(protocol="a", seed=4),
        tracks=("normal",),
    )
    assert other.to_dict()["split"]["test"] != report["split"]["test"]


def test_same_inputs_give_identical_results(sources, evaluation) -> None:
    assert evaluate_sources(sources).to_dict() == evaluation.to_dict()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"protocol": "c"}, "protocol 'c'"),
        ({"window": 0}, "window=0"),
        ({"gamma": 1.5}, "gamma=1.5"),
        ({"target_far_per_hour": 0}, "target_far_per_hour=0"),
        ({"thresholds": "tuned"}, "thresholds='tuned'"),
        ({"seed": -1}, "seed=-1"),
        ({"split": (21, 5)}, "split="),
    ],
)
def test_bad_configuration(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        ProtocolConfig(**kwargs)


def test_bad_requests(sources) -> None:
    with pytest.raises(ConfigError, match="only in protocol \\(a\\)"):
        evaluate_sources(sources, ["1"])
    with pytest.raises(ConfigError, match="needs AV-GPS dataset\\(s\\) 1"):
        evaluate_sources(sources, ["2"], config=ProtocolConfig(protocol="a"))
    with pytest.raises(ConfigError, match="give 1, 2 or 3"):
        evaluate_sources(sources, ["4"])
    with pytest.raises(ConfigError, match="tracks"):
        evaluate_sources(sources, ["3"], tracks=("shiny",))
    with pytest.raises(ConfigError, match="'bound' is a bound"):
        check_detectors(["bound"])
    with pytest.raises(ConfigError, match="unknown detector 'nope'"):
        check_detectors(["nope"])
    assert check_detectors(["cusum", RECORDED_EKF, "cusum"]) == [RECORDED_EKF, "cusum"]

"""Scoring: every metric against hand-computed values, events, FA/h and calibration."""

from __future__ import annotations

import inspect
import math
import warnings

import numpy as np
import pandas as pd
import pytest
from scipy.signal import lfilter

from spoofbench.errors import ConfigError, DataError
from spoofbench.scoring import (
    EVENT_COLUMNS,
    STEP_METRICS,
    AttackEvent,
    CalibrationWarning,
    alarm_onsets,
    alarms_from_scores,
    attack_events,
    bootstrap_median_interval,
    calibrate_threshold,
    clean_hours,
    event_metrics,
    false_alarms_per_hour,
    ranking_metrics,
    resolves,
    step_metrics,
    stretch_slices,
    summarize_events,
    time_matched_auc,
    wilson_interval,
)

NAN = math.nan


def assert_metrics(got: dict, want: dict) -> None:
    assert tuple(got) == STEP_METRICS
    for key, value in want.items():
        if isinstance(value, float) and math.isnan(value):
            assert math.isnan(got[key]), key
        else:
            assert got[key] == pytest.approx(value, abs=1e-12), key


# -- per step ------------------------------------------------------------------------------


def test_time_matched_auc_is_half_for_a_score_that_only_grows_with_time():
    t = np.arange(100.0)
    labels = (t >= 40).astype(int)
    # Per row, "score = t" separates late (attacked) from early frames perfectly …
    assert ranking_metrics(labels, t)["roc_auc"] == 1.0
    # … but against the same time steps of the clean twin it is a coin toss.
    got = time_matched_auc([labels, labels], [t, t], [t, t])
    assert got == pytest.approx({"roc_auc": 0.5, "pr_auc": 0.5}, abs=1e-12)


def test_time_matched_auc_hand_computed():
    labels = [np.array([0, 1, 1]), np.array([1, 1])]
    attacked = [np.array([9.0, 2.0, 5.0]), np.array([4.0, 1.0])]
    clean = [np.array([0.0, 3.0, 1.0]), np.array([0.0, 1.0])]
    # Positives 2, 5, 4, 1; negatives (twin, same rows) 3, 1, 0, 1; row 0 (label 0, score
    # 9) is not used. Pairs won: 2 > {1, 0, 1} = 3; 5 > all = 4; 4 > all = 4; 1 ties two
    # 1s and beats 0 = 2; of 16.
    got = time_matched_auc(labels, attacked, clean)
    assert got["roc_auc"] == pytest.approx(13 / 16)
    no_attack = time_matched_auc([np.array([0, 0])], [np.ones(2)], [np.zeros(2)])
    assert math.isnan(no_attack["roc_auc"]) and math.isnan(no_attack["pr_auc"])
    with pytest.raises(DataError, match=r"clean_list\[0\]: length 1 differs"):
        time_matched_auc([np.array([0, 1])], [np.ones(2)], [np.zeros(1)])


def test_wilson_interval_solves_the_score_equation():
    z = 1.959963984540054
    for k, n in [(2, 20), (3, 4), (10, 20), (1, 3)]:
        low, high = wilson_interval(k, n)
        assert low < k / n < high
        for p0 in (low, high):  # |p̂ − p0| = z √(p0 (1 − p0) / n) at both ends
            assert (k / n - p0) ** 2 == pytest.approx(z * z * p0 * (1 - p0) / n, rel=1e-9)
    # 0 of 20 is not "0.00 exactly": the upper end is z² / (n + z²).
    assert wilson_interval(0, 20) == (0.0, pytest.approx(z * z / (20 + z * z)))
    assert wilson_interval(20, 20) == (pytest.approx(20 / (20 + z * z)), 1.0)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))
    with pytest.raises(DataError, match="k=3 must lie in 0..n=2"):
        wilson_interval(3, 2)


def _brute_force_bootstrap(values, cluster, resamples=2000, seed=0):
    """Resample clusters with the helper's draws, take np.nanmedian of the concatenation."""
    values, cluster = np.asarray(values, float), np.asarray(cluster)
    ids = np.unique(cluster)
    draws = np.random.default_rng(seed).integers(0, len(ids), size=(resamples, len(ids)))
    medians = []
    for row in draws:
        sample = np.concatenate([values[cluster == ids[j]] for j in row])
        if (~np.isnan(sample)).any():
            medians.append(np.nanmedian(sample))
    return tuple(np.percentile(medians, [2.5, 97.5]))


def test_bootstrap_median_interval_resamples_episodes():
    rng = np.random.default_rng(3)
    values = rng.gamma(2.0, 3.0, size=30)
    values[[1, 7, 8]] = np.nan  # missed events: no delay
    cluster = np.repeat(np.arange(15), 2)  # two events per episode stay together
    got = bootstrap_median_interval(values, cluster)
    assert got == pytest.approx(_brute_force_bootstrap(values, cluster), rel=1e-12)
    assert got == bootstrap_median_interval(values, cluster)  # fixed seed: bit-reproducible
    assert got != bootstrap_median_interval(values)  # per-event resampling differs
    assert got[0] < np.nanmedian(values) < got[1]
    # The interval shrinks with more episodes of the same spread.
    many = rng.gamma(2.0, 3.0, size=600)
    assert np.diff(bootstrap_median_interval(many))[0] < np.diff(got)[0] / 2
    assert all(math.isnan(v) for v in bootstrap_median_interval([NAN, NAN]))
    # One detection is no spread: no interval rather than a zero-width one.
    assert all(math.isnan(v) for v in bootstrap_median_interval([3.0, NAN, NAN]))


def test_resolves_is_the_calibration_rule():
    assert resolves(1.0, 1.0) and not resolves(1.0, 0.5) and resolves(4.0, 0.25)


def test_step_metrics_hand_computed():
    labels = [0, 0, 0, 0, 1, 1, 1, 0, 1, 1]
    alarms = [0, 1, 0, 0, 0, 1, 1, 0, 1, 0]
    # TP rows 5, 6, 8; FP row 1; FN rows 4, 9; TN rows 0, 2, 3, 7.
    assert_metrics(
        step_metrics(labels, alarms),
        {
            "n": 10,
            "tp": 3,
            "fp": 1,
            "tn": 4,
            "fn": 2,
            "accuracy": 0.7,
            "precision": 0.75,
            "recall": 0.6,
            "f1": 2 / 3,
            "far": 0.2,
            "fnr": 0.4,
            "roc_auc": NAN,
            "pr_auc": NAN,
        },
    )


def test_auc_hand_computed():
    labels = np.array([0, 0, 1, 1])
    scores = np.array([0.1, 0.4, 0.35, 0.8])
    got = step_metrics(labels, scores >= 0.5, scores)
    # 3 of 4 (positive, negative) pairs ranked right; AP = 0.5·1 + 0.5·(2/3).
    assert got["roc_auc"] == pytest.approx(0.75)
    assert got["pr_auc"] == pytest.approx(0.5 + 1 / 3)
    assert step_metrics([0, 1], [0, 0], [0.5, 0.5])["roc_auc"] == pytest.approx(0.5)


@pytest.mark.parametrize(
    ("labels", "alarms", "scores", "want"),
    [
        pytest.param(
            [0, 0, 0],
            [0, 1, 0],
            [0.1, 0.9, 0.2],
            {
                "tp": 0,
                "fp": 1,
                "tn": 2,
                "fn": 0,
                "accuracy": 2 / 3,
                "precision": 0.0,
                "recall": NAN,
                "f1": 0.0,
                "far": 1 / 3,
                "fnr": NAN,
                "roc_auc": NAN,
                "pr_auc": NAN,
            },
            id="no-positives",
        ),
        pytest.param(
            [0, 0],
            [0, 0],
            [0.1, 0.2],
            {
                "accuracy": 1.0,
                "precision": NAN,
                "recall": NAN,
                "f1": NAN,
                "far": 0.0,
                "fnr": NAN,
                "roc_auc": NAN,
                "pr_auc": NAN,
            },
            id="no-positives-no-alarms",
        ),
        pytest.param(
            [0, 1, 1],
            [0, 0, 0],
            [0.3, 0.2, 0.9],
            {
                "tp": 0,
                "fp": 0,
                "tn": 1,
                "fn": 2,
                "accuracy": 1 / 3,
                "precision": NAN,
                "recall": 0.0,
                "f1": 0.0,
                "far": 0.0,
                "fnr": 1.0,
                "roc_auc": 0.5,
                "pr_auc": 5 / 6,
            },
            id="no-alarms",
        ),
        pytest.param(
            [0, 1, 1, 0, 1],
            [1, 1, 1, 1, 1],
            None,
            {
                "tp": 3,
                "fp": 2,
                "tn": 0,
                "fn": 0,
                "accuracy": 0.6,
                "precision": 0.6,
                "recall": 1.0,
                "f1": 0.75,
                "far": 1.0,
                "fnr": 0.0,
            },
            id="all-alarms",
        ),
        pytest.param(
            [1, 1],
            [1, 0],
            [0.9, 0.1],
            {
                "precision": 1.0,
                "recall": 0.5,
                "far": NAN,
                "fnr": 0.5,
                "roc_auc": NAN,
                "pr_auc": NAN,
            },
            id="all-positives",
        ),
    ],
)
def test_step_metrics_edge_cases(labels, alarms, scores, want):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no sklearn UndefinedMetricWarning either
        assert_metrics(step_metrics(labels, alarms, scores), want)


def test_step_metrics_accepts_bool_arrays():
    got = step_metrics(np.array([False, True]), np.array([True, True]))
    assert (got["tp"], got["fp"]) == (1, 1)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"labels": [0, 1, 1], "alarms": [0, 1]}, r"alarms: length 2 differs .* length 3"),
        ({"labels": [0, 2, 1], "alarms": [0, 1, 1]}, r"labels, row 1: value 2 is not 0 or 1"),
        ({"labels": [0, NAN], "alarms": [0, 1]}, r"labels, row 1: value nan is not 0 or 1"),
        ({"labels": [0, 1], "alarms": [0, 0.5]}, r"alarms, row 1: value 0\.5"),
        ({"labels": [0, 1], "alarms": [0, 1], "scores": [0.1, NAN]}, r"scores, row 1: non-finite"),
        ({"labels": [0, 1], "alarms": [0, 1], "scores": [np.inf, 0]}, r"scores, row 0: non-finite"),
        ({"labels": [0, 1], "alarms": [0, 1], "scores": [0.1]}, r"scores: length 1 differs"),
        ({"labels": [], "alarms": []}, r"labels: empty array"),
        ({"labels": [[0, 1]], "alarms": [[0, 1]]}, r"labels: expected a 1-D array"),
        ({"labels": ["a", "b"], "alarms": [0, 1]}, r"labels: not a numeric array"),
    ],
)
def test_step_metrics_validation(kwargs, match):
    with pytest.raises(DataError, match=match) as err:
        step_metrics(**kwargs)
    assert "\n" not in str(err.value)


def test_alarms_from_scores_is_greater_or_equal():
    np.testing.assert_array_equal(alarms_from_scores([0.5, 1.0, 1.5], 1.0), [False, True, True])
    with pytest.raises(ConfigError, match="threshold=nan"):
        alarms_from_scores([0.5], NAN)
    with pytest.raises(DataError, match="scores, row 0: non-finite"):
        alarms_from_scores([NAN], 1.0)


# -- attack events -------------------------------------------------------------------------

# Two segments. Segment 0 (rows 0–11, dt 0.5 s): events rows 3:6 and 8:11. Segment 1
# (rows 12–19, t from 50 s, dt 0.2 s): events rows 12:15 and 17:20.
SEGMENT = np.array([0] * 12 + [1] * 8)
T = np.concatenate((0.5 * np.arange(12), 50 + 0.2 * np.arange(8)))
LABELS = np.array([0, 0, 0, 1, 1, 1, 0, 0, 1, 1, 1, 0, 1, 1, 1, 0, 0, 1, 1, 1])
ALARMS = np.array([0, 1, 0, 0, 1, 1, 0, 1, 0, 0, 0, 1, 1, 0, 0, 1, 0, 0, 1, 1])
OFFSET = 0.25 * np.arange(20)


def test_alarm_onsets_restart_at_segments():
    np.testing.assert_array_equal(
        np.flatnonzero(alarm_onsets(ALARMS, SEGMENT)), [1, 4, 7, 11, 12, 15, 18]
    )
    # Without segments row 12 continues row 11's alarm.
    np.testing.assert_array_equal(np.flatnonzero(alarm_onsets(ALARMS)), [1, 4, 7, 11, 15, 18])


def test_attack_events():
    assert attack_events(LABELS, T, SEGMENT) == [
        AttackEvent(0, 3, 6, 0, 1.5),
        AttackEvent(0, 8, 11, 6, 4.0),
        AttackEvent(1, 12, 15, 12, 50.0),
        AttackEvent(1, 17, 20, 15, 51.0),
    ]
    # A run that crosses a segment boundary is two events; without t, onset_s is NaN.
    events = attack_events([0, 1, 1, 1, 0], segment=[0, 0, 1, 1, 1])
    assert [(e.segment, e.start, e.stop, e.normal_start) for e in events] == [
        (0, 1, 2, 0),
        (1, 2, 4, 2),
    ]
    assert all(math.isnan(e.onset_s) for e in events)
    assert attack_events([0, 0, 0]) == []


def test_event_metrics_hand_computed():
    table = event_metrics(LABELS, ALARMS, T, SEGMENT, offset_norm=OFFSET)
    assert tuple(table.columns) == EVENT_COLUMNS
    want = pd.DataFrame(
        {
            "segment": [0, 0, 1, 1],
            "onset_row": [3, 8, 12, 17],
            "stop_row": [6, 11, 15, 20],
            "onset_s": [1.5, 4.0, 50.0, 51.0],
            # Event 2 is missed: its only nearby alarms are before onset (row 7) and after it
            # ends (row 11). Event 3 is caught at its onset, the segment's first frame.
            "detected": [True, False, True, True],
            "detection_row": pd.array([4, None, 12, 18], dtype="Int64"),
            "detection_s": [2.0, NAN, 50.0, 51.2],
            "delay_steps": pd.array([1, None, 0, 1], dtype="Int64"),
            "delay_s": [0.5, NAN, 0.0, 0.2],
            "offset_at_detection_m": [1.0, NAN, 3.0, 4.5],
            # Onsets at rows 1 (before event 1), 7 (between events 1 and 2), 15 (before 4).
            "alarms_before_onset": [1, 1, 0, 1],
        }
    )
    pd.testing.assert_frame_equal(table, want, check_exact=False, atol=1e-12)


def test_event_summary():
    summary = summarize_events(event_metrics(LABELS, ALARMS, T, SEGMENT, offset_norm=OFFSET))
    points = {k: v for k, v in summary.items() if not k.endswith(("_low", "_high"))}
    assert points == pytest.approx(
        {
            "n_events": 4,
            "n_detected": 3,
            "n_missed": 1,
            "detection_rate": 0.75,
            "median_delay_s": 0.2,
            "median_delay_steps": 1.0,
            "median_offset_at_detection_m": 3.0,
            "alarms_before_onset": 3,
        }
    )
    # Every interval is there, and is the one helper's on the detected events.
    assert (summary["detection_rate_low"], summary["detection_rate_high"]) == wilson_interval(3, 4)
    delays, offsets = [0.5, NAN, 0.0, 0.2], [1.0, NAN, 3.0, 4.5]
    assert (summary["median_delay_s_low"], summary["median_delay_s_high"]) == (
        bootstrap_median_interval(delays)
    )
    assert (
        summary["median_offset_at_detection_m_low"],
        summary["median_offset_at_detection_m_high"],
    ) == bootstrap_median_interval(offsets)
    assert 0.0 <= summary["median_delay_s_low"] <= 0.2 <= summary["median_delay_s_high"] <= 0.5


def test_alarm_raised_before_onset_detects_at_onset():
    t = np.arange(6.0)
    table = event_metrics([0, 0, 0, 1, 1, 0], [0, 1, 1, 1, 0, 0], t)
    row = table.iloc[0]
    assert (row["detected"], row["detection_row"], row["delay_steps"], row["delay_s"]) == (
        True,
        3,
        0,
        0.0,
    )
    assert row["alarms_before_onset"] == 1  # the latched alarm is still a false alarm
    assert math.isnan(row["offset_at_detection_m"])  # no offset_norm given


def test_alarm_after_event_end_is_not_a_detection():
    table = event_metrics([0, 1, 1, 0, 0], [0, 0, 0, 1, 1], np.arange(5.0))
    assert not table["detected"].iloc[0]
    assert table["detection_row"].isna().all() and table["delay_s"].isna().all()


def test_event_metrics_without_events():
    table = event_metrics([0, 0, 0], [0, 1, 0], [0.0, 1.0, 2.0])
    assert len(table) == 0 and tuple(table.columns) == EVENT_COLUMNS
    summary = summarize_events(table)
    assert (summary["n_events"], summary["n_missed"], summary["alarms_before_onset"]) == (0, 0, 0)
    assert math.isnan(summary["detection_rate"]) and math.isnan(summary["median_delay_s"])


def test_summary_pools_episodes_and_ignores_unknown_offsets():
    a = event_metrics([0, 1, 1], [0, 0, 1], [0.0, 1.0, 2.0], offset_norm=[0, NAN, NAN])
    b = event_metrics([0, 1, 1], [0, 1, 1], [0.0, 1.0, 2.0], offset_norm=[0, 2.0, 3.0])
    summary = summarize_events(pd.concat([a, b], ignore_index=True))
    assert summary["median_delay_s"] == pytest.approx(0.5)
    assert summary["median_offset_at_detection_m"] == pytest.approx(2.0)


@pytest.mark.parametrize(
    ("args", "kwargs", "match"),
    [
        (([0, 1], [0, 1], [0.0, 0.0]), {}, r"t, row 1: time does not increase"),
        (([0, 1], [0, 1], [0.0, NAN]), {}, r"t, row 1: non-finite"),
        (([0, 1], [0, 1], [0.0]), {}, r"t: length 1 differs"),
        (([0, 1], [0, 1], [0.0, 1.0]), {"segment": [0]}, r"segment: length 1"),
        (
            ([0, 1], [0, 1], [0.0, 1.0]),
            {"offset_norm": [0.0, -1.0]},
            r"offset_norm, row 1: negative magnitude",
        ),
    ],
)
def test_event_metrics_validation(args, kwargs, match):
    with pytest.raises(DataError, match=match):
        event_metrics(*args, **kwargs)


def test_event_metrics_time_may_restart_in_a_new_segment():
    table = event_metrics([0, 1, 0, 1], [0, 1, 0, 1], [5.0, 6.0, 0.0, 1.0], [0, 0, 1, 1])
    assert list(table["onset_s"]) == [6.0, 1.0]


def test_summarize_events_rejects_other_tables():
    with pytest.raises(DataError, match="events table lacks column"):
        summarize_events(pd.DataFrame({"detected": [True]}))


# -- false alarms per hour ---------------------------------------------------------------


def test_false_alarms_per_hour_hand_computed():
    a1 = np.zeros(600, dtype=bool)  # 600 frames at 1 Hz = 600 s
    a1[0:3] = a1[100:106] = a1[599] = True  # 3 onsets (frame 0 counts)
    a2 = np.zeros(2400, dtype=bool)  # 2400 frames at 2 Hz = 1200 s
    a2[0:5] = a2[1000:1011] = True  # 2 onsets; frame 0 counts though a1 ended alarmed
    t1, t2 = np.arange(600.0), 0.5 * np.arange(2400)
    assert false_alarms_per_hour([a1, a2], [t1, t2]) == pytest.approx(5 / 0.5)
    assert false_alarms_per_hour(a1, t1) == pytest.approx(3 / (600 / 3600))
    assert false_alarms_per_hour([np.zeros(10)], [np.arange(10.0)]) == 0.0


def test_stretches_are_runs_of_kept_rows_inside_one_segment():
    keep = np.array([1, 1, 0, 1, 1, 1, 1, 0, 0, 1], dtype=bool)
    seg = np.array([0, 0, 0, 0, 0, 1, 1, 1, 2, 2])
    assert stretch_slices(keep, seg) == [slice(0, 2), slice(3, 5), slice(5, 7), slice(9, 10)]
    assert stretch_slices(np.zeros(4, dtype=bool), np.zeros(4)) == []
    assert stretch_slices(np.zeros(0, dtype=bool), np.zeros(0)) == []


@pytest.mark.filterwarnings("ignore::spoofbench.scoring.CalibrationWarning")
def test_clean_hours_is_the_rule_false_alarms_and_calibration_count_by():
    # a stretch lasts t[-1] - t[0] + dt: a 2 s step inside counts as driving, each
    # stretch adds one period at its end
    t1, t2 = np.array([0.0, 1.0, 3.0, 4.0]), np.array([10.0, 11.0])
    assert clean_hours([t1, t2], dt=1.0) == pytest.approx((5.0 + 2.0) / 3600)
    assert clean_hours([t1, t2]) == pytest.approx((5.0 + 2.0) / 3600)  # median step 1 s
    alarms = [np.array([1, 0, 0, 0]), np.array([0, 1])]
    assert false_alarms_per_hour(alarms, [t1, t2], dt=1.0) == pytest.approx(
        2 / clean_hours([t1, t2], dt=1.0)
    )
    cal = calibrate_threshold([np.zeros(4), np.zeros(2)], [t1, t2], 1.0, dt=1.0)
    assert cal.hours == clean_hours([t1, t2], dt=1.0)
    with pytest.raises(ConfigError, match="dt=0"):
        clean_hours([t1], dt=0)
    with pytest.raises(DataError, match=r"t_list\[0\], row 2: time does not increase"):
        clean_hours([[0.0, 1.0, 1.0]], dt=1.0)


def test_false_alarms_per_hour_dt_and_errors():
    assert false_alarms_per_hour([[1]], [[0.0]], dt=36.0) == pytest.approx(100.0)
    with pytest.raises(DataError, match=r"t_list\[0\]: a single frame has no duration"):
        false_alarms_per_hour([[1]], [[0.0]])
    with pytest.raises(ConfigError, match="dt=-1"):
        false_alarms_per_hour([[1]], [[0.0]], dt=-1)
    with pytest.raises(DataError, match="alarms_list has 2 episodes but t_list has 1"):
        false_alarms_per_hour([[0], [1]], [[0.0]])
    with pytest.raises(DataError, match="no episodes given"):
        false_alarms_per_hour([], [])
    with pytest.raises(DataError, match=r"t_list\[1\], row 2: time does not increase"):
        false_alarms_per_hour([[0, 0], [0, 0, 0]], [[0.0, 1.0], [0.0, 1.0, 1.0]])


# -- calibration ---------------------------------------------------------------------------


def brute_onsets(scores: list[np.ndarray], threshold: float) -> int:
    return sum(int(alarm_onsets(alarms_from_scores(s, threshold)).sum()) for s in scores)


@pytest.mark.parametrize("seed", range(20))
def test_calibration_rule_against_brute_force(seed):
    """Every threshold ≥ the result keeps the budget; the next lower level breaks it.

    The onset count is constant between consecutive score levels, so checking the levels
    checks every threshold. Budgets of 0.5–30 alarms land the result on every level from
    "above the maximum" to "the minimum" across these seeds.
    """
    rng = np.random.default_rng(seed)
    scores = [
        rng.integers(0, 8, size=int(rng.integers(1, 40))).astype(float) for _ in range(5)
    ]  # integer scores: many ties
    times = [np.arange(len(s), dtype=float) for s in scores]
    hours = sum(len(s) for s in scores) / 3600
    target = float(rng.uniform(0.5, 30)) / hours
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CalibrationWarning)
        cal = calibrate_threshold(scores, times, target, dt=1.0)
    budget = target * hours
    levels = np.unique(np.concatenate(scores))
    assert all(brute_onsets(scores, v) <= budget for v in levels[levels >= cal.threshold])
    below = levels[levels < cal.threshold]
    if len(below):
        assert brute_onsets(scores, below.max()) > budget
    else:
        assert cal.threshold == levels.min()
    assert cal.n_false_alarms == brute_onsets(scores, cal.threshold)
    assert cal.hours == pytest.approx(hours)
    assert cal.achieved_per_hour == pytest.approx(
        false_alarms_per_hour([alarms_from_scores(s, cal.threshold) for s in scores], times, dt=1.0)
    )


def test_calibration_handles_non_monotone_onset_counts():
    # Thresholds in (1, 5] give 3 onsets, ≤ 1 gives one merged alarm, > 5 gives none.
    scores, t = [np.array([5.0, 1, 5, 1, 5])], [np.arange(5.0)]
    per_onset = 3600 / 5  # one onset in these 5 s is 720 per hour
    cal = calibrate_threshold(scores, t, target_per_hour=1.5 * per_onset)
    assert cal.threshold == np.nextafter(5.0, np.inf)  # not 1.0, where the count is 1
    assert (cal.n_false_alarms, cal.achieved_per_hour, cal.resolved) == (0, 0.0, True)
    cal = calibrate_threshold(scores, t, target_per_hour=3 * per_onset)
    assert (cal.threshold, cal.n_false_alarms) == (1.0, 1)
    assert cal.achieved_per_hour == pytest.approx(per_onset)


def test_calibration_segments_are_independent():
    # Two stretches that each end/start high: one stretch would merge them into one alarm.
    cal = calibrate_threshold(
        [np.array([0.0, 2.0]), np.array([2.0, 0.0])],
        [np.arange(2.0), np.arange(2.0)],
        target_per_hour=3600 / 4,
    )
    assert cal.threshold == np.nextafter(2.0, np.inf)  # 2 onsets > budget 1
    cal = calibrate_threshold(
        [np.array([0.0, 2.0, 2.0, 0.0])], [np.arange(4.0)], target_per_hour=3600 / 4
    )
    assert cal.threshold == 0.0


def ar1_episodes(
    seed_seq: np.random.SeedSequence, n_episodes: int, n: int, phi: float = 0.9
) -> list[np.ndarray]:
    """A stationary unit-variance AR(1) score per episode, seeded."""
    rng = np.random.default_rng(seed_seq)
    out = []
    for _ in range(n_episodes):
        noise = rng.standard_normal(n) * math.sqrt(1 - phi**2)
        x, _ = lfilter([1.0], [1.0, -phi], noise, zi=[phi * rng.standard_normal()])
        out.append(x)
    return out


@pytest.mark.parametrize(("target", "hours"), [(1.0, 100), (10.0, 20)])
def test_calibration_hits_target_on_held_out_clean_data(target, hours):
    """Calibrate on one seed's clean scores, count false alarms on a disjoint seed's.

    Both counts are near-Poisson with mean target × hours, so the held-out rate over the
    target has relative s.d. ≈ sqrt(2 / (target × hours)) (0.14 for 100 alarms; measured
    0.141 over 200 seed pairs). The tolerance is 3.5 of those: ±50 % for 1/h over 100 h.
    """
    n = 1800  # 30-minute episodes at 1 Hz
    n_episodes = hours * 3600 // n
    cal_seed, test_seed = np.random.SeedSequence(2024).spawn(2)
    times = [np.arange(n, dtype=float)] * n_episodes
    cal = calibrate_threshold(ar1_episodes(cal_seed, n_episodes, n), times, target)
    assert cal.hours == pytest.approx(hours) and cal.n_episodes == n_episodes
    assert cal.resolved and cal.achieved_per_hour <= target
    held_out = ar1_episodes(test_seed, n_episodes, n)
    rate = false_alarms_per_hour([alarms_from_scores(s, cal.threshold) for s in held_out], times)
    tolerance = 3.5 * math.sqrt(2 / (target * hours))
    assert abs(rate / target - 1) <= tolerance, (rate, cal)


def test_calibration_is_deterministic():
    seq = np.random.SeedSequence(7)
    scores = ar1_episodes(seq, 4, 900)
    times = [np.arange(900.0)] * 4
    assert calibrate_threshold(scores, times, 4.0) == calibrate_threshold(scores, times, 4.0)


def test_calibration_never_sees_labels():
    params = list(inspect.signature(calibrate_threshold).parameters)
    assert params == ["clean_scores", "clean_t", "target_per_hour", "dt"]


def test_calibration_warns_when_data_are_too_short():
    scores = [np.array([0.1, 3.0, 0.2] * 240)]  # 720 s = 0.2 h at 1 Hz
    with pytest.warns(CalibrationWarning, match="0.2 h of clean data cannot resolve 1 false"):
        cal = calibrate_threshold(scores, [np.arange(720.0)], 1.0)
    assert not cal.resolved and cal.threshold > 3.0 and cal.n_false_alarms == 0
    assert cal.hours == pytest.approx(0.2)


@pytest.mark.parametrize(
    ("scores", "times", "target", "error", "match"),
    [
        ([[0.0, NAN]], [[0.0, 1.0]], 1.0, DataError, r"clean_scores\[0\], row 1: non-finite"),
        (
            [[0.0], [1.0, 2.0]],
            [[0.0], [0.0, 1.0]],
            1.0,
            DataError,
            r"clean_t\[0\]: a single frame has no duration",
        ),
        ([[0.0, 1.0]], [[0.0, 1.0], [0.0]], 1.0, DataError, "clean_scores has 1 episodes"),
        ([[0.0, 1.0]], [[0.0]], 1.0, DataError, r"clean_t\[0\]: length 1 differs"),
        ([[0.0, 1.0]], [[0.0, 1.0]], 0.0, ConfigError, "target_per_hour=0.0"),
        ([[0.0, 1.0]], [[0.0, 1.0]], NAN, ConfigError, "target_per_hour=nan"),
        ([], [], 1.0, DataError, "clean_scores: no episodes given"),
    ],
)
def test_calibration_validation(scores, times, target, error, match):
    with pytest.raises(error, match=match):
        calibrate_threshold(scores, times, target)


def test_the_aucs_are_scikit_learns_bit_for_bit():
    # spoofbench computes them itself (importing sklearn.metrics costs ~0.8 s of every
    # run's start-up); scikit-learn stays the reference, with ties, few positives and
    # constant stretches as detectors' scores have them.
    from sklearn.metrics import average_precision_score, roc_auc_score

    from spoofbench.scoring import ranking_metrics

    rng = np.random.default_rng(7)
    for trial in range(400):
        n = int(rng.integers(2, 2000))
        y = (rng.random(n) < rng.uniform(0.01, 0.99)).astype(np.int8)
        if not 0 < y.sum() < n:
            continue
        shapes = (
            rng.normal(size=n),
            np.round(rng.normal(size=n), 1),
            rng.integers(0, 3, n).astype(float),
            np.where(rng.random(n) < 0.5, 0.0, rng.exponential(size=n)),
        )
        s = shapes[trial % 4] + y * rng.random() * (trial % 4 != 2)
        got = ranking_metrics(y, s)
        assert got["roc_auc"] == roc_auc_score(y, s), trial
        assert got["pr_auc"] == average_precision_score(y, s), trial

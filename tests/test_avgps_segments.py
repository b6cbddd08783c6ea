"""Segmentation and time rules on constructed data (gaps, resets, dates, ties, stamps)."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pandas as pd
import pytest
from avgps_support import D3, csv_lines, needs_data, set_field, write_csv

from spoofbench.datasets.avgps import (
    SegmentRules,
    break_ties,
    clock_seconds,
    load_avgps,
    segment_rows,
)
from spoofbench.errors import ConfigError, DataError

DAY = 86400.0


def _clock(*stamps: float) -> np.ndarray:
    return np.array(stamps, dtype=float)


def test_gap_rule() -> None:
    clock = _clock(0, 1, 2, 4, 5, 11, 12, 18)  # steps 1 1 2 1 6 1 6
    run = np.arange(8.0)
    assert segment_rows(clock, run).tolist() == [0, 0, 0, 0, 0, 1, 1, 2]
    assert segment_rows(clock, run, SegmentRules(max_gap_s=6)).tolist() == [0] * 8
    assert segment_rows(clock, run, SegmentRules(max_gap_s=1)).tolist() == [0, 0, 0, 1, 1, 2, 2, 3]
    assert segment_rows(clock, run, SegmentRules(max_gap_s=math.inf)).max() == 0


def test_clock_backwards_always_splits() -> None:
    clock = _clock(10, 11, 12, 5, 6)
    rules = SegmentRules(max_gap_s=math.inf, split_on_date_change=False, split_on_run_reset=False)
    assert segment_rows(clock, np.zeros(5), rules).tolist() == [0, 0, 0, 1, 1]


def test_date_change_rule() -> None:
    # Midnight crossing: one second apart, but another date.
    clock = _clock(DAY - 2, DAY - 1, DAY, DAY + 1)
    run = np.arange(4.0)
    assert segment_rows(clock, run).tolist() == [0, 0, 1, 1]
    assert segment_rows(clock, run, SegmentRules(split_on_date_change=False)).max() == 0


def test_run_time_reset_rule() -> None:
    clock = _clock(0, 1, 2, 3, 4)
    run = _clock(100, 101, 0, 0, 1)  # Run Time restarts (and may stick at 0)
    assert segment_rows(clock, run).tolist() == [0, 0, 1, 1, 1]
    assert segment_rows(clock, run, SegmentRules(split_on_run_reset=False)).max() == 0


@pytest.mark.parametrize("bad", [0.5, 0, -1, float("nan"), "5", True])
def test_rules_are_checked(bad: object) -> None:
    with pytest.raises(ConfigError, match="max_gap_s"):
        SegmentRules(max_gap_s=bad)  # type: ignore[arg-type]


def test_rules_flags_are_checked() -> None:
    with pytest.raises(ConfigError, match="split_on_date_change"):
        SegmentRules(split_on_date_change=1)  # type: ignore[arg-type]


def test_ties_move_inside_their_second_causally() -> None:
    clock = _clock(12, 14, 14, 16, 17, 17, 17, 18)
    t, moved = break_ties(clock, np.zeros(8, dtype=int))
    assert moved.tolist() == [2, 5, 6]
    np.testing.assert_allclose(t, [12, 14, 14.5, 16, 17, 17.5, 17.75, 18])
    assert (np.diff(t) > 0).all() and ((t >= clock) & (t < clock + 1)).all()
    # Causal: a row's time depends only on earlier rows.
    t_prefix, _ = break_ties(clock[:6], np.zeros(6, dtype=int))
    np.testing.assert_array_equal(t_prefix, t[:6])


def test_equal_stamps_across_segments_are_not_ties() -> None:
    t, moved = break_ties(_clock(5, 5), np.array([0, 1]))
    assert moved.size == 0 and t.tolist() == [5, 5]


def _stamps(times: list[str | None], dates: list[str | None]) -> pd.DataFrame:
    return pd.DataFrame(
        {"Clock Time": pd.Series(times, dtype=object), "Clock Date": pd.Series(dates, dtype=object)}
    )


def test_clock_seconds_and_filled_first_row() -> None:
    raw = _stamps(
        [None, "10:55:59", "10:56:00", "0:00:01"], [None, "5/24/2022", "5/24/2022", "5/25/2022"]
    )
    clock, filled = clock_seconds(raw, "x.csv")
    base = (pd.Timestamp("2022-05-24 10:55:59") - pd.Timestamp("1970-01-01")).total_seconds()
    np.testing.assert_array_equal(clock - base, [-1, 0, 1, 13 * 3600 + 4 * 60 + 2])
    assert filled.tolist() == [0]


@pytest.mark.parametrize(
    ("times", "dates", "where"),
    [
        (
            [None, None, "10:00:00"],
            [None, None, "5/24/2022"],
            "'Clock Time': 2 missing stamp.* data rows 0, 1 ",
        ),  # two in a row
        (
            ["10:00:00", None],
            ["5/24/2022", None],
            "'Clock Time': 1 missing stamp.* data row 1 ",
        ),  # on the last row
        (
            ["10:00:00", "10:00:01"],
            ["5/24/2022", None],
            "'Clock Date': 1 empty value.* data row 1 ",
        ),  # only one of the two fields
        (
            ["10:00:00", "10:61:00"],
            ["5/24/2022", "5/24/2022"],
            "'Clock Time': 1 unparsable time.*'10:61:00'.* data row 1 ",
        ),
        (
            ["10:00:00", "25:00:00"],
            ["5/24/2022", "5/24/2022"],
            "'Clock Time': 1 unparsable time.*'25:00:00'.* data row 1 ",
        ),
        (
            ["10:00:00", "10:00:01"],
            ["5/24/2022", "2/30/2022"],
            "'Clock Date': 1 unparsable date.*'2/30/2022'.* data row 1 ",
        ),
    ],
)
def test_bad_stamps(times, dates, where) -> None:
    with pytest.raises(DataError, match=rf"^x\.csv: column {where}"):
        clock_seconds(_stamps(times, dates), "x.csv")


@needs_data
def test_rules_on_a_constructed_file(tmp_path) -> None:
    """Real D3 rows with a gap, a date change and a Run Time reset cut into them."""
    lines = csv_lines(D3)
    header, rows = lines[0], lines[1:41]
    stamp = pd.Timestamp("2022-05-24 10:00:00")
    out = []
    for i, line in enumerate(rows):
        k = i + (10 if i >= 10 else 0)  # 10 s gap before row 10
        when = stamp + pd.Timedelta(seconds=k)
        if i >= 20:  # next day from row 20 on
            when += pd.Timedelta(days=1)
        run = i if i < 30 else i - 30  # Run Time resets at row 30
        line = set_field(line, header, "Clock Time", when.strftime("%H:%M:%S"))
        line = set_field(line, header, "Clock Date", f"{when.month}/{when.day}/{when.year}")
        line = set_field(line, header, "Run Time", f"0:{run // 60:02d}:{run % 60:02d}")
        out.append(line)
    path = write_csv(tmp_path / "built.csv", [header, *out])
    starts = [s["start_row"] for s in load_avgps(path).meta["segments"]]
    assert starts == [0, 10, 20, 30]
    loose = SegmentRules(max_gap_s=20, split_on_date_change=False, split_on_run_reset=False)
    # Without the date rule the day jump is still a (huge) gap; at 20 s the 10 s gap is not.
    assert [s["start_row"] for s in load_avgps(path, segment_rules=loose).meta["segments"]] == [
        0,
        20,
    ]
    ep = load_avgps(path, segment_rules=SegmentRules(split_on_run_reset=False))
    assert [s["start_row"] for s in ep.meta["segments"]] == [0, 10, 20]
    assert ep.meta["segment_rules"] == {
        "max_gap_s": 5.0,
        "split_on_date_change": True,
        "split_on_run_reset": False,
    }


@needs_data
def test_one_row_segment(tmp_path) -> None:
    """A segment of a single row (gaps on both sides) loads cleanly, with zero derivatives."""
    lines = csv_lines(D3)
    header, rows = lines[0], lines[2:12]
    stamp = pd.Timestamp("2022-05-24 10:00:00")
    out = []
    for i, line in enumerate(rows):
        when = stamp + pd.Timedelta(seconds=i + 10 * (i >= 5) + 10 * (i >= 6))
        out.append(set_field(line, header, "Clock Time", when.strftime("%H:%M:%S")))
    path = write_csv(tmp_path / "one.csv", [header, *out])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ep = load_avgps(path)
    assert [s["rows"] for s in ep.meta["segments"]] == [5, 1, 4]
    assert ep.frame.loc[5, ["t", "yaw_rate", "accel_long", "accel_lat"]].tolist() == [0] * 4

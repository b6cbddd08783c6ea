"""Curve rows, the minimum detectable rate and the curve figures (spoofbench.curves,
spoofbench.figures): the horizon and Wilson bands, the monotone envelope, a PNG that opens
with its CSV equal to the curve, the bound dashed and never ranked, the same bytes twice."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from spoofbench.curves import (
    CURVE_COLUMNS,
    DEFAULT_HORIZON_S,
    MDR_PROBABILITY,
    curve_rows,
    minimum_detectable_rate,
    read_curve,
)
from spoofbench.errors import ConfigError
from spoofbench.evaluation import DetectorResult
from spoofbench.figures import curve_figure, plot_curve
from spoofbench.harm import OFF_ROAD_M
from spoofbench.scoring import wilson_interval

#: The columns issue 12's shared spec fixes for a curve row, in order.
SPEC_COLUMNS = [
    "rate",
    "detector",
    "is_bound",
    "bound_status",
    "error",
    "n_events",
    "detection_rate",
    "detection_rate_low",
    "detection_rate_high",
    "detected_within_horizon",
    "detected_within_horizon_low",
    "detected_within_horizon_high",
    "median_delay_s",
    "median_delay_s_low",
    "median_delay_s_high",
    "delay_q25_s",
    "delay_q75_s",
    "median_offset_m",
    "offset_q25_m",
    "offset_q75_m",
    "false_alarms_per_h",
    "threshold",
    "before_harm",
    "before_harm_low",
    "before_harm_high",
    "median_harm_margin_s",
]


def _result(
    name: str,
    delays: list[float | None],
    *,
    bound: bool = False,
    status: str | None = None,
    error: str | None = None,
    scale: float = 1.0,
) -> DetectorResult:
    """A judged detector whose events have these delays (None: missed); the offset at
    detection is ``scale`` × the delay (a ramp of rate ``scale``)."""
    records = [
        {
            "detected": d is not None,
            "delay_s": d,
            "offset_at_detection_m": None if d is None else scale * d,
        }
        for d in delays
    ]
    hit = [d for d in delays if d is not None]
    n = len(delays)
    low, high = wilson_interval(len(hit), n) if n else (math.nan, math.nan)
    events = (
        {}
        if error
        else {
            "n_events": n,
            "detection_rate": len(hit) / n,
            "detection_rate_low": low,
            "detection_rate_high": high,
            "median_delay_s": float(np.median(hit)) if hit else math.nan,
            "median_delay_s_low": min(hit, default=math.nan),
            "median_delay_s_high": max(hit, default=math.nan),
            "median_offset_at_detection_m": scale * float(np.median(hit)) if hit else math.nan,
        }
    )
    return DetectorResult(
        name=name,
        is_bound=bound,
        bound_status=(status or "bound") if bound else None,
        threshold=2.5,
        events=events,
        event_records=[] if error else records,
        false_alarms_per_hour=0.5,
        error=error,
    )


def _curve(horizon_s: float = DEFAULT_HORIZON_S) -> pd.DataFrame:
    """Three rates, cusum slowing down as the rate falls, the bound fast, one failure."""
    by_rate = {}
    for rate in (0.5, 0.1, 2.0):  # not in order: rows come out by rate
        slow = 1.0 / rate
        by_rate[rate] = [
            _result("cusum", [3 * slow, 5 * slow, None, 8 * slow], scale=rate),
            _result("nis", [None, None, 40.0, None], scale=rate),
            _result("broken", [], error="detector 'broken' failed to fit: boom"),
            _result("bound", [0.1 * slow, 0.2 * slow, 0.3 * slow, 0.4 * slow], bound=True),
        ]
    return curve_rows(by_rate, horizon_s=horizon_s)


def test_curve_rows_have_the_spec_columns_and_one_row_per_rate_and_detector():
    curve = _curve()
    assert list(curve.columns) == SPEC_COLUMNS == list(CURVE_COLUMNS)
    assert curve["rate"].tolist() == [0.1] * 4 + [0.5] * 4 + [2.0] * 4
    assert curve["detector"].tolist()[:4] == ["cusum", "nis", "broken", "bound"]
    broken = curve[curve["detector"] == "broken"].iloc[0]
    assert broken["error"] == "detector 'broken' failed to fit: boom" and broken["n_events"] == 0
    assert math.isnan(broken["detected_within_horizon"]) and math.isnan(broken["median_delay_s"])
    assert curve[curve["detector"] == "bound"]["is_bound"].all()
    assert set(curve[curve["detector"] == "bound"]["bound_status"]) == {"bound"}
    assert set(curve[curve["detector"] == "cusum"]["bound_status"]) == {""}


def test_detected_within_horizon_counts_only_detections_within_it_with_a_wilson_band():
    # cusum at rate 0.1: delays 30, 50, missed, 80 s
    for horizon, within in ((20.0, 0), (30.0, 1), (60.0, 2), (100.0, 3)):
        curve = _curve(horizon)
        row = curve[(curve["detector"] == "cusum") & (curve["rate"] == 0.1)].iloc[0]
        assert row["detected_within_horizon"] == within / 4
        low, high = wilson_interval(within, 4)
        assert (row["detected_within_horizon_low"], row["detected_within_horizon_high"]) == (
            low,
            high,
        )
        assert row["detection_rate"] == 0.75  # the horizon does not touch the plain rate
    row = _curve().query("detector == 'cusum' and rate == 0.1").iloc[0]
    q25, q75 = np.percentile([30.0, 50.0, 80.0], [25, 75])
    assert (row["delay_q25_s"], row["delay_q75_s"]) == (q25, q75)  # over detected events
    assert row["offset_q25_m"] == pytest.approx(0.1 * q25)
    with pytest.raises(ConfigError, match="horizon_s"):
        curve_rows({0.1: []}, horizon_s=0)


def _shares(**by_detector: dict[float, float]) -> pd.DataFrame:
    rows = [
        {"rate": r, "detector": name, "detected_within_horizon": p}
        for name, shares in by_detector.items()
        for r, p in shares.items()
    ]
    return pd.DataFrame(rows)


def test_mdr_is_the_lowest_rate_of_the_monotone_envelope():
    curve = _shares(
        # caught at 0.05 by luck, missed at 0.1: the envelope starts at 0.2
        lucky={0.05: 0.95, 0.1: 0.5, 0.2: 0.92, 0.5: 1.0},
        steady={0.05: 0.2, 0.1: 0.9, 0.2: 0.95, 0.5: 1.0},
        short={0.05: 0.0, 0.1: 0.3, 0.2: 0.6, 0.5: 0.85},
        failed={0.05: math.nan, 0.1: math.nan, 0.2: math.nan, 0.5: math.nan},
        dip_at_top={0.05: 1.0, 0.1: 1.0, 0.2: 1.0, 0.5: 0.8},
    )
    assert MDR_PROBABILITY == 0.9
    assert minimum_detectable_rate(curve) == {
        "lucky": 0.2,
        "steady": 0.1,
        "short": None,
        "failed": None,
        "dip_at_top": None,
    }
    assert minimum_detectable_rate(curve, p=0.5)["lucky"] == 0.05
    # rows in any order give the same answer
    shuffled = curve.sample(frac=1.0, random_state=3)
    assert minimum_detectable_rate(shuffled) == minimum_detectable_rate(curve)
    # on curve_rows' own output: the bound (0.4·(1/rate) s at most) is in time everywhere
    mdr = minimum_detectable_rate(_curve())
    assert mdr == {"cusum": None, "nis": None, "broken": None, "bound": 0.1}
    assert minimum_detectable_rate(_curve(100.0))["cusum"] is None  # 3 of 4 < 0.9
    assert minimum_detectable_rate(_curve(100.0), p=0.75)["cusum"] == 0.1


@pytest.mark.parametrize("what", ["delay", "detection", "offset"])
def test_plot_writes_a_png_that_opens_and_the_csv_of_the_curve(tmp_path, what):
    import matplotlib.image

    curve = _curve()
    path = plot_curve(curve, what, tmp_path / f"curve-{what}.png", "ramp on highway")
    assert path == tmp_path / f"curve-{what}.png"
    image = matplotlib.image.imread(path)
    assert image.shape[:2] == (480, 800) and image.std() > 0  # something is drawn
    pd.testing.assert_frame_equal(read_curve(path.with_suffix(".csv")), curve)


def test_the_bound_is_dashed_black_and_labelled_unranked_and_harm_lines_are_drawn():
    curve = _curve()
    lines = {line.get_label(): line for line in curve_figure(curve, "delay", "t").axes[0].lines}
    bound = lines["bound (not ranked)"]
    assert bound.get_linestyle() == "--" and bound.get_color() == "black"
    assert lines["broken (failed)"] is not None
    others = [line for label, line in lines.items() if "not ranked" not in label]
    assert others and all(line.get_linestyle() == "-" for line in others)
    assert len({line.get_color() for line in others}) == len(others)
    # x is the rate on a log axis
    assert curve_figure(curve, "delay", "t").axes[0].get_xscale() == "log"
    offset = {ln.get_label(): ln for ln in curve_figure(curve, "offset", "t").axes[0].lines}
    harm = [ln for label, ln in offset.items() if label.startswith("harm threshold")]
    assert len(harm) == 1 and set(harm[0].get_ydata()) == {OFF_ROAD_M}
    detection = curve_figure(curve, "detection", "t").axes[0].lines
    assert [ln for ln in detection if set(ln.get_ydata()) == {MDR_PROBABILITY}]
    referenced = curve.assign(bound_status=curve["bound_status"].replace("bound", "reference: x"))
    labels = [ln.get_label() for ln in curve_figure(referenced, "delay", "t").axes[0].lines]
    assert "bound (reference, not ranked)" in labels


def test_the_same_curve_gives_the_same_bytes(tmp_path):
    curve = _curve()
    first = plot_curve(curve, "delay", tmp_path / "a.png", "same").read_bytes()
    second = plot_curve(curve, "delay", tmp_path / "b.png", "same").read_bytes()
    assert first == second
    assert b"tIME" not in first and b"Software" not in first  # no stamp of when or what
    other = curve.assign(median_delay_s=curve["median_delay_s"] * 2)
    assert plot_curve(other, "delay", tmp_path / "c.png", "same").read_bytes() != first
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()


def test_bad_figure_requests_are_one_line(tmp_path):
    with pytest.raises(ConfigError, match="give one of delay, detection, offset"):
        plot_curve(_curve(), "speed", tmp_path / "x.png", "t")
    with pytest.raises(ConfigError, match="no rows"):
        plot_curve(_curve().iloc[:0], "delay", tmp_path / "x.png", "t")
    with pytest.raises(ConfigError, match="lacks column"):
        plot_curve(_curve().drop(columns="threshold"), "delay", tmp_path / "x.png", "t")
    assert not (tmp_path / "x.png").exists()


def test_curve_rows_carry_the_cores_harm_share_and_margin_and_old_curves_read_them_as_nan(
    tmp_path,
):
    from spoofbench.curves import CURVE_HARM
    from spoofbench.evaluation.judge import HARMS

    assert CURVE_HARM in HARMS
    result = _result("cusum", [3.0, None])
    result.harm = {
        "before_off_road": 0.5,
        "before_off_road_low": 0.1,
        "before_off_road_high": 0.9,
        "median_margin_off_road_s": 4.25,
        "before_lane_exit": 0.0,  # another harm: not the curve's
    }
    row = curve_rows({0.2: [result]}, horizon_s=DEFAULT_HORIZON_S).iloc[0]
    assert (row["before_harm"], row["before_harm_low"], row["before_harm_high"]) == (0.5, 0.1, 0.9)
    assert row["median_harm_margin_s"] == 4.25
    old = curve_rows({0.2: [result]}, horizon_s=DEFAULT_HORIZON_S).drop(
        columns=["before_harm", "before_harm_low", "before_harm_high", "median_harm_margin_s"]
    )
    old.to_csv(tmp_path / "old.csv", index=False)
    back = read_curve(tmp_path / "old.csv")
    assert list(back.columns) == list(CURVE_COLUMNS)
    assert back[["before_harm", "median_harm_margin_s"]].isna().all().all()

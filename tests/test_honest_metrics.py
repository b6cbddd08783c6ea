"""Honest metrics on real runner episodes: time-matched AUCs, calibration traffic disjoint
from the test traffic, intervals and the harm columns in the table and the JSON.

docs/scoring.md ('Time-matched ROC-AUC and PR-AUC', 'Intervals', 'Harm', 'Run tables')
and docs/evaluation.md ('Calibration and test data') are the reference.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from spoofbench.detectors import Detector, register_detector
from spoofbench.detectors.curvy_road import handmade_episode
from spoofbench.episode import Episode
from spoofbench.errors import DataError
from spoofbench.evaluation import TestSet, judge_scores
from spoofbench.harm import OFF_ROAD_M, harm_times
from spoofbench.recipes import as_attack, build_many, recipe
from spoofbench.run_config import calibration_seeds
from spoofbench.runner import RunConfig, RunResult, format_report, run
from spoofbench.scoring import ranking_metrics, wilson_interval
from spoofbench.world import load_scenario

# The runs here calibrate on minutes, not hours, of clean driving: the warning is expected.
pytestmark = pytest.mark.filterwarnings("ignore::spoofbench.scoring.CalibrationWarning")

DOCS = Path(__file__).resolve().parents[1] / "docs"


class GrowsWithTime(Detector):
    """Scores the time since the episode start: it sees no attack at all."""

    name = "grows-with-time"
    description = "test detector whose score is t"

    def update(self, frame) -> float:
        return float(frame["t"])

    def score_batch(self, obs: pd.DataFrame) -> np.ndarray:
        return obs["t"].to_numpy(dtype=float)


def _config(tmp_path, spec, cache, name: str, **options) -> RunConfig:
    base = {
        "env": str(spec),
        "attack": "ramp",
        "attack_options": {"rate": 2.0},
        "episodes": 4,
        "calibration_hours": 0.05,
        "out": str(tmp_path / name),
        "cache_dir": str(cache),
    }
    return RunConfig(**{**base, **options})


def test_time_matched_auc_gives_a_clock_half_and_a_real_detector_a_high_auc(
    tmp_path, highway_short, cache_dir
):
    register_detector(GrowsWithTime.name, GrowsWithTime, overwrite=True)
    config = _config(
        tmp_path, highway_short, cache_dir, "auc", detectors=("cusum", "grows-with-time")
    )
    result = run(config, progress=False, preflight=None)
    by_name = {d.name: d for d in result.detectors}
    clock, cusum = by_name["grows-with-time"], by_name["cusum"]
    assert clock.error is None and cusum.error is None
    assert clock.auc_basis == cusum.auc_basis == "time-matched"
    assert clock.step["roc_auc"] == pytest.approx(0.5, abs=0.05)
    assert cusum.step["roc_auc"] > 0.9
    # The per-row AUC over the attacked episodes alone rewards the clock: the bug fixed.
    scores = pd.read_csv(tmp_path / "auc" / "scores.csv.gz")
    attacked = scores[scores["kind"] == "attacked"]
    assert ranking_metrics(attacked["label"], attacked["grows-with-time"])["roc_auc"] > 0.9


SEEDS = (0, 1_000_000, 1_000_020, 1_000_040, 1_000_060)


@pytest.mark.parametrize("seed", SEEDS)
def test_calibration_seeds_are_disjoint_from_every_test_seed(seed):
    test = set(range(seed, seed + 20))  # test episodes: traffic seed = sensor seed
    pairs = calibration_seeds(seed, 20, 2.0, 90.0)
    traffic = {t for t, _ in pairs}
    sensors = [s for _, s in pairs]
    assert not traffic & test
    assert not set(sensors) & test
    assert not set(pairs) & {(s, s) for s in test}
    assert len(set(sensors)) == len(sensors)  # every calibration episode its own noise
    assert len(traffic) == len(pairs)  # every calibration episode its own drive
    assert len(pairs) * 90.0 >= 2.0 * 3600
    assert calibration_seeds(seed, 20, 2.0, 90.0) == pairs  # a function of the options


def test_with_seed_1000000_the_clean_twins_are_not_the_calibration_data(
    tmp_path, highway_short, cache_dir
):
    # Before, calibration replayed the test traffic with sensor seeds from 1000000 on: at
    # --seed 1000000 its first pass *was* the clean twins and every FA/h read 0.00.
    config = _config(
        tmp_path,
        highway_short,
        cache_dir,
        "seed1e6",
        seed=1_000_000,
        episodes=6,
        detectors=("cusum",),
        target_far_per_hour=120.0,
        calibration_hours=0.1,
    )
    result = run(config, progress=False)
    recorded = json.loads((tmp_path / "seed1e6" / "config.json").read_text())["seeds"]
    test = set(recorded["traffic"]) | set(recorded["sensor"])
    assert test == set(range(1_000_000, 1_000_006))
    assert not set(recorded["calibration_traffic"]) & test
    assert not set(recorded["calibration_sensor"]) & test
    assert len(recorded["calibration_traffic"]) == result.calibration_episodes
    cusum = result.detectors[0]
    assert cusum.calibration["resolved"]
    # Held-out driving, so not trivially 0, and near the target it was calibrated to.
    assert 0 < cusum.false_alarms_per_hour < 10 * config.target_far_per_hour


def test_twins_are_checked_by_position():
    attacked = [handmade_episode(i, duration_s=20.0, attack="ramp", rate=0.5) for i in range(2)]
    clean = [handmade_episode(i, duration_s=20.0) for i in range(2)]
    TestSet(attacked, clean=clean)  # fine
    with pytest.raises(DataError, match=r"^TestSet: 2 episodes but 1 clean twins; pass"):
        TestSet(attacked, clean=clean[:1])
    short = handmade_episode(1, duration_s=10.0)
    with pytest.raises(DataError, match=r"^TestSet: clean\[1\] .* rows vs \d+; pass the clean"):
        TestSet(attacked, clean=[clean[0], short])


def test_harm_shares_count_alarms_strictly_before_each_harm(highway_short, cache_dir):
    rate = 0.2
    scenario = load_scenario(highway_short)
    ramp = as_attack("ramp", rate=rate, onset_s=5)
    eps = build_many(
        [recipe(scenario, s, attack=ramp) for s in range(3)]
        + [recipe(scenario, s) for s in range(3)],
        cache_dir=cache_dir,
        workers=1,
    )
    attacked, clean = eps[:3], eps[3:]
    onset = [float(ep.frame["t"][ep.labels == 1].iloc[0]) for ep in attacked]
    off_road = [o + OFF_ROAD_M / rate for o in onset]
    # Episode 0 alarms 2 s after onset (before off-road, 4.5 s), episode 1 at 6 s (after
    # it), episode 2 never.
    alarm_at = [onset[0] + 2.0, onset[1] + 6.0, math.inf]
    scores = [
        (ep.frame["t"].to_numpy() >= a).astype(float)
        for ep, a in zip(attacked, alarm_at, strict=True)
    ]
    scores += [np.zeros(len(ep)) for ep in clean]
    result = judge_scores("timed", scores, TestSet(attacked, clean=clean), 0.5)
    records = result.event_records
    for rec, want in zip(records, off_road, strict=True):
        assert rec["off_road_s"] == pytest.approx(want, abs=0.11)  # within one frame
    assert [r["before_off_road"] for r in records] == [True, False, False]
    harm = result.harm
    assert harm["before_off_road"] == pytest.approx(1 / 3)
    assert (harm["before_off_road_low"], harm["before_off_road_high"]) == wilson_interval(1, 3)
    # The margin: only episode 0 was alarmed before an off-road that happened, by ~2.5 s.
    margins = [r["margin_off_road_s"] for r in records]
    assert margins[1:] == [None, None]
    assert margins[0] == pytest.approx(records[0]["off_road_s"] - records[0]["detection_s"])
    assert margins[0] == pytest.approx(OFF_ROAD_M / rate - 2.0, abs=0.21)
    assert harm["median_margin_off_road_s"] == margins[0]
    # Lane exit from highway-env's lane geometry, the same event definition.
    exits = [harm_times(ep.frame.iloc[ep.labels.argmax() :]).lane_exit_s for ep in attacked]
    want = [
        not math.isinf(a) and (math.isnan(x) or a < x) for a, x in zip(alarm_at, exits, strict=True)
    ]
    assert [r["before_lane_exit"] for r in records] == want
    assert harm["before_lane_exit"] == pytest.approx(sum(want) / 3)


def test_harm_is_unknown_without_truth():
    # Curvy-road episodes have an offset but no lane columns: lane exit cannot be told.
    attacked = [handmade_episode(i, duration_s=30.0, attack="ramp", rate=1.0) for i in range(2)]
    clean = [handmade_episode(i, duration_s=30.0) for i in range(2)]
    scores = [np.ones(len(ep)) for ep in attacked] + [np.zeros(len(ep)) for ep in clean]
    harm = judge_scores("always", scores, TestSet(attacked, clean=clean), 0.5).harm
    assert harm["before_off_road"] == 1.0 and harm["n_off_road_known"] == 2
    assert math.isnan(harm["before_lane_exit"]) and harm["n_lane_exit_known"] == 0


def test_table_and_json_carry_intervals_harm_and_the_calibration_note(
    tmp_path, highway_short, cache_dir
):
    config = _config(tmp_path, highway_short, cache_dir, "table", detectors=("cusum", "null"))
    result = run(config, progress=False)
    written = (tmp_path / "table" / "table.txt").read_text()
    *report, run_id = written.splitlines()  # the run folder's id closes every file
    assert report == format_report(result).splitlines() and run_id.startswith("run id: ")
    lines = written.splitlines()
    header = lines[0].split()
    assert header == [c for c in _documented_columns() if c != "error"]
    cusum = next(line for line in lines if line.split()[0] == "cusum")
    ev = next(d for d in result.detectors if d.name == "cusum").events
    shown = f"{ev['detection_rate']:.2f} [{ev['detection_rate_low']:.2f},"
    assert shown in cusum
    assert re.search(r"calibration: 0\.0\d h of clean driving \(\d+ episodes", written)
    assert "cannot resolve 1 false alarm/h (needs >= 1 h)" in written
    assert "zero observed alarms" in written
    metrics = json.loads((tmp_path / "table" / "metrics.json").read_text())
    assert metrics["calibration"]["resolved"] is False
    assert metrics["calibration"]["hours"] == pytest.approx(result.calibration_hours)
    det = next(d for d in metrics["detectors"] if d["name"] == "cusum")
    for key in ("detection_rate", "median_delay_s", "median_offset_at_detection_m"):
        assert det["events"][f"{key}_low"] <= det["events"][key] <= det["events"][f"{key}_high"]
    for key in ("before_off_road", "before_lane_exit"):
        assert det["harm"][f"{key}_low"] <= det["harm"][key] <= det["harm"][f"{key}_high"]
    assert det["auc_basis"] == "time-matched"


def test_a_resolved_calibration_says_so_in_one_line(tmp_path):
    result = RunResult(RunConfig(target_far_per_hour=1.0), tmp_path, [], 2.0, {}, 80)
    notes = result.notes()
    assert notes[0].startswith("calibration: 2.00 h of clean driving (80 episodes")
    assert not any("cannot resolve" in n for n in notes)
    assert result.calibration_summary()["resolved"]


def _documented_columns() -> list[str]:
    """The `name` cells of the table under docs/scoring.md's 'Run tables'."""
    text = (DOCS / "scoring.md").read_text().split("## Run tables", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"^\| `([a-z_0-9]+)` \|", text, flags=re.M)


def test_docs_list_every_run_table_column():
    from spoofbench.evaluation import DetectorResult

    row = DetectorResult(name="x").row()
    shown = [c for c in row if not c.endswith(("_low", "_high"))]
    assert _documented_columns() == shown


def test_one_episode_with_several_events_resamples_its_events():
    # An AV-GPS file is one episode: resampling episodes would give a zero-width interval.
    ep = handmade_episode(0, duration_s=60.0)
    frame = ep.frame.copy()
    label = np.zeros(len(frame), dtype=np.int8)
    starts = [50, 150, 250, 350, 450]
    for a in starts:
        label[a : a + 50] = 1
    frame["label"] = label
    one = Episode(frame, dict(ep.meta), source="five-events")
    scores = np.zeros(len(frame))
    for a, delay in zip(starts, (2, 5, 9, 14, 20), strict=True):
        scores[a + delay] = 1.0  # each event detected after `delay` frames
    events = judge_scores("timed", [scores], TestSet([one]), 0.5).events
    assert events["median_delay_s"] == pytest.approx(0.9)
    assert events["median_delay_s_low"] < 0.9 < events["median_delay_s_high"]


def _events(rate: float, low: float, high: float, delay: float, d_low: float, d_high: float):
    return {
        "detection_rate": rate,
        "detection_rate_low": low,
        "detection_rate_high": high,
        "median_delay_s": delay,
        "median_delay_s_low": d_low,
        "median_delay_s_high": d_high,
    }


def test_an_early_median_over_fewer_detections_does_not_beat_the_bound():
    """The default sweep's slow ramp: doppler detects 2 of 20 (median 56 s), the bound all
    20 (median 84 s). Conditional medians over different subsets are no evidence."""
    from spoofbench.evaluation import DetectorResult, beats_bound

    bound = DetectorResult(
        name="bound",
        is_bound=True,
        bound_status="bound",
        events=_events(1.0, 0.84, 1.0, 84, 77, 99),
    )
    few = DetectorResult(name="few", events=_events(0.1, 0.03, 0.30, 56, 49, 63))
    assert beats_bound(few, bound) is None
    # The same delays at the bound's detection rate do beat it, and so does a higher rate.
    same = DetectorResult(name="same", events=_events(1.0, 0.84, 1.0, 56, 49, 63))
    assert "median delay" in beats_bound(same, bound)
    weak = DetectorResult(
        name="weak",
        is_bound=True,
        bound_status="bound",
        events=_events(0.2, 0.08, 0.42, 90, 80, 99),
    )
    more = DetectorResult(name="more", events=_events(0.9, 0.7, 0.97, 120, 100, 140))
    assert "detection rate" in beats_bound(more, weak)

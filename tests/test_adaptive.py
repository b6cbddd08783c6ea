"""The adaptive attacker (spoofbench.adaptive): it keeps a detector's statistic under its bar
until caught, goes further than the ramp of its budget, is reproducible, never shows the
detector the truth, does nothing with a zero rate, and its report and CLI say that the
bound is only a reference against it."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import ClassVar

import numpy as np
import pytest

from spoofbench.adaptive import (
    BOUND_REFERENCE,
    DEFAULT_MARGIN,
    AdaptiveBudget,
    adaptive_episode,
    adaptive_report,
    reference_ramp,
)
from spoofbench.atomic import dumps_json
from spoofbench.cli import main
from spoofbench.detectors import Cusum, make_detector
from spoofbench.detectors.curvy_road import handmade_episode
from spoofbench.episode import OBS_COLUMNS, OPTIONAL_OBS_COLUMNS, TRUTH_COLUMNS, Episode
from spoofbench.errors import ConfigError
from spoofbench.evaluation import (
    CalibrationSet,
    FrozenThreshold,
    TargetFalseAlarmRate,
    TestSet,
    calibrate,
    judge,
)

pytestmark = pytest.mark.filterwarnings("ignore::spoofbench.scoring.CalibrationWarning")

ONSET_S = 20.0


@pytest.fixture(scope="module")
def calibration() -> CalibrationSet:
    """One hour of hand-made clean driving (its seeds are not the test episodes')."""
    return CalibrationSet(fit=[handmade_episode(1000 + i, duration_s=120) for i in range(30)])


@pytest.fixture(scope="module")
def cusum(calibration):
    """A cusum fitted and thresholded to 1 false alarm per hour, and its result."""
    det = make_detector("cusum")
    prepared = calibrate(det, calibration, TargetFalseAlarmRate(1.0))
    assert prepared.error is None
    return det, prepared


@pytest.fixture(scope="module")
def clean() -> list[Episode]:
    return [handmade_episode(seed, duration_s=60) for seed in range(6)]


def _offset(ep: Episode) -> np.ndarray:
    return np.hypot(ep.frame["offset_e"].to_numpy(), ep.frame["offset_n"].to_numpy())


@pytest.mark.parametrize("margin", [1.0, 0.5])
def test_the_attacker_keeps_cusums_score_under_its_bar_until_caught(cusum, clean, margin):
    det, prepared = cusum
    budget = AdaptiveBudget(max_rate_mps=2.0, margin=margin)
    caught_any = False
    for ep in clean[:3]:
        attacked, rec = adaptive_episode(det, ep, budget, onset_s=ONSET_S)
        result = judge(det, None, TestSet([attacked], clean=[ep]), FrozenThreshold.of(prepared))
        batch = result.scores[0]  # the core's batch path, not the attacker's own copy
        np.testing.assert_allclose(batch, rec.scores, rtol=0, atol=1e-9)
        t, offset = attacked.frame["t"].to_numpy(), _offset(attacked)
        grew = np.diff(offset, prepend=0.0) > 0
        end = math.inf if rec.caught_s is None else rec.caught_s
        before = (t >= ONSET_S) & (t < end)
        assert rec.bar == pytest.approx(margin * prepared.threshold)
        assert grew.any()
        assert np.all(batch[grew & before] <= rec.bar)  # it grew only while under its bar
        assert np.all(batch[before] < prepared.threshold)  # and was not caught before
        event = result.event_records[0]
        assert event["detected"] == (rec.caught_s is not None)
        if rec.caught_s is not None:
            caught_any = True
            assert event["detection_s"] == pytest.approx(rec.caught_s)
            held = offset[t >= rec.caught_s]
            assert np.ptp(held) == 0 and held[0] == pytest.approx(rec.offset_at_caught_m)
    assert caught_any  # 2 m/s against cusum: it is forced at some point


def _reached(result, episodes) -> np.ndarray:
    """Per episode, the offset when detected, else at the end (what the attacker got)."""
    return np.array(
        [
            rec["offset_at_detection_m"] if rec["detected"] else float(_offset(ep)[-1])
            for rec, ep in zip(result.event_records, episodes, strict=True)
        ]
    )


def test_it_goes_further_before_detection_than_the_ramp_at_its_rate(cusum, clean):
    det, prepared = cusum
    frozen = FrozenThreshold.of(prepared)
    budget = AdaptiveBudget(max_rate_mps=0.5)
    assert budget.margin == DEFAULT_MARGIN
    attacked = [adaptive_episode(det, ep, budget, onset_s=ONSET_S)[0] for ep in clean]
    ramp = reference_ramp(budget, onset_s=ONSET_S)
    ramped = [ramp.apply(ep) for ep in clean]
    adaptive = judge(det, None, TestSet(attacked, clean=clean), frozen)
    reference = judge(det, None, TestSet(ramped, clean=clean), frozen)
    assert reference.events["detection_rate"] == 1.0
    for a, r in zip(attacked, ramped, strict=True):  # paired: the same onset and direction
        for key in ("onset_s", "direction_e", "direction_n"):
            assert a.meta["attack"][key] == r.meta["attack"][key]
    assert np.median(_reached(adaptive, attacked)) > 1.5 * np.median(_reached(reference, ramped))


def test_the_same_seed_gives_the_same_path(cusum, clean):
    det, _ = cusum
    budget = AdaptiveBudget(max_rate_mps=1.0, direction="random", seed=3)
    first, rec1 = adaptive_episode(det, clean[0], budget, onset_fraction=(0.2, 0.5))
    again, rec2 = adaptive_episode(det, clean[0], budget, onset_fraction=(0.2, 0.5))
    assert first.frame.equals(again.frame)
    assert rec1.to_dict() == rec2.to_dict()
    assert np.array_equal(rec1.scores, rec2.scores)


class Recorder(Cusum):
    """A cusum that records the columns of every frame it is stepped on."""

    seen: ClassVar[set[str]] = set()  # shared by the attacker's copies

    def update(self, frame: Mapping[str, float]) -> float:
        type(self).seen.update(frame)
        return super().update(frame)


def test_the_detector_is_stepped_on_observation_frames_only(calibration, clean):
    det = Recorder(key="recorder")
    assert calibrate(det, calibration, TargetFalseAlarmRate(1.0)).error is None
    Recorder.seen.clear()
    before = det.score_batch(clean[1].observations())
    Recorder.seen.clear()
    adaptive_episode(det, clean[1], AdaptiveBudget(max_rate_mps=1.0), onset_s=ONSET_S)
    assert Recorder.seen, "the attacker never stepped the detector"
    assert Recorder.seen <= set(OBS_COLUMNS) | set(OPTIONAL_OBS_COLUMNS)
    assert not Recorder.seen & set(TRUTH_COLUMNS)
    # the detector it was given is left as it was: the attacker stepped copies
    assert np.array_equal(det.score_batch(clean[1].observations()), before)


@pytest.mark.parametrize("budget", [{"max_rate_mps": 0.0}, {"max_offset_m": 0.0}])
def test_a_zero_budget_is_no_attack(cusum, clean, budget):
    det, _ = cusum
    attacked, rec = adaptive_episode(det, clean[2], AdaptiveBudget(**budget), onset_s=ONSET_S)
    assert attacked.observations().equals(clean[2].observations())
    assert not _offset(attacked).any()
    assert rec.final_offset_m == 0.0 and rec.off_road_s is None


def _with_doppler(ep: Episode) -> Episode:
    """``ep`` with a GNSS velocity (the true one), so a consistent attacker has one to fake."""
    frame = ep.frame.assign(gnss_speed=ep.frame["true_speed"], gnss_course=ep.frame["true_heading"])
    return Episode(frame, ep.meta, source=ep.source)


def _velocity(ep: Episode) -> np.ndarray:
    s, c = ep.frame["gnss_speed"].to_numpy(), ep.frame["gnss_course"].to_numpy()
    return np.stack([s * np.cos(c), s * np.sin(c)], axis=1)


@pytest.mark.parametrize("velocity", ["consistent", "truthful"])
def test_the_doppler_carries_the_offsets_derivative_when_consistent(cusum, clean, velocity):
    det, _ = cusum
    ep = _with_doppler(clean[3])
    budget = AdaptiveBudget(max_rate_mps=2.0, velocity=velocity)
    attacked, _ = adaptive_episode(det, ep, budget, onset_s=ONSET_S)
    t = attacked.frame["t"].to_numpy()
    d = attacked.frame[["offset_e", "offset_n"]].to_numpy()
    span = np.diff(np.maximum(t, ONSET_S), prepend=ONSET_S)[:, None]
    rate = np.divide(np.diff(d, axis=0, prepend=0.0), span, out=np.zeros_like(d), where=span > 0)
    assert np.abs(rate).max() > 0.5  # it moved, and at most at the budget's rate
    assert np.hypot(*rate.T).max() <= 2.0 + 1e-9
    shift = _velocity(attacked) - _velocity(ep)
    expected = rate if velocity == "consistent" else np.zeros_like(rate)
    np.testing.assert_allclose(shift, expected, atol=1e-9)


@pytest.mark.parametrize(
    ("options", "named"),
    [
        ({"max_rate_mps": -1.0}, "max_rate_mps"),
        ({"max_offset_m": math.nan}, "max_offset_m"),
        ({"max_rate_mps": 1e3}, "max_rate_mps"),
        ({"max_offset_m": 1e7}, "max_offset_m"),
        ({"margin": 0.0}, "margin"),
        ({"margin": 1.5}, "margin"),
        ({"direction": "up"}, "direction"),
        ({"velocity": "fast"}, "velocity"),
    ],
)
def test_a_bad_budget_is_one_line_naming_it(options, named):
    with pytest.raises(ConfigError) as err:
        AdaptiveBudget(**options)
    assert named in str(err.value) and "\n" not in str(err.value)


def test_the_report_is_reproducible_and_independent_of_workers(highway_short, cache_dir):
    budget = AdaptiveBudget(max_rate_mps=1.0)
    runs = [
        adaptive_report(
            ["cusum", "null"],
            highway_short,
            None,
            range(2),
            budget,
            onset_s=5.0,
            calibration_hours=0.05,
            cache_dir=cache_dir,
            workers=workers,
        )
        for workers in (1, 2)
    ]
    assert dumps_json(runs[0].to_json()) == dumps_json(runs[1].to_json())
    null = runs[0].row([r.name for r in runs[0].results].index("null"))
    assert null["detection_rate"] == 0.0  # it never alarms: the attacker takes the whole budget
    assert null["median_final_offset_m"] == pytest.approx(15.0, abs=0.11)  # 1 m/s for 15 s


def test_the_cli_prints_a_table_writes_json_and_labels_the_bound_a_reference(
    highway_short, cache_dir, tmp_path, capsys
):
    out = tmp_path / "adaptive"
    args = ["adaptive", "--env", str(highway_short), "--episodes", "2", "--onset", "5"]
    args += ["--calibration-hours", "0.05", "--detector", "cusum", "--detector", "bound"]
    args += ["--max-rate", "1", "--out", str(out), "--cache-dir", str(cache_dir), "--no-progress"]
    assert main(args) == 0
    printed = capsys.readouterr().out
    header = next(line for line in printed.splitlines() if line.split()[:1] == ["detector"])
    assert "median_offset_m" in header.split() and "median_final_offset_m" in header.split()
    assert "bound (reference)" in printed
    report = json.loads((out / "adaptive.json").read_text())
    assert report["format"] == 1 and report["budget"]["max_rate_mps"] == 1.0
    by_name = {d["name"]: d for d in report["detectors"]}
    assert by_name["bound"]["adaptive"]["bound_status"] == BOUND_REFERENCE
    assert len(by_name["cusum"]["episodes"]) == 2
    assert (out / "table.txt").read_text().startswith(printed.splitlines()[0])


def test_the_cli_refuses_a_margin_above_one_in_one_line(capsys):
    assert main(["adaptive", "--margin", "2", "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "margin" in err and "\n" not in err

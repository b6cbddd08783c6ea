"""The road-aware detectors ``lane`` and ``map-match`` (issue 14; docs/lanes.md).

The issue's test: on ``envs/highway-lane.toml`` (the default profile plus a lane camera)
``lane`` detects FusionRipper's 0.2 m/s lateral ramp in ≥ 95 % of episodes at 1 FA/h, with
the threshold set by the evaluation core's target-FA/h rule on clean calibration drives
whose traffic seeds are disjoint from the test's, and a ramp of the same rate along the
road is not caught. Added with the velocity channel (docs/lanes.md): against the
consistent (default) FusionRipper, whose Doppler follows the fake track, ``lane`` alarms
before the 0.895 m of highway lane departure (median offset at detection); against the
truthful-velocity one, whose Doppler stays on the true track, the position channel alone
still detects ≥ 95 %.

Episode counts, as small as the statistics allow (the CI has minutes for everything):

- calibration: 40 clean drives of 90 s = 1 h, the least clean time that resolves 1 FA/h
  (``scoring.resolves``: the budget must allow one alarm);
- test: 20 drives. "≥ 95 %" on 20 means at most one miss: a detector whose true rate is
  80 % passes with probability 7 %, one at 99 % fails with probability 1.7 %. The
  longitudinal spoof may be "detected" at most 3 times in 20 (15 %): at 1 FA/h a chance
  alarm falls in its 45–72 s attack window with probability ≤ 2 % per drive, so 3 of 20
  is already far above chance, and far below the lateral ramp's ≥ 19 of 20.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from spoofbench.attacks import make_attack
from spoofbench.catalog import catalog_dir
from spoofbench.detectors import make_detector
from spoofbench.detectors.check import check_detector
from spoofbench.detectors.curvy_road import handmade_episode
from spoofbench.detectors.lane import (
    LaneConsistency,
    MapMatch,
    RampGLR,
    SeriesNoise,
    lateral_velocity_residual,
)
from spoofbench.env import SpoofEnv
from spoofbench.errors import ConfigError, DetectorError
from spoofbench.evaluation import (
    CalibrationSet,
    TargetFalseAlarmRate,
    TestSet,
    judge,
    judge_all,
)
from spoofbench.recipes import build_many, make_episode, recipe
from spoofbench.roadmap import Lane, RoadMap
from tests.conftest import short_spec

SCENARIO = catalog_dir("envs") / "highway-lane.toml"
#: Traffic seeds of the clean calibration drives: disjoint from the test's.
CAL_SEEDS = range(7000, 7040)
TEST_SEEDS = range(20)
#: The lateral ramp: FusionRipper's 0.2 m/s (attacks/fusionripper.toml).
LATERAL = "fusionripper"
#: Highway off-road harm starts near 0.895 m of lateral deviation (attacks/fusionripper.toml).
LANE_DEPARTURE_M = 0.895
#: The same rate along the road: the longitudinal-only spoof that stays in the lane
#: (attacks/longitudinal-ramp.toml, direction "along-lane": same rate and onsets).
LONGITUDINAL = "longitudinal-ramp"


@pytest.fixture(scope="module")
def drives():
    """Calibration drives, and per test seed the clean twin, the lateral ramp (consistent
    and truthful velocity) and the longitudinal ramp (one emulation per seed)."""
    cal = build_many([recipe(SCENARIO, s) for s in CAL_SEEDS])
    lateral = make_attack(LATERAL)
    truthful = make_attack(LATERAL, velocity="truthful")
    longitudinal = make_attack(LONGITUDINAL)
    recs = []
    for s in TEST_SEEDS:
        recs += [
            recipe(SCENARIO, s),
            recipe(SCENARIO, s, attack=lateral),
            recipe(SCENARIO, s, attack=longitudinal),
            recipe(SCENARIO, s, attack=truthful),
        ]
    built = build_many(recs)
    return {
        "cal": cal,
        "clean": built[0::4],
        "lateral": built[1::4],
        "longitudinal": built[2::4],
        "truthful": built[3::4],
    }


def _judge(name: str, drives, attacked: str):
    det = make_detector(name)
    result = judge(
        det,
        CalibrationSet(fit=tuple(drives["cal"])),
        TestSet(tuple(drives[attacked]), clean=tuple(drives["clean"])),
        TargetFalseAlarmRate(1.0),
    )
    assert result.error is None, result.error
    assert result.calibration["resolved"], result.calibration
    return result


def _report(res, what: str) -> tuple[float, float]:
    ev = res.events
    offset = ev["median_offset_at_detection_m"]
    print(
        f"\nlane vs {what}, {len(TEST_SEEDS)} drives at 1 FA/h "
        f"(threshold {res.threshold:.2f}): detection rate {ev['detection_rate']:.2f}, "
        f"median delay {ev['median_delay_s']:.2f} s, median offset at detection "
        f"{offset:.3f} m (lane departure: {LANE_DEPARTURE_M} m), before lane exit "
        f"{res.harm.get('before_lane_exit', math.nan):.2f}, false alarms on the clean twins "
        f"{res.false_alarms_per_hour:.2f}/h"
    )
    return ev["detection_rate"], offset


def test_lane_detects_the_lateral_ramp_before_lane_departure(drives) -> None:
    """The consistent spoofer's Doppler steps by the ramp's rate across the lane: the
    velocity channel alarms within about a second, before 0.895 m."""
    res = _judge("lane", drives, "lateral")
    rate, offset = _report(res, f"{LATERAL} (0.2 m/s lateral, consistent velocity)")
    assert rate >= 0.95
    assert math.isfinite(offset) and 0 < offset < LANE_DEPARTURE_M


def test_lane_detects_the_truthful_velocity_ramp(drives) -> None:
    """Doppler left on the true track: the velocity channel is silent, the position
    channel still catches the ramp (late: docs/lanes.md, 'Figures')."""
    res = _judge("lane", drives, "truthful")
    rate, offset = _report(res, f"{LATERAL} (0.2 m/s lateral, truthful velocity)")
    assert rate >= 0.95
    assert math.isfinite(offset) and offset > 0


def test_lane_misses_the_longitudinal_ramp(drives) -> None:
    res = _judge("lane", drives, "longitudinal")
    rate = res.events["detection_rate"]
    print(f"\nlane vs the 0.2 m/s longitudinal ramp: detection rate {rate:.2f}")
    assert rate <= 0.15


def test_map_match_is_calibrated(drives) -> None:
    """map-match has no camera: against 0.2 m/s it is weak (docs/lanes.md), but it runs
    through the core at its 1 FA/h threshold and alarms on the clean twins near that."""
    res = _judge("map-match", drives, "lateral")
    print(
        f"\nmap-match vs {LATERAL}: detection rate {res.events['detection_rate']:.2f}, "
        f"false alarms on the clean twins {res.false_alarms_per_hour:.2f}/h"
    )
    assert res.false_alarms_per_hour <= 5.0  # 30 min of twins: a handful of alarms at most


@pytest.mark.parametrize("name", ["lane", "map-match"])
def test_conformance(name: str, tmp_path) -> None:
    spec = short_spec(tmp_path, "highway-lane", 30)
    episodes = [
        make_episode(spec, 3),
        make_episode(spec, 4, attack=make_attack("ramp", rate=0.5, onset_fraction=0.3)),
    ]
    report = check_detector(name, episodes=episodes, fit_on=[make_episode(spec, 5).observations()])
    assert report.passed, str(report)


def _one_line(exc: pytest.ExceptionInfo) -> str:
    text = str(exc.value)
    assert "\n" not in text
    return text


@pytest.mark.parametrize("cls", [LaneConsistency, MapMatch])
def test_no_map_is_one_line(cls, tmp_path) -> None:
    """Data with a camera but no map (as an episode read from CSV), in fit and in both
    scoring paths; hand-made episodes have no map either."""
    ep = make_episode(short_spec(tmp_path, "highway-lane", 10), 1)
    ep.road_map = None
    det = cls()
    with pytest.raises(DetectorError) as exc:
        det.fit([ep.observations()])
    assert "road map" in _one_line(exc) and "highway-lane" in str(exc.value)
    with pytest.raises(DetectorError):
        cls().fit([handmade_episode(0, duration_s=10.0).observations()])
    ep.road_map = make_episode(short_spec(tmp_path, "highway-lane", 10), 2).road_map
    det.fit([ep.observations()])
    ep.road_map = None
    with pytest.raises(DetectorError) as exc:
        det.score_batch(ep.observations())
    assert "road map" in _one_line(exc)
    env = det.wrap(SpoofEnv(ep))
    with pytest.raises(DetectorError) as exc:
        env.reset()
    assert "road map" in _one_line(exc)


def test_lane_without_camera_is_one_line(tmp_path) -> None:
    """A profile without a camera (its data have no camera columns), and data whose
    camera never sees a lane: both one line naming the profile to use."""
    ep = make_episode(short_spec(tmp_path, "highway", 10), 1)  # automotive: no camera
    with pytest.raises(DetectorError) as exc:
        LaneConsistency().fit([ep.observations()])
    assert "automotive-lane" in _one_line(exc)
    blind = make_episode(short_spec(tmp_path, "highway-lane", 10), 1).observations().copy()
    blind["cam_conf"] = 0.0
    with pytest.raises(DetectorError) as exc:
        LaneConsistency().fit([blind])
    assert "sees a lane" in _one_line(exc) and "automotive-lane" in str(exc.value)


def _straight_map() -> RoadMap:
    lanes = tuple(
        Lane(f"a>b:{i}", np.array([[0.0, 4.0 * i], [1e4, 4.0 * i]]), 4.0) for i in range(3)
    )
    return RoadMap("straight", lanes)


def test_lane_changes_do_not_move_the_residual() -> None:
    """The fix crossing a lane line, then the car changing lane (the camera's offset
    jumping by a lane width), each at its own instant: the unwrapped residual stays put."""
    n = 60
    t = np.arange(n) * 0.1
    fix_n = np.where(t < 2.0, 5.9, 6.1)  # the fix crosses the line between lanes 1 and 2
    cam = np.where(t < 4.0, 1.9, -1.9)  # then the car's own lane changes (camera jump)
    obs = pd.DataFrame(
        {
            "t": t,
            "segment": 0,
            "gnss_e": 25.0 * t,
            "gnss_n": fix_n,
            "gnss_valid": 1,
            "cam_lateral": cam,
            "cam_conf": np.where((t > 1.0) & (t < 1.5), 0.0, 0.9),  # and a dropout
        }
    )
    obs.attrs["road_map"] = _straight_map()
    det = LaneConsistency()
    det.road_map = obs.attrs["road_map"]
    det._start()
    frames = obs.to_dict("records")
    ys = [det._inputs(f, m)[0][0] for f, m in zip(frames, det._match_all(obs), strict=True)]
    seen = np.isfinite(ys)
    assert np.allclose(np.array(ys)[seen], np.array(ys)[seen][0], atol=0.21)
    assert not seen[(t > 1.0) & (t < 1.5)].any()


def test_glr_sees_a_ramp_and_not_a_level() -> None:
    """The GLR's statistic grows on a ramp and ignores a step of the level's size."""
    noise = (SeriesNoise(white=0.01, level=0.001, drift=0.0),)
    rng = np.random.default_rng(0)
    t = np.arange(300) * 0.1
    white = 0.1 * rng.standard_normal(300)

    def run(y: np.ndarray) -> np.ndarray:
        glr = RampGLR(noise, window_s=20.0)
        return np.array([glr.step(tk, [yk], [0.1]) for tk, yk in zip(t, y, strict=True)])

    ramp = run(white + np.where(t > 10.0, 0.5 * (t - 10.0), 0.0))
    quiet = run(white)
    assert ramp[t > 15.0].min() > 10 * quiet.max()


def test_streaming_through_the_env_scores_as_the_batch_path(drives) -> None:
    # The streaming harness hands the env an episode stripped of truth: the road map,
    # which is no truth, must survive it, and the streamed scores equal the batch ones.
    cal = CalibrationSet(fit=tuple(drives["cal"][:2]))
    test = TestSet(tuple(drives["lateral"][:2]), clean=tuple(drives["clean"][:2]))
    rule = TargetFalseAlarmRate(1.0)
    batch = judge_all([make_detector("lane")], cal, test, rule)[0]
    stream = judge_all([make_detector("lane")], cal, test, rule, stream=True)[0]
    assert batch.error is None and stream.error is None, (batch.error, stream.error)
    for a, b in zip(batch.scores, stream.scores, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)


def test_glr_step_series_sees_a_step() -> None:
    """A series flagged as a step: the statistic grows on a step of the mean, where the
    ramp-shaped series of the same data needs the step to keep growing."""
    noise = (SeriesNoise(white=0.01, level=1e-5, drift=0.0),)
    rng = np.random.default_rng(1)
    t = np.arange(300) * 0.1
    white = 0.1 * rng.standard_normal(300)

    def run(y: np.ndarray, steps: tuple[bool, ...]) -> np.ndarray:
        glr = RampGLR(noise, window_s=20.0, steps=steps)
        return np.array([glr.step(tk, [yk], [0.1]) for tk, yk in zip(t, y, strict=True)])

    step = white + np.where(t >= 10.0, 0.2, 0.0)
    quiet = run(white, (True,))
    seen = run(step, (True,))
    assert seen[(t >= 11.0) & (t < 20.0)].min() > 2 * quiet.max()
    with pytest.raises(DetectorError) as exc:
        RampGLR(noise, window_s=20.0, steps=(True, False))
    assert "one per series" in _one_line(exc)


def test_velocity_residual_steps_by_the_consistent_rate(drives) -> None:
    """The velocity channel's input (Doppler across the map's lane minus the camera's
    heading in the lane, with slip): its mean moves by the ramp's 0.2 m/s at onset when
    the Doppler follows the fake track, by nothing when it stays truthful (the labels,
    truth, serve only this test)."""
    det = make_detector("lane")

    def shift(episodes) -> float:
        moved = []
        for ep in episodes:
            obs = ep.observations()
            det.road_map = obs.attrs["road_map"]
            matches = det._match_all(obs)
            z = np.array(
                [
                    math.nan if m is None else lateral_velocity_residual(f, m[1])
                    for f, m in zip(obs.to_dict("records"), matches, strict=True)
                ]
            )
            on = ep.frame["label"].to_numpy() > 0
            moved.append(np.nanmean(z[on]) - np.nanmean(z[~on]))
        return float(np.median(moved))

    assert abs(shift(drives["lateral"][:5]) - 0.2) < 0.05
    assert abs(shift(drives["truthful"][:5])) < 0.05
    assert abs(shift(drives["longitudinal"][:5])) < 0.05


def test_lane_without_doppler_falls_back_to_the_position_channel(tmp_path) -> None:
    """Data without the GNSS Doppler columns: fit runs the position channel alone, and
    scores as velocity=False does; a detector fitted with Doppler refuses data without
    it in one line; a non-boolean option is one line."""
    spec = short_spec(tmp_path, "highway-lane", 30)
    fit_on = make_episode(spec, 5).observations()
    test = make_episode(spec, 4, attack=make_attack("ramp", rate=0.5, onset_fraction=0.3))
    obs = test.observations()
    bare = obs.drop(columns=["gnss_speed", "gnss_course"])
    no_doppler = LaneConsistency().fit([fit_on.drop(columns=["gnss_speed", "gnss_course"])])
    assert no_doppler.series == ("lateral",)
    position_only = LaneConsistency(velocity=False).fit([fit_on])
    assert position_only.series == ("lateral",)
    np.testing.assert_array_equal(no_doppler.score_batch(bare), position_only.score_batch(obs))
    both = LaneConsistency().fit([fit_on])
    assert both.series == ("lateral", "velocity")
    assert both.score_batch(obs).max() > position_only.score_batch(obs).max()
    with pytest.raises(DetectorError) as exc:
        both.score_batch(bare)
    assert "gnss_speed" in _one_line(exc) and "velocity=False" in str(exc.value)
    with pytest.raises(ConfigError) as cfg:
        LaneConsistency(velocity="yes")
    assert "velocity" in _one_line(cfg)

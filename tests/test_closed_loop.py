"""The closed loop (spoofbench.closed_loop, docs/closed-loop.md): the ego steers by a fused
estimate, so a spoofed GNSS moves the real simulated car, and harm is measured on truth.

Drives are the 20 s highway spec (``highway_short``): short enough that 20 seeds take a few
seconds, long enough for a ramp from t = 5 s to take the car out of its lane.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd
import pytest

from spoofbench import recipes
from spoofbench.closed_loop import (
    ESTIMATE_COLUMNS,
    LOOP_TRUTH_COLUMNS,
    ClosedLoop,
    DetectorMonitor,
    FusedEstimator,
    run_closed_loop,
)
from spoofbench.episode import OBS_COLUMNS, OPTIONAL_OBS_COLUMNS, TRUTH_COLUMNS, Episode
from spoofbench.errors import ConfigError, DataError
from spoofbench.harm import OFF_ROAD_M, WRONG_WAY_M, closed_loop_harm
from spoofbench.sensors import PROFILES
from spoofbench.world import load_scenario
from spoofbench.world.roadmap_export import road_map

#: A profile without a lane camera whose GNSS can keep a car in its lane: RTK, the grade of
#: FusionRipper's victim (Baidu Apollo's MSF fuses RTK GNSS with the IMU). Automotive GNSS
#: (1.5 m bias) cannot: without a camera the car wanders by its bias (docs/closed-loop.md).
NO_CAMERA = "rtk"
#: The lane-camera profile of the lane-camera work (issue 14); its tests wait for it.
CAMERA = "automotive-lane"
ONSET_S = 5.0
RAMP_MPS = 0.5


@pytest.fixture(scope="module")
def scenario(highway_short):
    return load_scenario(highway_short)


def ramp(**options):
    return recipes.as_attack("ramp", rate=RAMP_MPS, onset_s=ONSET_S, **options)


def ego_params(scenario) -> tuple[float, float]:
    """The ego's lateral and heading time constants [s] (the scenario's ``[ego]``)."""
    return scenario.ego["lateral_tau_s"], scenario.ego["heading_tau_s"]


def test_no_attack_keeps_its_lane_over_20_seeds(scenario):
    """Without an attack the car stays near its lane centre on every seed.

    Bound 0.45 m, half of the 0.895 m at which it would leave the lane. Where the error
    comes from: the RTK fix is good to ~1.4 cm, so the estimate's position is right (the
    test checks it to 0.1 m); what moves the car is the heading the controller starts
    with, the AHRS's (σ ≈ 0.3° on RTK's compass figures, so up to ~1° at 3σ): until the
    EKF has learnt the heading from the fixes' track, highway-env's P controller holds a
    lateral offset of about ψ_err · v · τ_lat (0.01 rad · 25 m/s · 2.5 s ≈ 0.6 m at most
    in steady state, much less in the ~1 s the error lasts).
    """
    peaks, est_errors = [], []
    for seed in range(20):
        run = run_closed_loop(recipes.recipe(scenario, seed, profile=NO_CAMERA))
        frame = run.episode.frame
        assert not frame["label"].any() and not frame["crashed"].any()
        peaks.append(run.harm.peak_deviation_m)
        est = run.estimates["est_kept_lateral"] - frame["kept_lateral"]
        est_errors.append(float(np.abs(est).max()))
    assert max(peaks) < 0.45, sorted(peaks)
    assert max(est_errors) < 0.1, sorted(est_errors)
    assert min(peaks) > 0.0  # the car really moves by its estimate, not on rails


def test_lateral_ramp_departs_the_lane_on_time(scenario):
    """A 0.5 m/s lateral ramp with no detector: the car leaves its lane about 0.895 / 0.5 s
    after onset, later by the lags of the loop, and no later than their sum.

    Lower bound: the car cannot deviate by more than the offset, so not before
    onset + 0.895/0.5. Upper bound: a first-order lateral loop (τ_lat, highway-env's
    KP_LATERAL = 1/τ_lat) tracks a ramp r with a steady lag of r·τ_lat, so the car reaches
    0.895 m by onset + 0.895/r + τ_lat; the heading loop adds at most τ_heading, and the
    estimator (RTK: it follows the fix within a frame or two) at most 0.5 s.
    """
    tau_lat, tau_heading = ego_params(scenario)
    rec = recipes.recipe(scenario, 0, profile=NO_CAMERA, attack=ramp())
    run = run_closed_loop(rec)
    harm = run.harm
    assert harm.onset_s == ONSET_S
    ideal = ONSET_S + OFF_ROAD_M / RAMP_MPS
    assert ideal <= harm.lane_departure_s <= ideal + tau_lat + tau_heading + 0.5, harm
    assert harm.time_to_harm_s == pytest.approx(harm.lane_departure_s - ONSET_S)
    # It keeps going: the estimate holds the fake position at the lane centre.
    ideal_wrong = ONSET_S + WRONG_WAY_M / RAMP_MPS
    assert ideal_wrong <= harm.wrong_way_s <= ideal_wrong + tau_lat + tau_heading + 0.5
    # The car moves away from the spoofed side: the attack pushes the fix left.
    frame = run.episode.frame
    assert frame["kept_lateral"].iloc[-1] < -WRONG_WAY_M


@pytest.mark.skipif(CAMERA not in PROFILES, reason="the lane-camera profile is not there yet")
def test_lane_camera_resists_the_ramp(scenario):
    """With a lane camera the same ramp does not take the car out of its lane: the camera
    measures the car's offset in its lane, which a GNSS spoofer cannot touch, and the EKF
    weighs it against the map far above the metre-level fix."""
    for seed in range(3):
        run = run_closed_loop(recipes.recipe(scenario, seed, profile=CAMERA, attack=ramp()))
        assert run.estimates["used_camera"].mean() > 0.9
        assert math.isnan(run.harm.lane_departure_s), run.harm
        assert run.harm.peak_deviation_m < OFF_ROAD_M / 2, run.harm


def test_attacks_that_know_the_lane(scenario):
    """The lane-aware attacks run in the loop (the lane-following one moves the fix along
    the road map the loop hands the attack). On a straight road an offset along the lane
    moves the estimate along the lane only, which lane keeping does not act on: neither
    takes the car out of its lane, even without a camera."""
    for direction in ("longitudinal", "lane-following"):
        rec = recipes.recipe(scenario, 0, profile=NO_CAMERA, attack=ramp(direction=direction))
        run = run_closed_loop(rec)
        assert run.episode.meta["attack"]["direction"] == direction
        assert math.isnan(run.harm.lane_departure_s), (direction, run.harm)


def oracle(at_s: float):
    """A monitor that alarms from ``at_s`` on (an oracle standing in for a detector)."""
    return lambda obs: obs["t"] >= at_s


def test_mitigation_lowers_the_peak_deviation(scenario):
    """An alarm at onset + 2 s with mitigation: from then on the estimate is dead
    reckoning, which the spoofer no longer pulls, so the car stops drifting; without
    mitigation the alarm changes nothing."""
    rec = recipes.recipe(scenario, 0, profile=NO_CAMERA, attack=ramp())
    free = run_closed_loop(rec)
    watched = run_closed_loop(rec, monitor=oracle(ONSET_S + 2.0))
    mitigated = run_closed_loop(rec, monitor=oracle(ONSET_S + 2.0), mitigation=True)
    assert watched.first_alarm_s == mitigated.first_alarm_s == ONSET_S + 2.0
    pd.testing.assert_frame_equal(free.episode.frame, watched.episode.frame)
    assert mitigated.harm.peak_deviation_m < 0.5 * free.harm.peak_deviation_m
    assert mitigated.harm.peak_deviation_m < WRONG_WAY_M
    fallback = mitigated.estimates["fallback"].to_numpy() > 0
    t = mitigated.estimates["t"].to_numpy()
    assert (fallback == (t >= ONSET_S + 2.0)).all()
    assert not mitigated.estimates["used_gnss"][fallback].any()


def test_a_streaming_detector_as_the_monitor(scenario):
    """DetectorMonitor runs a real detector (map-match: the fix against the map and the
    odometry) frame by frame in the loop: its scores are the detector's batch scores of
    the episode's observations, bit for bit (the monitor saw exactly them, causally); it
    alarms after onset, and its alarm with mitigation keeps the car near its lane."""
    from spoofbench.detectors import make_detector

    clean = [recipes.make_episode(scenario, 100 + s, profile=NO_CAMERA) for s in range(4)]
    detector = make_detector("map-match").fit([e.observations() for e in clean])
    rec = recipes.recipe(scenario, 0, profile=NO_CAMERA, attack=ramp())
    monitor = DetectorMonitor(detector)
    watched = run_closed_loop(rec, monitor=monitor)
    batch = detector.score_batch(watched.episode.observations())
    np.testing.assert_array_equal(np.array(monitor.scores), batch)
    assert ONSET_S < watched.first_alarm_s < ONSET_S + 1.0
    mitigated = run_closed_loop(rec, monitor=DetectorMonitor(detector), mitigation=True)
    assert mitigated.first_alarm_s == watched.first_alarm_s
    assert mitigated.harm.peak_deviation_m < 0.25 * watched.harm.peak_deviation_m
    with pytest.raises(ConfigError) as excinfo:
        DetectorMonitor(object())
    assert "streaming detector" in one_line(excinfo)


def test_alarm_by_hand_is_the_monitors_alarm(scenario):
    """ClosedLoop.alarm() (what an environment's action calls) latches like a monitor."""
    rec = recipes.recipe(scenario, 0, profile=NO_CAMERA, attack=ramp())
    by_monitor = run_closed_loop(rec, monitor=oracle(7.0), mitigation=True)
    loop = ClosedLoop(rec, mitigation=True)
    loop.reset()
    while not loop.done:
        frame = loop.step()
        if frame["t"] >= 7.0:
            loop.alarm()
    loop.close()
    # The monitor's alarm at frame k applies to frame k's update; alarm() after step k
    # applies from frame k + 1: one frame later.
    assert loop.first_alarm_s == pytest.approx(7.0)
    assert by_monitor.first_alarm_s == pytest.approx(7.0)
    assert loop.estimates()["fallback"].sum() == by_monitor.estimates["fallback"].sum() - 1


def test_reproducible_bit_for_bit(scenario):
    rec = recipes.recipe(scenario, 3, sensor_seed=11, profile=NO_CAMERA, attack=ramp())
    a, b = run_closed_loop(rec), run_closed_loop(rec)
    pd.testing.assert_frame_equal(a.episode.frame, b.episode.frame, check_exact=True)
    pd.testing.assert_frame_equal(a.estimates, b.estimates, check_exact=True)
    assert a.episode.meta == b.episode.meta
    other = run_closed_loop(dataclasses.replace(rec, sensor_seed=12))
    assert not np.array_equal(a.episode.frame["true_e"], other.episode.frame["true_e"])


def test_episode_schema_and_what_the_monitor_sees(scenario):
    """The episode has the usual schema (truth is the real car's) plus the loop's truth;
    the monitor gets observation columns only."""
    seen: list[set[str]] = []

    def monitor(obs):
        seen.append(set(obs))
        return False

    run = run_closed_loop(
        recipes.recipe(scenario, 0, profile=NO_CAMERA, attack=ramp()), monitor=monitor
    )
    episode = run.episode
    assert isinstance(episode, Episode)
    frame = episode.frame
    for column in (*OBS_COLUMNS, *TRUTH_COLUMNS, *LOOP_TRUTH_COLUMNS):
        assert column in frame, column
    assert list(run.estimates.columns) == list(ESTIMATE_COLUMNS)
    assert len(run.estimates) == len(frame) == round(scenario.duration_s * scenario.gnss_hz) + 1
    observation = set(OBS_COLUMNS) | set(OPTIONAL_OBS_COLUMNS)
    assert len(seen) == len(frame)
    assert all(keys <= observation for keys in seen)
    assert all(not (keys & {*TRUTH_COLUMNS, *LOOP_TRUTH_COLUMNS}) for keys in seen)
    # The truth is the real car's: its lane offset is the simulator's, and it moved.
    inside = np.abs(frame["kept_lateral"]) < 0.5 * frame["lane_width"]
    assert np.allclose(frame["kept_lateral"][inside], frame["lane_lateral"][inside])
    assert episode.meta["attack"]["name"] == "ramp"
    assert episode.road_map == road_map(scenario)
    assert episode.meta["closed_loop"] == {
        "mitigation": False,
        "monitor": True,
        "first_alarm_s": None,
    }


def test_float_filter_is_filterpys(scenario):
    """The float EKF the loop runs equals filterpy's ExtendedKalmanFilter on a drive's
    frames, GNSS outages of the fallback included."""
    run = run_closed_loop(recipes.recipe(scenario, 1, profile="automotive", attack=ramp()))
    frames = run.episode.observations().to_dict("records")
    states = {}
    for backend in ("float", "filterpy"):
        est = FusedEstimator("automotive", scenario.gnss_hz, backend=backend)
        out = [est.reset(frames[0])]
        out += [est.update(f, fallback=i > 100) for i, f in enumerate(frames[1:])]
        states[backend] = np.array([[o.e, o.n, o.heading, o.cross_sigma_m] for o in out])
    assert np.abs(states["float"] - states["filterpy"]).max() < 1e-9


def test_straight_kept_lane_is_the_maps_projection():
    """The camera's kept lane projects a straight lane in closed form; it is the road
    map's own projection onto that lane (in front of, on and past the lane)."""
    from spoofbench.closed_loop.estimator import _KeptLane
    from spoofbench.roadmap import RoadMap

    road = road_map(load_scenario("highway"))
    rng = np.random.default_rng(0)
    for lane_id in road.lane_ids:
        kept = _KeptLane(road, lane_id)
        assert kept.straight and not kept.others
        single = RoadMap("one lane", (road.lanes[road.lane_index(lane_id)],))
        for e, n in rng.uniform([-100.0, -10.0], [12000.0, 20.0], size=(50, 2)):
            lateral, heading, width = kept.project(e, n)
            match = single.project(e, n)
            assert lateral == pytest.approx(float(match.lateral), abs=1e-9)
            assert heading == pytest.approx(float(match.heading), abs=1e-12)
            assert width == float(match.width)


def test_harm_from_truth():
    """closed_loop_harm reads truth only: the deviation's threshold crossings, the crash,
    the onset from the label."""
    t = np.arange(0, 10.05, 0.1)
    kept = np.where(t >= 2.0, -(t - 2.0), 0.0)  # 1 m/s off the centre from t = 2 s
    frame = pd.DataFrame(
        {
            "t": t,
            "label": (t >= 2.0).astype(int),
            "kept_lateral": kept,
            "lane_lateral": kept,
            "crashed": (t >= 8.0).astype(float),
        }
    )
    harm = closed_loop_harm(frame)
    assert harm.onset_s == pytest.approx(2.0)
    assert harm.lane_departure_s == pytest.approx(2.9)  # first frame with 0.9 >= 0.895
    assert harm.wrong_way_s == pytest.approx(4.5)
    assert harm.collision_s == pytest.approx(8.0)
    assert harm.time_to_harm_s == pytest.approx(0.9)
    assert harm.peak_deviation_m == pytest.approx(8.0) and harm.peak_s == pytest.approx(10.0)
    clean = closed_loop_harm(frame.assign(label=0, kept_lateral=0.1, crashed=0.0))
    assert math.isnan(clean.onset_s) and math.isnan(clean.lane_departure_s)
    assert math.isnan(clean.time_to_harm_s) and clean.peak_deviation_m == pytest.approx(0.1)
    no_lanes = closed_loop_harm(pd.DataFrame({"t": t, "label": 0}))
    assert math.isnan(no_lanes.peak_deviation_m) and math.isnan(no_lanes.lane_departure_s)


# -- bad input: one line each -------------------------------------------------------------------


def one_line(excinfo) -> str:
    text = str(excinfo.value)
    assert "\n" not in text
    return text


def test_replay_only_data_is_refused(scenario):
    episode = recipes.make_episode(scenario, 0)
    with pytest.raises(ConfigError) as excinfo:
        ClosedLoop(episode)
    assert "closed loop needs a simulated scenario" in one_line(excinfo)
    no_scenario = recipes.EpisodeRecipe(None, 0, 0, "av-gps-rover")
    with pytest.raises(ConfigError) as excinfo:
        run_closed_loop(no_scenario)
    assert "cannot react" in one_line(excinfo)


def test_bad_options_are_one_line(scenario):
    rec = recipes.recipe(scenario, 0)
    with pytest.raises(ConfigError) as excinfo:
        ClosedLoop(rec, monitor="mdr")
    assert "callable" in one_line(excinfo)
    with pytest.raises(ConfigError) as excinfo:
        ClosedLoop(rec, mitigation="yes")
    assert "True or False" in one_line(excinfo)
    with pytest.raises(ConfigError) as excinfo:
        FusedEstimator(NO_CAMERA, 10, backend="scipy")
    assert "backend" in one_line(excinfo)
    with pytest.raises(DataError) as excinfo:
        FusedEstimator(NO_CAMERA, 10).reset({"t": 0.0, "gnss_e": math.nan, "gnss_n": 1.0})
    assert "no GNSS position" in one_line(excinfo)


# -- SpoofEnv(mode="closed-loop") ---------------------------------------------------------------
def _drive_env(env, alarm_at_s: float | None) -> tuple[list[np.ndarray], dict]:
    """Step ``env`` to the end, alarming (action 1) from ``alarm_at_s`` on."""
    from gymnasium.spaces.utils import flatten

    obs, info = env.reset(seed=3)
    seen, done = [flatten(env.observation_space, obs)], False
    while not done:
        action = int(alarm_at_s is not None and info["t"] >= alarm_at_s)
        obs, reward, done, truncated, info = env.step(action)
        assert reward == 0.0 and not truncated
        seen.append(flatten(env.observation_space, obs))
    return seen, info


def test_the_env_in_closed_loop_is_the_loop_and_its_alarm_mitigates(scenario):
    from gymnasium.utils.env_checker import check_env

    from spoofbench.env import HARM_KEY, SpoofEnv

    kw = {"scenario": scenario, "profile": NO_CAMERA, "attack": ramp(), "mode": "closed-loop"}
    check_env(SpoofEnv(**kw), skip_render_check=True)
    plain = SpoofEnv(**kw)
    frames, info = _drive_env(plain, None)
    # The env's frames are the loop's: same observations and harm as run_closed_loop.
    run = run_closed_loop(recipes.recipe(scenario, 3, profile=NO_CAMERA, attack=ramp()))
    want = run.episode.frame[list(plain.unwrapped.columns)].fillna(0.0).to_numpy()
    np.testing.assert_array_equal(np.array(frames), want)
    assert info[HARM_KEY] == pytest.approx(dataclasses.asdict(run.harm), nan_ok=True)
    assert {"kept_lateral", "crashed"} <= set(info["truth"])
    # Without mitigation an alarm changes nothing; with it the car falls back and the
    # peak deviation drops (an alarm 1 s after onset, before the 0.895 m departure).
    ignored = _drive_env(SpoofEnv(**kw), ONSET_S + 1.0)[1][HARM_KEY]
    assert ignored == pytest.approx(info[HARM_KEY], nan_ok=True)
    mitigated = _drive_env(SpoofEnv(**kw, mitigation=True), ONSET_S + 1.0)[1][HARM_KEY]
    assert mitigated["peak_deviation_m"] < 0.5 * info[HARM_KEY]["peak_deviation_m"]
    assert _drive_env(SpoofEnv(**kw, mitigation=True), ONSET_S + 1.0)[1][HARM_KEY] == (
        pytest.approx(mitigated, nan_ok=True)
    )


def test_the_env_refuses_closed_loop_on_replayed_data_and_mitigation_in_open_loop(scenario):
    from spoofbench.detectors.curvy_road import handmade_episode
    from spoofbench.env import SpoofEnv

    with pytest.raises(ConfigError, match="closed-loop mode .* a given episode .* cannot react"):
        SpoofEnv(handmade_episode(0, duration_s=10.0), mode="closed-loop")
    with pytest.raises(ConfigError, match="mitigation acts on the car, which only mode="):
        SpoofEnv(scenario=scenario, mitigation=True)
    env = SpoofEnv(scenario=scenario, profile=NO_CAMERA, mode="closed-loop")
    with pytest.raises(ConfigError, match="closed-loop mode cannot, make the env with mode="):
        env.reset(options={"episode": handmade_episode(0, duration_s=10.0)})
    # A profile whose car wanders out of its lane with no attack is warned about.
    with pytest.warns(UserWarning, match="on profile 'automotive' the car leaves its lane"):
        SpoofEnv(scenario=scenario, mode="closed-loop")

"""The lane camera (spoofbench.sensors, docs/sensors.md 'Lane camera')."""

from __future__ import annotations

import hashlib
import math
import types

import numpy as np
import pandas as pd
import pytest

from spoofbench.episode import CAMERA_COLUMNS, Episode
from spoofbench.errors import ConfigError, DataError
from spoofbench.recipes import make_episode
from spoofbench.sensors import PROFILES, SensorSuite, emulate, get_profile
from spoofbench.world import load_scenario

#: The columns every episode had before the camera, in their order.
OLD_COLUMNS = [
    "t",
    "segment",
    "gnss_e",
    "gnss_n",
    "gnss_valid",
    "gnss_hdop",
    "gnss_sats",
    "speed",
    "yaw_rate",
    "heading",
    "accel_long",
    "accel_lat",
    "steering",
    "gnss_speed",
    "gnss_course",
    "label",
    "true_e",
    "true_n",
    "offset_e",
    "offset_n",
    "true_heading",
    "true_speed",
    "lane_lateral",
    "lane_width",
    "lane_heading",
]
#: sha256 of those columns of make_episode(scenario, 3, profile=…, sensor_seed=5), computed
#: at the commit before the camera (c3a1fc7): the camera must change none of their bits.
BEFORE = {
    ("highway", None): "4e66c98e16762600204f7d625e180d065f71f4ae57400d9366437ce4a7593e7d",
    ("highway", "consumer"): "deb17c5d6cbb8de64f26faff291f824f91ca39397f7c6c1dcba3787160c0a8dd",
    ("highway", "rtk"): "6dac5e7958ab51c52b401674a273b1af5eaa1b51a797c440ec40d44666387908",
    ("roundabout", None): "f0ff7e4b0d1b351e8c4c13f939e3c49c6ba681221695b2ac5e274a6d34125eac",
    ("rover", None): "e40e4f3f88c659c831901cd34114bcadf1e17647a35d938b9ad56a3298d24528",
}
LANE = PROFILES["automotive-lane"]


def _digest(frame: pd.DataFrame) -> str:
    h = hashlib.sha256()
    for c in OLD_COLUMNS:
        h.update(c.encode())
        h.update(np.ascontiguousarray(frame[c].to_numpy()).tobytes())
    return h.hexdigest()


def _lane_drive(n: int, *, lateral: np.ndarray | None = None, hz: int = 10) -> pd.DataFrame:
    """A straight truth drive at 20 m/s, ``n`` + 1 rows, in a 3.5 m lane heading 0.3 rad."""
    t = np.arange(n + 1) / hz
    lat = np.full_like(t, 0.3) if lateral is None else lateral
    return pd.DataFrame(
        {
            "t": t,
            "true_e": 20.0 * t,
            "true_n": np.zeros_like(t),
            "true_heading": np.full_like(t, 0.31),
            "true_speed": np.full_like(t, 20.0),
            "yaw_rate": np.zeros_like(t),
            "accel_long": np.zeros_like(t),
            "accel_lat": np.zeros_like(t),
            "steering": np.zeros_like(t),
            "lane_lateral": lat,
            "lane_width": np.full_like(t, 3.5),
            "lane_heading": np.full_like(t, 0.3),
        }
    )


def _scenario(n: int, hz: int = 10, name: str = "straight-lane") -> types.SimpleNamespace:
    return types.SimpleNamespace(
        name=name, duration_s=n / hz, policy_hz=hz, gnss_hz=hz, profile="automotive-lane"
    )


# --------------------------------------------------------------------------- bit identity


@pytest.mark.parametrize(("scenario", "profile"), sorted(BEFORE, key=str))
def test_existing_columns_are_bit_identical_to_before_the_camera(scenario, profile) -> None:
    ep = make_episode(scenario, 3, profile=profile, sensor_seed=5)
    assert _digest(ep.frame) == BEFORE[(scenario, profile)]
    # No camera: no camera columns (and nothing drawn for it).
    assert not set(CAMERA_COLUMNS) & set(ep.frame.columns)


def test_the_camera_profile_leaves_every_other_column_as_automotive() -> None:
    ep = make_episode("highway-lane", 3, sensor_seed=5)
    assert ep.meta["profile"] == "automotive-lane"
    assert _digest(ep.frame) == BEFORE[("highway", None)]  # highway-lane = highway + camera
    assert (ep.frame["cam_conf"] > 0).mean() > 0.9


# --------------------------------------------------------------------------- noise


def test_noise_statistics_match_the_profile() -> None:
    """Over 20 000 frames: the white part from first differences (the bias barely moves in
    0.1 s: its share of the difference variance is < 0.2 %), the total from the error with
    a 2 s bias correlation time (≈ 5 000 independent bias values), to the stated
    tolerances (standard errors are ≈ 0.5 % and ≈ 1.5 %)."""
    n = 20_000
    tr = _lane_drive(n)
    fast = LANE.replace(name="fast-bias", cam_bias_tau_s=2.0, cam_dropout_rate_per_h=0.0)
    frame = emulate(tr, _scenario(n), profile=fast, seed=11).frame
    assert (frame["cam_conf"] == fast.cam_conf_seen).all()
    err_lat = frame["cam_lateral"].to_numpy() - 0.3
    err_head = frame["cam_heading"].to_numpy() - 0.01
    err_width = frame["cam_width"].to_numpy() - 3.5
    total_lat = math.hypot(fast.cam_lateral_white_m, fast.cam_lateral_bias_sigma_m)
    total_head = math.hypot(fast.cam_heading_white_rad, fast.cam_heading_bias_sigma_rad)
    assert err_lat.std() == pytest.approx(total_lat, rel=0.06)
    assert err_head.std() == pytest.approx(total_head, rel=0.06)
    assert abs(err_lat.mean()) < 4 * fast.cam_lateral_bias_sigma_m / math.sqrt(n / 40) + 0.003
    assert err_width.std() == pytest.approx(fast.cam_width_white_m, rel=0.03)
    assert abs(err_width.mean()) < 4 * fast.cam_width_white_m / math.sqrt(n)
    slow = emulate(tr, _scenario(n), profile=LANE.replace(cam_dropout_rate_per_h=0.0), seed=11)
    white = np.diff(slow.frame["cam_lateral"].to_numpy()).std() / math.sqrt(2)
    assert white == pytest.approx(LANE.cam_lateral_white_m, rel=0.03)
    white_h = np.diff(slow.frame["cam_heading"].to_numpy()).std() / math.sqrt(2)
    assert white_h == pytest.approx(LANE.cam_heading_white_rad, rel=0.03)
    # The bias is a Gauss–Markov process: the lag-10 (1 s) correlation of the error is
    # its share of the variance times e^(−1 s / τ) (τ = 2 s; standard error ≈ 0.01).
    share = fast.cam_lateral_bias_sigma_m**2 / total_lat**2
    corr = np.corrcoef(err_lat[:-10], err_lat[10:])[0, 1]
    assert corr == pytest.approx(share * math.exp(-0.5), abs=0.04)


def test_dropouts_follow_their_rate_and_length() -> None:
    """One hour at 10 Hz with 60 dropouts an hour of 2 s mean: the count is Poisson (mean
    60, σ ≈ 8; accepted 30–90) and the mean length 2 s (+ ≤ 0.1 s of rounding up to whole
    frames; accepted within 35 %); no lane is seen during one."""
    n = 36_000
    profile = LANE.replace(name="drops", cam_dropout_rate_per_h=60.0, cam_dropout_mean_s=2.0)
    frame = emulate(_lane_drive(n), _scenario(n), profile=profile, seed=3).frame
    out = frame["cam_conf"].to_numpy() == 0
    assert frame.loc[out, ["cam_lateral", "cam_heading", "cam_width"]].isna().all().all()
    assert frame.loc[~out, ["cam_lateral", "cam_heading", "cam_width"]].notna().all().all()
    starts = np.flatnonzero(np.diff(out.astype(int)) == 1)
    assert 30 <= len(starts) <= 90
    mean_s = out.sum() / len(starts) / 10.0
    assert mean_s == pytest.approx(2.0, rel=0.35)


def test_a_lane_crossing_jumps_the_lateral_and_drops_the_confidence() -> None:
    """The car drifts left at 0.5 m/s; at +1.75 m highway-env's lane becomes the next one
    and the lateral jumps to −1.75 m. The confidence is low for cam_crossing_s from there."""
    n = 200
    t = np.arange(n + 1) / 10
    lateral = (0.5 * t + 1.75) % 3.5 - 1.75  # crossings at t = 7 s and t = 14 s (+ 7 s steps)
    profile = LANE.replace(name="crossing", cam_dropout_rate_per_h=0.0)
    frame = emulate(_lane_drive(n, lateral=lateral), _scenario(n), profile=profile, seed=1).frame
    conf = frame["cam_conf"].to_numpy()
    jump = np.flatnonzero(np.abs(np.diff(frame["cam_lateral"].to_numpy())) > 2.5) + 1
    crossings = np.flatnonzero(np.abs(np.diff(lateral)) > 1.75) + 1
    np.testing.assert_array_equal(jump, crossings)
    low = np.zeros(n + 1, dtype=bool)
    for k in crossings:
        low[k : k + round(profile.cam_crossing_s * 10)] = True
    np.testing.assert_array_equal(conf == profile.cam_conf_crossing, low)
    assert (conf[~low] == profile.cam_conf_seen).all()


# --------------------------------------------------------------------------- channels


@pytest.mark.parametrize("attack", ["ramp", "step", "drift", "meander", "fusionripper"])
def test_no_attack_touches_the_camera(attack: str) -> None:
    clean = make_episode("highway-lane", 2)
    attacked = make_episode("highway-lane", 2, attack=attack)
    assert attacked.frame["label"].any()
    for c in CAMERA_COLUMNS:
        np.testing.assert_array_equal(attacked.frame[c].to_numpy(), clean.frame[c].to_numpy())


def test_streaming_equals_batch() -> None:
    from spoofbench.world import load_trajectory

    scenario = load_scenario("highway-lane")
    tr = load_trajectory(scenario, 4)
    batch = emulate(tr, scenario, seed=9).frame
    suite = SensorSuite(scenario.profile, scenario.gnss_hz, scenario.policy_hz, 9)
    records, rows, i = tr.to_dict("records"), [], 0
    while i + suite.rows_needed <= len(tr):
        k = suite.rows_needed
        rows.append(suite.step(records[i : i + k]))
        i += k
    streamed = pd.DataFrame(rows)
    assert list(streamed.columns) == list(batch.columns)
    for c in batch.columns:
        np.testing.assert_array_equal(streamed[c].to_numpy(float), batch[c].to_numpy(float))


def test_the_env_shows_no_lane_as_zero_and_live_equals_replay_and_no_camera_no_columns() -> None:
    from spoofbench.env import SpoofEnv

    replay, live = SpoofEnv(scenario="highway-lane"), SpoofEnv(scenario="highway-lane", mode="live")
    obs_r, _ = replay.reset(seed=1)
    obs_l, _ = live.reset(seed=1)
    frame = replay.episode.frame
    k, done = 0, False
    while not done:
        for c in CAMERA_COLUMNS:
            expected = frame[c].iloc[k]
            assert float(obs_r[c]) == (0.0 if math.isnan(expected) else expected)
            assert float(obs_l[c]) == float(obs_r[c])
        obs_r, _, done, _, _ = replay.step(0)
        obs_l, _, _, _, _ = live.step(0)
        k += 1
    # A car without a camera has no camera in its observation space either.
    assert not set(CAMERA_COLUMNS) & set(SpoofEnv(scenario="highway").reset(seed=0)[0])
    assert set(CAMERA_COLUMNS) <= set(replay.observation_space.spaces)


# --------------------------------------------------------------------------- bad input


def test_a_camera_without_lanes_is_a_one_line_config_error() -> None:
    tr = _lane_drive(50).drop(columns=["lane_lateral", "lane_width", "lane_heading"])
    with pytest.raises(ConfigError, match="'automotive-lane'.*'no-lanes'.*no lanes") as caught:
        emulate(tr, _scenario(50, name="no-lanes"))
    assert "\n" not in str(caught.value)
    nan_lanes = _lane_drive(50, lateral=np.full(51, np.nan))
    with pytest.raises(ConfigError, match="'automotive-lane'.*'nan-lanes'"):
        emulate(nan_lanes, _scenario(50, name="nan-lanes"))
    suite = SensorSuite("automotive-lane", 10, 10, 0)
    with pytest.raises(ConfigError, match="'automotive-lane'.*SensorSuite.step"):
        suite.step(tr.iloc[:1].to_dict("records"))
    emulate(tr, _scenario(50), profile="automotive")  # without a camera, no lanes are fine


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"lane_camera": 2}, "lane_camera must be 0"),
        ({"lane_camera": True}, "lane_camera must be 0"),
        ({"cam_bias_tau_s": 0.0}, "cam_bias_tau_s must be > 0"),
        ({"cam_conf_seen": 0.0}, r"cam_conf_seen = 0.0 must be in \(0, 1\]"),
        ({"cam_lateral_white_m": -0.1}, "cam_lateral_white_m"),
    ],
)
def test_bad_camera_figures_are_one_line_errors(changes, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        get_profile("automotive-lane").replace(**changes)


@pytest.mark.parametrize(("value", "problem"), [(1.5, "outside"), (np.nan, "non-finite")])
def test_the_episode_checks_cam_conf(value: float, problem: str) -> None:
    frame = make_episode("highway-lane", 0).frame.copy()
    frame.loc[3, "cam_conf"] = value
    with pytest.raises(DataError, match=f"'cam_conf', row 3.*{problem}"):
        Episode(frame, source="x.csv")

"""Sensor emulation: determinism, streaming == batch, noise statistics, heading filter."""

from __future__ import annotations

import math
import types

import numpy as np
import pandas as pd
import pytest
from conftest import short_spec

from spoofbench import sensors
from spoofbench.episode import (
    CAMERA_COLUMNS,
    OBS_COLUMNS,
    OPTIONAL_OBS_COLUMNS,
    TRUTH_COLUMNS,
    Episode,
)
from spoofbench.errors import ConfigError, DataError
from spoofbench.sensors import (
    BLOCK,
    FRAME_COLUMNS,
    NO_FIX_HDOP,
    PROFILES,
    SensorProfile,
    SensorSuite,
    emulate,
    get_profile,
    heading_model,
    wrap_angle,
)
from spoofbench.world import load_scenario, load_trajectory

TRAJ_COLUMNS = (
    "t",
    "true_e",
    "true_n",
    "true_heading",
    "true_speed",
    "yaw_rate",
    "accel_long",
    "accel_lat",
    "steering",
    "crashed",
)


def trajectory(
    kind: str, duration_s: float = 120.0, hz: int = 10, speed: float = 20.0, radius: float = 60.0
) -> pd.DataFrame:
    """A synthetic truth trajectory: ``straight``, ``circle`` or ``s-curve`` (speed varies)."""
    t = np.arange(round(duration_s * hz) + 1) / hz
    if kind == "straight":
        psi, dpsi = np.full_like(t, 0.4), np.zeros_like(t)
        v, dv = np.full_like(t, speed), np.zeros_like(t)
    elif kind == "circle":  # heading left unwrapped on purpose: the sensors must wrap it
        w = speed / radius
        psi, dpsi = 1.0 + w * t, np.full_like(t, w)
        v, dv = np.full_like(t, speed), np.zeros_like(t)
    elif kind == "s-curve":
        a, p_psi, p_v = 0.8, 40.0, 60.0
        psi = a * np.sin(2 * np.pi * t / p_psi)
        dpsi = a * 2 * np.pi / p_psi * np.cos(2 * np.pi * t / p_psi)
        v = speed + 6.0 * np.sin(2 * np.pi * t / p_v)
        dv = 6.0 * 2 * np.pi / p_v * np.cos(2 * np.pi * t / p_v)
    else:
        raise ValueError(kind)
    ve, vn = v * np.cos(psi), v * np.sin(psi)
    dt = np.diff(t, prepend=0.0)
    e = np.cumsum(0.5 * (ve + np.roll(ve, 1)) * dt)
    n = np.cumsum(0.5 * (vn + np.roll(vn, 1)) * dt)
    return pd.DataFrame(
        {
            "t": t,
            "true_e": e - e[0],
            "true_n": n - n[0],
            "true_heading": psi,
            "true_speed": v,
            "yaw_rate": dpsi,
            "accel_long": dv,
            "accel_lat": v * dpsi,
            "steering": np.arctan(2.5 * dpsi / np.maximum(v, 0.1)),
            "crashed": np.zeros_like(t),
        }
    )


def scenario(
    duration_s: float = 120.0, policy_hz: int = 10, gnss_hz: int = 10, profile: str = "consumer"
) -> types.SimpleNamespace:
    return types.SimpleNamespace(
        name="synthetic",
        duration_s=duration_s,
        policy_hz=policy_hz,
        gnss_hz=gnss_hz,
        profile=profile,
    )


def noiseless() -> SensorProfile:
    """Every noise figure zero: measurements must then equal (averaged) truth."""
    zero = {
        f: 0.0
        for f in SensorProfile.__dataclass_fields__
        if f
        not in (
            "name",
            "gnss_bias_tau_s",
            "hdop_tau_s",
            "gyro_bias_tau_s",
            "hdop_mean",
            "sats_mean",
            "sats_min",
            "sats_max",
            "outage_mean_s",
            "outage_sats",
        )
    }
    return get_profile("consumer").replace(name="noiseless", **zero)


def frames_equal(a: pd.DataFrame, b: pd.DataFrame) -> bool:
    return list(a.columns) == list(b.columns) and all(
        np.array_equal(a[c].to_numpy(float), b[c].to_numpy(float), equal_nan=True)
        for c in a.columns
    )


def stream(tr: pd.DataFrame, suite: SensorSuite, as_dicts: bool) -> pd.DataFrame:
    """Feed a trajectory through ``SensorSuite.step`` as the live environment does."""
    suite.reset()
    records = tr.to_dict("records")
    out, i = [], 0
    while i + suite.rows_needed <= len(tr):
        k = suite.rows_needed
        out.append(suite.step(records[i : i + k] if as_dicts else tr.iloc[i : i + k]))
        i += k
    return pd.DataFrame(out)


# -- profiles ------------------------------------------------------------------------------
def test_profiles_are_the_four_grades_with_sane_figures():
    assert set(PROFILES) == {"consumer", "automotive", "rtk", "av-gps-rover", "automotive-lane"}
    for p in PROFILES.values():
        assert 1.0 <= p.gnss_bias_sigma_m <= 3.0 or p.name == "rtk"
        assert 0.2 <= p.gnss_white_m <= 0.5 or p.name == "rtk"
        assert 0.005 <= p.wheel_scale_max <= 0.03
        assert 5 * math.pi / 180 / 3600 <= p.gyro_bias_sigma_rad_s <= 30 * math.pi / 180 / 3600
    assert PROFILES["rtk"].gnss_white_m <= 0.02 and PROFILES["rtk"].gnss_bias_sigma_m <= 0.02
    assert get_profile("automotive") is PROFILES["automotive"]


def test_unknown_profile_lists_known_ones():
    with pytest.raises(ConfigError, match="unknown sensor profile 'phone'.*consumer.*rtk"):
        get_profile("phone")


@pytest.mark.parametrize(
    "change",
    [
        {"gnss_white_m": -0.1},
        {"gnss_bias_tau_s": 0.0},
        {"hdop_mean": float("nan")},
        {"sats_min": 12},
        {"wheel_scale_max": 3.0},
        {"gyro_turn_on_rad_s": "big"},
    ],
)
def test_bad_profile_figures_are_config_errors(change):
    with pytest.raises(ConfigError, match="sensor profile 'consumer'") as info:
        get_profile("consumer").replace(**change)
    assert "\n" not in str(info.value)


def test_wrap_angle_range_and_float_path_agree():
    a = np.array([-7.0, -math.pi, -1.0, 0.0, math.pi, 3.5, 50.0, -50.0])
    w = wrap_angle(a)
    assert np.all((w > -math.pi) & (w <= math.pi))
    assert w[1] == w[4] == pytest.approx(math.pi)
    assert np.allclose(np.cos(w), np.cos(a)) and np.allclose(np.sin(w), np.sin(a))
    assert [wrap_angle(float(x)) for x in a] == w.tolist()


# -- structure and reproducibility ---------------------------------------------------------
def test_emulate_returns_a_valid_clean_episode_with_metadata():
    tr = trajectory("s-curve", 60.0)
    ep = emulate(tr, scenario(60.0), seed=4, traffic_seed=9)
    assert isinstance(ep, Episode)
    # The scenario's profile has no lane camera: its episodes carry no camera columns.
    assert list(ep.frame.columns) == [c for c in FRAME_COLUMNS if c not in CAMERA_COLUMNS]
    assert set(OBS_COLUMNS) | set(OPTIONAL_OBS_COLUMNS) - set(CAMERA_COLUMNS) <= set(
        ep.frame.columns
    )
    assert set(TRUTH_COLUMNS) <= set(ep.frame.columns)
    assert ep.meta == {
        "scenario": "synthetic",
        "seed": 9,
        "sensor_seed": 4,
        "profile": "consumer",
        "rate_hz": 10.0,
        "duration_s": 60.0,
        "attack": None,
    }
    assert emulate(tr, scenario(60.0), seed=4).meta["seed"] == 4
    f = ep.frame
    assert len(f) == len(tr) and np.array_equal(f["t"], tr["t"])
    assert (f["segment"] == 0).all() and (f["label"] == 0).all()
    assert (f["offset_e"] == 0).all() and (f["offset_n"] == 0).all()
    assert np.array_equal(f["true_e"], tr["true_e"]) and np.array_equal(
        f["true_speed"], tr["true_speed"]
    )
    assert f["heading"].between(-math.pi, math.pi).all()


def test_profile_argument_overrides_the_scenario_profile():
    tr = trajectory("straight", 30.0)
    ep = emulate(tr, scenario(30.0, profile="consumer"), profile="rtk", seed=1)
    assert ep.meta["profile"] == "rtk"
    assert np.nanmax(np.abs(ep.frame["gnss_e"] - tr["true_e"])) < 0.2


def test_same_seed_is_bit_identical_and_different_seeds_differ():
    tr = trajectory("s-curve", 200.0)
    a, b = emulate(tr, scenario(200.0), seed=11), emulate(tr, scenario(200.0), seed=11)
    pd.testing.assert_frame_equal(a.frame, b.frame, check_exact=True)
    c = emulate(tr, scenario(200.0), seed=12)
    for col in (
        "gnss_e",
        "gnss_n",
        "gnss_hdop",
        "speed",
        "yaw_rate",
        "heading",
        "accel_long",
        "accel_lat",
        "steering",
        "gnss_speed",
        "gnss_course",
    ):
        assert not np.array_equal(a.frame[col], c.frame[col]), col


def test_changing_one_figure_leaves_the_other_streams_alone():
    tr = trajectory("s-curve", 150.0)
    base = get_profile("automotive")
    a = emulate(tr, scenario(150.0), profile=base, seed=3).frame
    b = emulate(tr, scenario(150.0), profile=base.replace(gnss_white_m=0.45), seed=3).frame
    for col in (
        "speed",
        "yaw_rate",
        "heading",
        "accel_long",
        "steering",
        "gnss_hdop",
        "gnss_speed",
    ):
        assert np.array_equal(a[col], b[col]), col
    assert not np.array_equal(a["gnss_e"], b["gnss_e"])
    c = emulate(tr, scenario(150.0), profile=base.replace(compass_white_rad=0.05), seed=3).frame
    assert np.array_equal(a["gnss_e"], c["gnss_e"]) and np.array_equal(a["yaw_rate"], c["yaw_rate"])
    assert not np.array_equal(a["heading"], c["heading"])


@pytest.mark.parametrize(
    ("kind", "policy_hz", "gnss_hz"),
    [("s-curve", 10, 10), ("circle", 10, 1), ("s-curve", 20, 5), ("straight", 15, 5)],
)
def test_emulate_is_exactly_the_loop_of_step(kind, policy_hz, gnss_hz):
    # long enough to cross a noise block, with outages so the carried state is exercised
    duration = math.ceil((BLOCK + 80) / gnss_hz)
    tr = trajectory(kind, duration, hz=policy_hz)
    prof = get_profile("consumer").replace(outage_rate_per_h=400.0, outage_mean_s=4.0)
    batch = emulate(tr, scenario(duration, policy_hz, gnss_hz), profile=prof, seed=21).frame
    assert (batch["gnss_valid"] == 0).any() and len(batch) > BLOCK
    suite = SensorSuite(prof, gnss_hz, policy_hz, 21)
    assert frames_equal(batch, stream(tr, suite, as_dicts=policy_hz == 10))
    # a second pass after reset() repeats itself
    assert frames_equal(batch, stream(tr, suite, as_dicts=True))


def test_step_returns_python_scalars_with_every_frame_column():
    tr = trajectory("straight", 2.0)
    suite = SensorSuite("consumer", 10, 10, 0)
    frame = suite.step(tr.iloc[:1])
    assert tuple(frame) == tuple(c for c in FRAME_COLUMNS if c not in CAMERA_COLUMNS)
    assert all(type(frame[c]) is int for c in ("segment", "gnss_valid", "gnss_sats", "label"))
    assert type(frame["gnss_e"]) is float and frame["t"] == 0.0


def test_frames_average_the_interval_and_sample_its_last_row():
    tr = trajectory("s-curve", 30.0, hz=10).iloc[:-3]  # 3 rows short of a full interval
    ep = emulate(tr, scenario(30.0, 10, 2), profile=noiseless(), seed=0)
    f = ep.frame
    assert len(f) == 1 + (len(tr) - 1) // 5
    last = tr.iloc[::5].reset_index(drop=True).iloc[: len(f)]
    assert np.array_equal(f["t"], last["t"]) and np.array_equal(f["gnss_e"], last["true_e"])
    means = (
        tr.iloc[1 : 1 + 5 * (len(f) - 1)][["yaw_rate", "true_speed", "accel_long"]]
        .to_numpy()
        .reshape(len(f) - 1, 5, 3)
        .mean(axis=1)
    )
    assert np.allclose(f["yaw_rate"][1:], means[:, 0], atol=1e-12)
    assert np.allclose(f["speed"][1:], means[:, 1], atol=1e-12)
    assert np.allclose(f["accel_long"][1:], means[:, 2], atol=1e-12)
    assert f["yaw_rate"][0] == tr["yaw_rate"][0]
    # the gyro integrates interval means (not the exact integral): a small model error
    assert np.abs(wrap_angle(f["heading"] - f["true_heading"])).max() < 0.01
    assert np.allclose(f["gnss_speed"], f["true_speed"], atol=1e-12)
    # Doppler's course is the heading plus the bicycle's slip at the frame's steering
    slip = np.arctan(0.5 * np.tan(last["steering"].to_numpy()))
    assert np.abs(slip).max() > 0.005  # the s-curve steers, so the slip is tested
    assert np.abs(wrap_angle(f["gnss_course"] - f["true_heading"] - slip)).max() < 1e-12


# -- noise statistics ----------------------------------------------------------------------
def test_gnss_error_std_matches_the_profile():
    tr = trajectory("straight", 3600.0)
    p = get_profile("consumer").replace(gnss_bias_tau_s=2.0, outage_rate_per_h=0.0)
    errs = []
    for seed in range(2):
        f = emulate(tr, scenario(3600.0), profile=p, seed=seed).frame
        errs.append(np.stack([f["gnss_e"] - f["true_e"], f["gnss_n"] - f["true_n"]]))
    err = np.concatenate(errs, axis=1)
    expected = math.sqrt(
        (p.gnss_bias_sigma_m**2 + p.gnss_white_m**2) * math.exp(p.hdop_log_sigma**2)
    )
    assert err.std(axis=1) == pytest.approx([expected, expected], rel=0.08)
    assert np.abs(err.mean(axis=1)).max() < 0.15


def test_gnss_error_scales_with_hdop():
    p = get_profile("consumer").replace(
        gnss_bias_tau_s=1.0, hdop_log_sigma=0.4, hdop_tau_s=30.0, outage_rate_per_h=0.0
    )
    f = emulate(trajectory("straight", 3600.0), scenario(3600.0), profile=p, seed=4).frame
    err = np.hypot(f["gnss_e"] - f["true_e"], f["gnss_n"] - f["true_n"]).to_numpy()
    hdop = f["gnss_hdop"].to_numpy()
    low, high = hdop <= np.quantile(hdop, 0.25), hdop >= np.quantile(hdop, 0.75)
    ratio = np.sqrt(np.mean(err[high] ** 2) / np.mean(err[low] ** 2))
    assert ratio == pytest.approx(hdop[high].mean() / hdop[low].mean(), rel=0.1)
    assert ratio > 1.5


def test_gnss_white_and_gauss_markov_parts_separate():
    tr = trajectory("straight", 3600.0)
    p = get_profile("automotive").replace(hdop_log_sigma=0.0, outage_rate_per_h=0.0)
    f = emulate(tr, scenario(3600.0), profile=p, seed=5).frame
    d = np.diff(f["gnss_e"] - f["true_e"])
    phi = math.exp(-0.1 / p.gnss_bias_tau_s)
    expected = math.sqrt(2 * p.gnss_white_m**2 + 2 * p.gnss_bias_sigma_m**2 * (1 - phi))
    assert d.std() == pytest.approx(expected, rel=0.05)
    # the slow part: 60 s means wander by about sigma_b, far more than white noise would
    slow = (f["gnss_e"] - f["true_e"]).to_numpy()[:36000].reshape(60, 600).mean(axis=1)
    assert 0.4 * p.gnss_bias_sigma_m < slow.std() < 1.6 * p.gnss_bias_sigma_m


def test_slow_processes_run_on_across_noise_blocks():
    p = noiseless().replace(
        gnss_bias_sigma_m=2.0, gnss_bias_tau_s=100.0, hdop_log_sigma=0.2, gyro_bias_sigma_rad_s=1e-3
    )
    f = emulate(
        trajectory("straight", 3 * BLOCK / 10), scenario(3 * BLOCK / 10), profile=p, seed=1
    ).frame
    for col, truth in (("gnss_e", "true_e"), ("gnss_hdop", None), ("yaw_rate", None)):
        x = (f[col] - f[truth]) if truth else f[col]
        jumps = np.abs(np.diff(x.to_numpy()))
        at_edges = jumps[[BLOCK - 1, 2 * BLOCK - 1]]
        assert at_edges.max() < 6 * jumps.std() + 0.011, col


def test_hdop_and_satellites_move_together_in_their_ranges():
    p = get_profile("consumer").replace(outage_rate_per_h=0.0)
    f = emulate(trajectory("straight", 3600.0), scenario(3600.0), profile=p, seed=2).frame
    hdop, sats = f["gnss_hdop"].to_numpy(), f["gnss_sats"].to_numpy()
    assert 1.3 < hdop.mean() < 1.7 and hdop.std() > 0.05
    assert np.percentile(hdop, 1) > 1.0 and np.percentile(hdop, 99) < 2.2
    assert sats.min() >= 5 and sats.max() <= 10 and len(np.unique(sats)) >= 3
    assert np.corrcoef(hdop, sats)[0, 1] < -0.6
    assert np.abs(np.diff(hdop)).max() < 0.05  # slowly varying
    assert np.array_equal(hdop, np.round(hdop, 2))


def test_outages_report_no_fix():
    p = get_profile("consumer").replace(outage_rate_per_h=60.0, outage_mean_s=5.0)
    ep = emulate(trajectory("straight", 3600.0), scenario(3600.0), profile=p, seed=8)
    f = ep.frame
    out = f["gnss_valid"].to_numpy() == 0
    starts = np.flatnonzero(np.diff(out.astype(int)) == 1)
    assert 30 <= len(starts) <= 95
    assert 3.0 < out.sum() / 10 / len(starts) < 7.5
    assert f.loc[out, ["gnss_e", "gnss_n", "gnss_speed", "gnss_course"]].isna().all().all()
    assert (f.loc[out, "gnss_hdop"] == NO_FIX_HDOP).all()
    assert (f.loc[out, "gnss_sats"] == p.outage_sats).all()
    assert f.loc[~out, ["gnss_e", "gnss_n"]].notna().all().all()
    clean = emulate(
        trajectory("straight", 600.0),
        scenario(600.0),
        profile=p.replace(outage_rate_per_h=0.0),
        seed=8,
    ).frame
    assert (clean["gnss_valid"] == 1).all()


def test_wheel_scale_factor_stays_in_range_and_speed_is_quantised():
    tr = trajectory("straight", 200.0, speed=25.0)
    p = get_profile("consumer")
    scales = []
    for seed in range(20):
        f = emulate(tr, scenario(200.0), profile=p, seed=seed).frame
        speed = f["speed"].to_numpy()[1:]
        assert np.allclose(speed / p.wheel_quant_mps, np.rint(speed / p.wheel_quant_mps))
        scales.append(speed.mean() / 25.0 - 1.0)
    scales = np.abs(scales)
    assert scales.max() <= p.wheel_scale_max + 0.002
    assert scales.max() > 0.5 * p.wheel_scale_max and len(np.unique(scales)) == 20


def test_imu_white_noise_and_gnss_velocity_match_the_profile():
    tr = trajectory("straight", 1800.0)
    p = get_profile("automotive").replace(gyro_bias_sigma_rad_s=0.0)
    f = emulate(tr, scenario(1800.0), profile=p, seed=6).frame
    assert f["accel_long"].std() == pytest.approx(p.accel_white_mps2_rthz * math.sqrt(10), rel=0.05)
    assert f["yaw_rate"].std() == pytest.approx(p.gyro_white_rad_s_rthz * math.sqrt(10), rel=0.05)
    assert abs(f["yaw_rate"].mean()) < 3 * p.gyro_turn_on_rad_s
    assert f["gnss_speed"].std() == pytest.approx(p.gnss_vel_white_mps, rel=0.1)
    assert abs(f["gnss_speed"].mean() - 20.0) < 0.01
    assert (f["gnss_course"] - 0.4).std() == pytest.approx(p.gnss_vel_white_mps / 20.0, rel=0.1)
    assert (f["steering"]).std() == pytest.approx(p.steering_white_rad, rel=0.05)


@pytest.mark.parametrize("profile", ["consumer", "automotive", "av-gps-rover"])
def test_heading_filter_tracks_a_circle_without_diverging(profile):
    tr = trajectory("circle", 900.0, speed=12.0, radius=40.0)  # ~43 laps, heading wraps
    sc = scenario(900.0, 10, 1 if profile == "av-gps-rover" else 10, profile)
    f = emulate(tr, sc, seed=13).frame
    err = np.degrees(wrap_angle(f["heading"] - f["true_heading"]))
    hz = sc.gnss_hz
    assert np.all((f["heading"] > -math.pi) & (f["heading"] <= math.pi))
    assert np.abs(err[20 * hz :]).max() < 4.0
    assert np.sqrt(np.mean(err[-60 * hz :] ** 2)) < 2.0
    # without the compass the gyro bias alone would have drifted by this much
    gyro_bias = np.degrees((f["yaw_rate"] - 12.0 / 40.0).mean())
    assert abs(gyro_bias) * 900 > 10 * np.abs(err[-60 * hz :]).max()


# -- bad input -----------------------------------------------------------------------------
def test_rates_must_divide():
    with pytest.raises(ConfigError, match="multiple of gnss_hz"):
        SensorSuite("consumer", gnss_hz=3, policy_hz=10, seed=0)
    with pytest.raises(ConfigError, match="multiple of gnss_hz"):
        emulate(trajectory("straight", 5.0), scenario(5.0, 10, 4))
    with pytest.raises(ConfigError, match="gnss_hz must be a positive"):
        SensorSuite("consumer", gnss_hz=0, policy_hz=10, seed=0)


def test_bad_trajectories_and_rows_are_data_errors():
    tr = trajectory("straight", 5.0)
    with pytest.raises(DataError, match="yaw_rate"):
        emulate(tr.drop(columns="yaw_rate"), scenario(5.0))
    with pytest.raises(DataError, match="does not match policy_hz"):
        emulate(tr, scenario(5.0, 20, 10))
    shifted = tr.assign(t=tr["t"] + 1.0)
    with pytest.raises(DataError, match="starts at 1 s"):
        emulate(shifted, scenario(5.0))
    broken = tr.copy()
    broken.loc[7, "true_e"] = np.nan
    with pytest.raises(DataError, match="'true_e', row 7"):
        emulate(broken, scenario(5.0))
    suite = SensorSuite("consumer", 2, 10, 0)
    with pytest.raises(DataError, match="expected 1"):
        suite.step(tr.iloc[:5])
    suite.step(tr.iloc[:1])
    with pytest.raises(DataError, match="expected 5"):
        suite.step(tr.iloc[1:3].to_dict("records"))


# -- Doppler against highway-env's motion ---------------------------------------------------


def _lateral_misfit(frame: pd.DataFrame, ve: np.ndarray, vn: np.ndarray, dt: float) -> float:
    """rms (m) across the heading of Δp − Δt·(v_k + v_{k−1})/2 per frame.

    Δp is the GNSS position increment minus the GNSS error increment, i.e. the true
    increment (measured on truth: the error is gnss − true), so what is left is how well
    the velocity the receiver reports describes how the car really moved.
    """
    err_e = frame["gnss_e"].to_numpy() - frame["true_e"].to_numpy()
    err_n = frame["gnss_n"].to_numpy() - frame["true_n"].to_numpy()
    de = np.diff(frame["gnss_e"].to_numpy()) - np.diff(err_e)
    dn = np.diff(frame["gnss_n"].to_numpy()) - np.diff(err_n)
    re = de - dt * (ve[1:] + ve[:-1]) / 2
    rn = dn - dt * (vn[1:] + vn[:-1]) / 2
    psi = frame["true_heading"].to_numpy()[1:]
    return float(np.sqrt(np.nanmean((-re * np.sin(psi) + rn * np.cos(psi)) ** 2)))


@pytest.mark.parametrize(("name", "seed", "gain"), [("highway", 1, 0.85), ("racetrack", 0, 0.3)])
def test_doppler_follows_the_course_so_integrated_velocity_matches_positions(
    tmp_path_factory, cache_dir, name, seed, gain
):
    """highway-env moves the car along ψ + β; a Doppler along ψ alone (the old model,
    rebuilt here from truth) shows a lateral velocity v·sin β the positions do not have,
    in every lane change (highway seed 1 changes lanes in its first 20 s) and bend."""
    spec = load_scenario(short_spec(tmp_path_factory.mktemp(f"doppler-{name}"), name, 20))
    traj = load_trajectory(spec, seed, cache_dir=cache_dir)
    if name == "highway":  # a lane change is in the data
        assert (np.abs(np.diff(traj["lane_lateral"].to_numpy())) > 1.0).any()
    quiet = get_profile(spec.profile).replace(gnss_vel_white_mps=0.0)
    f = emulate(traj, spec, profile=quiet, seed=seed).frame
    dt = 1.0 / spec.gnss_hz
    speed, course = f["gnss_speed"].to_numpy(), f["gnss_course"].to_numpy()
    now = _lateral_misfit(f, speed * np.cos(course), speed * np.sin(course), dt)
    v, psi = f["true_speed"].to_numpy(), f["true_heading"].to_numpy()
    before = _lateral_misfit(f, v * np.cos(psi), v * np.sin(psi), dt)
    print(f"{name}: lateral misfit {now:.5f} m per frame, {before:.5f} m along the heading")
    assert now < gain * before, (now, before)
    if name == "highway":
        assert now < 0.003  # below 3 cm/s of lateral velocity error per 0.1 s frame


# -- the fast kernels are the reference libraries bit for bit ------------------------------


class FilterpyHeading:
    """The onboard heading filter as it ran before the gains were tabulated: a filterpy
    KalmanFilter stepped frame by frame (the reference :class:`sensors._HeadingFilter`
    must equal to the bit)."""

    def __init__(self, profile: SensorProfile, dt: float) -> None:
        from filterpy.kalman import KalmanFilter

        f, q, r, p0 = heading_model(profile, dt)
        self.kf = KalmanFilter(dim_x=2, dim_z=1, dim_u=1)
        self.kf.F, self.kf.B, self.kf.H = f, np.array([[dt], [0.0]]), np.array([[1.0, 0.0]])
        self.kf.Q, self.kf.R, self.kf.inv = q, np.array([[r]]), np.reciprocal
        self.p0 = p0

    def run(self, gyro, compass, *, start: bool) -> np.ndarray:
        kf, out = self.kf, np.empty(len(compass))
        for k, (u, c) in enumerate(zip(gyro, compass, strict=True)):
            if start and k == 0:
                kf.x, kf.P = np.array([[wrap_angle(c)], [0.0]]), self.p0
            else:
                kf.predict(u=u)
                pred = float(kf.x[0, 0])
                kf.update(pred + wrap_angle(c - pred))
                kf.x[0, 0] = wrap_angle(float(kf.x[0, 0]))
            out[k] = float(kf.x[0, 0])
        return out


def lfilter_gauss_markov(w, sigma, phi, prev):
    """The Gauss–Markov process through scipy's lfilter, as the sensors computed it."""
    from scipy.signal import lfilter

    x = sigma * math.sqrt(1.0 - phi * phi) * w
    if prev is None:
        x[0] = sigma * w[0]
        zi = np.zeros((1, *w.shape[1:]))
    else:
        zi = (phi * prev)[None, ...]
    return lfilter([1.0], [1.0, -phi], x, axis=0, zi=zi)[0]


def bits(values) -> np.ndarray:
    """Float bits, so -0.0 != 0.0 and NaN payloads count."""
    return np.ascontiguousarray(values, dtype=float).view(np.int64)


@pytest.mark.parametrize("profile", sorted(PROFILES))
@pytest.mark.parametrize("gnss_hz", [10, 1])
def test_heading_filter_is_filterpys_bit_for_bit(profile, gnss_hz):
    rng = np.random.default_rng(gnss_hz)
    n = 3 * BLOCK  # far past the gains' settling, heading wrapping on a circle
    gyro = (0.3 + 0.01 * rng.standard_normal(n)).tolist()
    compass = (np.cumsum(gyro) / gnss_hz + 0.02 * rng.standard_normal(n)).tolist()
    prof = get_profile(profile)
    want = FilterpyHeading(prof, 1.0 / gnss_hz).run(gyro, compass, start=True)
    fast = sensors._HeadingFilter(prof, 1.0 / gnss_hz)
    assert np.array_equal(bits(fast.run(gyro, compass, start=True)), bits(want))
    # streaming in uneven pieces continues the same recursion
    fast, cuts = sensors._HeadingFilter(prof, 1.0 / gnss_hz), [0, 1, 2, 700, 701, 2000, n]
    pieces = [
        fast.run(gyro[a:b], compass[a:b], start=a == 0)
        for a, b in zip(cuts, cuts[1:], strict=False)
    ]
    assert np.array_equal(bits(np.concatenate(pieces)), bits(want))


@pytest.mark.parametrize("shape", [(BLOCK,), (BLOCK, 2), (7, 3)])
@pytest.mark.parametrize("sigma", [0.0, 1e-3, 2.5])
def test_gauss_markov_is_scipys_lfilter_bit_for_bit(shape, sigma):
    rng = np.random.default_rng(len(shape) + int(sigma * 10))
    for tau_s, prev in ((200.0, None), (3.0, rng.standard_normal(shape[1:])), (1e6, None)):
        phi = math.exp(-0.1 / tau_s)
        w = rng.standard_normal(shape)
        got = sensors._gauss_markov(w.copy(), sigma, phi, prev)
        assert got.shape == shape
        assert np.array_equal(bits(got), bits(lfilter_gauss_markov(w.copy(), sigma, phi, prev)))


@pytest.mark.parametrize(
    ("profile", "policy_hz", "gnss_hz"),
    [("consumer", 10, 10), ("automotive", 10, 10), ("rtk", 20, 5), ("av-gps-rover", 10, 1)],
)
def test_episodes_are_those_of_filterpy_and_lfilter(profile, policy_hz, gnss_hz, monkeypatch):
    """Every column of whole episodes, batch and streaming, against the slow reference
    path: the sensors with filterpy's filter and scipy's lfilter put back."""
    duration = math.ceil((BLOCK + 80) / gnss_hz)
    tr = trajectory("circle", duration, hz=policy_hz)
    prof = get_profile(profile).replace(outage_rate_per_h=300.0)
    sc = scenario(duration, policy_hz, gnss_hz, profile)
    fast = [emulate(tr, sc, profile=prof, seed=s).frame for s in (0, 5)]
    monkeypatch.setattr(sensors, "_HeadingFilter", FilterpyHeading)
    monkeypatch.setattr(sensors, "_gauss_markov", lfilter_gauss_markov)
    for seed, got in zip((0, 5), fast, strict=True):
        want = emulate(tr, sc, profile=prof, seed=seed).frame
        assert list(got.columns) == list(want.columns)
        for col in want.columns:
            assert got[col].dtype == want[col].dtype, col
            assert np.array_equal(bits(got[col]), bits(want[col])), col


def test_the_heading_gains_are_a_filterpy_filters_bit_for_bit():
    # The sensors replay the heading filter's gains from their own copy of filterpy's
    # covariance recursion (importing filterpy costs every run ~1 s); filterpy is the
    # reference, on every profile and rate, past the first table extension.
    from filterpy.kalman import KalmanFilter

    from spoofbench.sensors import _Gains, heading_model

    for profile in PROFILES.values():
        for dt in (0.1, 0.2, 1.0):
            gains = _Gains(profile, dt)
            gains.upto(300)
            k0, k1 = gains.upto(700)
            f, q, r, p0 = heading_model(profile, dt)
            kf = KalmanFilter(dim_x=2, dim_z=1, dim_u=1)
            kf.F, kf.B, kf.H, kf.Q = f, np.array([[dt], [0.0]]), np.array([[1.0, 0.0]]), q
            kf.R, kf.inv, kf.x, kf.P = np.array([[r]]), np.reciprocal, np.zeros((2, 1)), p0
            for i in range(700):
                kf.predict(u=0.0)
                kf.update(0.0)
                assert (k0[i], k1[i]) == (float(kf.K[0, 0]), float(kf.K[1, 0])), (profile.name, i)

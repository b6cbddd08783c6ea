"""Attacks: closed-form offsets, labels, streaming == batch, presets, validation, plugins."""

from __future__ import annotations

import math
import re
import textwrap
import types

import numpy as np
import pandas as pd
import pytest

from spoofbench.attacks import (
    ATTACKS,
    LOSS_OF_LOCK_HDOP,
    ROAD_DIRECTIONS,
    Attack,
    Drift,
    Meander,
    Ramp,
    Step,
    make_attack,
    register_attack,
)
from spoofbench.catalog import catalog_dir, catalog_names
from spoofbench.episode import Episode
from spoofbench.errors import ConfigError, DataError
from spoofbench.sensors import SensorSuite, emulate, get_profile

DURATION = 120.0
GNSS_COLUMNS = (
    "gnss_e",
    "gnss_n",
    "gnss_valid",
    "gnss_hdop",
    "gnss_sats",
    "gnss_speed",
    "gnss_course",
)
SCENARIO = types.SimpleNamespace(
    name="synthetic", duration_s=DURATION, policy_hz=10, gnss_hz=10, profile="consumer"
)
#: A profile with frequent outages, so attacks meet frames without a fix.
GAPPY = get_profile("consumer").replace(outage_rate_per_h=120.0, outage_mean_s=3.0)
#: Presets whose direction does not need a road (the s-curve below has no lanes; the
#: road directions are tested on real roads in tests/test_lane_attacks.py).
LANE_FREE_PRESETS = [
    p for p in catalog_names("attacks") if make_attack(p).direction not in ROAD_DIRECTIONS
]
CLOSED_FORMS = {
    "ramp": lambda r, tau: r * tau,
    "drift": lambda r, tau: 0.5 * r * tau**2,
    "meander": lambda r, tau: r * tau * np.sin(2 * np.pi * tau / 30.0),
    "step": lambda r, tau: np.full_like(tau, r),
}


def s_curve(duration_s: float = DURATION, hz: int = 10) -> pd.DataFrame:
    """Truth of a car weaving (heading ±0.8 rad) while its speed swings 14–26 m/s."""
    t = np.arange(round(duration_s * hz) + 1) / hz
    w_psi, w_v = 2 * np.pi / 40.0, 2 * np.pi / 60.0
    psi, dpsi = 0.8 * np.sin(w_psi * t), 0.8 * w_psi * np.cos(w_psi * t)
    v, dv = 20.0 + 6.0 * np.sin(w_v * t), 6.0 * w_v * np.cos(w_v * t)
    e = np.concatenate(([0.0], np.cumsum(v[1:] * np.cos(psi[1:]) / hz)))
    n = np.concatenate(([0.0], np.cumsum(v[1:] * np.sin(psi[1:]) / hz)))
    return pd.DataFrame(
        {
            "t": t,
            "true_e": e,
            "true_n": n,
            "true_heading": psi,
            "true_speed": v,
            "yaw_rate": dpsi,
            "accel_long": dv,
            "accel_lat": v * dpsi,
            "steering": 0.1 * dpsi,
            "crashed": np.zeros_like(t),
        }
    )


@pytest.fixture(scope="module")
def clean() -> Episode:
    ep = emulate(s_curve(), SCENARIO, profile=GAPPY, seed=3)
    assert (ep.frame["gnss_valid"] == 0).any()
    return ep


def stream(attack: Attack, episode: Episode, episode_seed=None) -> pd.DataFrame:
    attack.reset(episode.meta["duration_s"], episode_seed=episode_seed)
    return pd.DataFrame([attack.step(r) for r in episode.frame.to_dict("records")])


def same(a: pd.Series | np.ndarray, b: pd.Series | np.ndarray) -> bool:
    return np.array_equal(np.asarray(a, float), np.asarray(b, float), equal_nan=True)


def expected_unit(direction: str, heading: float, bearing_deg: float = 0.0):
    if direction == "lateral":
        return np.array([-math.sin(heading), math.cos(heading)])
    if direction == "longitudinal":
        return np.array([math.cos(heading), math.sin(heading)])
    b = math.radians(bearing_deg)
    return np.array([math.sin(b), math.cos(b)])


# -- offsets and labels --------------------------------------------------------------------
@pytest.mark.parametrize("family", ["ramp", "drift", "meander", "step"])
@pytest.mark.parametrize("direction", ["lateral", "longitudinal", "bearing"])
def test_offsets_equal_the_closed_forms(clean, family, direction):
    rate, onset = 0.7, 41.23
    extra = {"bearing_deg": 30.0} if direction == "bearing" else {}
    attacked = (
        make_attack(family, rate=rate, onset_s=onset, direction=direction, **extra)
        .apply(clean)
        .frame
    )
    t = clean.frame["t"].to_numpy()
    active = t >= onset
    k0 = int(np.argmax(active))
    assert k0 == int(np.searchsorted(t, onset)) and t[k0 - 1] < onset <= t[k0]
    u = expected_unit(direction, clean.frame["true_heading"][k0], 30.0)
    m = np.where(active, CLOSED_FORMS[family](rate, np.where(active, t - onset, 0.0)), 0.0)
    assert np.allclose(attacked["offset_e"], m * u[0], rtol=0, atol=1e-9)
    assert np.allclose(attacked["offset_n"], m * u[1], rtol=0, atol=1e-9)
    assert (attacked.loc[~active, ["offset_e", "offset_n"]] == 0).all().all()
    assert np.array_equal(attacked["label"], active.astype(int))
    shift = attacked["gnss_e"] - clean.frame["gnss_e"]
    valid = clean.frame["gnss_valid"].to_numpy() == 1
    assert np.allclose(shift[valid], attacked["offset_e"][valid], rtol=0, atol=1e-9)


def test_lateral_is_left_of_the_heading_at_onset():
    frame = {
        "t": 0.0,
        "gnss_e": 0.0,
        "gnss_n": 0.0,
        "gnss_valid": 1,
        "gnss_hdop": 1.0,
        "gnss_sats": 8,
        "true_heading": 0.0,
    }
    out = make_attack("step", rate=2.0, onset_s=0.0).reset(10.0).step(frame)
    assert (out["offset_e"], out["offset_n"]) == pytest.approx((0.0, 2.0))  # east → north
    out = (
        make_attack("step", rate=2.0, onset_s=0.0, direction="bearing", bearing_deg=90.0)
        .reset(10.0)
        .step(frame)
    )
    assert (out["offset_e"], out["offset_n"]) == pytest.approx((2.0, 0.0))  # due east


def test_random_direction_comes_from_the_seed(clean):
    a = make_attack("ramp", rate=0.5, onset_s=10.0, direction="random", seed=1).apply(clean)
    b = make_attack("ramp", rate=0.5, onset_s=10.0, direction="random", seed=1).apply(clean)
    c = make_attack("ramp", rate=0.5, onset_s=10.0, direction="random", seed=2).apply(clean)
    ua = (a.meta["attack"]["direction_e"], a.meta["attack"]["direction_n"])
    uc = (c.meta["attack"]["direction_e"], c.meta["attack"]["direction_n"])
    assert math.hypot(*ua) == pytest.approx(1.0) and ua != uc
    assert same(a.frame["offset_e"], b.frame["offset_e"])
    tau = np.clip(a.frame["t"] - 10.0, 0, None)
    assert np.allclose(np.hypot(a.frame["offset_e"], a.frame["offset_n"]), 0.5 * tau, atol=1e-9)


@pytest.mark.parametrize("fraction", [0.25, 0.333])
def test_onset_fraction_attacks_from_the_first_frame_at_or_after_it(clean, fraction):
    attacked = make_attack("ramp", rate=0.3, onset_fraction=fraction).apply(clean)
    t = clean.frame["t"].to_numpy()
    first = int(np.flatnonzero(attacked.frame["label"])[0])
    assert t[first] >= fraction * DURATION > t[first - 1]
    assert attacked.meta["attack"]["onset_s"] == fraction * DURATION
    assert attacked.frame["label"][first:].all()


def test_cap_bounds_the_offset(clean):
    attacked = make_attack("drift", rate=0.5, onset_s=20.0, cap=12.5).apply(clean).frame
    mag = np.hypot(attacked["offset_e"], attacked["offset_n"])
    tau = np.clip(attacked["t"] - 20.0, 0, None)
    assert np.allclose(mag, np.minimum(0.25 * tau**2, 12.5), atol=1e-9)
    assert mag.max() == pytest.approx(12.5) and np.isclose(mag, 12.5).sum() > 100
    meander = make_attack("meander", rate=1.0, onset_s=5.0, cap=3.0).apply(clean).frame
    assert np.abs(np.hypot(meander["offset_e"], meander["offset_n"])).max() <= 3.0 + 1e-12


def test_duration_ends_the_attack(clean):
    attacked = make_attack("ramp", rate=1.0, onset_s=30.0, duration_s=20.0).apply(clean).frame
    t = clean.frame["t"].to_numpy()
    active = (t >= 30.0) & (t < 50.0)
    assert np.array_equal(attacked["label"], active.astype(int))
    after = t >= 50.0
    assert (attacked.loc[after, ["offset_e", "offset_n"]] == 0).all().all()
    assert same(attacked.loc[after, "gnss_e"], clean.frame.loc[after, "gnss_e"])
    assert np.hypot(attacked["offset_e"], attacked["offset_n"]).max() == pytest.approx(19.9)


def test_step_onset_on_a_frame_boundary(clean):
    attacked = make_attack("step", rate=4.0, onset_s=30.0).apply(clean).frame
    first = int(np.flatnonzero(attacked["label"])[0])
    assert attacked["t"][first] == 30.0
    assert np.hypot(attacked["offset_e"][first], attacked["offset_n"][first]) == pytest.approx(4.0)


# -- paired episodes, quality, velocity ----------------------------------------------------
@pytest.mark.parametrize("preset", LANE_FREE_PRESETS)
def test_attacked_equals_clean_outside_the_attack(clean, preset):
    attacked = make_attack(preset, duration_s=40.0).apply(clean)
    a, c = attacked.frame, clean.frame
    active = a["label"].to_numpy() == 1
    assert active.sum() == 400
    for col in c.columns:
        assert same(a.loc[~active, col], c.loc[~active, col]), col
        if col not in (*GNSS_COLUMNS, "label", "offset_e", "offset_n"):
            assert same(a[col], c[col]), col
    invalid = c["gnss_valid"].to_numpy() == 0
    assert a.loc[invalid, ["gnss_e", "gnss_n"]].isna().all().all()
    assert clean.meta["attack"] is None and (c["label"] == 0).all()
    assert attacked.meta["attack"]["name"] == preset
    assert {k: v for k, v in attacked.meta.items() if k != "attack"} == {
        k: v for k, v in clean.meta.items() if k != "attack"
    }


def test_loss_of_lock_reports_no_fix_and_no_satellites_while_active(clean):
    attacked = make_attack("loss-of-lock", onset_s=60.0, duration_s=30.0).apply(clean).frame
    active = attacked["label"].to_numpy() == 1
    assert (attacked.loc[active, "gnss_hdop"] == LOSS_OF_LOCK_HDOP).all()
    assert (attacked.loc[active, "gnss_sats"] == 0).all()
    assert (attacked.loc[active, "gnss_valid"] == 0).all()  # as AV-GPS: no fix ...
    had_fix = active & (clean.frame["gnss_valid"].to_numpy() == 1)
    moved = np.hypot(
        *(attacked.loc[had_fix, c] - clean.frame.loc[had_fix, c] for c in ("gnss_e", "gnss_n"))
    )
    assert had_fix.any() and (moved > 1.0).all()  # ... yet a position
    for column in ("gnss_hdop", "gnss_valid", "gnss_sats"):
        assert same(attacked.loc[~active, column], clean.frame.loc[~active, column])
    nominal = make_attack("step", rate=50.0, onset_s=60.0).apply(clean).frame
    assert same(nominal["gnss_hdop"], clean.frame["gnss_hdop"])
    assert same(nominal["gnss_sats"], clean.frame["gnss_sats"])


@pytest.mark.parametrize(
    ("family", "rate_of"),
    [
        ("ramp", lambda r, tau: np.full_like(tau, r)),
        ("drift", lambda r, tau: r * tau),
        (
            "meander",
            lambda r, tau: (
                r
                * (
                    np.sin(2 * np.pi * tau / 30)
                    + 2 * np.pi * tau / 30 * np.cos(2 * np.pi * tau / 30)
                )
            ),
        ),
    ],
)
def test_consistent_velocity_follows_the_fake_track(clean, family, rate_of):
    rate, onset = 0.4, 50.0
    attacked = make_attack(family, rate=rate, onset_s=onset).apply(clean).frame  # the default
    c = clean.frame
    hit = (attacked["label"] == 1).to_numpy() & (c["gnss_valid"] == 1).to_numpy()

    def velocity(f):
        return np.stack(
            [f["gnss_speed"] * np.cos(f["gnss_course"]), f["gnss_speed"] * np.sin(f["gnss_course"])]
        )

    dv = velocity(attacked)[:, hit] - velocity(c)[:, hit]
    k0 = int(np.flatnonzero(attacked["label"])[0])
    u = expected_unit("lateral", c["true_heading"][k0])
    expected = rate_of(rate, (c["t"].to_numpy() - onset)[hit])
    assert np.allclose(dv, np.outer(u, expected), atol=1e-9)
    assert same(attacked.loc[~hit, "gnss_speed"], c.loc[~hit, "gnss_speed"])
    plain = make_attack(family, rate=rate, onset_s=onset, velocity="truthful").apply(clean).frame
    assert same(plain["gnss_e"], attacked["gnss_e"])
    assert same(plain["gnss_speed"], c["gnss_speed"]) and same(
        plain["gnss_course"], c["gnss_course"]
    )


def test_consistent_velocity_stops_when_the_cap_holds(clean):
    attacked = (
        make_attack("ramp", rate=1.0, onset_s=50.0, cap=5.0, velocity="consistent")
        .apply(clean)
        .frame
    )
    held = (attacked["t"] > 56.0).to_numpy() & (clean.frame["gnss_valid"] == 1).to_numpy()
    assert np.allclose(
        attacked.loc[held, "gnss_speed"], clean.frame.loc[held, "gnss_speed"], atol=1e-9
    )
    moving = (attacked["t"].between(50.0, 54.9)).to_numpy() & (
        clean.frame["gnss_valid"] == 1
    ).to_numpy()
    assert not np.allclose(
        attacked.loc[moving, "gnss_speed"], clean.frame.loc[moving, "gnss_speed"], atol=1e-3
    )


# -- streaming == batch --------------------------------------------------------------------
@pytest.mark.parametrize(
    "options",
    [
        {"family": "ramp", "rate": 0.2, "onset_s": 33.33},
        {
            "family": "drift",
            "rate": 0.05,
            "onset_fraction": 0.4,
            "cap": 20.0,
            "velocity": "consistent",
        },
        {
            "family": "meander",
            "rate": 0.3,
            "onset_s": 10.0,
            "period_s": 12.0,
            "direction": "longitudinal",
            "duration_s": 70.0,
        },
        {"family": "ramp", "rate": 0.5, "onset_fraction": [0.1, 0.6], "velocity": "truthful"},
        {"family": "step", "rate": 8.0, "onset_s": 90.05, "quality": "loss-of-lock"},
        {"family": "ramp", "rate": 0.1, "onset_s": 5.0, "direction": "random", "seed": 7},
        {
            "family": "drift",
            "rate": 0.1,
            "onset_s": 0.0,
            "direction": "bearing",
            "bearing_deg": 200.0,
        },
    ],
)
def test_streaming_equals_batch_to_the_bit(clean, options):
    options = dict(options)
    attack = make_attack(options.pop("family"), **options)
    batch = attack.apply(clean).frame
    live = stream(attack, clean, episode_seed=(clean.meta["seed"], clean.meta["sensor_seed"]))
    assert list(live.columns) == list(batch.columns)
    for col in batch.columns:
        assert same(live[col], batch[col]), col


@pytest.mark.parametrize("preset", LANE_FREE_PRESETS)
def test_live_pipeline_equals_replay(preset):
    tr = s_curve(60.0)
    sc = types.SimpleNamespace(**{**vars(SCENARIO), "duration_s": 60.0})
    attack = make_attack(preset)
    replay = attack.apply(emulate(tr, sc, profile=GAPPY, seed=5)).frame
    suite = SensorSuite(GAPPY, 10, 10, 5)
    attack.reset(60.0, episode_seed=(5, 5))  # the recipe's seeds, as SpoofEnv passes them
    rows = tr.to_dict("records")
    live = pd.DataFrame([attack.step(suite.step(rows[i : i + 1])) for i in range(len(rows))])
    for col in replay.columns:
        assert same(live[col], replay[col]), col


def test_streaming_direction_uses_the_heading_of_the_first_attacked_frame():
    attack = make_attack("ramp", rate=1.0, onset_s=1.0).reset(10.0)
    base = {"gnss_e": 0.0, "gnss_n": 0.0, "gnss_valid": 1, "gnss_hdop": 1.0, "gnss_sats": 8}
    attack.step({**base, "t": 0.5, "true_heading": 1.0})
    out = attack.step({**base, "t": 1.5, "true_heading": math.pi / 2})
    assert (out["offset_e"], out["offset_n"]) == pytest.approx((-0.5, 0.0))
    out = attack.step({**base, "t": 2.0, "true_heading": 0.0})  # direction stays fixed
    assert (out["offset_e"], out["offset_n"]) == pytest.approx((-1.0, 0.0))
    assert out["label"] == 1 and type(out["label"]) is int


def test_step_needs_reset_and_apply_refuses_an_attacked_episode(clean):
    with pytest.raises(ConfigError, match="reset"):
        make_attack("ramp").step(clean.frame.iloc[0].to_dict())
    attacked = make_attack("ramp").apply(clean)
    with pytest.raises(DataError, match="already attacked"):
        make_attack("drift").apply(attacked)
    no_heading = Episode(clean.frame.drop(columns="true_heading"), dict(clean.meta))
    with pytest.raises(DataError, match="true_heading"):
        make_attack("ramp").apply(no_heading)
    assert make_attack("ramp", direction="bearing", bearing_deg=10.0).apply(no_heading)
    # Data without Doppler have none to fake: a consistent attack moves the position only.
    no_velocity = Episode(clean.frame.drop(columns=["gnss_speed", "gnss_course"]), dict(clean.meta))
    moved = make_attack("ramp", onset_s=30.0).apply(no_velocity).frame
    assert same(moved["gnss_e"], make_attack("ramp", onset_s=30.0).apply(clean).frame["gnss_e"])
    assert "gnss_speed" not in moved
    course_only = Episode(clean.frame.drop(columns=["gnss_speed"]), dict(clean.meta))
    with pytest.raises(DataError, match="has gnss_course but not gnss_speed.*truthful") as info:
        make_attack("stealthy-ramp").apply(course_only)
    assert "\n" not in str(info.value)
    assert make_attack("stealthy-ramp", velocity="truthful").apply(course_only)


def test_meta_records_the_attack(clean):
    attacked = make_attack("meander", rate=0.25, onset_s=12.0, cap=9.0, duration_s=50.0).apply(
        clean
    )
    meta = attacked.meta["attack"]
    k0 = int(np.flatnonzero(attacked.frame["label"])[0])
    u = expected_unit("lateral", clean.frame["true_heading"][k0])
    assert meta["family"] == "meander" and meta["rate"] == 0.25 and meta["onset_s"] == 12.0
    assert (meta["direction_e"], meta["direction_n"]) == pytest.approx(tuple(u))
    assert meta["bearing_deg"] == pytest.approx(math.degrees(math.atan2(u[0], u[1])) % 360)
    assert (meta["cap"], meta["duration_s"], meta["quality"], meta["period_s"]) == (
        9.0,
        50.0,
        "nominal",
        30.0,
    )
    assert meta["velocity"] == "consistent" and meta["onset_range_s"] is None


# -- validation ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"rate": 0.0}, "rate must be > 0"),
        ({"rate": -0.2}, "rate must be > 0"),
        ({"rate": float("nan")}, "finite number"),
        ({"rate": float("inf")}, "finite number"),
        ({"rate": "fast"}, "finite number"),
        ({"rate": True}, "finite number"),
        ({"cap": -1.0}, "cap must be >= 0"),
        ({"direction": "sideways"}, "unknown attack direction 'sideways'; known: lateral"),
        ({"quality": "spotty"}, "unknown attack quality 'spotty'; known: nominal, loss-of-lock"),
        ({"direction": "bearing"}, "needs bearing_deg"),
        ({"duration_s": 0.0}, "duration_s must be > 0"),
        ({"onset_fraction": 1.0, "onset_s": None}, "onset_fraction must be in"),
        ({"onset_s": -3.0}, "onset_s must be >= 0"),
        ({"velocity": "yes"}, "unknown attack velocity 'yes'; known: consistent, truthful"),
        ({"onset_s": [10.0, 5.0]}, r"onset_s range \[10.0, 5.0\]: low must be <= high"),
        ({"onset_s": [1.0, 2.0, 3.0]}, "one number or a range"),
        ({"onset_s": [-1.0, 2.0]}, "both ends must be >= 0 s"),
        ({"onset_fraction": [0.2, 1.0], "onset_s": None}, "both ends must be in"),
        ({"onset_fraction": [0.2, "x"], "onset_s": None}, "finite number"),
        ({"seed": -1}, "seed must be"),
    ],
)
def test_bad_options_are_one_line_config_errors(options, message):
    kwargs = {"rate": 0.2, "onset_s": 10.0, **options}
    with pytest.raises(ConfigError, match=message) as info:
        Ramp(**{k: v for k, v in kwargs.items() if v is not None})
    assert "\n" not in str(info.value)


def test_exactly_one_onset_form():
    with pytest.raises(ConfigError, match="exactly one attack onset"):
        Ramp(0.2)
    with pytest.raises(ConfigError, match="exactly one attack onset"):
        Ramp(0.2, onset_s=3.0, onset_fraction=0.2)
    with pytest.raises(ConfigError, match="attack 'drift'.*exactly one attack onset"):
        make_attack("drift", rate=0.1, onset_s=3.0, onset_fraction=0.2)
    with pytest.raises(ConfigError, match="period_s must be > 0"):
        Meander(0.2, onset_s=1.0, period_s=0.0)


def test_onset_past_the_end_is_caught_when_the_duration_is_known(clean):
    attack = make_attack("ramp", onset_s=150.0)
    with pytest.raises(ConfigError, match="onset 150 s is past the episode end"):
        attack.apply(clean)
    with pytest.raises(ConfigError, match="past the episode end"):
        attack.reset(DURATION)
    attack.reset(200.0)


def test_unknown_attack_lists_presets_and_families():
    with pytest.raises(
        ConfigError,
        match=r"unknown attack 'zap'; presets: .*fusionripper"
        r".*; families: .*meander.*step",
    ):
        make_attack("zap")


def test_unknown_override_is_named():
    with pytest.raises(ConfigError, match="attack 'ramp': unknown option 'speed'"):
        make_attack("ramp", speed=3.0)
    with pytest.raises(ConfigError, match="unknown option 'period_s'"):
        make_attack("ramp", period_s=3.0)


# -- presets -------------------------------------------------------------------------------
def test_required_presets_exist_with_headers():
    names = set(catalog_names("attacks"))
    assert {
        "ramp",
        "drift",
        "meander",
        "step",
        "fusionripper",
        "stealthy-ramp",
        "loss-of-lock",
    } <= names
    for name in names:
        text = (catalog_dir("attacks") / f"{name}.toml").read_text()
        assert text.startswith("#") and "family = " in text, name


@pytest.mark.parametrize("preset", catalog_names("attacks"))
def test_every_preset_builds_and_its_family_matches(preset):
    attack = make_attack(preset)
    assert attack.name == preset
    assert type(attack) is ATTACKS.get(attack.family)
    assert attack.onset_s is not None or attack.onset_fraction is not None


def test_preset_values_and_overrides():
    fr = make_attack("fusionripper")
    assert isinstance(fr, Ramp) and fr.rate == 0.2 and fr.direction == "lateral"
    assert make_attack("stealthy-ramp").velocity == "consistent"
    assert make_attack("ramp").onset_fraction == (0.2, 0.5)
    assert make_attack("loss-of-lock").quality == "loss-of-lock"
    assert isinstance(make_attack("step"), Step) and isinstance(make_attack("drift"), Drift)
    assert make_attack("meander").period_s == 30.0
    over = make_attack("ramp", rate=0.05, onset_s=12.0, cap=None, quality=None)
    assert (over.rate, over.onset_s, over.onset_fraction, over.cap) == (0.05, 12.0, None, None)
    bearing = make_attack("ramp", bearing_deg=45.0)
    assert bearing.direction == "bearing" and bearing.bearing_deg == 45.0


def test_preset_from_a_path(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('family = "drift"\nrate = 0.3\nonset_s = 4.0\ndirection = "longitudinal"\n')
    attack = make_attack(str(path), cap=7.0)
    assert isinstance(attack, Drift) and attack.name == "mine"
    assert (attack.rate, attack.onset_s, attack.cap) == (0.3, 4.0, 7.0)


def test_preset_with_unknown_key_names_file_and_key(tmp_path):
    path = tmp_path / "typo.toml"
    path.write_text('family = "ramp"\nrate = 0.3\nonset_s = 4.0\nonset = 5.0\n')
    with pytest.raises(ConfigError, match=rf"{path}: unknown key 'onset'; allowed: .*rate"):
        make_attack(path)


def test_malformed_preset_names_file_and_line(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text('family = "ramp"\nrate = 0.3\nonset_s = = 4\n')
    with pytest.raises(ConfigError, match=rf"{path}: malformed TOML: .*line 3") as info:
        make_attack(path)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("rate = 0.3\nonset_s = 1.0\n", "needs family"),
        ('family = "wobble"\nrate = 0.3\nonset_s = 1.0\n', "unknown attack 'wobble'; known: drift"),
        ('family = "ramp"\nrate = -0.3\nonset_s = 1.0\n', "rate must be > 0"),
        ('family = "ramp"\nonset_s = 1.0\n', "give rate"),
    ],
)
def test_bad_preset_contents(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message) as info:
        make_attack(path)
    assert "\n" not in str(info.value)


def test_missing_preset_path():
    with pytest.raises(ConfigError, match="no such attack spec file"):
        make_attack("nowhere/else.toml")


# -- plugins -------------------------------------------------------------------------------
class Zigzag(Attack):
    """A user's family: a triangle wave of amplitude ``rate`` metres and period 10 s."""

    family = "zigzag"
    rate_unit = "m"

    def magnitude(self, tau):
        phase = (tau / 10.0) % 1.0
        return self.rate * (1.0 - 4.0 * np.abs(phase - 0.5))


def test_a_registered_user_attack_works_by_name(clean, monkeypatch):
    monkeypatch.setattr(ATTACKS, "_items", dict(ATTACKS._items))
    register_attack("zigzag", Zigzag)
    attack = make_attack("zigzag", rate=0.3, onset_s=20.0)  # consistent velocity by default
    assert isinstance(attack, Zigzag)
    attacked = attack.apply(clean)
    tau = np.clip(attacked.frame["t"].to_numpy() - 20.0, 0, None)
    expected = np.where(tau > 0, 0.3 * (1 - 4 * np.abs((tau / 10) % 1 - 0.5)), 0.0)
    expected[np.flatnonzero(tau == 0)[-1]] = 0.3 * (1 - 4 * 0.5)  # m(0) at onset itself
    assert np.allclose(
        np.hypot(attacked.frame["offset_e"], attacked.frame["offset_n"]),
        np.abs(expected),
        atol=1e-9,
    )
    assert attacked.meta["attack"]["family"] == "zigzag"
    assert same(stream(attack, clean)["gnss_speed"], attacked.frame["gnss_speed"])
    with pytest.raises(ConfigError, match="already registered"):
        register_attack("zigzag", Ramp)
    with pytest.raises(ConfigError, match="not a subclass"):
        register_attack("not-an-attack", dict)


def test_an_entry_point_attack_works_by_name(tmp_path, monkeypatch):
    (tmp_path / "spoof_plugin.py").write_text(
        textwrap.dedent("""
        import numpy as np
        from spoofbench.attacks import Attack

        class Square(Attack):
            def magnitude(self, tau):
                return self.rate * tau ** 3
    """)
    )
    dist = tmp_path / "spoof_plugin-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: spoof-plugin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[spoofbench.attacks]\ncubic = spoof_plugin:Square\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(ATTACKS, "_items", dict(ATTACKS._items))
    monkeypatch.setattr(ATTACKS, "_entry_points_loaded", False)
    attack = make_attack("cubic", rate=0.01, onset_s=0.0)
    assert attack.family == "cubic" and attack.name == "cubic"
    tau = np.array([0.0, 1.0, 2.0])
    assert np.allclose(attack.magnitude_rate(tau), 0.03 * tau**2, atol=1e-6)


def test_get_params_rebuild_every_family_and_describe_carries_a_plugins_options(monkeypatch):
    from spoofbench.attacks import attack_class

    for name in ("ramp", "drift", "meander", "step", "loss-of-lock", "fusionripper"):
        attack = make_attack(name, rate=0.3, onset_s=4.0)
        rebuilt = type(attack)(**attack.get_params())
        assert rebuilt.get_params() == attack.get_params()
        assert type(attack) is attack_class(name)
    assert make_attack("meander", rate=1.0, onset_s=0.0, period_s=12.0).describe()["period_s"] == 12

    class Wobble(Zigzag):
        def __init__(self, rate, *, wobble_hz: float = 0.5, **options):
            super().__init__(rate, **options)
            self.wobble_hz = wobble_hz

    monkeypatch.setattr(ATTACKS, "_items", dict(ATTACKS._items))
    register_attack("wobble", Wobble)
    wobble = make_attack("wobble", rate=0.3, onset_s=1.0, wobble_hz=2.0)
    assert wobble.get_params()["wobble_hz"] == 2.0
    assert wobble.describe()["wobble_hz"] == 2.0 and wobble.describe()["period_s"] is None
    with pytest.raises(ConfigError, match="unknown attack 'nope'.*--plugin FILE.py"):
        attack_class("nope")


# -- onsets drawn per episode ------------------------------------------------------------
def test_a_ranged_onset_is_drawn_per_episode_and_recorded_as_truth(clean):
    attack = make_attack("ramp", rate=0.3, onset_fraction=[0.2, 0.5])
    onsets = []
    for sensor_seed in range(12):
        ep = Episode(clean.frame, {**clean.meta, "sensor_seed": sensor_seed}, source="x")
        attacked = attack.apply(ep)
        meta = attacked.meta["attack"]
        t = attacked.frame["t"].to_numpy()
        first = int(np.flatnonzero(attacked.frame["label"])[0])
        assert t[first] >= meta["onset_s"] > t[first - 1]  # the label starts at the draw
        assert meta["onset_range_s"] == [0.2 * DURATION, 0.5 * DURATION]
        assert meta["onset_fraction"] == [0.2, 0.5]
        onsets.append(meta["onset_s"])
        again = make_attack("ramp", rate=0.3, onset_fraction=[0.2, 0.5]).apply(ep)
        assert again.meta["attack"]["onset_s"] == meta["onset_s"]  # same seeds, same onset
    assert min(onsets) >= 24.0 and max(onsets) < 60.0
    assert len(set(onsets)) == len(onsets) and np.ptp(onsets) > 15.0  # spread, not fixed
    other = make_attack("ramp", rate=0.3, onset_fraction=[0.2, 0.5], seed=1).apply(clean)
    assert other.meta["attack"]["onset_s"] != attack.apply(clean).meta["attack"]["onset_s"]
    fixed = make_attack("ramp", rate=0.3, onset_s=33.0).apply(clean).meta["attack"]
    assert (fixed["onset_s"], fixed["onset_range_s"]) == (33.0, None)


def test_a_ranged_onset_past_the_end_fails_whatever_the_draw(clean):
    with pytest.raises(ConfigError, match="range ends at 130 s, which is past the episode end"):
        make_attack("ramp", onset_s=[10.0, 130.0]).apply(clean)
    attack = make_attack("ramp", onset_s=[10.0, 10.0]).reset(DURATION)
    assert attack.onset_s_ == 10.0


def test_live_env_draws_the_same_onset_as_replay(highway_short, cache_dir):
    from spoofbench.env import SpoofEnv

    onsets = []
    for seed in (0, 1):
        kw = dict(scenario=highway_short, seed=seed, cache_dir=cache_dir)
        labels = {}
        for mode in ("replay", "live"):
            options = {"rate": 0.5, "onset_fraction": [0.2, 0.8]}
            env = SpoofEnv(attack="ramp", attack_options=options, mode=mode, **kw)
            _, info = env.reset()
            rows, done = [info["truth"]["label"]], False
            while not done:
                _, _, done, _, info = env.step(0)
                rows.append(info["truth"]["label"])
            labels[mode] = rows
        assert labels["live"] == labels["replay"] and 0 < sum(labels["live"]) < len(rows)
        onsets.append(labels["live"].index(1))
    assert onsets[0] != onsets[1]  # each episode draws its own onset


def test_a_retired_option_names_its_replacement(tmp_path):
    path = tmp_path / "old.toml"
    path.write_text('family = "ramp"\nrate = 0.3\nonset_s = 4.0\nconsistent_velocity = true\n')
    for call in (lambda: make_attack(path), lambda: make_attack("ramp", consistent_velocity=1)):
        with pytest.raises(ConfigError, match='consistent_velocity.*replaced by velocity = "c'):
            call()


def test_cli_onset_ranges_and_velocity_parse_or_fail_in_one_line(capsys):
    import argparse

    from spoofbench.commands.common import add_attack_options, attack_from_args

    parser = argparse.ArgumentParser()
    add_attack_options(parser, default="ramp")
    args = parser.parse_args(["--onset", "20,40", "--velocity", "truthful"])
    attack = attack_from_args(args)
    assert (attack.onset_s, attack.onset_fraction, attack.velocity) == (
        (20.0, 40.0),
        None,
        "truthful",
    )
    args = parser.parse_args(["--onset-fraction", "0.2, 0.5"])
    assert attack_from_args(args).onset_fraction == (0.2, 0.5)
    assert attack_from_args(parser.parse_args(["--onset", "7"])).onset_s == 7.0
    for bad, message in (
        (["--onset", "40,20"], "LOW must be <= HIGH"),
        (["--onset", "1,2,3"], "not one number or a range LOW,HIGH"),
        (["--onset-fraction", "0.2,1.5"], "must be in \\[0, 1\\)"),
        (["--onset=-1,3"], "must be >= 0"),
        (["--consistent-velocity"], "replaced by --velocity consistent|truthful"),
        (["--velocity", "fake"], "invalid choice"),
    ):
        with pytest.raises(SystemExit):
            parser.parse_args(bad)
        err = capsys.readouterr().err.strip().splitlines()
        assert re.search(message, err[-1]), err


def test_training_attacks_keep_the_naive_spoofer_the_checkpoints_were_trained_on():
    from spoofbench.learned.training_data import draw_attack

    rng = np.random.default_rng(0)
    drawn = [draw_attack(rng) for _ in range(20)]
    assert {a.velocity for a in drawn} == {"truthful"}
    assert all(isinstance(a.onset_fraction, float) for a in drawn)  # one fixed onset each


# -- plugin families that misbehave, and the plausibility limits (docs/attacks.md) -------------
class _Raises(Ramp):
    family = "raises"

    def magnitude(self, tau):
        raise ZeroDivisionError("plugin bug")


class _Scalar(Ramp):
    family = "scalar"

    def magnitude(self, tau):
        return 3.0


class _Short(Ramp):
    family = "short"

    def magnitude(self, tau):
        return np.asarray(tau)[:-1]


class _NotNumbers(Ramp):
    family = "words"

    def magnitude(self, tau):
        return ["far"] * len(tau)


class _NaN(Ramp):
    family = "nan"

    def magnitude(self, tau):
        return np.where(tau > 2.0, np.nan, self.rate * tau)


@pytest.mark.parametrize(
    ("cls", "needle"),
    [
        (_Raises, r"magnitude\(tau\) raised ZeroDivisionError: plugin bug; fix the attack family"),
        (_Scalar, r"magnitude\(tau\) returned shape \(\) for tau of shape \(1201,\)"),
        (_Short, r"magnitude\(tau\) returned shape \(1200,\) for tau of shape \(1201,\)"),
        (_NotNumbers, r"magnitude\(tau\) returned list, not numbers"),
        (_NaN, r"offset is nan at t = 12\.1 s \(\d+ attacked frame\(s\)\)"),
    ],
)
def test_a_misbehaving_family_is_one_line_naming_it(clean, cls, needle) -> None:
    attack = cls(0.5, onset_s=10.0)
    with pytest.raises(ConfigError, match=needle) as info:
        attack.apply(clean)
    text = str(info.value)
    assert text.startswith(f"attack '{cls.family}' (test_attacks.{cls.__qualname__}): ")
    assert "\n" not in text and "data" not in text.split(":")[0]


def test_a_misbehaving_family_fails_the_same_way_streaming(clean) -> None:
    attack = _Short(0.5, onset_s=0.0).reset(DURATION)
    frame = clean.frame.iloc[5].to_dict()
    with pytest.raises(ConfigError, match=r"returned shape \(0,\) for tau of shape \(1,\)"):
        attack.step(frame)


def test_offsets_beyond_the_limit_are_refused_naming_the_attack(clean) -> None:
    from spoofbench.attacks import MAX_OFFSET_M

    # 1e6 m after 10 s of ramp at 1e5 m/s: the first frame past the limit is t = 20.1 s
    rate = MAX_OFFSET_M / 10.0
    with pytest.raises(
        ConfigError, match=r"attack 'ramp': offset reaches 1\.01e\+06 m at t = 20\.1 s"
    ):
        Ramp(rate, onset_s=10.0).apply(clean)
    with pytest.raises(ConfigError, match=r"offset reaches .* lower the rate \(now 1e\+300 m/s\)"):
        make_attack("ramp", rate=1e300, onset_s=10.0).apply(clean)
    # a cap keeps it in bounds, and the limit itself is allowed
    capped = Ramp(rate, onset_s=10.0, cap=MAX_OFFSET_M).apply(clean)
    assert np.abs(capped.frame["offset_e"]).max() <= MAX_OFFSET_M


def test_an_attack_window_with_no_frame_is_refused(clean) -> None:
    # frames every 0.1 s: [10.01, 10.06) holds none, [10.01, 10.11) holds t = 10.1
    with pytest.raises(ConfigError, match=r"window \[10\.01 s, 10\.06 s\) holds no frame"):
        Ramp(0.5, onset_s=10.01, duration_s=0.05).apply(clean)
    hit = Ramp(0.5, onset_s=10.01, duration_s=0.1).apply(clean)
    assert hit.frame["label"].sum() == 1
    assert hit.frame.loc[hit.frame["label"] == 1, "t"].item() == pytest.approx(10.1)

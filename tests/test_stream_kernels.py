"""The streamed frame's fast path is the batch kernel bit for bit.

``SensorSuite.step`` and ``Attack.step`` run the shared elementwise kernels on Python
floats (``spoofbench.sensors.FloatOps``) where ``SensorSuite.run`` and ``Attack.apply`` run
them on arrays (``ArrayOps``). These tests compare float bits (so −0.0 ≠ 0.0 and NaN
payloads count) over episodes longer than a noise block, through outages, dropouts, lane
crossings and heading wraps, and check that the fast path is the one the stream takes.
"""

from __future__ import annotations

import math
import types

import numpy as np
import pandas as pd
import pytest

from spoofbench import sensors
from spoofbench.attacks import Attack, episode_seed, make_attack
from spoofbench.episode import INT_COLUMNS
from spoofbench.sensors import (
    ARRAY_OPS,
    BLOCK,
    FLOAT_OPS,
    PROFILES,
    SensorSuite,
    emulate,
    get_profile,
    wrap_angle,
)


def bits(values) -> np.ndarray:
    """Float bits, so -0.0 != 0.0 and NaN payloads count."""
    return np.ascontiguousarray(values, dtype=float).view(np.int64)


def lane_drive(n_rows: int, hz: int, *, seed: int = 0) -> pd.DataFrame:
    """A drive that circles (its heading wraps past ±π, unwrapped as the simulator may
    give it) while weaving across 3.5 m lanes (the lateral jumps by a lane width at each
    crossing) with a noisy steering, and a few rows where the lane is unknown (NaN)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_rows) / hz
    psi = 0.3 + 0.25 * t + 0.05 * np.sin(t)
    v = 22.0 + 4.0 * np.sin(t / 7.0)
    width = 3.5 + 0.1 * np.sin(t / 11.0)
    offset = 2.6 * np.sin(t / 3.0)  # across two lane boundaries
    lateral = (offset + width / 2) % width - width / 2
    lateral[rng.choice(n_rows, 5, replace=False)] = np.nan
    return pd.DataFrame(
        {
            "t": t,
            "true_e": np.cumsum(v * np.cos(psi)) / hz,
            "true_n": np.cumsum(v * np.sin(psi)) / hz,
            "true_heading": psi,
            "true_speed": v,
            "yaw_rate": 0.25 + 0.05 * np.cos(t),
            "accel_long": 4.0 / 7.0 * np.cos(t / 7.0),
            "accel_lat": v * 0.25,
            "steering": 0.05 * rng.standard_normal(n_rows),
            "lane_lateral": lateral,
            "lane_width": width,
            "lane_heading": wrap_angle(psi - 0.02 * np.cos(t / 3.0)),
        }
    )


def streamed(suite: SensorSuite, table: pd.DataFrame, *, as_frames: bool = False) -> list[dict]:
    suite.reset()
    records, out, i = table.to_dict("records"), [], 0
    while i + suite.rows_needed <= len(records):
        k = suite.rows_needed
        out.append(suite.step(table.iloc[i : i + k] if as_frames else records[i : i + k]))
        i += k
    return out


def assert_frames_equal(stream: list[dict], batch: pd.DataFrame) -> None:
    assert len(stream) == len(batch)
    for frame in stream[:3] + stream[-3:]:
        assert list(frame) == list(batch.columns)
        for c, v in frame.items():
            assert type(v) is (int if c in INT_COLUMNS else float), (c, type(v))
    table = pd.DataFrame(stream)
    for c in batch.columns:
        assert np.array_equal(bits(table[c]), bits(batch[c])), c


def array_path_forbidden(*_args, **_kwargs):
    raise AssertionError("the stream took the array path")


PROFILE_CASES = [
    *sorted(PROFILES),
    "gappy-lane",  # outages and camera dropouts every few seconds, coarse wheel quantisation
]


def profile_of(name: str) -> sensors.SensorProfile:
    if name == "gappy-lane":
        return get_profile("automotive-lane").replace(
            name="gappy-lane",
            outage_rate_per_h=600.0,
            outage_mean_s=2.0,
            cam_dropout_rate_per_h=900.0,
            cam_dropout_mean_s=0.5,
            wheel_quant_mps=0.25,
        )
    return get_profile(name)


@pytest.mark.parametrize("profile", PROFILE_CASES)
@pytest.mark.parametrize(("policy_hz", "gnss_hz"), [(10, 10), (20, 5)])
def test_sensor_step_is_run_bit_for_bit(profile, policy_hz, gnss_hz, monkeypatch):
    ratio = policy_hz // gnss_hz
    table = lane_drive(1 + ratio * (BLOCK + 90), policy_hz)
    suite = SensorSuite(profile_of(profile), gnss_hz, policy_hz, seed=7)
    batch = suite.run(table)
    if profile == "gappy-lane":
        assert (batch["gnss_valid"] == 0).any() and (batch["cam_conf"] == 0).any()
    monkeypatch.setattr(SensorSuite, "_frames", array_path_forbidden)
    assert_frames_equal(streamed(suite, table), batch)
    assert_frames_equal(streamed(suite, table, as_frames=True), batch)


def test_sensor_rows_the_fast_path_cannot_take_continue_the_same_stream():
    """A lane value of None reads as NaN (the array path takes that row); the streams and
    filter go on as if every row had been streamed alike."""
    table = lane_drive(300, 10)
    table.loc[[40, 41, 200], "lane_lateral"] = np.nan
    records = table.to_dict("records")
    for k in (40, 41, 200):
        records[k]["lane_lateral"] = None
    for profile in ("automotive", "automotive-lane"):
        suite = SensorSuite(profile, 10, 10, seed=2)
        batch = suite.run(table)
        suite.reset()
        assert_frames_equal([suite.step([r]) for r in records], batch)


def test_float_ops_are_numpys_array_loops_bit_for_bit():
    rng = np.random.default_rng(0)
    edges = [0.0, -0.0, math.pi, -math.pi, math.pi / 2, 1e-300, -1e-300, 1e300, 710.0]
    x = np.concatenate((edges, [math.nan, math.inf, -math.inf], rng.uniform(-8, 8, 20_000)))
    y = np.concatenate((edges[::-1], [1.0, -math.inf, 0.0], rng.uniform(-8, 8, 20_000)))
    with np.errstate(all="ignore"):
        for name in ("tan", "arctan", "cos", "sin"):
            want = getattr(ARRAY_OPS, name)(x)
            got = [getattr(FLOAT_OPS, name)(v) for v in x.tolist()]
            assert np.array_equal(bits(got), bits(want)), name
        for name in ("hypot", "arctan2"):
            want = getattr(ARRAY_OPS, name)(x, y)
            got = [
                getattr(FLOAT_OPS, name)(a, b) for a, b in zip(x.tolist(), y.tolist(), strict=True)
            ]
            assert np.array_equal(bits(got), bits(want)), name
        halves = np.concatenate((np.arange(-6, 6) + 0.5, [-0.4, -0.0, 0.0, 2.5000001], x))
        got = [FLOAT_OPS.rint(v) for v in halves.tolist()]
        assert np.array_equal(bits(got), bits(np.rint(halves)))
        got = [wrap_angle(v) for v in x.tolist()]
        assert np.array_equal(bits(got), bits(wrap_angle(x)))


# -- attacks -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def clean():
    """A clean lane episode with outages (attacked frames without a fix), past one block."""
    table = lane_drive(BLOCK + 200, 10)
    table["lane_lateral"] = table["lane_lateral"].fillna(0.0)  # along-lane needs its lanes
    sc = types.SimpleNamespace(
        name="stream-kernels",
        duration_s=float(table["t"].iloc[-1]),
        policy_hz=10,
        gnss_hz=10,
        profile="automotive-lane",
    )
    ep = emulate(table, sc, profile=profile_of("gappy-lane"), seed=4)
    assert (ep.frame["gnss_valid"] == 0).any()
    return ep


ATTACKS = [
    ("ramp", {}),
    ("drift", {"rate": 0.05, "direction": "longitudinal"}),
    ("meander", {"rate": 0.3, "period_s": 17.0, "cap": 4.0}),
    ("step", {"rate": 5.0, "direction": "bearing", "bearing_deg": 200.0, "duration_s": 30.0}),
    ("ramp", {"direction": "random", "seed": 3, "quality": "loss-of-lock"}),
    ("ramp", {"rate": 0.4, "velocity": "truthful", "cap": 0.0}),
    ("longitudinal-ramp", {}),
    ("longitudinal-ramp", {"rate": 1.0, "duration_s": 25.0, "quality": "loss-of-lock"}),
]


def attack_stream(attack: Attack, episode, *, fast: bool = True) -> list[dict]:
    attack.reset(episode.meta["duration_s"], episode_seed=episode_seed(episode.meta))
    if not fast:
        attack._fast = False  # the 1-frame array path, as every frame streamed before
    return [attack.step(r) for r in episode.frame.to_dict("records")]


def assert_values_equal(stream: list[dict], batch: pd.DataFrame) -> None:
    """Equal values (NaN where NaN): streaming leaves the offset +0.0 before onset, where
    the batch, which knows the direction at onset from the start, has ±0.0."""
    table = pd.DataFrame(stream)
    assert list(table.columns) == list(batch.columns)
    for c in batch.columns:
        assert np.array_equal(table[c].to_numpy(float), batch[c].to_numpy(float), equal_nan=True)


@pytest.mark.parametrize(("name", "options"), ATTACKS)
def test_attack_step_is_the_array_kernel_bit_for_bit(clean, name, options, monkeypatch):
    attack = make_attack(name, onset_fraction=[0.1, 0.6], **options)
    batch = attack.apply(clean).frame
    reference = attack_stream(attack, clean, fast=False)
    assert_values_equal(reference, batch)
    monkeypatch.setattr(Attack, "_corrupt", array_path_forbidden)
    assert_frames_equal(attack_stream(attack, clean), pd.DataFrame(reference))


class Doubled(Attack):
    """A family that changes the kernel itself: its stream takes the array path."""

    family = "doubled-test"

    def magnitude(self, tau):
        return self.rate * tau

    def _corrupt(self, cols):
        out = super()._corrupt(cols)
        out["offset_e"] = 2.0 * out["offset_e"]
        return out


def test_a_family_overriding_the_kernel_streams_through_it(clean):
    attack = Doubled(0.5, onset_s=30.0)
    batch = attack.apply(clean).frame
    assert_values_equal(attack_stream(attack, clean), batch)
    plain = make_attack("ramp", rate=0.5, onset_s=30.0).apply(clean).frame
    assert (plain["offset_e"] != 0).any()
    assert np.array_equal(bits(batch["offset_e"]), bits(2.0 * plain["offset_e"]))

"""Harm times on real highway-env drives: off-road, wrong-way and lane exit of the spoofed fix."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import short_spec

from spoofbench.attacks import make_attack
from spoofbench.harm import (
    LANE_COLUMNS,
    OFF_ROAD_M,
    WRONG_WAY_M,
    harm_times,
    lane_exit_mask,
)
from spoofbench.recipes import make_episode

ONSET_S = 5.0
RATE = 0.2
#: Highway seeds whose first 30 s keep one lane (0) and change lanes (2): see the lateral
#: jumps asserted below, so the choice is checked, not assumed.
KEEPS_LANE, CHANGES_LANE = 0, 2


@pytest.fixture(scope="module")
def highway30(tmp_path_factory):
    return short_spec(tmp_path_factory.mktemp("harm-specs"), "highway", 30)


def _lane_jumps(frame) -> np.ndarray:
    return np.flatnonzero(np.abs(np.diff(frame["lane_lateral"].to_numpy())) > 1.0)


def _ramp(**options):
    return make_attack("ramp", rate=RATE, onset_s=ONSET_S, **options)


def test_clean_drives_never_come_to_harm_even_through_lane_changes(highway30, cache_dir):
    for seed, changes in ((KEEPS_LANE, False), (CHANGES_LANE, True)):
        frame = make_episode(highway30, seed, cache_dir=cache_dir).frame
        assert (len(_lane_jumps(frame)) > 0) == changes, seed
        lateral, half = frame["lane_lateral"].to_numpy(), frame["lane_width"].to_numpy() / 2
        assert np.all(np.abs(lateral) <= half)  # highway-env's lane is the closest one
        assert not lane_exit_mask(frame).any()
        times = harm_times(frame)
        assert all(math.isnan(v) for v in (times.off_road_s, times.lane_exit_s, times.wrong_way_s))


def test_lateral_ramp_reaches_off_road_wrong_way_and_leaves_the_lane(highway30, cache_dir):
    frame = make_episode(highway30, KEEPS_LANE, attack=_ramp(), cache_dir=cache_dir).frame
    times = harm_times(frame)
    dt = 0.1  # 10 Hz frames: the first frame at or after the analytic crossing
    assert times.off_road_s == pytest.approx(ONSET_S + math.ceil(OFF_ROAD_M / RATE / dt) * dt)
    assert times.off_road_s == pytest.approx(ONSET_S + 4.5)
    assert times.wrong_way_s == pytest.approx(ONSET_S + math.ceil(WRONG_WAY_M / RATE / dt) * dt)
    assert 8.0 <= times.lane_exit_s - ONSET_S <= 12.0
    # A car that keeps its lane centre (|lateral| ≈ 0) leaves a 4 m lane after (w/2)/rate.
    assert times.lane_exit_s - ONSET_S == pytest.approx(2.0 / RATE, abs=0.3)


def test_left_ramp_leaves_on_the_left_and_right_ramp_on_the_right(highway30, cache_dir):
    """The attack's ``lateral`` (left of the heading) is the lane's left normal: a left ramp
    pushes the spoofed fix to positive ``lane_lateral``, a right one to negative."""
    episodes = {
        "left": make_episode(highway30, KEEPS_LANE, attack=_ramp(), cache_dir=cache_dir),
        # the highway runs east, so a bearing of 180° (south) is right of the heading
        "right": make_episode(
            highway30,
            KEEPS_LANE,
            attack=_ramp(direction="bearing", bearing_deg=180.0),
            cache_dir=cache_dir,
        ),
    }
    exits = {}
    for side, ep in episodes.items():
        f = ep.frame
        theta = f["lane_heading"].to_numpy()
        across = -f["offset_e"].to_numpy() * np.sin(theta) + f["offset_n"].to_numpy() * np.cos(
            theta
        )
        active = f["label"].to_numpy() == 1
        assert np.all(np.sign(across[active][1:]) == (1 if side == "left" else -1))
        t_exit = harm_times(f).lane_exit_s
        row = int(np.flatnonzero(f["t"].to_numpy() == t_exit)[0])
        spoofed = f["lane_lateral"].iloc[row] + across[row]
        assert np.sign(spoofed) == (1 if side == "left" else -1)
        exits[side] = t_exit
    # centred in the lane, either way out is as far
    assert exits["left"] == pytest.approx(exits["right"], abs=0.3)


def test_frames_without_lanes_or_offsets_have_no_lane_harm(highway30, cache_dir):
    frame = make_episode(highway30, KEEPS_LANE, attack=_ramp(), cache_dir=cache_dir).frame
    with_lanes = harm_times(frame)
    no_lanes = harm_times(frame.drop(columns=list(LANE_COLUMNS)))  # as AV-GPS data
    assert math.isnan(no_lanes.lane_exit_s)
    assert no_lanes.off_road_s == with_lanes.off_road_s
    nan_lanes = frame.copy()
    nan_lanes[list(LANE_COLUMNS)] = np.nan  # a hand-made trajectory's episode
    assert math.isnan(harm_times(nan_lanes).lane_exit_s)
    no_offsets = harm_times(frame.drop(columns=["offset_e", "offset_n"]))
    assert all(math.isnan(v) for v in (no_offsets.off_road_s, no_offsets.lane_exit_s))

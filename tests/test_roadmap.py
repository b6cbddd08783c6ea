"""The road map (spoofbench.roadmap) and its export from highway-env (world.roadmap_export)."""

from __future__ import annotations

import copy
import dataclasses
import json
import math

import numpy as np
import pandas as pd
import pytest

from spoofbench.detectors.base import Detector
from spoofbench.env import SpoofEnv
from spoofbench.episode import Episode
from spoofbench.errors import ConfigError, DataError, DetectorError
from spoofbench.evaluation.judge import _hand, _table
from spoofbench.recipes import build_many, make_episode, recipe
from spoofbench.roadmap import Lane, RoadMap
from spoofbench.world import Drive, load_scenario, scenario_names
from spoofbench.world.roadmap_export import export_road_map, road_map

R = 20.0
CENTRE = np.array([5.0, 7.0])


def _toy_map() -> RoadMap:
    """A half circle (counter-clockwise in (e, n), so left is inward) and a straight lane
    running south from its end."""
    phi = np.linspace(0.0, np.pi, 64)
    arc = Lane(
        "a>b:0",
        CENTRE + R * np.stack((np.cos(phi), np.sin(phi)), axis=1),
        4.0,
        headings=phi + np.pi / 2,
    )
    straight = Lane("b>c:0", np.array([[-15.0, 7.0], [-15.0, -100.0]]), 3.5)
    return RoadMap("toy", (arc, straight))


def test_arc_is_exact_whatever_the_sampling() -> None:
    rng = np.random.default_rng(0)
    phi = rng.uniform(0.01, np.pi - 0.01, 2000)
    radius = R + rng.uniform(-1.8, 1.8, 2000)
    match = _toy_map().project(CENTRE[0] + radius * np.cos(phi), CENTRE[1] + radius * np.sin(phi))
    assert (match.lane == 0).all()
    np.testing.assert_allclose(match.lateral, R - radius, atol=1e-12)  # inward = left
    np.testing.assert_allclose(match.s, R * phi, atol=1e-11)
    np.testing.assert_allclose(np.cos(match.heading), np.cos(phi + np.pi / 2), atol=1e-12)
    assert (match.width == 4.0).all()
    assert _toy_map().lanes[0].length == pytest.approx(np.pi * R, abs=1e-12)


def test_project_point_at_round_trip_and_lateral_sign() -> None:
    road = _toy_map()
    rng = np.random.default_rng(1)
    lane = rng.integers(0, 2, 500)
    s = rng.uniform(0.5, 60.0, 500)
    lateral = rng.uniform(-1.5, 1.5, 500)
    e, n = road.point_at(lane, s, lateral)
    match = road.project(e, n)
    np.testing.assert_array_equal(match.lane, lane)
    np.testing.assert_allclose(match.s, s, atol=1e-9)
    np.testing.assert_allclose(match.lateral, lateral, atol=1e-9)
    # The straight lane runs south: its left is east.
    e0, _ = road.point_at(1, 20.0)
    e1, _ = road.point_at(1, 20.0, 1.0)
    assert float(e1 - e0) == pytest.approx(1.0)
    assert float(road.project(-14.0, -50.0).lateral) == pytest.approx(1.0)
    assert float(road.heading_at(1, 3.0)) == pytest.approx(-np.pi / 2)


def test_nan_in_nan_out_and_shapes() -> None:
    road = _toy_map()
    match = road.project(np.array([[np.nan, -15.0]]), np.array([[0.0, np.nan]]))
    assert match.lane.shape == (1, 2) and (match.lane == -1).all()
    assert np.isnan(match.s).all() and np.isnan(match.lateral).all()
    e, n = road.point_at(np.array([-1, 0]), np.array([1.0, np.nan]))
    assert np.isnan(e).all() and np.isnan(n).all()
    scalar = road.project(5.0, 27.5)
    assert int(scalar.lane) == 0 and float(scalar.lateral) == pytest.approx(-0.5)


def test_past_the_ends_continues_along_the_tangent() -> None:
    road = _toy_map()
    match = road.project(-14.0, -110.0)  # 10 m past the straight lane's end
    assert int(match.lane) == 1
    assert float(match.s) == pytest.approx(117.0)
    assert float(match.lateral) == pytest.approx(1.0)
    e, n = road.point_at(1, 117.0, 1.0)
    assert (float(e), float(n)) == pytest.approx((-14.0, -110.0))


def test_json_round_trip_digest_and_equality() -> None:
    road = _toy_map()
    text = json.dumps(road.to_dict())
    back = RoadMap.from_dict(json.loads(text))
    assert back == road and back.digest() == road.digest() and hash(back) == hash(road)
    assert back.lanes == road.lanes
    other = RoadMap("toy", road.lanes[:1])
    assert other != road
    assert len(road.digest()) == 64 and road.lane_index("b>c:0") == 1


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (lambda: RoadMap("empty", ()), "has no lanes"),
        (lambda: Lane("x", np.zeros((1, 2)), 3.0), "k >= 2"),
        (lambda: Lane("x", [[0, 0], [1, np.nan]], 3.0), "finite"),
        (lambda: Lane("x", [[0, 0], [0, 0]], 3.0), "consecutive points are equal"),
        (lambda: Lane("x", [[0, 0], [1, 0]], -1.0), "width"),
        (lambda: Lane("x", [[0, 0], [1, 0]], 3.0, s=[0.0, 2.0]), "arc length"),
        (lambda: Lane("x", [[0, 0], [1, 0]], 3.0, headings=[0.0, 0.0, 0.0]), "one value"),
        (lambda: Lane("x", [[0, 0], [1, 0]], 3.0, headings=[2.0, 2.0]), "90°"),
        (lambda: RoadMap.from_dict({"name": "m"}), "exactly 'name' and 'lanes'"),
        (lambda: RoadMap.from_dict({"name": "m", "lanes": [{"lane_id": "a"}]}), "missing"),
        (lambda: RoadMap("m", (_toy_map().lanes[0],) * 2), "repeat"),
        (lambda: _toy_map().point_at(5, 1.0), "lane must be an index"),
        (lambda: _toy_map().lane_index("nope"), "no lane"),
    ],
)
def test_bad_maps_are_one_line_errors(build, message: str) -> None:
    with pytest.raises(DataError, match=message) as caught:
        build()
    assert "\n" not in str(caught.value)


def _drive_with_lanes(name: str) -> tuple[pd.DataFrame, np.ndarray, np.ndarray, np.ndarray]:
    """Seed 0's truth, highway-env's lane of the ego at each row (``"from>to:index"``),
    its lane class and whether the car is between the lane's ends."""
    drive = Drive(load_scenario(name), 0)
    rows, ids, kinds, within = [drive.reset()], [], [], []

    def record() -> None:
        ego = drive.vehicle
        ids.append("{}>{}:{}".format(*ego.lane_index))
        kinds.append(type(ego.lane).__name__)
        s, _ = ego.lane.local_coordinates(ego.position)
        within.append(0.0 <= s <= ego.lane.length)

    record()
    while not drive.done:
        rows.append(drive.step())
        record()
    drive.close()
    return pd.DataFrame(rows), np.array(ids), np.array(kinds), np.array(within)


@pytest.mark.parametrize("name", sorted(scenario_names()))
def test_truth_lane_lateral_is_the_map_lateral(name: str) -> None:
    """Where the map's nearest lane is highway-env's lane of the ego, the truth columns are
    the map's to 1e-9 m. The exceptions (counted, bounded): rows where highway-env keeps a
    lane past its joint with the next one (its closest-lane search weighs heading, and a
    circular lane continues as a circle past its end, the map along the tangent): under 2 %
    of the rows of the racetracks; and the roundabout's sine entry lane, where highway-env
    measures the lateral along the straight base line's normal, not the curve's (< 5 cm)."""
    road = road_map(load_scenario(name))
    truth, ids, kinds, within = _drive_with_lanes(name)
    match = road.project(truth["true_e"].to_numpy(), truth["true_n"].to_numpy())
    mapped = np.array([road.lane_ids[i] for i in match.lane])
    same = (mapped == ids) & within
    sine = kinds == "SineLane"
    compared = same & ~sine
    assert compared.mean() > 0.5
    np.testing.assert_allclose(
        match.lateral[compared], truth["lane_lateral"].to_numpy()[compared], rtol=0, atol=1e-9
    )
    np.testing.assert_array_equal(match.width[compared], truth["lane_width"].to_numpy()[compared])
    heading_gap = np.angle(np.exp(1j * (match.heading - truth["lane_heading"].to_numpy())))
    np.testing.assert_allclose(heading_gap[compared], 0.0, atol=1e-9)
    assert (~same).mean() < 0.02
    if sine.any():
        gap = np.abs(match.lateral - truth["lane_lateral"].to_numpy())[same & sine]
        assert gap.max() < 0.05


@pytest.mark.parametrize("name", sorted(scenario_names()))
def test_the_road_does_not_depend_on_the_seed(name: str) -> None:
    scenario = load_scenario(name)
    first = export_road_map(scenario, seed=0)
    assert export_road_map(scenario, seed=12345) == first
    assert road_map(scenario) is road_map(scenario)  # memoised
    assert road_map(scenario) == first and first.name == name
    ids = first.lane_ids
    assert all(">" in i and ":" in i for i in ids)


def test_curves_are_sampled_every_metre_at_most() -> None:
    road = road_map(load_scenario("roundabout"))
    steps = [np.diff(lane.s).max() for lane in road.lanes if len(lane.s) > 2]
    assert steps and max(steps) <= 1.0 + 1e-9
    assert all(len(lane.s) == 2 for lane in road_map(load_scenario("highway")).lanes)


def test_a_scenario_without_a_road_is_a_one_line_config_error() -> None:
    scenario = dataclasses.replace(
        load_scenario("highway"), name="cartpole", env_id="CartPole-v1", env_config={}
    )
    with pytest.raises(ConfigError, match="'cartpole'.*cannot be exported") as caught:
        road_map(scenario)
    assert "\n" not in str(caught.value)


# --------------------------------------------------------------------------- the map channel


class _MapLateral(Detector):
    """Test detector: |lateral| of the GNSS fix on the map (0 without a fix)."""

    uses = ("gnss_e", "gnss_n")

    def update(self, frame) -> float:
        lateral = float(self.require_road_map().project(frame["gnss_e"], frame["gnss_n"]).lateral)
        return 0.0 if math.isnan(lateral) else abs(lateral)


def test_recipes_attach_the_scenario_map_to_clean_and_attacked_episodes() -> None:
    scenario = load_scenario("highway")
    expected = road_map(scenario)
    clean = make_episode("highway", 1)
    attacked = make_episode("highway", 1, attack="ramp")
    assert clean.road_map is expected and attacked.road_map is expected
    built = build_many([recipe("highway", 1), recipe("highway", 1), recipe("merge", 2)], workers=1)
    assert [ep.road_map for ep in built] == [expected, expected, road_map(load_scenario("merge"))]
    assert clean.observations().attrs["road_map"] is expected
    assert "road_map" not in clean.frame.attrs  # the table itself carries no map


def test_a_detector_sees_the_map_in_batch_and_streaming() -> None:
    episode = make_episode("highway-lane", 0, attack="ramp")
    table = _table(episode)
    handed = _hand(table)
    assert handed.attrs["road_map"] is episode.road_map
    det = _MapLateral()
    batch = det.score_batch(handed)
    assert det.road_map is episode.road_map and batch.max() > 1.0
    env = _MapLateral().wrap(SpoofEnv(episode, truth_in_info=False))
    assert env.unwrapped.road_map is episode.road_map
    _, info = env.reset()
    assert env.road_map is episode.road_map
    streamed, done = [info["spoof_score"][env.info_key]], False
    while not done:
        _, _, done, _, info = env.step(0)
        streamed.append(info["spoof_score"][env.info_key])
    np.testing.assert_array_equal(np.array(streamed), batch)
    live = SpoofEnv(scenario="highway", mode="live")
    live.reset(seed=0)
    assert live.road_map == road_map(load_scenario("highway"))


def test_a_detector_that_needs_a_map_on_an_episode_without_one_is_a_one_line_error() -> None:
    episode = make_episode("highway", 0)
    bare = Episode(episode.frame, dict(episode.meta), source="bare.csv")  # e.g. read from CSV
    assert bare.road_map is None and SpoofEnv(bare).road_map is None
    missing = "needs the episode.s road map, and this episode has none"
    with pytest.raises(DetectorError, match=missing) as e:
        _MapLateral().score_batch(_hand(_table(bare)))
    assert "\n" not in str(e.value)
    with pytest.raises(DataError, match="road_map must be a spoofbench.roadmap.RoadMap"):
        Episode(episode.frame, source="x", road_map={"name": "m"})


def test_a_camera_profile_on_a_scenario_without_lanes_is_a_one_line_error() -> None:
    scenario = dataclasses.replace(
        load_scenario("highway"), name="cartpole", env_id="CartPole-v1", env_config={}
    )
    with pytest.raises(ConfigError, match="'automotive-lane'.*'cartpole'.*no lanes") as caught:
        recipe(scenario, 0, profile="automotive-lane")
    assert "\n" not in str(caught.value)


def test_the_map_is_shared_not_copied() -> None:
    road = _toy_map()
    assert copy.deepcopy(road) is road and copy.copy(road) is road
    table = pd.DataFrame({"a": [1.0, 2.0]})
    table.attrs["road_map"] = road
    assert table[["a"]].attrs["road_map"] is road


def _bits(values: object) -> bytes:
    """The bytes of float64 values: equality of these is bit equality (NaN and −0.0 too)."""
    return np.asarray(values, dtype=np.float64).tobytes()


def _hard_points(road: RoadMap, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Points where the one-point path could part from the array path: random ones over
    the map and around it, on and beside the centre-lines (arcs and their sample points),
    at lane ends and beyond, midway between lanes (ties), NaN, inf, −0.0 and far away."""
    points = np.concatenate([lane.points for lane in road.lanes])
    low, high = points.min(axis=0) - 40.0, points.max(axis=0) + 40.0
    e = [rng.uniform(low[0], high[0], 1500)]
    n = [rng.uniform(low[1], high[1], 1500)]
    for index, lane in enumerate(road.lanes):
        s = np.concatenate((rng.uniform(-20.0, lane.length + 20.0, 40), lane.s, [0.0, -0.0]))
        for lateral in (0.0, lane.width / 2, -lane.width / 2, rng.normal(0.0, 3.0)):
            pe, pn = road.point_at(np.full(len(s), index), s, lateral)
            e.append(pe)
            n.append(pn)
        e.append(lane.points[:, 0])  # the samples themselves, and lane ends where lanes join
        n.append(lane.points[:, 1])
    if len(road.lanes) > 1:  # midway between two lanes' samples: ties between lanes
        a, b = road.lanes[0].points, road.lanes[1].points
        k = min(len(a), len(b))
        e.append(0.5 * (a[:k, 0] + b[:k, 0]))
        n.append(0.5 * (a[:k, 1] + b[:k, 1]))
    odd = [math.nan, 0.0, math.inf, -0.0, 1e7, -3e6, 2e5, 5.0]
    e.append(np.array(odd))
    n.append(np.array(odd[::-1]))
    return np.concatenate(e), np.concatenate(n)


@pytest.mark.parametrize("name", scenario_names())
def test_one_point_projection_is_the_array_projection_bit_for_bit(name: str) -> None:
    """project_one / point_at_one / heading_at_one (the streamed frame's path) give the
    array path's bits on every scenario's map."""
    road = road_map(load_scenario(name))
    rng = np.random.default_rng(7)
    e, n = _hard_points(road, rng)
    m = road.project(e, n)
    one = [road.project_one(a, b) for a, b in zip(e.tolist(), n.tolist(), strict=True)]
    assert [r[0] for r in one] == m.lane.tolist()
    for k, key in enumerate(("s", "lateral", "heading", "width"), start=1):
        assert _bits([r[k] for r in one]) == _bits(getattr(m, key)), key
    assert (m.lane >= 0).sum() > len(e) - 10  # the odd points are few; the rest matched

    lanes = np.concatenate((rng.integers(-1, len(road.lanes), 3000), m.lane))
    s = np.concatenate((rng.uniform(-60.0, 400.0, 3000), m.s))
    s[:6] = (0.0, -0.0, math.nan, math.inf, -1e-300, road.lanes[0].length)
    lateral = np.concatenate((rng.normal(0.0, 3.0, 3000), m.lateral))
    lateral[6:8] = (math.nan, -0.0)
    pe, pn = road.point_at(lanes, s, lateral)
    heading = road.heading_at(lanes, s)
    rows = zip(lanes.tolist(), s.tolist(), lateral.tolist(), strict=True)
    at = [(*road.point_at_one(ln, a, b), road.heading_at_one(ln, a)) for ln, a, b in rows]
    assert _bits([r[0] for r in at]) == _bits(pe)
    assert _bits([r[1] for r in at]) == _bits(pn)
    assert _bits([r[2] for r in at]) == _bits(heading)
    with pytest.raises(DataError, match="lane must be an index"):
        road.point_at_one(len(road.lanes), 0.0)


def test_one_point_projection_breaks_ties_as_the_array_path() -> None:
    """Two identical lanes: every point ties, and both paths name the lower lane."""
    lane = _toy_map().lanes[0]
    twin = Lane("c>d:0", lane.points, lane.width, headings=lane.headings)
    road = RoadMap("twins", (lane, twin))
    rng = np.random.default_rng(3)
    e, n = rng.uniform(-20.0, 30.0, 300), rng.uniform(-10.0, 30.0, 300)
    lanes = [road.project_one(a, b)[0] for a, b in zip(e.tolist(), n.tolist(), strict=True)]
    assert lanes == road.project(e, n).lane.tolist() == [0] * 300

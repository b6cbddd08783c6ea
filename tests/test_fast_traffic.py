"""spoofbench.world.traffic: the fast Road and IDMVehicle compute highway-env's bits.

Drives of every packaged scenario with highway-env's own classes (``reference=True``) and
with the fast ones must agree in every truth column, bit for bit; so must the pieces the
fast classes are built from (numpy's 2-vector dot and norm, ``np.clip``, the lanes'
projections and the closest-lane search), on many inputs and edge cases.
"""

from __future__ import annotations

import dataclasses
import math
import random

import gymnasium as gym
import highway_env  # noqa: F401  (registers the highway-env ids)
import numpy as np
import pytest
from highway_env.road.road import Road
from highway_env.vehicle.behavior import IDMVehicle

from spoofbench.world import Drive, load_scenario, scenario_names, simulate, traffic
from spoofbench.world.ego import EgoVehicle, ReferenceEgoVehicle
from spoofbench.world.scenario import Scenario

#: Seconds simulated per drive: enough for lane changes, merges, roundabout entries.
DURATION_S = 20.0


def _bits(value: float) -> tuple[bool, bytes]:
    """A float's identity for bit-for-bit comparison (every NaN alike)."""
    value = float(value)
    return (value != value, b"" if value != value else np.float64(value).tobytes())


def _short(name: str, duration_s: float = DURATION_S) -> Scenario:
    scenario = load_scenario(name)
    return dataclasses.replace(scenario, duration_s=min(duration_s, scenario.duration_s))


def _network(env_id: str, seed: int = 0) -> gym.Env:
    env = gym.make(env_id).unwrapped
    env.reset(seed=seed)
    return env


# --------------------------------------------------------------------------- arithmetic


def _dot_inputs(n: int = 4000) -> list[tuple[float, float, float, float]]:
    rng = random.Random(5)
    special = [0.0, -0.0, 1.0, -1.0, 1e-310, -1e-310, 1e-200, 1e300, math.inf, -math.inf]
    special += [math.nan, 0.7071067811865475, 2.0**-1022, 1.5]
    cases = []
    for _ in range(n):  # road-like magnitudes: positions, velocities, unit vectors
        cases.append(
            (rng.uniform(-2e4, 2e4), rng.uniform(-60, 60), rng.uniform(-1, 1), rng.uniform(-1, 1))
        )
    for _ in range(n // 4):
        cases.append(tuple(rng.choice(special) * rng.choice((1.0, 3.3)) for _ in range(4)))
    return cases


def test_dot_and_norm_are_numpys_bit_for_bit():
    """Whatever form this machine's np.dot takes, the one chosen reproduces it."""
    assert traffic.DOT_FLAVOUR in ("fused", "plain", "numpy")
    with np.errstate(all="ignore"):  # the edge cases overflow, in numpy as in the copy
        _check_dot_and_norm()


def _check_dot_and_norm() -> None:
    for a0, a1, b0, b1 in _dot_inputs():
        want = np.dot(np.array([a0, a1]), np.array([b0, b1]))
        assert _bits(traffic._dot2(a0, a1, b0, b1)) == _bits(want), (a0, a1, b0, b1)
        norm = np.linalg.norm(np.array([a0, a1]))
        assert _bits(traffic.norm2(a0, a1)) == _bits(norm), (a0, a1)


def test_fused_form_rounds_once_like_an_fma():
    """The fused emulation equals the exact fraction fma(a1, b1, a0 b0) on any machine,
    so the probe's choice between the forms means something."""
    from fractions import Fraction

    differ = 0
    for a0, a1, b0, b1 in _dot_inputs(3000)[:3000]:
        exact = float(Fraction(a1) * Fraction(b1) + Fraction(0.0 + a0 * b0))
        assert _bits(traffic._fused_dot2(a0, a1, b0, b1)) == _bits(exact)
        differ += exact != traffic._plain_dot2(a0, a1, b0, b1)
    assert differ > 10  # the two forms do differ on road-like inputs (~1 % of these)


def test_clip_and_wrap_are_numpys():
    values = [-0.0, 0.0, 0.5, -0.5, 1.0, -1.0, 2.0, -2.0, 30.0, 45.0, math.nan, math.inf]
    values += [-math.inf, np.pi / 4, -np.pi / 3, 1e-300]
    bounds = [(0, 30.0), (-1.0, 1.0), (-np.pi / 4, np.pi / 4), (-np.pi / 3, np.pi / 3), (-6, 6)]
    for x in values:
        for low, high in bounds:
            assert _bits(traffic._clip(x, low, high)) == _bits(np.clip(x, low, high)), (x, low)
    rng = random.Random(1)
    for x in [rng.uniform(-20, 20) for _ in range(2000)] + [np.pi, -np.pi, 0.0, -0.0, 3 * np.pi]:
        assert _bits(traffic._wrap_to_pi(x)) == _bits(highway_env.utils.wrap_to_pi(np.float64(x)))


def test_power_of_an_integer_exponent_is_the_float_exponents():
    """np.power(x, 2), as highway-env's IDM writes it, and np.power(x, 2.0), as the fast
    IDM does: the integer converts to the float it equals and the same loop runs."""
    rng = random.Random(3)
    values = [rng.uniform(-50, 50) for _ in range(3000)] + [rng.uniform(0, 3) for _ in range(3000)]
    values += [0.0, -0.0, 1e-300, 1e300, math.inf, -math.inf, math.nan, 2.0**-1074]
    with np.errstate(all="ignore"):
        for x in values:
            assert _bits(np.power(x, 2.0)) == _bits(np.power(x, 2)), x
            assert _bits(np.power(np.float64(x), 2.0)) == _bits(np.power(x, 2)), x


def test_collision_pre_check_is_skipped_only_where_it_finds_the_pair_apart():
    """_apart (the road's skip of handle_collisions) is True only where highway-env's
    spherical pre-check also says apart, including pairs a few ulps from its threshold;
    and it does skip most distant pairs."""
    env = _network("highway-v0")
    ego, other = env.road.vehicles[:2]
    rng = random.Random(11)
    skipped = 0
    with np.errstate(all="ignore"):
        for k in range(4000):
            speed, dt = rng.choice([0.0, 20.0, -3.0, rng.uniform(-5, 40)]), 0.1
            reach = (ego.diagonal + other.diagonal) / 2 + speed * dt
            angle = rng.uniform(-np.pi, np.pi)
            distance = reach * (1 + rng.choice([0.0, 1e-16, -1e-16, 1e-12, rng.uniform(-1, 3)]))
            if k % 200 == 0:
                distance = rng.choice([math.inf, math.nan, 1e200])
            x, y = rng.uniform(-1e4, 1e4), rng.uniform(-20, 20)
            ego.position = np.array([x, y])
            other.position = ego.position + distance * np.array([np.cos(angle), np.sin(angle)])
            ego.speed = speed
            stock = bool(np.linalg.norm(other.position - ego.position) > reach)
            apart = traffic._apart(x, y, ego.diagonal, speed * dt, other)
            assert not apart or stock, (x, y, distance, speed)
            skipped += apart
    assert skipped > 400  # a fifth of the pairs are far from the threshold


@pytest.mark.parametrize("env_id", ("highway-v0", "merge-generic-v1", "roundabout-generic-v1"))
def test_lane_facts_are_the_lanes_own_values(env_id):
    """LaneFacts' constants give what the lane's methods compute at any point: the heading
    of a straight lane, after_end's threshold, on_lane(margin=1)."""
    env = _network(env_id)
    rng = random.Random(2)
    for lane in env.road.network.lanes_list():
        facts = traffic.LaneFacts(lane)
        assert facts.half_width is not None and facts.end_s is not None
        for x, y in _points_near(lane, rng, 100):
            position = np.array([x, y])
            s, lat = lane.local_coordinates(position)
            if facts.heading is not None:
                assert _bits(facts.heading) == _bits(lane.heading_at(s))
            assert (s > facts.end_s) == lane.after_end(position)
            on = abs(lat) <= facts.half_width and facts.low <= s < facts.high
            assert on == lane.on_lane(position, s, lat, margin=1), (lane, s, lat)


# --------------------------------------------------------------------------- lanes


LANE_ENVS = ("highway-v0", "merge-generic-v1", "racetrack-v1", "roundabout-generic-v1")


def _points_near(lane, rng: random.Random, n: int) -> list[tuple[float, float]]:
    """Points on, beside and beyond a lane, and far away."""
    points = []
    for _ in range(n):
        s = rng.uniform(-30, float(lane.length) + 30)
        r = rng.choice([rng.uniform(-3, 3), rng.uniform(-15, 15), rng.uniform(-200, 200)])
        x, y = lane.position(s, r).tolist()
        points.append((x, y))
    return points


@pytest.mark.parametrize("env_id", LANE_ENVS)
def test_lane_projections_and_distance_bounds(env_id):
    """Each lane's fast projection is highway-env's; its bound never exceeds highway-env's
    distance_with_heading (so pruning by it never drops the closest lane)."""
    env = _network(env_id)
    rng = random.Random(hash(env_id) % 1000)
    for lane in env.road.network.lanes_list():
        fn = traffic.lane_coords_function(lane)
        bound = traffic.lane_bound_function(lane)
        assert bound is not None, type(lane)
        for x, y in _points_near(lane, rng, 150):
            want = lane.local_coordinates(np.array([x, y]))
            got = fn(x, y)
            assert [_bits(v) for v in got] == [_bits(v) for v in want], (lane, x, y)
            heading = rng.uniform(-4, 4)
            distance = lane.distance_with_heading(np.array([x, y]), heading)
            assert bound(x, y) <= distance, (lane, x, y)


@pytest.mark.parametrize("env_id", LANE_ENVS)
def test_closest_lane_search_is_highway_envs(env_id):
    """The pruned search and the in-order search choose get_closest_lane_index's lane,
    from any start lane, including points on lane seams where distances tie."""
    env = _network(env_id)
    road = env.road
    assert traffic.install(env) and isinstance(road, traffic.FastRoad)
    table = road._lane_table
    probe = next(v for v in road.vehicles if isinstance(v, traffic.FastIDMVehicle))
    rng = random.Random(7)
    points = []
    for lane in road.network.lanes_list():
        points += _points_near(lane, rng, 20)
        points += [tuple(lane.position(0.0, 0.0).tolist()), tuple(lane.position(lane.length, 2.0))]
    for k, (x, y) in enumerate(points):
        probe.heading = rng.choice([rng.uniform(-4, 4), 0.0, np.pi / 2])
        want = road.network.get_closest_lane_index(np.array([x, y]), probe.heading)
        first = k % len(table)
        pruned = probe._closest_lane(table, first, float(x), float(y), {})
        in_order = probe._closest_lane_in_order(table, float(x), float(y), {})
        assert pruned is not None and pruned[0] == want and in_order[0] == want, (x, y)


# --------------------------------------------------------------------------- drives


def _drive_pair(scenario: Scenario, seed: int) -> tuple[np.ndarray, np.ndarray]:
    ref = simulate(scenario, seed, reference=True).to_numpy()
    fast = simulate(scenario, seed).to_numpy()
    return ref, fast


@pytest.mark.parametrize("name", scenario_names())
def test_fast_drives_equal_highway_envs_bit_for_bit(name):
    """Every truth column of every packaged scenario, fast against stock classes."""
    scenario = _short(name)
    for seed in (0, 1, 2) if name == "highway" else (0, 1):
        ref, fast = _drive_pair(scenario, seed)
        assert ref.shape == fast.shape == (scenario.n_rows, 13)
        diff = np.argwhere(ref.view(np.uint64) != fast.view(np.uint64))
        assert len(diff) == 0, f"{name} seed {seed}: first difference at (row, col) {diff[0]}"


def test_the_drives_run_the_classes_they_say():
    scenario = _short("highway", 1.0)
    fast, ref = Drive(scenario, 0), Drive(scenario, 0, reference=True)
    fast.reset()
    ref.reset()
    assert type(fast.env.road) is traffic.FastRoad and type(fast.vehicle) is EgoVehicle
    assert {type(v) for v in fast.env.road.vehicles} == {traffic.FastIDMVehicle, EgoVehicle}
    assert type(ref.env.road) is Road and type(ref.vehicle) is ReferenceEgoVehicle
    assert {type(v) for v in ref.env.road.vehicles} == {IDMVehicle, ReferenceEgoVehicle}


def test_one_ulp_in_the_fast_arithmetic_is_caught(monkeypatch):
    """The equality test has teeth: the IDM's projected speed difference one ulp off
    changes the highway trajectory."""
    scenario = _short("highway", 10.0)
    ref = simulate(scenario, 0, reference=True).to_numpy()
    dot = traffic._dot2
    monkeypatch.setattr(traffic, "_dot2", lambda *a: float(np.nextafter(dot(*a), math.inf)))
    assert not np.array_equal(simulate(scenario, 0).to_numpy(), ref)


def test_memo_notices_a_vehicle_moved_between_steps():
    """A position changed outside Road.step (here: every car nudged between two policy
    steps) is seen by the next act phase, as highway-env sees it."""
    scenario = _short("highway", 4.0)
    runs = []
    for reference in (True, False):
        drive = Drive(scenario, 3, reference=reference)
        rows = [drive.reset()]
        for k in range(scenario.n_rows - 1):
            if k == 10:
                for vehicle in drive.env.road.vehicles:
                    vehicle.position[1] += 0.37
            rows.append(drive.step())
        runs.append([[_bits(v) for v in row.values()] for row in rows])
    assert runs[0] == runs[1]


def test_a_crash_is_simulated_alike():
    """Collisions (the impact, the crashed car's braking) follow highway-env's code: a car
    put 3 m ahead of the ego, standing, is hit in both drives at the same step."""
    scenario = _short("highway", 5.0)
    runs = []
    for reference in (True, False):
        drive = Drive(scenario, 4, reference=reference)
        rows = [drive.reset()]
        for k in range(scenario.n_rows - 1):
            if k == 5:
                other = next(v for v in drive.env.road.vehicles if v is not drive.vehicle)
                other.position[:] = drive.vehicle.position + np.array([3.0, 0.0])
                other.heading, other.speed = drive.vehicle.heading, 0.0
            rows.append(drive.step())
        runs.append([[_bits(v) for v in row.values()] for row in rows])
        assert rows[-1]["crashed"] == 1.0 and rows[5]["crashed"] == 0.0
    assert runs[0] == runs[1]


def test_an_env_with_fast_traffic_pickles_and_copies_like_highway_envs():
    """The memos (closures) are rebuilt, not pickled; a copy drives on as the original."""
    import copy
    import pickle

    drive = Drive(_short("roundabout", 2.0), 0)
    drive.reset()
    for _ in range(5):
        drive.step()
    envs = [drive.env, pickle.loads(pickle.dumps(drive.env)), copy.deepcopy(drive.env)]
    assert all(type(env.road) is traffic.FastRoad for env in envs)
    states = []
    for env in envs:
        for _ in range(20):
            env.road.act()
            env.road.step(0.1)
        states.append(np.array([[*v.position, v.heading, v.speed] for v in env.road.vehicles]))
    assert states[0].tobytes() == states[1].tobytes() == states[2].tobytes()


def test_other_vehicle_classes_keep_their_own_code(tmp_path):
    """Traffic of another highway-env class stays that class on the fast road, and the
    drive still equals the stock one."""
    scenario = _short("highway", 10.0)
    config = dict(
        scenario.env_config, other_vehicles_type="highway_env.vehicle.behavior.LinearVehicle"
    )
    scenario = dataclasses.replace(scenario, env_config=config)
    drive = Drive(scenario, 0)
    drive.reset()
    kinds = {type(v).__name__ for v in drive.env.road.vehicles}
    assert kinds == {"LinearVehicle", "EgoVehicle"} and type(drive.env.road) is traffic.FastRoad
    ref, fast = _drive_pair(scenario, 0)
    assert np.array_equal(ref.view(np.uint64), fast.view(np.uint64))


def test_install_leaves_other_roads_alone(monkeypatch):
    """A road class other than highway-env's plain Road (the intersection's RegulatedRoad)
    keeps its own act and step, and its vehicles keep theirs."""
    from spoofbench.world.drive import IDM_CLASS_CONSTANTS

    for name in IDM_CLASS_CONSTANTS:  # the intersection env sets them class-wide: undo after
        monkeypatch.setattr(IDMVehicle, name, getattr(IDMVehicle, name))
    env = _network("intersection-v2")
    kinds = [type(v) for v in env.road.vehicles]
    assert traffic.install(env) is False
    assert type(env.road).__name__ == "RegulatedRoad"
    assert [type(v) for v in env.road.vehicles] == kinds


def test_an_intersection_env_does_not_change_later_drives():
    """highway-env's intersection env sets IDMVehicle's DISTANCE_WANTED, COMFORT_ACC_MAX and
    COMFORT_ACC_MIN on the class whenever it makes vehicles; a drive after it must be the
    drive before it (world.drive restores them at every reset). Without the restore the
    traffic follows with 7 m gaps and another comfort band, and the drive differs."""
    from spoofbench.world.drive import IDM_CLASS_CONSTANTS

    scenario = load_scenario("highway")
    before = simulate(scenario, 1).to_numpy()
    stock = {name: getattr(IDMVehicle, name) for name in IDM_CLASS_CONSTANTS}
    try:
        _network("intersection-v2")
        assert {name: getattr(IDMVehicle, name) for name in IDM_CLASS_CONSTANTS} != stock
        after = simulate(scenario, 1).to_numpy()
        assert {name: getattr(IDMVehicle, name) for name in IDM_CLASS_CONSTANTS} == stock
    finally:
        for name, value in stock.items():
            setattr(IDMVehicle, name, value)
    assert np.array_equal(before.view(np.uint64), after.view(np.uint64))

"""spoofbench.world: scenario specs, highway-env drives, the trajectory cache.

The slowest part is the catalog check (no crash, on the road, plausible motion): it builds
seeds 0–19 of every default scenario once, with ``load_trajectories`` on two workers into
a private cache, and every catalog test reads from that cache.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import pickle
import time
from pathlib import Path
from typing import Any

import highway_env
import numpy as np
import pandas as pd
import platformdirs
import pytest

import spoofbench
from spoofbench import catalog, world
from spoofbench.errors import ConfigError
from spoofbench.world import TRAJ_COLUMNS, Drive, load_scenario, simulate
from spoofbench.world import cache as world_cache
from spoofbench.world.ego import _wrap_angle

DEFAULTS = ("highway", "merge", "roundabout", "racetrack", "rover")
SEEDS = range(20)
LANE_WIDTH = 4.0  # highway-env's straight lanes

BASE: dict[str, Any] = {
    "env_id": "highway-v0",
    "duration_s": 3,
    "policy_hz": 10,
    "gnss_hz": 5,
    "profile": "automotive",
    "env_config": {"lanes_count": 3, "vehicles_count": 5, "simulation_frequency": 10},
    "ego": {"speed_range": [22.0, 28.0]},
}


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return repr(value)


def write_spec(folder: Path, name: str = "tiny", **changes: Any) -> Path:
    """A TOML spec from BASE; ``changes`` set keys (``table__key`` for nested ones, a
    value of None deletes the key)."""
    spec = {k: dict(v) if isinstance(v, dict) else v for k, v in BASE.items()}
    for key, value in changes.items():
        table, _, sub = key.partition("__")
        target, field = (spec.setdefault(table, {}), sub) if sub else (spec, table)
        if value is None:
            target.pop(field, None)
        else:
            target[field] = value
    lines = [f"{k} = {_toml_value(v)}" for k, v in spec.items() if not isinstance(v, dict)]
    for k, v in spec.items():
        if isinstance(v, dict):
            lines += [f"[{k}]"] + [f"{kk} = {_toml_value(vv)}" for kk, vv in v.items()]
    path = folder / f"{name}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def tiny(tmp_path) -> world.Scenario:
    return load_scenario(write_spec(tmp_path))


# --------------------------------------------------------------------------- specs


def test_catalog_scenarios_load_with_their_documented_rates_and_profiles():
    assert set(DEFAULTS) <= set(world.scenario_names())
    scenarios = {name: load_scenario(name) for name in DEFAULTS}
    for name, sc in scenarios.items():
        assert sc.name == name
        assert len(sc.spec_hash) == 64 and int(sc.spec_hash, 16) >= 0
        assert sc.env_config["simulation_frequency"] % sc.policy_hz == 0
        assert sc.policy_hz % sc.gnss_hz == 0
        assert sc.n_rows == round(sc.duration_s * sc.policy_hz) + 1
        header = (catalog.catalog_dir("envs") / f"{name}.toml").read_text()
        assert header.startswith(f"# {name}"), f"{name}.toml lacks its comment header"
    assert scenarios["highway"].gnss_hz == 10
    assert scenarios["highway"].profile in ("automotive", "consumer")
    assert scenarios["highway"].env_config["vehicles_count"] >= 10
    assert scenarios["rover"].gnss_hz == 1 and scenarios["rover"].profile == "av-gps-rover"
    assert len({sc.spec_hash for sc in scenarios.values()}) == len(DEFAULTS)


def test_spec_resolves_defaults_and_hashes_content_not_spelling(tmp_path):
    a = load_scenario(write_spec(tmp_path, "a"))
    assert a.ego["politeness"] == 0.0 and a.ego["lane_change"] is True
    assert a.ego["speed_change_every_s"] == [20.0, 40.0]
    # Same content, other file name and integer spelling of a float: same hash.
    b = load_scenario(write_spec(tmp_path, "b", ego__speed_range=[22, 28], ego__politeness=0))
    assert b.spec_hash == a.spec_hash and b.name == "b"
    c = load_scenario(write_spec(tmp_path, "c", ego__politeness=0.5))
    d = load_scenario(write_spec(tmp_path, "d", env_config__vehicles_count=6))
    assert len({a.spec_hash, c.spec_hash, d.spec_hash}) == 3
    assert hash(a) == hash(load_scenario(write_spec(tmp_path, "a")))
    assert pickle.loads(pickle.dumps(a)) == a


def test_missing_simulation_frequency_takes_the_env_default_and_is_checked(tmp_path):
    path = write_spec(tmp_path, env_config__simulation_frequency=None, policy_hz=5)
    assert load_scenario(path).env_config["simulation_frequency"] == 15  # highway-v0's
    bad = write_spec(tmp_path, "bad", env_config__simulation_frequency=None)
    with pytest.raises(ConfigError, match=r"simulation_frequency \(15 \(highway-v0's default"):
        load_scenario(bad)


BAD_SPECS = [
    ({"colour": "red"}, r"unknown key 'colour'; known keys: env_id"),
    ({"env_id": None}, r"missing key 'env_id'"),
    ({"ego": None}, r"missing key 'ego'"),
    ({"duration_s": "long"}, r"duration_s must be a positive number of seconds, got 'long'"),
    ({"duration_s": 0}, r"duration_s must be a positive number"),
    ({"duration_s": -5.0}, r"duration_s must be a positive number"),
    ({"duration_s": 3.1}, r"duration_s \(3.1\) must be a whole number of GNSS intervals"),
    ({"policy_hz": 2.5}, r"policy_hz must be a positive integer"),
    ({"policy_hz": 0}, r"policy_hz must be a positive integer"),
    ({"gnss_hz": True}, r"gnss_hz must be a positive integer"),
    ({"gnss_hz": 3}, r"policy_hz \(10\) must be a multiple of gnss_hz \(3\)"),
    ({"profile": "gold"}, r"profile must be a sensor profile: one of consumer, automotive"),
    ({"env_config": 3}, r"env_config must be a table"),
    (
        {"env_config__simulation_frequency": 15},
        r"simulation_frequency \(15\) must be a positive integer multiple of policy_hz \(10\)",
    ),
    ({"env_config__simulation_frequency": 20.0}, r"simulation_frequency \(20.0\) must be"),
    (
        {"env_id": "highway-v9"},
        r"env_id 'highway-v9' is not a highway-env environment; "
        r"known: .*highway-v0",
    ),
    ({"env_id": "CartPole-v1"}, r"env_id 'CartPole-v1' is not a highway-env environment"),
    (
        {"env_config__lane_count": 3},
        r"env_config.lane_count is not an option of highway-v0; "
        r"known: .*lanes_count",
    ),
    ({"env_config__lanes_count": "three"}, r"env_config.lanes_count must be a number"),
    ({"env_config__offroad_terminal": 1}, r"env_config.offroad_terminal must be true or false"),
    (
        {"env_config__policy_frequency": 10},
        r"env_config.policy_frequency is not allowed: "
        r"set the top-level policy_hz",
    ),
    ({"ego__speed": 3}, r"unknown key ego.speed; known: speed_range"),
    ({"ego__speed_range": None}, r"missing key ego.speed_range"),
    ({"ego__speed_range": [30.0, 20.0]}, r"ego.speed_range must be \[low, high\]"),
    ({"ego__speed_range": [0.0, 20.0]}, r"ego.speed_range must be \[low, high\]"),
    ({"ego__speed_range": 25.0}, r"ego.speed_range must be \[low, high\]"),
    ({"ego__politeness": 2}, r"ego.politeness must be a number in \[0, 1\], got 2"),
    ({"ego__lane_change": "yes"}, r"ego.lane_change must be true or false"),
    ({"ego__time_wanted_s": -1.0}, r"ego.time_wanted_s must be a positive time gap"),
    ({"ego__route": ["ser"]}, r"ego.route must be a list of at least two"),
    ({"ego__yield_at": [["ses"]]}, r"ego.yield_at must be a list of \[from, to\]"),
]


@pytest.mark.parametrize(
    ("changes", "message"),
    BAD_SPECS,
    ids=[next(iter(c)) + "-" + str(i) for i, (c, _) in enumerate(BAD_SPECS)],
)
def test_bad_spec_is_one_line_error_naming_file_and_key(tmp_path, changes, message):
    path = write_spec(tmp_path, **changes)
    with pytest.raises(ConfigError, match=message) as info:
        load_scenario(path)
    text = str(info.value)
    assert text.startswith(f"{path}: ") and "\n" not in text


def test_malformed_toml_names_file_and_line(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text('env_id = "highway-v0"\nduration_s = = 3\n')
    with pytest.raises(ConfigError, match=r"broken\.toml: malformed TOML: .*line 2") as info:
        load_scenario(path)
    assert "\n" not in str(info.value)


def test_unknown_scenario_lists_the_known_ones(tmp_path):
    with pytest.raises(ConfigError, match=r"unknown scenario 'motorway'; known: .*highway.*rover"):
        load_scenario("motorway")
    with pytest.raises(ConfigError, match=r"no such env spec file"):
        load_scenario(tmp_path / "absent.toml")


def test_route_and_yield_roads_are_checked_against_the_road_network(tmp_path):
    bad_road = load_scenario(write_spec(tmp_path, "road", ego__yield_at=[["a", "zz"]]))
    with pytest.raises(
        ConfigError,
        match=r"scenario 'road': .*road 'a' -> 'zz' that highway-v0 "
        r"does not have; its nodes: ",
    ):
        Drive(bad_road, 0).reset()
    wrong_start = load_scenario(
        write_spec(
            tmp_path,
            "start",
            env_id="roundabout-generic-v1",
            env_config={"vehicles_count": 1, "simulation_frequency": 10},
            ego__route=["ses", "se", "ex"],
        )
    )
    with pytest.raises(ConfigError, match=r"ego.route must start on the ego's road, 'ser' -> "):
        Drive(wrong_start, 0).reset()


# --------------------------------------------------------------------------- drives


def test_drive_rows_start_at_zero_and_count_duration_times_rate(tiny):
    drive = Drive(tiny, 3)
    with pytest.raises(RuntimeError, match="reset"):
        drive.step()
    first = drive.reset()
    assert tuple(first) == TRAJ_COLUMNS and first["t"] == 0.0
    rows = [first]
    while not drive.done:
        rows.append(drive.step())
    assert len(rows) == tiny.n_rows == 31 and not drive.crashed
    assert [r["t"] for r in rows] == [k / 10 for k in range(31)]
    with pytest.raises(RuntimeError, match="done"):
        drive.step()
    assert drive.reset() == first  # a reset replays the same drive
    frame = simulate(tiny, 3)
    assert list(frame.columns) == list(TRAJ_COLUMNS)
    assert (frame.dtypes == np.float64).all()
    np.testing.assert_array_equal(frame.to_numpy(), pd.DataFrame(rows).to_numpy())


def test_odd_duration_gives_rounded_row_count(tmp_path):
    sc = load_scenario(write_spec(tmp_path, duration_s=2.5, gnss_hz=2))
    frame = simulate(sc, 0)
    assert len(frame) == round(2.5 * 10) + 1 == sc.n_rows
    assert frame["t"].iloc[-1] == 2.5


def test_same_seed_is_bit_identical_and_other_seeds_differ(tiny):
    a, b, c = simulate(tiny, 7), simulate(tiny, 7), simulate(tiny, 8)
    assert a.to_numpy().tobytes() == b.to_numpy().tobytes()
    assert not np.array_equal(a[["true_e", "true_n"]], c[["true_e", "true_n"]])


def test_a_drive_on_a_reused_env_is_the_drive_on_a_new_one(tiny, monkeypatch):
    """A closed drive leaves its env for the next drive of the same config; that drive
    is bit for bit the drive on a new env, after any earlier drive (another seed, a
    reference drive, another env id). An env whose config was changed is not reused."""
    from spoofbench.world import drive as world_drive

    roundabout = dataclasses.replace(load_scenario("roundabout"), duration_s=3.0)
    made = []
    make = world_drive.gym.make
    monkeypatch.setattr(world_drive.gym, "make", lambda *a, **k: made.append(a[0]) or make(*a, **k))

    def fresh(scenario, seed, reference=False):
        world_drive._SPARE_ENVS.envs = {}
        return simulate(scenario, seed, reference=reference).to_numpy().tobytes()

    want = {(sc.name, seed): fresh(sc, seed) for sc in (tiny, roundabout) for seed in (4, 5)}
    world_drive._SPARE_ENVS.envs = {}
    made.clear()
    for scenario, seed, reference in [
        (tiny, 5, False),
        (tiny, 4, True),
        (roundabout, 4, False),
        (tiny, 4, False),
        (roundabout, 5, False),
        (tiny, 5, False),
    ]:
        got = simulate(scenario, seed, reference=reference).to_numpy().tobytes()
        assert got == want[(scenario.name, seed)], (scenario.name, seed, reference)
    assert made == ["highway-v0", "roundabout-generic-v1"]  # one env per config
    drive = Drive(tiny, 4)
    drive.reset()
    drive.env.config["vehicles_count"] = 1
    drive.close()
    assert simulate(tiny, 4).to_numpy().tobytes() == want[("tiny", 4)]
    assert made[-1] == "highway-v0"  # the changed env was dropped, a new one made


def test_ego_replaces_the_controlled_vehicle_and_is_stepped_once_per_sim_step(
    tmp_path, monkeypatch
):
    sc = load_scenario(write_spec(tmp_path, env_config__simulation_frequency=30))
    calls: list[float] = []
    original = world.EgoVehicle.step

    def counting(self, dt):
        calls.append(dt)
        original(self, dt)

    monkeypatch.setattr(world.EgoVehicle, "step", counting)
    drive = Drive(sc, 1)
    drive.reset()
    ego = drive.vehicle
    assert isinstance(ego, world.EgoVehicle)
    assert drive.env.vehicle is ego and drive.env.controlled_vehicles == [ego]
    assert sum(v is ego for v in drive.env.road.vehicles) == 1
    assert not any(type(v).__name__ == "MDPVehicle" for v in drive.env.road.vehicles)
    for _ in range(4):
        drive.step()
    assert calls == [pytest.approx(1 / 30)] * 12


def test_seed_must_be_a_non_negative_integer(tiny):
    for seed in (-1, 1.5, "3", True):
        with pytest.raises(ConfigError, match="seed must be a non-negative integer"):
            Drive(tiny, seed)


def test_wrap_angle_is_half_open_at_minus_pi():
    wrap = _wrap_angle
    assert wrap(math.pi) == math.pi and wrap(-math.pi) == math.pi
    assert wrap(3 * math.pi) == pytest.approx(math.pi)
    assert wrap(0.25) == 0.25 and wrap(-0.25) == -0.25
    assert wrap(2 * math.pi + 0.5) == pytest.approx(0.5)


# --------------------------------------------------------------------------- cache


def _npz(cache: Path) -> Path:
    (path,) = (cache / "trajectories").glob("*.npz")
    return path


def test_cache_miss_writes_and_hit_does_not_simulate(tiny, tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    fresh = world.load_trajectory(tiny, 2, cache_dir=cache)
    path = _npz(cache)
    assert path == world.trajectory_path(tiny, 2, cache) and path.name.startswith("tiny_s2_")
    calls = []
    monkeypatch.setattr(world_cache, "simulate", lambda *a: calls.append(a) or simulate(*a))
    hit = world.load_trajectory(tiny, 2, cache_dir=cache)
    assert calls == []
    assert hit.to_numpy().tobytes() == fresh.to_numpy().tobytes()
    world.load_trajectory(tiny, 5, cache_dir=cache)  # another seed misses
    assert len(calls) == 1


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _flip_bit(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x10
    path.write_bytes(bytes(data))


def _resave_with_stale_checksum(path: Path) -> None:
    """A readable file whose data changed after the checksum was taken."""
    with np.load(path) as npz:
        parts = {k: npz[k] for k in npz.files}
    parts["data"] = parts["data"].copy()
    parts["data"][5, 1] += 1e-9
    with open(path, "wb") as fh:
        np.savez(fh, **parts)


@pytest.mark.parametrize("damage", [_truncate, _flip_bit, _resave_with_stale_checksum])
def test_corrupt_cache_file_is_detected_and_rebuilt(tiny, tmp_path, damage):
    cache = tmp_path / "cache"
    fresh = world.load_trajectory(tiny, 4, cache_dir=cache)
    damage(_npz(cache))
    with pytest.warns(RuntimeWarning, match=r"corrupt trajectory cache file .*regenerating"):
        rebuilt = world.load_trajectory(tiny, 4, cache_dir=cache)
    assert rebuilt.to_numpy().tobytes() == fresh.to_numpy().tobytes()
    assert world_cache._read_cached(tiny, 4, cache) is not None  # the file was rewritten whole


def test_cache_dir_argument_beats_env_var_beats_user_cache(tiny, tmp_path, monkeypatch):
    monkeypatch.delenv("SPOOFBENCH_CACHE", raising=False)
    user = Path(platformdirs.user_cache_dir("spoofbench")) / "trajectories"
    assert world.trajectory_cache_dir() == user
    monkeypatch.setenv("SPOOFBENCH_CACHE", str(tmp_path / "env"))
    assert world.trajectory_cache_dir() == tmp_path / "env" / "trajectories"
    world.load_trajectory(tiny, 1)
    assert _npz(tmp_path / "env")
    world.load_trajectory(tiny, 1, cache_dir=tmp_path / "arg")
    assert _npz(tmp_path / "arg")


def test_cache_key_covers_spec_seed_and_versions(tiny, tmp_path, monkeypatch):
    key = world.trajectory_key(tiny, 1)
    assert world.trajectory_key(tiny, 2) != key
    other = load_scenario(write_spec(tmp_path, "other", ego__politeness=0.3))
    assert world.trajectory_key(other, 1) != key
    monkeypatch.setattr(spoofbench, "__version__", "99.0")
    assert world.trajectory_key(tiny, 1) != key
    monkeypatch.undo()
    monkeypatch.setattr(world_cache, "highway_env_version", lambda: "0.0.1")
    assert world.trajectory_key(tiny, 1) != key


def test_cache_key_is_sha256_of_spec_seed_versions_and_format(tiny, tmp_path):
    """The key's recipe is pinned: a change to it would orphan every cached trajectory."""
    parts = {
        "spec": tiny.spec_hash,
        "seed": 3,
        "spoofbench": spoofbench.__version__,
        "highway_env": highway_env.__version__,
        "format": 2,
    }
    expected = hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()
    assert world_cache.highway_env_version() == highway_env.__version__
    assert world.trajectory_key(tiny, 3) == expected
    path = world.trajectory_path(tiny, 3, tmp_path)
    assert path == tmp_path / "trajectories" / f"tiny_s3_{expected[:20]}.npz"


def test_parallel_build_equals_serial_and_keeps_seed_order(tiny, tmp_path, monkeypatch):
    seeds = [3, 0, 2, 3]
    parallel = world.load_trajectories(tiny, seeds, cache_dir=tmp_path / "p", workers=2)
    serial = world.load_trajectories(tiny, seeds, cache_dir=tmp_path / "s", workers=1)
    assert len(parallel) == 4 and len(list((tmp_path / "p" / "trajectories").glob("*"))) == 3
    for p, s, seed in zip(parallel, serial, seeds, strict=True):
        assert p.to_numpy().tobytes() == s.to_numpy().tobytes()
        assert p.to_numpy().tobytes() == simulate(tiny, seed).to_numpy().tobytes()
    calls = []
    monkeypatch.setattr(world_cache, "simulate", lambda *a: calls.append(a[1]) or simulate(*a))
    again = world.load_trajectories(tiny, [2, 5, 0], cache_dir=tmp_path / "s", progress=True)
    assert calls == [5]  # only the missing seed is simulated
    assert again[0].to_numpy().tobytes() == serial[2].to_numpy().tobytes()
    with pytest.raises(ConfigError, match="workers must be a positive integer"):
        world.load_trajectories(tiny, [0], cache_dir=tmp_path / "s", workers=0)


# --------------------------------------------------------------------------- catalog


@pytest.fixture(scope="module")
def catalog_runs(tmp_path_factory) -> dict[str, list[pd.DataFrame]]:
    """Seeds 0–19 of every default scenario, built on two workers (about 2 minutes)."""
    cache = tmp_path_factory.mktemp("world-cache")
    start = time.perf_counter()
    runs = {
        name: world.load_trajectories(load_scenario(name), SEEDS, cache_dir=cache, workers=2)
        for name in DEFAULTS
    }
    print(
        f"\nbuilt {len(DEFAULTS)} x {len(SEEDS)} trajectories in "
        f"{time.perf_counter() - start:.0f} s"
    )
    return runs


def test_no_ego_crash_on_seeds_0_to_19_of_every_default_scenario(catalog_runs):
    crashed = [
        (name, seed)
        for name, frames in catalog_runs.items()
        for seed, frame in zip(SEEDS, frames, strict=True)
        if frame["crashed"].any()
    ]
    assert crashed == []


def _distance_outside_road(network: Any, east: np.ndarray, north: np.ndarray) -> np.ndarray:
    """Per point, how far [m] outside the nearest lane edge it is (negative: inside)."""
    out = np.full(len(east), np.inf)
    for lane in network.lanes_list():
        for i, point in enumerate(zip(east, north, strict=True)):
            s, r = lane.local_coordinates(np.array(point))
            if -1.0 <= s <= lane.length + 1.0:
                out[i] = min(out[i], abs(r) - lane.width_at(s) / 2)
    return out


def test_ego_stays_on_the_road_for_the_whole_episode(catalog_runs):
    worst = {}
    for name, frames in catalog_runs.items():
        drive = Drive(load_scenario(name), 0)
        drive.reset()
        network = drive.env.road.network  # the road does not depend on the seed
        worst[name] = max(
            float(
                _distance_outside_road(
                    network, f["true_e"].to_numpy()[::5], f["true_n"].to_numpy()[::5]
                ).max()
            )
            for f in frames
        )
    assert all(w < 0.5 for w in worst.values()), worst


def test_kinematics_match_the_bicycle_model_exactly(catalog_runs):
    """With one simulation step per row, consecutive rows obey highway-env's update."""
    for name, frames in catalog_runs.items():
        sc = load_scenario(name)
        assert sc.env_config["simulation_frequency"] == sc.policy_hz
        dt = 1 / sc.policy_hz
        for f in frames[:5]:
            v, psi, delta = (
                f["true_speed"].to_numpy(),
                f["true_heading"].to_numpy(),
                f["steering"].to_numpy(),
            )
            beta = np.arctan(0.5 * np.tan(delta[1:]))  # the steering applied in each step
            np.testing.assert_allclose(
                np.diff(f["true_e"]), v[:-1] * np.cos(psi[:-1] + beta) * dt, atol=1e-9
            )
            np.testing.assert_allclose(
                np.diff(f["true_n"]), v[:-1] * np.sin(psi[:-1] + beta) * dt, atol=1e-9
            )
            np.testing.assert_allclose(np.diff(v), f["accel_long"].to_numpy()[1:] * dt, atol=1e-9)
            dpsi = np.diff(np.unwrap(psi))
            np.testing.assert_allclose(dpsi, v[:-1] * np.sin(beta) / 2.5 * dt, atol=1e-9)
            np.testing.assert_allclose(
                f["yaw_rate"], v * np.sin(np.arctan(0.5 * np.tan(delta))) / 2.5, atol=1e-12
            )
            np.testing.assert_allclose(f["accel_lat"], v * f["yaw_rate"], atol=1e-12)
            # And the coarse check: position increments follow speed and heading.
            step = np.hypot(np.diff(f["true_e"]), np.diff(f["true_n"]))
            np.testing.assert_allclose(step, v[:-1] * dt, atol=1e-9)
            assert (psi > -math.pi).all() and (psi <= math.pi).all()


def test_motion_is_plausible_for_a_road_vehicle(catalog_runs):
    for name, frames in catalog_runs.items():
        for f in frames:
            assert f["true_speed"].min() >= -1e-9, name
            assert f["accel_long"].abs().max() <= 6.0 + 1e-9, name
            assert f["accel_lat"].abs().max() < 5.0, name
            assert f["steering"].abs().max() <= math.pi / 3 + 1e-9, name


def test_highway_ego_changes_lanes_and_speed(catalog_runs):
    frames = catalog_runs["highway"]
    lane_changes = [
        int(np.count_nonzero(np.diff(np.round(f["true_n"] / LANE_WIDTH)))) for f in frames
    ]
    assert sum(n > 0 for n in lane_changes) >= len(frames) // 2, lane_changes
    speed_spread = [f["true_speed"].max() - f["true_speed"].min() for f in frames]
    assert min(speed_spread) > 2.0, speed_spread
    assert all(f["true_speed"].between(10, 31).all() for f in frames)
    assert max(f["yaw_rate"].abs().max() for f in frames) < 0.3  # lane changes are gentle


def test_racetrack_and_roundabout_have_curvature(catalog_runs):
    # The roundabout's 40 s cover the entry and about 0.6–1 lap of the ring (a net turn of
    # more than half a circle); the loops are long enough for a full lap.
    for name, laps in (("racetrack", 1.0), ("roundabout", 0.5), ("rover", 1.0)):
        for f in catalog_runs[name]:
            turned = abs(np.unwrap(f["true_heading"])[-1] - f["true_heading"].iloc[0])
            assert turned > laps * 2 * math.pi, (name, turned)
            assert (f["yaw_rate"].abs() > 0.1).mean() > (0.05 if name == "rover" else 0.3), name
    for f in catalog_runs["roundabout"]:
        assert f["true_speed"].max() - f["true_speed"].min() > 3.0


def test_rover_is_slow_with_1_hz_gnss(catalog_runs):
    assert load_scenario("rover").gnss_hz == 1
    for f in catalog_runs["rover"]:
        assert f["true_speed"].max() <= 4.0 + 1e-9
        assert 1.0 < f["true_speed"].mean() < 4.0
        assert f["true_speed"].iloc[50:].min() >= 1.0


# --------------------------------------------------------------------------- lane truth


def test_lane_truth_is_the_ego_lanes_own_geometry_row_by_row(tiny):
    """Each row's lane columns are highway-env's coordinates of the car in ``ego.lane``."""
    drive = Drive(tiny, 2)
    rows = [drive.reset()]
    for _ in range(10):
        rows.append(drive.step())
        ego, row = drive.vehicle, rows[-1]
        s, r = ego.lane.local_coordinates(ego.position)
        assert row["lane_lateral"] == r
        assert row["lane_width"] == ego.lane.width_at(s) == LANE_WIDTH
        assert row["lane_heading"] == _wrap_angle(ego.lane.heading_at(s))
        # on a straight east-bound highway lane the left normal is north: lateral = y − y_c
        centre = ego.lane.position(s, 0.0)
        assert row["lane_lateral"] == pytest.approx(row["true_n"] - centre[1], abs=1e-9)


@pytest.mark.parametrize("name", ["highway", "merge", "roundabout", "racetrack"])
def test_lane_lateral_runs_along_the_attacks_left_normal_on_every_lane_kind(name):
    """Moving a point by δ along u = (−sin θ, cos θ), the direction of an attack's
    ``lateral`` offset (docs/attacks.md), raises highway-env's lateral coordinate by δ on
    every lane of every scenario road (straight and circular lanes), so harm may add an
    offset's projection to ``lane_lateral``. A sine lane (the merge ramp) measures lateral
    along its straight base's normal, so there δ reads as δ / cos α, α the angle between
    the curve and its base (docs/sensors.md, 'Truth rows')."""
    drive = Drive(load_scenario(name), 0)
    drive.reset()
    kinds = set()
    for lane in drive.env.road.network.lanes_list():
        kinds.add(type(lane).__name__)
        for s in np.linspace(0.1, 0.9, 5) * lane.length:
            theta = lane.heading_at(s)
            normal = np.array([-math.sin(theta), math.cos(theta)])
            for delta in (-1.5, 0.7):
                s2, r2 = lane.local_coordinates(lane.position(s, 0.0) + delta * normal)
                expected, tol = delta, 1e-6
                if type(lane).__name__ == "SineLane":
                    alpha = theta - math.atan2(lane.direction[1], lane.direction[0])
                    expected, tol = delta / math.cos(alpha), 0.02 * abs(delta)
                assert r2 == pytest.approx(expected, abs=tol), (type(lane).__name__, s, delta)
    drive.close()
    assert kinds  # every lane kind met is checked; racetrack and roundabout have arcs
    if name in ("roundabout", "racetrack"):
        assert "CircularLane" in kinds


def test_lane_truth_of_the_catalog_is_plausible_and_jumps_at_lane_changes(catalog_runs):
    for name, frames in catalog_runs.items():
        for f in frames:
            lat, width = f["lane_lateral"].to_numpy(), f["lane_width"].to_numpy()
            assert np.isfinite(lat).all() and (width > 2.5).all(), name
            assert (np.abs(lat) <= width / 2 + 0.5).all(), name  # on the road (see above)
            off = np.abs(_wrap_angle_array(f["true_heading"] - f["lane_heading"]))
            assert np.quantile(off, 0.99) < 0.7, name  # the car follows its lane
            # a lane change: the car crosses a lane line, lateral jumps by about a width
            jumps = np.flatnonzero(np.abs(np.diff(lat)) > 1.0)
            np.testing.assert_allclose(np.abs(np.diff(lat)[jumps]), width[jumps], atol=0.5)
    highway = catalog_runs["highway"]
    assert sum(len(np.flatnonzero(np.abs(np.diff(f["lane_lateral"])) > 1.0)) > 0 for f in highway)


def _wrap_angle_array(angle: Any) -> np.ndarray:
    return np.angle(np.exp(1j * np.asarray(angle, dtype=float)))


def test_a_folder_at_the_cache_file_path_is_one_line_before_simulating(tiny, tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    path = world.trajectory_path(tiny, 4, cache)
    (path / "inside").mkdir(parents=True)  # a user's folder, with something in it
    calls = []
    monkeypatch.setattr(world_cache, "simulate", lambda *a: calls.append(a) or simulate(*a))
    with pytest.raises(
        ConfigError, match="a folder sits where this trajectory cache file goes"
    ) as info:
        world.load_trajectory(tiny, 4, cache_dir=cache)
    assert str(info.value).startswith(f"{path}: ") and "--cache-dir" in str(info.value)
    with pytest.raises(ConfigError, match="a folder sits where"):
        world.load_trajectories(tiny, [3, 4], cache_dir=cache, workers=1)
    assert calls == [] and (path / "inside").is_dir()  # nothing simulated, nothing deleted


def test_toml_that_is_not_utf8_names_file_and_line(tmp_path):
    path = write_spec(tmp_path)
    data = path.read_bytes()
    path.write_bytes(data + b"# caf\xe9\n")
    line = data.count(b"\n") + 1
    with pytest.raises(
        ConfigError, match=rf"tiny\.toml: line {line}: not UTF-8 \(byte 0xe9\)"
    ) as info:
        load_scenario(path)
    assert "re-save the file as UTF-8" in str(info.value) and "\n" not in str(info.value)

"""Attacks that know the road (issue 14): the along-lane and lane-following directions.

On a real drive of every packaged scenario (straight motorway, merge with its sine lane,
roundabout, racetrack, the 1 Hz rover): the along-lane offset never has a component across
the true lane; the lane-following fix stays inside a lane, at the car's lateral offset, and
its distance along the road from the truth is m(τ); streaming equals batch to the bit; the
presets load, the suites carry them; bad inputs are one line; and the bound is exact (and
not beaten) where the road is straight, a labelled reference elsewhere.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from conftest import short_spec

from spoofbench import attacks as attacks_module
from spoofbench.attacks import ROAD_DIRECTIONS, lane_links, make_attack
from spoofbench.catalog import catalog_names
from spoofbench.detectors import bound as bound_module
from spoofbench.detectors import builtin_detectors, make_detector
from spoofbench.detectors.bound import Bound
from spoofbench.episode import Episode
from spoofbench.errors import ConfigError, DataError
from spoofbench.evaluation import (
    CalibrationSet,
    TargetFalseAlarmRate,
    TestSet,
    bound_beaten,
    judge,
    judge_grid,
)
from spoofbench.recipes import build, build_many, recipe
from spoofbench.run_config import calibration_seeds
from spoofbench.sweep import load_suite
from spoofbench.world import load_scenario

SCENARIOS = catalog_names("envs")
#: Short drives (the attack starts at 20 % of them).
DURATION_S = 40.0
CLOSED_FORMS = {
    "ramp": lambda r, tau: r * tau,
    "drift": lambda r, tau: 0.5 * r * tau**2,
    "meander": lambda r, tau: r * tau * np.sin(2 * np.pi * tau / 30.0),
    "step": lambda r, tau: np.full_like(tau, r),
}
#: Family and rate: offsets of some tens of metres within the drive, meander going back.
SHAPES = [("ramp", 1.0), ("drift", 0.1), ("meander", 0.8), ("step", 12.0)]


@pytest.fixture(scope="module")
def drives(tmp_path_factory) -> dict[str, Episode]:
    """One clean drive of each packaged scenario, with its road map."""
    folder = tmp_path_factory.mktemp("lane-specs")
    out = {}
    for name in SCENARIOS:
        episode = build(recipe(load_scenario(short_spec(folder, name, DURATION_S)), 1))
        assert episode.road_map is not None, name
        out[name] = episode
    return out


def _attack(family: str, rate: float, direction: str, **options):
    options = {"onset_fraction": 0.2, **options}
    return make_attack(family, rate=rate, direction=direction, **options)


def _magnitude(frame: pd.DataFrame, attacked: Episode, family: str, rate: float) -> np.ndarray:
    tau = frame["t"].to_numpy() - attacked.meta["attack"]["onset_s"]
    return np.where(frame["label"] == 1, CLOSED_FORMS[family](rate, np.maximum(tau, 0.0)), 0.0)


def _same(a, b) -> bool:
    return np.array_equal(np.asarray(a, float), np.asarray(b, float), equal_nan=True)


# -- along-lane ------------------------------------------------------------------------------
@pytest.mark.parametrize("name", SCENARIOS)
@pytest.mark.parametrize(("family", "rate"), SHAPES)
def test_along_lane_offset_has_no_component_across_the_true_lane(drives, name, family, rate):
    attacked = _attack(family, rate, "along-lane").apply(drives[name])
    f = attacked.frame
    theta = f["lane_heading"].to_numpy()
    d_e, d_n = f["offset_e"].to_numpy(), f["offset_n"].to_numpy()
    across = -d_e * np.sin(theta) + d_n * np.cos(theta)
    along = d_e * np.cos(theta) + d_n * np.sin(theta)
    m = _magnitude(f, attacked, family, rate)
    assert (f["label"] == 1).sum() > 0.7 * len(f)
    assert np.abs(across).max() <= 1e-12 * max(1.0, np.abs(m).max())
    assert np.abs(along - m).max() <= 1e-9 * max(1.0, np.abs(m).max())


@pytest.mark.parametrize("name", ["roundabout", "racetrack"])
def test_along_lane_doppler_follows_the_fake_track_as_the_lane_turns(drives, name):
    """The consistent Doppler carries ṁ·u + m·θ̇·n: against the fake track's own velocity
    (a central difference of the offset) it is off by the backward difference's lag, and
    many times closer than ṁ·u alone (what a fixed direction carries)."""
    clean = drives[name]
    attacked = _attack("ramp", 2.0, "along-lane").apply(clean)
    f, c = attacked.frame, clean.frame
    t = f["t"].to_numpy()

    def velocity(frame):
        s, course = frame["gnss_speed"].to_numpy(), frame["gnss_course"].to_numpy()
        return np.stack([s * np.cos(course), s * np.sin(course)], axis=1)

    shift = velocity(f) - velocity(c)
    d = f[["offset_e", "offset_n"]].to_numpy()
    truth = (d[2:] - d[:-2]) / (t[2:] - t[:-2])[:, None]
    active = (f["label"].to_numpy()[:-2] == 1) & (f["gnss_valid"].to_numpy()[1:-1] == 1)
    theta = f["lane_heading"].to_numpy()[1:-1]
    rate_only = 2.0 * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    err = np.hypot(*(shift[1:-1] - truth)[active].T)
    err_fixed = np.hypot(*(rate_only - truth)[active].T)
    assert np.median(err_fixed) > 0.5  # the lane turns under the fix: m·θ̇ is large here
    assert np.median(err) < 0.1 * np.median(err_fixed)


# -- lane-following ----------------------------------------------------------------------------
def _along_road(road, lane_t, s_t, lane_f, s_f, forward: bool, steps: int = 12) -> float:
    """Distance along the road from (lane_t, s_t) to (lane_f, s_f) by the map's links
    (NaN where the walk does not reach lane_f within ``steps`` lanes)."""
    succ, succ_s, pred, pred_s = lane_links(road)
    lengths = [ln.length for ln in road.lanes]
    lane, entry, total = int(lane_t), float(s_t), 0.0
    for _ in range(steps):
        if lane == lane_f:
            return total + (s_f - entry)
        if forward:
            total, entry, lane = total + lengths[lane] - entry, succ_s[lane], succ[lane]
        else:
            total, entry, lane = total - entry, pred_s[lane], pred[lane]
        if lane < 0:
            return math.nan
    return math.nan


@pytest.mark.parametrize("name", SCENARIOS)
@pytest.mark.parametrize(("family", "rate"), SHAPES)
def test_lane_following_fix_stays_in_its_lane_at_m_along_the_road(drives, name, family, rate):
    clean = drives[name]
    road = clean.road_map
    attacked = _attack(family, rate, "lane-following").apply(clean)
    assert attacked.road_map is road
    f = attacked.frame
    e, n = f["true_e"].to_numpy(), f["true_n"].to_numpy()
    true = road.project(e, n)
    fake = road.project(e + f["offset_e"].to_numpy(), n + f["offset_n"].to_numpy())
    m = _magnitude(f, attacked, family, rate)
    active = f["label"].to_numpy() == 1
    inside = active & (np.abs(true.lateral) <= true.width / 2)
    assert inside.sum() > 0.6 * len(f)
    assert (np.abs(fake.lateral[inside]) <= fake.width[inside] / 2 + 1e-6).all()
    rows = np.flatnonzero(inside)
    distance = np.array(
        [
            _along_road(road, true.lane[i], true.s[i], fake.lane[i], fake.s[i], m[i] >= 0)
            for i in rows
        ]
    )
    lengths = np.array([lane.length for lane in road.lanes])

    def on_lane(match, s):  # within the lane's own length, not on an end's tangent
        return (s >= 0) & (s <= lengths[match.lane[rows]])

    ahead = true.s[rows] + m[rows]  # where the fix goes on the car's lane: no end crossed
    same = (fake.lane[rows] == true.lane[rows]) & on_lane(true, true.s[rows])
    same &= on_lane(true, ahead) & on_lane(fake, fake.s[rows])
    # On the car's own lane the fix is m further on, at its lateral offset, to rounding.
    assert np.abs(distance[same] - m[rows][same]).max() <= 1e-6
    assert np.abs(fake.lateral[rows][same] - true.lateral[rows][same]).max() <= 1e-6
    # Across a lane's end: m to rounding where lanes meet, to the entry point's
    # approximation where they do not (the racetrack's, by up to a metre: a fix just past
    # a join may project on the end tangent of the lane it left, some cm off), and at a
    # junction where an entry overlaps the ring the projection may pick the ring (1.3 m).
    walked = np.isfinite(distance)
    assert walked.mean() >= 0.9
    err = np.abs(distance - m[rows])[walked & ~same]
    if len(err):
        assert np.percentile(err, 95) <= 0.05 and err.max() <= 1.5


def test_lane_links_follow_the_node_chain_and_take_the_ring_at_a_fork(drives):
    road = drives["roundabout"].road_map
    succ, _, pred, _ = lane_links(road)
    ids = road.lane_ids
    after = {ids[i]: (ids[j] if j >= 0 else None) for i, j in enumerate(succ)}
    assert after["se>ex:0"] == "ex>ee:0" and after["se>ex:1"] == "ex>ee:1"  # not the exit
    assert after["ses>se:0"] is not None and after["ses>se:0"].startswith("se>ex:")
    before = {ids[i]: (ids[j] if j >= 0 else None) for i, j in enumerate(pred)}
    assert before["ex>ee:1"] == "se>ex:1"
    track = drives["racetrack"].road_map
    succ, _, _, _ = lane_links(track)
    assert (succ >= 0).all()  # a closed circuit: every lane goes on


# -- streaming and batch ---------------------------------------------------------------------
@pytest.mark.parametrize("direction", ROAD_DIRECTIONS)
@pytest.mark.parametrize("velocity", ["consistent", "truthful"])
@pytest.mark.parametrize("name", ["roundabout", "racetrack", "merge"])
def test_streaming_equals_batch_to_the_bit(drives, direction, velocity, name):
    clean = drives[name]
    for family, rate in SHAPES:
        attack = _attack(family, rate, direction, velocity=velocity, onset_fraction=[0.1, 0.3])
        batch = attack.apply(clean).frame
        seeds = (clean.meta["seed"], clean.meta["sensor_seed"])
        attack.reset(clean.meta["duration_s"], episode_seed=seeds, road_map=clean.road_map)
        live = pd.DataFrame([attack.step(r) for r in clean.frame.to_dict("records")])
        assert list(live.columns) == list(batch.columns)
        for col in batch.columns:
            assert _same(live[col], batch[col]), (family, col)


# -- presets and suites ------------------------------------------------------------------------
def test_presets_load_with_their_directions():
    along = make_attack("longitudinal-ramp")
    assert (along.family, along.rate, along.direction) == ("ramp", 0.2, "along-lane")
    follow = make_attack("lane-following")
    assert (follow.family, follow.rate, follow.direction) == ("ramp", 0.2, "lane-following")
    assert make_attack("lane-following", rate=0.5, direction="along-lane").rate == 0.5
    assert attacks_module.ROAD_DIRECTIONS == bound_module.ROAD_DIRECTIONS


@pytest.mark.parametrize("suite", ["default", "smoke"])
def test_suites_carry_both_and_validate(suite):
    loaded = load_suite(suite)
    names = {spec.name for spec in loaded.attacks}
    assert {"longitudinal-ramp", "lane-following"} <= names
    plan = loaded.plan()
    assert {c.coordinates["family"] for c in plan.cells} >= {"longitudinal-ramp", "lane-following"}


# -- bad input ----------------------------------------------------------------------------------
def _one_line(exc: pytest.ExceptionInfo) -> str:
    text = str(exc.value)
    assert "\n" not in text
    return text


def test_lane_following_without_a_map_is_one_line(drives):
    clean = drives["highway"]
    bare = Episode(clean.frame, dict(clean.meta), source="avgps-like.csv")
    with pytest.raises(ConfigError) as exc:
        make_attack("lane-following").apply(bare)
    text = _one_line(exc)
    assert "'lane-following'" in text and "road map" in text and "avgps-like.csv" in text
    attack = make_attack("lane-following").reset(DURATION_S)  # a recipe's check: no map
    frame = clean.frame.to_dict("records")[0]
    with pytest.raises(ConfigError, match="pass road_map= to attack.reset") as exc:
        attack.step(frame)  # refused on the first frame, not at the onset
    _one_line(exc)


def test_road_directions_on_data_without_lanes_are_one_line(drives):
    clean = drives["highway"]
    no_lanes = clean.frame.drop(columns=["lane_lateral", "lane_width", "lane_heading"])
    bare = Episode(no_lanes, dict(clean.meta), source="replay.csv")
    with pytest.raises(ConfigError) as exc:
        make_attack("longitudinal-ramp").apply(bare)
    text = _one_line(exc)
    assert "'longitudinal-ramp'" in text and "no lanes" in text and "'longitudinal'" in text
    off_road = clean.frame.copy()
    off_road.loc[off_road.index[-5:], "lane_heading"] = np.nan
    with pytest.raises(DataError) as exc:
        make_attack("longitudinal-ramp").apply(Episode(off_road, dict(clean.meta), "gap.csv"))
    assert "lane heading" in _one_line(exc)
    with pytest.raises(ConfigError, match="unknown attack direction 'along-road'") as exc:
        make_attack("ramp", direction="along-road")
    assert "along-lane" in _one_line(exc) and "lane-following" in str(exc.value)


# -- the bound ---------------------------------------------------------------------------------
def test_the_bound_is_exact_on_a_straight_road_and_a_reference_elsewhere():
    for direction in ROAD_DIRECTIONS:
        attack = make_attack("ramp", rate=0.5, onset_s=10.0, direction=direction)
        told = Bound.params_for_attack(attack)
        straight = Bound(**told, **Bound.params_for_context(load_scenario("highway"), None))
        assert straight.status == "bound" and straight.direction_kind == "fixed"
        assert straight.fixed_unit == pytest.approx([1.0, 0.0])
        for name in ("racetrack", "merge", "highway-long"):  # curves, or a sine ramp
            context = Bound.params_for_context(load_scenario(name), None)
            assert "road_heading" not in context, name
            curved = Bound(**told, **context)
            assert curved.status.startswith(f"reference: the {direction} offset"), name
            assert curved.direction_kind == "longitudinal"
        plain = Bound(attack={"family": "ramp", "rate": 0.5}, road_heading=0.0)
        assert plain.status == "bound" and plain.direction_kind == "lateral"
    with pytest.raises(ConfigError, match="road_heading") as exc:
        Bound(road_heading="east")
    _one_line(exc)


#: Cells of the straight-road check: the road directions' consistent ramp, drift and step
#: and the naive (truthful) ramp, at a slow and a fast rate.
BOUND_CELLS = [
    (family, rate, velocity, direction)
    for direction in ROAD_DIRECTIONS
    for family, rate, velocity in [
        ("ramp", 0.1, "consistent"),
        ("ramp", 0.5, "consistent"),
        ("drift", 0.1, "consistent"),
        ("step", 2.0, "consistent"),
        ("ramp", 0.5, "truthful"),
    ]
]
EPISODES, CALIBRATION_HOURS, TARGET = 6, 0.4, 5.0


@pytest.fixture(scope="module")
def straight_world():
    """Calibration and every cell's test set on the highway, every built-in competitor
    judged on all cells in one grid (as tests/test_bound_not_beaten.py)."""
    sc = load_scenario("highway")
    cal = [
        recipe(sc, traffic, sensor_seed=sensor)
        for traffic, sensor in calibration_seeds(0, EPISODES, CALIBRATION_HOURS, sc.duration_s)
    ]
    clean = [recipe(sc, s) for s in range(EPISODES)]
    attacked = [
        recipe(sc, s, attack=_bound_attack(*c)) for c in BOUND_CELLS for s in range(EPISODES)
    ]
    built = build_many([*clean, *cal, *attacked], progress=False)
    twins, built = built[:EPISODES], built[EPISODES:]
    calibration = CalibrationSet(fit=built[: len(cal)])
    tests = {
        cell: TestSet(built[len(cal) + k * EPISODES : len(cal) + (k + 1) * EPISODES], clean=twins)
        for k, cell in enumerate(BOUND_CELLS)
    }
    competitors = [make_detector(n) for n in builtin_detectors()]
    competitors = [det for det in competitors if not det.is_bound]
    grid = judge_grid(competitors, calibration, list(tests.values()), TargetFalseAlarmRate(TARGET))
    return sc, calibration, tests, dict(zip(BOUND_CELLS, grid, strict=True))


def _bound_attack(family: str, rate: float, velocity: str, direction: str):
    return make_attack(
        family, rate=rate, velocity=velocity, direction=direction, onset_s=[20.0, 45.0]
    )


@pytest.mark.parametrize(("family", "rate", "velocity", "direction"), BOUND_CELLS)
def test_no_builtin_detector_beats_the_bound_on_a_straight_road(
    straight_world, family, rate, velocity, direction
):
    sc, calibration, tests, competitors = straight_world
    cell = family, rate, velocity, direction
    attack = _bound_attack(*cell)
    bound = make_detector(
        "bound", **Bound.params_for_attack(attack), **Bound.params_for_context(sc, None)
    )
    results = [judge(bound, calibration, tests[cell], TargetFalseAlarmRate(TARGET))]
    assert results[0].error is None and results[0].bound_status == "bound"
    results += competitors[cell]
    assert all(r.error is None for r in results), [r.error for r in results if r.error]
    assert bound_beaten(results) == []
    if rate >= 0.5 and family != "step":
        assert results[0].events["detection_rate"] == 1.0


def test_off_a_straight_road_the_bounds_row_says_reference(drives):
    """Where the bound cannot model the road directions its row is labelled, never
    compared (the run table, the sweep's curves and the leaderboard read this status)."""
    clean = drives["racetrack"]
    attack = _attack("ramp", 0.5, "lane-following")
    sc = load_scenario("racetrack")
    bound = make_detector(
        "bound", **Bound.params_for_attack(attack), **Bound.params_for_context(sc, None)
    )
    result = judge(
        bound,
        CalibrationSet(fit=[clean]),
        TestSet([attack.apply(clean)], clean=[clean]),
        TargetFalseAlarmRate(TARGET),
    )
    assert result.error is None and result.bound_status.startswith("reference: the lane-f")
    assert result.label == " (reference)"


def test_the_leaderboard_labels_a_bounds_reference_families(tmp_path):
    """A family whose bound cells are a reference (its model cannot represent them) keeps
    its numbers on the board, labelled, and the bound stays unranked."""
    import leaderboard_plugin  # noqa: F401  (registers the toy sweep's detectors)
    from leaderboard_data import make_sweep

    from spoofbench.leaderboard import rank_entries, read_sweep
    from spoofbench.leaderboard.entries import synthetic_metrics
    from spoofbench.leaderboard.render import cells, columns

    folder = make_sweep(tmp_path)
    curves = pd.read_csv(folder / "curves.csv", keep_default_na=False)
    why = "reference: the along-lane offset follows the lanes row by row"
    curves.loc[
        (curves["detector"] == "toy-bound") & (curves["family"] == "drift"), "bound_status"
    ] = why
    curves.to_csv(folder / "curves.csv", index=False)
    sweep = read_sweep(folder)
    metrics = synthetic_metrics(sweep, "toy-bound", "consistent")
    assert metrics["drift"]["reference"] == [why] and metrics["ramp"]["reference"] == []
    assert synthetic_metrics(sweep, "cusum", "consistent")["drift"]["reference"] == []
    entry = {
        "name": "toy-bound",
        "is_bound": True,
        "beats_bound": False,
        "synthetic": metrics,
        "false_alarms_per_h": None,
        "step_latency_us": None,
        "check": {"passed": True, "failures": []},
        "av_gps": None,
    }
    board = rank_entries([entry])
    assert board.bounds[0].rank is None
    shown = dict(zip(columns(board), (c.text for c in cells(board, board.bounds[0])), strict=True))
    mdr = {k.split(" MDR")[0]: v for k, v in shown.items() if " MDR" in k}
    assert mdr["drift"].endswith(" (reference)") and "reference" not in mdr["ramp"]


@pytest.mark.parametrize("preset", ["longitudinal-ramp", "lane-following"])
def test_live_env_equals_replay(tmp_path, preset):
    """SpoofEnv's live stream passes the scenario's map to the attack: the same truth and
    GNSS rows as the replayed episode, on a curved road."""
    from spoofbench.env import SpoofEnv

    spec = short_spec(tmp_path, "racetrack", 20.0)
    rows = {}
    for mode in ("replay", "live"):
        options = {"rate": 2.0, "onset_fraction": [0.2, 0.4]}
        env = SpoofEnv(scenario=spec, seed=3, attack=preset, attack_options=options, mode=mode)
        obs, info = env.reset()
        seen, done = [(obs, info["truth"])], False
        while not done:
            obs, _, done, _, info = env.step(0)
            seen.append((obs, info["truth"]))
        rows[mode] = seen
    assert len(rows["live"]) == len(rows["replay"])
    assert sum(t["label"] for _, t in rows["live"]) > 0
    for (obs_l, truth_l), (obs_r, truth_r) in zip(rows["live"], rows["replay"], strict=True):
        assert np.array_equal(obs_l, obs_r) and truth_l == truth_r

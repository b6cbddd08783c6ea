"""The gymnasium contract: registration on import, check_env on detector stacks, the flat
Box variant (stable-baselines3), seeding in vector envs, and the plugin base-class defaults.

The scenario is a 3 s racetrack (31 frames, about 0.1 s to simulate), so every unseeded
reset, which draws a fresh traffic seed, stays cheap.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import uuid
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from conftest import short_spec
from gymnasium.utils.env_checker import check_env
from gymnasium.wrappers import FlattenObservation, NormalizeObservation

from spoofbench import ENV_ID, FLAT_ENV_ID
from spoofbench.detectors import DETECTORS, SCORE_KEY, Detector, make_detector, register_detector
from spoofbench.detectors.base import NotBoundError
from spoofbench.detectors.check import check_detector
from spoofbench.detectors.curvy_road import handmade_episode
from spoofbench.env import SpoofEnv
from spoofbench.episode import OBS_COLUMNS, OPTIONAL_OBS_COLUMNS
from spoofbench.errors import ConfigError, DetectorError

#: check_env's warnings that are expected on a wrapped env: it is wrapped (by the
#: detector), and a SpoofEnv made without gym.make has no spec to re-make render modes from.
EXPECTED_WARNINGS = ("is different from the unwrapped version", "not having a spec")


@pytest.fixture(scope="session")
def tiny(tmp_path_factory) -> Path:
    return short_spec(tmp_path_factory.mktemp("tiny-specs"), "racetrack", 3)


@pytest.fixture(scope="session")
def cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("tiny-cache")


@pytest.fixture(scope="session")
def fit_on() -> list:
    return [handmade_episode(100 + s, duration_s=60.0).observations() for s in range(2)]


def strict_check_env(env: gym.Env) -> None:
    """gymnasium's check_env, every check on, failing on any warning but the expected ones."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    odd = [
        str(w.message) for w in caught if not any(e in str(w.message) for e in EXPECTED_WARNINGS)
    ]
    assert not odd, odd


def rollout_scores(env: gym.Env, key: str, seed: int | None = None) -> np.ndarray:
    _, info = env.reset(seed=seed)
    scores = [info[SCORE_KEY][key]]
    done = False
    while not done:
        _, _, terminated, truncated, info = env.step(0)
        scores.append(info[SCORE_KEY][key])
        done = terminated or truncated
    return np.array(scores)


def run_python(code: str, tmp_path: Path) -> dict:
    env = {**os.environ, "SPOOFBENCH_CACHE": str(tmp_path / "cache")}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env
    )
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


# -- registration ---------------------------------------------------------------------------------
def test_import_spoofbench_registers_both_ids_and_stays_lazy(tmp_path) -> None:
    got = run_python(
        "import json, sys, gymnasium, spoofbench\n"
        "heavy = [m for m in ('torch', 'highway_env', 'spoofbench.env', 'spoofbench.detectors')"
        " if m in sys.modules]\n"
        "env = gymnasium.make('spoofbench/SpoofEnv-v0')\n"
        "flat = gymnasium.make('spoofbench/SpoofEnvFlat-v0')\n"
        "print(json.dumps({'heavy': heavy, 'dict': type(env.observation_space).__name__,"
        " 'flat': [type(flat.observation_space).__name__, str(flat.observation_space.dtype),"
        " list(flat.observation_space.shape)], 'ids': [env.spec.id, flat.spec.id]}))",
        tmp_path,
    )
    assert got["heavy"] == []
    assert got["dict"] == "Dict" and got["flat"] == ["Box", "float32", [15]]
    assert got["ids"] == [ENV_ID, FLAT_ENV_ID] == ["spoofbench/SpoofEnv-v0", FLAT_ENV_ID]


# -- check_env on detector stacks -----------------------------------------------------------------
@pytest.mark.parametrize(
    "how",
    ["raw", "make", "flat", "live", "two-detectors", "outside-flatten"],
)
def test_detector_stacks_pass_gymnasium_check_env(how, tiny, cache, fit_on) -> None:
    kw = dict(scenario=tiny, cache_dir=cache, attack="ramp", attack_options={"onset_s": 1.0})
    if how == "make":
        env = gym.make(ENV_ID, **kw)
    elif how == "flat":
        env = gym.make(FLAT_ENV_ID, **kw)
    elif how == "live":
        env = SpoofEnv(mode="live", **kw)
    else:
        env = SpoofEnv(**kw)
    env = make_detector("random", env, seed=5)
    if how == "two-detectors":
        env = make_detector("cusum").fit(fit_on).wrap(env)
    if how == "outside-flatten":
        env = make_detector("quality").wrap(FlattenObservation(env))
    strict_check_env(env)


def test_a_made_stack_records_the_detectors_and_spec_make_rebuilds_it(tiny, cache) -> None:
    env = make_detector("random", gym.make(ENV_ID, scenario=tiny, cache_dir=cache), seed=9)
    env = make_detector("quality", env, min_sats=5, key="q")
    wrappers = env.spec.additional_wrappers[-2:]
    assert [(w.name, w.entry_point) for w in wrappers] == [
        ("Random", "spoofbench.detectors.baselines:Random"),
        ("Quality", "spoofbench.detectors.baselines:Quality"),
    ]
    assert wrappers[0].kwargs == {"seed": 9, "threshold": None, "key": "random", "strict": False}
    assert wrappers[1].kwargs["min_sats"] == 5 and wrappers[1].kwargs["key"] == "q"
    again = env.spec.make()
    assert isinstance(again, Detector) and again.get_params() == env.get_params()
    np.testing.assert_array_equal(
        rollout_scores(again, "random", seed=2), rollout_scores(env, "random", seed=2)
    )


# -- where a detector may stand -------------------------------------------------------------------
def test_a_detector_reads_dict_flat_and_flattened_frames_alike(fit_on) -> None:
    ep = handmade_episode(7, duration_s=20, attack="ramp", rate=0.5, onset_s=5, outage=(9, 0.5))
    batch = make_detector("cusum").fit(fit_on).score_batch(ep.observations())
    stacks = {
        "dict": SpoofEnv(ep),
        "flattened": FlattenObservation(SpoofEnv(ep)),
        "flat": SpoofEnv(ep, obs_mode="box"),
    }
    scores = {
        name: rollout_scores(make_detector("cusum").fit(fit_on).wrap(env), "cusum")
        for name, env in stacks.items()
    }
    assert batch.max() > 5  # the ramp drives the statistic up: a test that can fail
    np.testing.assert_allclose(scores["dict"], batch, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(scores["flattened"], scores["dict"])  # lossless float64
    np.testing.assert_allclose(scores["flat"], scores["dict"], rtol=1e-4, atol=1e-4)  # float32


def test_a_detector_outside_an_observation_transform_says_where_to_go() -> None:
    ep = handmade_episode(1, duration_s=5)
    for env in (
        NormalizeObservation(FlattenObservation(SpoofEnv(ep))),
        NormalizeObservation(SpoofEnv(ep, obs_mode="box")),
    ):
        with pytest.raises(DetectorError) as err:
            make_detector("null", env)
        msg = str(err.value)
        assert "\n" not in msg and "'null'" in msg
        assert "directly on the SpoofEnv" in msg and "det.wrap(env)" in msg


def test_an_unbound_detector_has_a_repr_and_says_it_is_unbound() -> None:
    det = make_detector("cusum", k=0.3)
    assert repr(det) == (
        "<unbound detector 'cusum': Cusum(k=0.3, threshold=None, key='cusum', strict=False)>"
    )
    assert det.spec is None and not det.bound
    for attr in ("observation_space", "action_space", "unwrapped", "np_random"):
        with pytest.raises(DetectorError, match=r"'cusum' is not bound .* det\.wrap\(env\)"):
            getattr(det, attr)
    assert not hasattr(det, "observation_space")  # a NotBoundError is an AttributeError too
    with pytest.raises(NotBoundError):
        det.reset()
    with pytest.raises(DetectorError, match="can only wrap a gymnasium.Env"):
        det.wrap("highway")
    bound = det.wrap(SpoofEnv(handmade_episode(1, duration_s=5)))
    assert bound.bound and repr(bound).startswith("<Cusum<SpoofEnv")


# -- the flat Box variant -------------------------------------------------------------------------
def test_the_flat_variant_is_a_float32_vector_in_the_documented_order() -> None:
    ep = handmade_episode(3, duration_s=10, outage=(4.0, 1.0))
    flat, nested = SpoofEnv(ep, obs_mode="box"), FlattenObservation(SpoofEnv(ep))
    columns = flat.columns
    assert columns == tuple(sorted(OBS_COLUMNS)) == tuple(sorted(ep.obs_columns))
    assert columns == tuple(SpoofEnv(ep).observation_space.spaces)
    recipe_columns = SpoofEnv(scenario="highway", obs_mode="box").columns
    no_camera = [c for c in OPTIONAL_OBS_COLUMNS if not c.startswith("cam_")]
    assert recipe_columns == tuple(sorted((*OBS_COLUMNS, *no_camera)))
    camera_columns = SpoofEnv(scenario="highway-lane", obs_mode="box").columns
    assert camera_columns == tuple(sorted((*OBS_COLUMNS, *OPTIONAL_OBS_COLUMNS)))
    space = flat.observation_space
    assert isinstance(space, gym.spaces.Box) and space.dtype == np.float32
    assert space.shape == (13,)
    obs, _ = flat.reset(seed=0)
    ref, _ = nested.reset(seed=0)
    rows, i = [], 0
    while True:
        assert obs.dtype == np.float32 and obs in space
        np.testing.assert_array_equal(obs, ref.astype(np.float32))
        np.testing.assert_allclose(
            obs, np.nan_to_num(ep.frame[list(columns)].to_numpy()[i]), rtol=1e-6, atol=1e-3
        )
        rows.append(obs)
        obs, _, done, _, _ = flat.step(0)
        ref, *_ = nested.step(0)
        i += 1
        if done:
            break
    table = np.array(rows)
    no_fix = table[:, columns.index("gnss_valid")] == 0
    assert no_fix.sum() == 10  # the 1 s outage at 10 Hz
    assert np.all(table[no_fix, columns.index("gnss_e")] == 0.0)  # NaN while no fix -> 0.0


def test_stable_baselines3_takes_the_flat_variant_as_it_is(tiny, cache) -> None:
    sb3 = pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(FLAT_ENV_ID, scenario=tiny, cache_dir=cache)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(env)
    assert [str(w.message) for w in caught] == []
    model = sb3.PPO("MlpPolicy", env, n_steps=32, batch_size=16, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=64)
    assert model.num_timesteps == 64
    action, _ = model.predict(env.reset(seed=1)[0], deterministic=True)
    assert env.action_space.contains(int(action))


# -- seeding --------------------------------------------------------------------------------------
def test_seeding_follows_gymnasium(tiny, cache) -> None:
    kw = dict(scenario=tiny, cache_dir=cache)
    a, b = SpoofEnv(**kw), SpoofEnv(**kw)
    first = [env.reset()[1]["traffic_seed"] for env in (a, b)]
    assert first[0] != first[1]  # unseeded first resets come from fresh entropy
    seeded = SpoofEnv(seed=4, sensor_seed=40, **kw)
    _, info = seeded.reset()  # the constructor seed is the first unseeded reset's
    assert (info["traffic_seed"], info["sensor_seed"]) == (4, 40)
    obs_a, info_a = seeded.reset()
    obs_b, info_b = a.reset(seed=4)
    _, info_b = a.reset()
    assert info_a["traffic_seed"] == info_b["traffic_seed"] not in (4, 5)
    assert info_a["sensor_seed"] == info_a["traffic_seed"] + 36  # the offset is kept
    _, info = seeded.reset(seed=7)
    assert (info["traffic_seed"], info["sensor_seed"]) == (7, 43)
    with pytest.raises(ConfigError, match="sensor_seed needs seed too"):
        SpoofEnv(sensor_seed=3, **kw)


def test_a_fixed_episode_env_replays_its_episode_whatever_the_seed() -> None:
    ep = handmade_episode(2, duration_s=5)
    env = SpoofEnv(ep)
    runs = [env.reset(seed=s)[0]["gnss_e"] for s in (None, 1, None, 2)]
    assert all(float(r) == float(ep.frame["gnss_e"].iloc[0]) for r in runs)
    assert "traffic_seed" not in env.reset()[1]


def vector_drives(vec: gym.vector.VectorEnv, episodes: int, seed) -> list[list[tuple]]:
    """Per sub-env, each episode's (traffic seed, its gnss_e sequence)."""
    n = vec.num_envs
    obs, info = vec.reset(seed=seed)
    seeds = [[int(s)] for s in info["traffic_seed"]]
    tracks = [[[float(obs["gnss_e"][i])]] for i in range(n)]
    while min(len(s) for s in seeds) <= episodes:
        obs, _, terminated, _, info = vec.step(np.zeros(n, dtype=int))
        started = info.get("_traffic_seed", np.zeros(n, bool))
        for i in range(n):
            if started[i]:
                seeds[i].append(int(info["traffic_seed"][i]))
                tracks[i].append([])
            tracks[i][-1].append(float(obs["gnss_e"][i]))
    vec.close()
    return [
        [(s, tuple(t)) for s, t in zip(seeds[i][:episodes], tracks[i][:episodes], strict=True)]
        for i in range(n)
    ]


@pytest.mark.parametrize("vector", [gym.vector.SyncVectorEnv, gym.vector.AsyncVectorEnv])
def test_vector_sub_envs_never_replay_each_others_drives(vector, tiny, cache) -> None:
    def make() -> gym.Env:
        return SpoofEnv(scenario=tiny, cache_dir=cache)

    drives = vector_drives(vector([make] * 4), 3, seed=10)
    seeds = [s for sub in drives for s, _ in sub]
    tracks = [t for sub in drives for _, t in sub]
    assert [sub[0][0] for sub in drives] == [10, 11, 12, 13]  # gymnasium's seed + i
    assert len(set(seeds)) == 12 and len(set(tracks)) == 12
    assert drives[0][1][0] != drives[1][0][0]  # not the old "next seed" replay
    assert all(len(t) == 31 for t in tracks)
    again = vector_drives(vector([make] * 4), 3, seed=[10, 11, 12, 13])
    assert again == drives  # same seeds, same drives
    other = vector_drives(vector([make] * 4), 2, seed=None)
    assert len({s for sub in other for s, _ in sub}) == 8


def test_make_vec_gives_the_same_drives_as_the_vector_classes(tiny, cache) -> None:
    vec = gym.make_vec(
        ENV_ID, num_envs=2, vectorization_mode="sync", scenario=tiny, cache_dir=cache
    )
    drives = vector_drives(vec, 2, seed=3)
    ref = vector_drives(
        gym.vector.SyncVectorEnv([lambda: SpoofEnv(scenario=tiny, cache_dir=cache)] * 2), 2, 3
    )
    assert drives == ref


# -- plugin defaults ------------------------------------------------------------------------------
class SpeedJump(Detector):
    """Absolute change of wheel speed between frames,
    scaled by ``gain``.

    The README's recipe: update() and a constructor of its own, nothing else.
    """

    def __init__(self, env=None, *, gain: float = 1.0):
        super().__init__(env)
        self.gain = gain

    def reset_state(self) -> None:
        self.last = None

    def update(self, frame):
        last, self.last = self.last, frame["speed"]
        return 0.0 if last is None else self.gain * abs(frame["speed"] - last)


class NoInit(Detector):
    """Scores the speed; defines no __init__ and no super() call at all."""

    def update(self, frame):
        return frame["speed"]


class OwnInitNoSuper(Detector):
    """Takes neither env nor the base parameters and never calls super().__init__()."""

    def __init__(self, scale: float = 2.0):
        self.scale = scale

    def update(self, frame):
        return self.scale * frame["speed"]


def fresh_name(stem: str) -> str:
    return f"{stem}-{uuid.uuid4().hex[:8]}"


def test_a_readme_style_plugin_gets_name_description_and_base_params() -> None:
    name = fresh_name("jump")
    assert register_detector(name, SpeedJump) is SpeedJump and DETECTORS.get(name) is SpeedJump
    assert SpeedJump.name == name
    assert SpeedJump.description == (
        "Absolute change of wheel speed between frames, scaled by ``gain``."
    )
    det = make_detector(name, gain=2.0, threshold=3.0, strict=True)
    params = {"gain": 2.0, "threshold": 3.0, "key": name, "strict": True}
    assert det.get_params() == params and det.clone().get_params() == params
    assert det.alarm_threshold == 3.0
    env = det.wrap(SpoofEnv(handmade_episode(4, duration_s=5)))
    scores = rollout_scores(env, name)
    speed = handmade_episode(4, duration_s=5).frame["speed"].to_numpy()
    np.testing.assert_allclose(scores, np.r_[0.0, 2.0 * np.abs(np.diff(speed))], atol=1e-12)
    report = check_detector(name, gain=2.0)
    assert report["api"].status == "pass", str(report)


@pytest.mark.parametrize("cls", [NoInit, OwnInitNoSuper])
def test_a_subclass_init_without_the_base_parameters_still_builds(cls) -> None:
    name = fresh_name("plain")
    register_detector(name, cls)
    det = make_detector(name, threshold=4.0, key="mine")
    assert (det.threshold, det.key, det.strict) == (4.0, "mine", False)
    assert det.clone().get_params() == det.get_params()
    env = cls(env=SpoofEnv(handmade_episode(5, duration_s=5)), key="bound")  # env= it lacks
    assert env.bound and rollout_scores(env, "bound").max() > 0


def test_registration_names_what_is_missing() -> None:
    class Nothing(Detector):
        """Implements nothing."""

    with pytest.raises(DetectorError) as err:
        register_detector(fresh_name("nothing"), Nothing)
    msg = str(err.value)
    assert "\n" not in msg and "Nothing" in msg and "update(frame)" in msg

    Undocumented = type("Undocumented", (Detector,), {"update": lambda self, f: 0.0})
    assert Undocumented.description.startswith("Undocumented (undocumented: give the class")
    Child = type("Child", (Undocumented,), {})
    assert Child.description.startswith("Child (undocumented")
    Told = type("Told", (Detector,), {"description": "set by hand", "__doc__": "Not this."})
    assert Told.description == "set by hand"

    class Renamed(SpeedJump):
        """A subclass registered under its own name."""

    name = fresh_name("renamed")
    register_detector(name, Renamed)
    assert Renamed.name == name != SpeedJump.name

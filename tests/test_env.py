"""SpoofEnv: gymnasium conformance, replay == live, paired seeds, truth only in info."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from spoofbench.attacks import make_attack
from spoofbench.env import ENV_ID, TRUTH_KEY, SpoofEnv
from spoofbench.episode import TRUTH_COLUMNS, Episode
from spoofbench.errors import ConfigError
from spoofbench.recipes import make_episode


def ramp():
    return make_attack("ramp", rate=0.5, onset_s=5.0)


def rollout(env: gym.Env, seed: int | None = None):
    obs, info = env.reset(seed=seed)
    frames, infos = [obs], [info]
    done = False
    while not done:
        obs, reward, terminated, truncated, info = env.step(0)
        assert reward == 0.0
        frames.append(obs)
        infos.append(info)
        done = terminated or truncated
    return frames, infos


def stack(frames) -> dict[str, np.ndarray]:
    return {k: np.array([float(f[k]) for f in frames]) for k in frames[0]}


@pytest.mark.parametrize("mode, obs_mode", [("replay", "dict"), ("live", "dict"), ("live", "box")])
def test_check_env_passes(mode, obs_mode, highway_short, cache_dir) -> None:
    # No check skipped: with no render modes, the render checks have nothing to render.
    env = SpoofEnv(
        scenario=highway_short, attack=ramp(), mode=mode, obs_mode=obs_mode, cache_dir=cache_dir
    )
    check_env(env)


def test_registered_id_makes_the_env(highway_short, cache_dir) -> None:
    env = gym.make(ENV_ID, scenario=highway_short, cache_dir=cache_dir)
    obs, info = env.reset(seed=3)
    assert set(obs) == set(env.observation_space.spaces)


def test_live_equals_replay(highway_short, cache_dir) -> None:
    kw = dict(scenario=highway_short, seed=4, sensor_seed=40, cache_dir=cache_dir)
    replay = stack(rollout(SpoofEnv(attack=ramp(), **kw), seed=None)[0])
    live = stack(rollout(SpoofEnv(attack=ramp(), mode="live", **kw), seed=None)[0])
    assert replay.keys() == live.keys()
    for key in replay:
        np.testing.assert_array_equal(live[key], replay[key], err_msg=key)


def test_observation_has_no_truth_and_info_has_it(highway_short, cache_dir) -> None:
    frames, infos = rollout(SpoofEnv(scenario=highway_short, attack=ramp(), cache_dir=cache_dir))
    assert not set(frames[0]) & set(TRUTH_COLUMNS)
    labels = np.array([i[TRUTH_KEY]["label"] for i in infos])
    t = np.array([float(f["t"]) for f in frames])
    np.testing.assert_array_equal(labels, (t >= 5.0).astype(int))
    assert {"true_e", "true_n", "offset_e", "offset_n"} <= set(infos[-1][TRUTH_KEY])


def test_paired_seeds_differ_only_where_the_attack_acts(highway_short, cache_dir) -> None:
    attacked = make_episode(highway_short, 2, attack=ramp(), cache_dir=cache_dir).frame
    clean = make_episode(highway_short, 2, cache_dir=cache_dir).frame
    active = attacked["label"].to_numpy() == 1
    off = np.hypot(attacked["offset_e"], attacked["offset_n"]).to_numpy()
    for col in ("gnss_e", "gnss_n", "gnss_speed", "gnss_course"):  # velocity: consistent
        moved = attacked[col].to_numpy() - clean[col].to_numpy()
        np.testing.assert_allclose(moved[~active], 0.0, atol=0)
    np.testing.assert_allclose(
        np.hypot(attacked["gnss_e"] - clean["gnss_e"], attacked["gnss_n"] - clean["gnss_n"]),
        off,
        atol=1e-9,
    )
    changed = ("gnss_e", "gnss_n", "gnss_speed", "gnss_course", "label", "offset_e", "offset_n")
    same = [c for c in clean if c not in changed]
    assert attacked[same].equals(clean[same])


def test_reset_seeds(highway_short, cache_dir) -> None:
    """reset(seed=s) is the drive of traffic seed s; a plain reset() draws the next traffic
    seed from np_random, so it is reproducible after a seeded reset and never seed s + 1."""
    env = SpoofEnv(scenario=highway_short, cache_dir=cache_dir)
    a, ia = env.reset(seed=1)
    b, _ = env.reset(seed=1)
    c, ic = env.reset()
    assert (ia["traffic_seed"], ia["sensor_seed"]) == (1, 1)
    drawn = int(np.random.default_rng(1).integers(0, 2**31))  # np_random of reset(seed=1)
    assert ic["traffic_seed"] == ic["sensor_seed"] == drawn
    d, _ = env.reset(seed=drawn)
    assert float(a["gnss_e"]) == float(b["gnss_e"])
    assert float(c["gnss_e"]) == float(d["gnss_e"]) != float(a["gnss_e"])
    assert env.episode.meta["seed"] == drawn


def test_replays_a_given_episode_and_refuses_stepping_past_the_end(
    highway_short, cache_dir
) -> None:
    ep = make_episode(highway_short, 0, cache_dir=cache_dir)
    env = SpoofEnv(ep)
    frames, _ = rollout(env)
    assert len(frames) == len(ep)
    np.testing.assert_array_equal(stack(frames)["gnss_e"], ep.frame["gnss_e"].to_numpy())
    with pytest.raises(gym.error.ResetNeeded):
        env.step(0)


def test_bad_options_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="unknown SpoofEnv mode 'fast'; known: replay, live"):
        SpoofEnv(mode="fast")
    with pytest.raises(ConfigError, match="unknown SpoofEnv obs_mode 'flat'; known: dict, box"):
        SpoofEnv(obs_mode="flat")


def test_reset_options_episode_switches_the_replayed_episode(highway_short, cache_dir) -> None:
    ep = make_episode(highway_short, 4, attack=ramp(), cache_dir=cache_dir)
    env = SpoofEnv(scenario=highway_short, cache_dir=cache_dir)
    assert env.reset(seed=2)[0]["gnss_e"] != ep.frame["gnss_e"].iloc[0]
    assert env.reset(options={"episode": ep})[0]["gnss_e"] == ep.frame["gnss_e"].iloc[0]
    again, _ = rollout(env)  # it stays: a plain reset replays the new episode
    np.testing.assert_array_equal(stack(again)["gnss_e"], ep.frame["gnss_e"].to_numpy())
    short = Episode(ep.frame.drop(columns=["gnss_speed", "gnss_course"]))
    with pytest.raises(ConfigError, match="observation columns .* differ from this env's"):
        env.reset(options={"episode": short})
    with pytest.raises(ConfigError, match="needs a spoofbench Episode, got DataFrame"):
        env.reset(options={"episode": ep.frame})


# -- hostile calls: one line each (issue 11) ---------------------------------------------


def _small_episode() -> Episode:
    from spoofbench.detectors.curvy_road import handmade_episode

    return handmade_episode(0, duration_s=5.0, attack="ramp", rate=1.0, onset_s=1.0)


def test_hostile_calls_are_one_line_errors() -> None:
    env = SpoofEnv(_small_episode())
    with pytest.raises(gym.error.ResetNeeded, match=r"before reset\(\); call reset\(\) first"):
        env.step(0)
    with pytest.raises(ConfigError, match="needs a spoofbench Episode, got str 'x'") as bad:
        env.reset(options={"episode": "x"})
    assert "\n" not in str(bad.value)
    with pytest.raises(ConfigError, match=r"a seed is a non-negative integer or None, got True"):
        env.reset(seed=True)
    with pytest.raises(ConfigError, match="non-negative integer"):
        env.reset(seed=-1)
    with pytest.raises(ConfigError, match=r"options=\.\.\.\) takes a dict, got str"):
        env.reset(options="episode")
    with pytest.raises(ConfigError, match=r"SpoofEnv\(seed=\.\.\.\)"):
        SpoofEnv(seed=1.5)
    env.reset(seed=3)  # still usable after the refusals
    env.step(0)


def test_truth_can_be_kept_out_of_info() -> None:
    ep = _small_episode()
    _, with_truth = rollout(SpoofEnv(ep))
    frames, infos = rollout(SpoofEnv(ep, truth_in_info=False))
    assert all(TRUTH_KEY not in info for info in infos)
    assert [i["step"] for i in infos] == [i["step"] for i in with_truth]
    plain = stack(rollout(SpoofEnv(ep))[0])
    assert all(np.array_equal(v, plain[k]) for k, v in stack(frames).items())
    assert any(i[TRUTH_KEY]["label"] == 1 for i in with_truth)
    with pytest.raises(ConfigError, match="truth_in_info must be True or False"):
        SpoofEnv(ep, truth_in_info="no")

"""SpoofEnv speed: live mode against raw highway-env, replay frames/s, episode build times.

Prints, for each scenario:

- raw highway-env policy steps/s (``gym.make`` with the scenario's config, stepped with an
  idle action, observation included), spoofbench's bare :class:`~spoofbench.world.Drive`
  (the same physics without the RL observation), and SpoofEnv live-mode policy steps/s
  (Drive + sensors + attack); overhead = how much slower live is than each (goal ≤ 10 %
  against raw highway-env);
- replay frames/s of SpoofEnv over a prebuilt episode (goal ≥ 50,000);
- time to build one attacked episode with a cold and a warm trajectory cache.

Usage: ``python benchmarks/bench_env.py [--scenario highway ...] [--frames N]``
"""

from __future__ import annotations

import argparse
import tempfile
import time

import gymnasium as gym
import highway_env  # noqa: F401  (registers the highway-env ids)
import numpy as np

from spoofbench.attacks import make_attack
from spoofbench.env import SpoofEnv
from spoofbench.recipes import make_episode
from spoofbench.world import Drive, load_scenario, scenario_names


def idle_action(space: gym.Space):
    """Keep lane and speed: IDLE for meta-actions, zero for continuous control."""
    return 1 if isinstance(space, gym.spaces.Discrete) else np.zeros(space.shape)


def raw_steps_per_s(scenario, steps: int) -> float:
    config = {**scenario.env_config, "policy_frequency": scenario.policy_hz}
    env = gym.make(scenario.env_id, config=config)
    env.reset(seed=0)
    action = idle_action(env.action_space)
    start = time.perf_counter()
    done = 0
    while done < steps:
        _, _, terminated, truncated, _ = env.step(action)
        done += 1
        if terminated or truncated:
            env.reset(seed=done)
    return steps / (time.perf_counter() - start)


def drive_steps_per_s(scenario, steps: int) -> float:
    """spoofbench's own highway-env stepping (no observation, no sensors, no attack)."""
    drive = Drive(scenario, 0)
    drive.reset()
    start = time.perf_counter()
    for _ in range(steps):
        if drive.done:
            drive.reset()
        drive.step()
    return steps / (time.perf_counter() - start)


def live_steps_per_s(scenario, attack, frames: int, cache: str) -> float:
    env = SpoofEnv(scenario=scenario, attack=attack, mode="live", cache_dir=cache)
    env.reset(seed=0)
    ratio = scenario.policy_hz // scenario.gnss_hz
    start = time.perf_counter()
    stepped = 0
    while stepped < frames:
        _, _, terminated, _, _ = env.step(0)
        stepped += 1
        if terminated:
            env.reset(seed=stepped)
    return stepped * ratio / (time.perf_counter() - start)


def replay_frames_per_s(episode, repeats: int = 5) -> float:
    env = SpoofEnv(episode)
    best = 0.0
    for _ in range(repeats):
        env.reset()
        start = time.perf_counter()
        n = 0
        terminated = False
        while not terminated:
            _, _, terminated, _, _ = env.step(0)
            n += 1
        best = max(best, n / (time.perf_counter() - start))
    return best


def build_times(scenario, attack, cache: str) -> tuple[float, float]:
    start = time.perf_counter()
    make_episode(scenario, 123, attack=attack, cache_dir=cache)
    cold = time.perf_counter() - start
    start = time.perf_counter()
    make_episode(scenario, 123, attack=attack, cache_dir=cache)
    return cold, time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--scenario",
        action="append",
        default=None,
        help="scenario to measure (repeatable; default: all)",
    )
    parser.add_argument("--frames", type=int, default=300, help="frames per live measurement")
    args = parser.parse_args()
    names = args.scenario or scenario_names()
    header = (
        f"{'scenario':<11}{'raw steps/s':>12}{'drive st/s':>11}{'live steps/s':>13}"
        f"{'vs raw':>8}{'vs drive':>9}"
        f"{'replay fr/s':>13}{'build cold s':>13}{'build warm s':>13}"
    )
    print(header)
    with tempfile.TemporaryDirectory() as cache:
        for name in names:
            sc = load_scenario(name)
            attack = make_attack("ramp", rate=0.2)
            steps = args.frames * max(1, sc.policy_hz // sc.gnss_hz)
            raw = raw_steps_per_s(sc, steps)
            drive = drive_steps_per_s(sc, steps)
            live = live_steps_per_s(sc, attack, args.frames, cache)
            cold, warm = build_times(sc, attack, cache)
            replay = replay_frames_per_s(make_episode(sc, 123, attack=attack, cache_dir=cache))
            print(
                f"{name:<11}{raw:>12.0f}{drive:>11.0f}{live:>13.0f}{raw / live - 1:>8.1%}"
                f"{drive / live - 1:>9.1%}{replay:>13.0f}"
                f"{cold:>13.2f}{warm:>13.3f}"
            )


if __name__ == "__main__":
    main()

"""Per-step streaming latency and batch throughput of every classical detector.

Streams a hand-made 10-minute, 10 Hz episode through ``SpoofEnv`` with the detector as
its wrapper (median µs per ``env.step``, the bare environment's own cost shown in the
first row), then scores the same observation table with ``score_batch`` (frames/s, best
of three). Run: ``python benchmarks/bench_detectors.py [--minutes M]``.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

from spoofbench.detectors import BUILTIN_DETECTORS, make_detector
from spoofbench.detectors.curvy_road import handmade_episode
from spoofbench.env import SpoofEnv


def stream_latency_us(env: gym.Env) -> float:
    """Median wall time of one ``env.step`` over a whole episode, in µs."""
    env.reset(seed=0)
    times = []
    done = False
    while not done:
        t0 = time.perf_counter_ns()
        _, _, done, _, _ = env.step(0)
        times.append(time.perf_counter_ns() - t0)
    return float(np.median(times)) / 1000.0


def batch_fps(det, obs, repeats: int = 3) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        det.score_batch(obs)
        best = min(best, time.perf_counter() - t0)
    return len(obs) / best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="episode length")
    args = parser.parse_args()
    episode = handmade_episode(1, duration_s=60 * args.minutes, attack="ramp", rate=0.5)
    fit_on = [handmade_episode(2, duration_s=120.0).observations()]
    obs = episode.observations()
    print(f"{len(episode)} frames at {episode.rate_hz:g} Hz (hand-made, ramp 0.5 m/s)")
    print(f"{'detector':<12} {'stream µs/step':>15} {'stream frames/s':>16} {'batch frames/s':>15}")
    bare = stream_latency_us(SpoofEnv(episode))
    print(f"{'(bare env)':<12} {bare:>15.1f} {1e6 / bare:>16,.0f} {'':>15}")
    for cls in BUILTIN_DETECTORS:
        det = make_detector(cls.name).fit(fit_on)
        step_us = stream_latency_us(det.wrap(SpoofEnv(episode)))
        print(
            f"{cls.name:<12} {step_us:>15.1f} {1e6 / step_us:>16,.0f} {batch_fps(det, obs):>15,.0f}"
        )


if __name__ == "__main__":
    main()

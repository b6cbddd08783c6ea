"""Batch throughput of every built-in detector beside ``cusum``'s, and streaming latency.

Scores a hand-made 10-minute, 10 Hz episode (a 0.5 m/s ramp) with each built-in's
``score_batch``: frames/s (best of ``--rounds``; the detectors take turns round by round,
so a neighbour's load on a shared machine hits them alike) and the ratio to ``cusum``'s
frames/s in the same run (issue 9's goal: every built-in at least 1/3). Then, unless
``--no-stream``, the median µs per ``env.step`` with the detector as the ``SpoofEnv``'s
wrapper (the bare environment's own cost in the first row).

Machines differ by up to 3x, so the ``nn.LSTM`` reference rate of
``benchmarks/bench_liquid.py`` is measured first, in the same sitting, to scale by.

Run: ``python benchmarks/bench_detectors.py [--minutes M] [--rounds R] [--no-stream]``
"""

from __future__ import annotations

import argparse
import os
import time

import gymnasium as gym
import numpy as np
from bench_liquid import reference_line

from spoofbench.detectors import BUILTIN_DETECTORS, make_detector
from spoofbench.detectors.curvy_road import handmade_episode
from spoofbench.env import SpoofEnv

#: Issue 9: every built-in's batch path at least this fraction of cusum's frames/s.
GOAL_RATIO = 1 / 3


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


def batch_seconds(detectors: dict, obs, rounds: int) -> dict[str, float]:
    """Best wall seconds of each detector's ``score_batch(obs)``, taking turns per round."""
    best = dict.fromkeys(detectors, np.inf)
    for det in detectors.values():
        det.score_batch(obs)  # warm-up: first-call costs (imports, caches) are not timed
    for _ in range(rounds):
        for name, det in detectors.items():
            t0 = time.perf_counter()
            det.score_batch(obs)
            best[name] = min(best[name], time.perf_counter() - t0)
    return best


def bound_lockstep(n: int, rounds: int) -> str:
    """The bound as the runner uses it: ``score_many`` of ``n`` emulated highway episodes
    (clean, automotive; traffic from the cache), stepped in lockstep."""
    from spoofbench.recipes import build_many, recipe
    from spoofbench.world import load_scenario

    scenario = load_scenario("highway")
    tables = [
        e.observations()
        for e in build_many([recipe(scenario, s) for s in range(n)], progress=False)
    ]
    bound = make_detector("bound")
    best = min(_timed(bound.score_many, tables) for _ in range(max(1, rounds // 3)))
    frames = sum(len(t) for t in tables)
    return f"bound, {n} highway episodes in lockstep: {frames / best:,.0f} frames/s ({best:.2f} s)"


def _timed(fn, *args) -> float:
    t0 = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="episode length")
    parser.add_argument("--rounds", type=int, default=7, help="timed batch rounds")
    parser.add_argument("--no-stream", action="store_true", help="skip streaming latency")
    parser.add_argument(
        "--bound-episodes",
        type=int,
        default=40,
        help="emulated highway episodes the bound scores in lockstep (0: skip)",
    )
    args = parser.parse_args()
    print(f"cores: {os.cpu_count()}; {reference_line()}")
    episode = handmade_episode(1, duration_s=60 * args.minutes, attack="ramp", rate=0.5)
    fit_on = [handmade_episode(2, duration_s=120.0).observations()]
    obs = episode.observations()
    print(f"{len(episode)} frames at {episode.rate_hz:g} Hz (hand-made, ramp 0.5 m/s)")
    detectors = {cls.name: make_detector(cls.name).fit(fit_on) for cls in BUILTIN_DETECTORS}
    seconds = batch_seconds(detectors, obs, args.rounds)
    cusum = len(obs) / seconds["cusum"]
    print(f"{'detector':<12} {'batch frames/s':>15} {'/ cusum':>8}  goal >= {GOAL_RATIO:.2f}")
    for name, s in seconds.items():
        fps = len(obs) / s
        mark = "ok" if fps >= GOAL_RATIO * cusum else "BELOW"
        print(f"{name:<12} {fps:>15,.0f} {fps / cusum:>8.2f}  {mark}")
    if args.bound_episodes:
        print(bound_lockstep(args.bound_episodes, args.rounds))
    if args.no_stream:
        return
    print(f"{'detector':<12} {'stream µs/step':>15} {'stream frames/s':>16}")
    bare = stream_latency_us(SpoofEnv(episode))
    print(f"{'(bare env)':<12} {bare:>15.1f} {1e6 / bare:>16,.0f}")
    for name, det in detectors.items():
        step_us = stream_latency_us(det.wrap(SpoofEnv(episode)))
        print(f"{name:<12} {step_us:>15.1f} {1e6 / step_us:>16,.0f}")


if __name__ == "__main__":
    main()

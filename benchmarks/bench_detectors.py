"""Batch throughput of every built-in detector beside ``cusum``'s, and streaming latency.

Scores a hand-made 10-minute, 10 Hz episode (a 0.5 m/s ramp) with each built-in's
``score_batch`` (``doppler`` the same episode with a GNSS Doppler velocity added: hand-made
episodes have none, and without it ``doppler`` has nothing to compute and scores zeros):
frames/s (best of ``--rounds``; the detectors take turns round by round,
so a neighbour's load on a shared machine hits them alike) and the ratio to ``cusum``'s
frames/s in the same run. Then, unless
``--no-stream``, the median µs per ``env.step`` with the detector as the ``SpoofEnv``'s
wrapper on its episode (the bare environment's own cost in the first row).

Then, unless ``--judge-episodes 0``, every built-in as the runner uses it: through the
judge's own entry point (``spoofbench.evaluation.judge.score_all``: one ``score_many``
call where a detector has it, else ``score_batch`` per episode) on the main job's episode
mix (``spoofbench run --attack ramp --rate 0.2``: 20 attacked and 20 clean test episodes,
2 h of clean calibration episodes, highway, automotive; traffic from the cache), scored as
the judge scores them (the calibration tables in one call, the test tables in another),
with the ratio to ``cusum`` in that same mode. The bound is told what the runner tells it.

Issue 9's goal (every built-in at least 1/3 of ``cusum``'s frames/s) is judged on that
second table: its batch path is "one pass over all episodes", which is how the runner
scores. The first table, one episode alone, is shown for what it is: a detector whose
state runs frame by frame (liquid-HO's recurrence, the bound's Kalman filter) cannot batch
over time, so there it is slower (with ``--judge-episodes 0`` the goal is marked on it).

Machines differ by up to 3x, so the ``nn.LSTM`` reference rate of
``benchmarks/bench_liquid.py`` is measured first, in the same sitting, to scale by.

Run: ``python benchmarks/bench_detectors.py [--minutes M] [--rounds R] [--judge-episodes N]
[--no-stream]``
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
from spoofbench.episode import Episode

#: Issue 9: every built-in's batch path at least this fraction of cusum's frames/s.
GOAL_RATIO = 1 / 3


#: White noise of the emulated GNSS Doppler velocity, m/s per axis (as tests/test_doppler.py).
DOPPLER_WHITE = 0.05


def with_doppler(ep: Episode, seed: int) -> Episode:
    """``ep`` with a GNSS Doppler velocity (the true one plus white noise, NaN without a
    fix): hand-made episodes have none, and ``doppler`` scores zeros without it."""
    f = ep.frame.copy()
    rng = np.random.default_rng(seed)
    ve = f["true_speed"] * np.cos(f["true_heading"]) + rng.normal(0, DOPPLER_WHITE, len(f))
    vn = f["true_speed"] * np.sin(f["true_heading"]) + rng.normal(0, DOPPLER_WHITE, len(f))
    fix = f["gnss_valid"].to_numpy() > 0
    f["gnss_speed"] = np.where(fix, np.hypot(ve, vn), np.nan)
    f["gnss_course"] = np.where(fix, np.arctan2(vn, ve), np.nan)
    return Episode(f, dict(ep.meta), source=ep.source)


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


def batch_seconds(detectors: dict, tables: dict, rounds: int) -> dict[str, float]:
    """Best wall seconds of each detector's ``score_batch`` of its table (``tables``, by
    name; all of one length), taking turns per round."""
    best = dict.fromkeys(detectors, np.inf)
    for name, det in detectors.items():
        det.score_batch(tables[name])  # warm-up: first-call costs (imports, caches) untimed
    for _ in range(rounds):
        for name, det in detectors.items():
            t0 = time.perf_counter()
            det.score_batch(tables[name])
            best[name] = min(best[name], time.perf_counter() - t0)
    return best


def main_job_tables(episodes: int) -> tuple[list, list, object, object]:
    """The tables the judge scores in the main job with ``episodes`` test episodes: the
    calibration tables and the test tables (attacked, then clean), built as the runner
    builds them; and the attack and scenario (what the runner tells a bound)."""
    import pandas as pd

    from spoofbench.attacks import make_attack
    from spoofbench.recipes import build_many, recipe
    from spoofbench.run_config import calibration_seeds
    from spoofbench.world import load_scenario

    scenario = load_scenario("highway")
    attack = make_attack("ramp", rate=0.2)
    seeds = range(episodes)
    test = [recipe(scenario, s, attack=attack) for s in seeds]
    clean = [recipe(scenario, s) for s in seeds]
    calib = [
        recipe(scenario, traffic, sensor_seed=sensor)
        for traffic, sensor in calibration_seeds(0, episodes, 2.0, scenario.duration_s)
    ]
    built = build_many([*test, *clean, *calib], progress=False)
    # As the judge builds its tables: one block per dtype (it then makes them read-only).
    tables = []
    for ep in built:
        obs = ep.observations()
        tables.append(pd.DataFrame({c: obs[c].to_numpy() for c in obs.columns}, index=obs.index))
    n = 2 * len(test)
    return tables[n:], tables[:n], attack, scenario


def judge_seconds(detectors: dict, calibration: list, test: list, rounds: int) -> dict[str, float]:
    """Best wall seconds of each detector scoring ``calibration`` then ``test`` through the
    judge's ``score_all`` (as the runner does), taking turns per round."""
    from spoofbench.evaluation.judge import score_all

    def once(name: str, det) -> float:
        t0 = time.perf_counter()
        score_all(det, name, calibration, "calibration")
        score_all(det, name, test, "scoring")
        return time.perf_counter() - t0

    for name, det in detectors.items():
        once(name, det)  # warm-up
    best = dict.fromkeys(detectors, np.inf)
    for _ in range(rounds):
        for name, det in detectors.items():
            best[name] = min(best[name], once(name, det))
    return best


def print_table(
    frames: int, seconds: dict[str, float], label: str = "batch frames/s", goal: bool = True
) -> None:
    """Frames/s of each detector and its ratio to cusum's, against issue 9's goal where
    ``goal`` (the judge's path: issue 9's batch path is one pass over all episodes)."""
    cusum = frames / seconds["cusum"]
    head = f"goal >= {GOAL_RATIO:.2f}" if goal else "(no goal: one table alone)"
    print(f"{'detector':<12} {label:>15} {'/ cusum':>8}  {head}")
    for name, s in seconds.items():
        fps = frames / s
        mark = ("ok" if fps >= GOAL_RATIO * cusum else "BELOW") if goal else ""
        print(f"{name:<12} {fps:>15,.0f} {fps / cusum:>8.2f}  {mark}".rstrip())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="episode length")
    parser.add_argument("--rounds", type=int, default=7, help="timed batch rounds")
    parser.add_argument("--no-stream", action="store_true", help="skip streaming latency")
    parser.add_argument(
        "--judge-episodes",
        type=int,
        default=20,
        help="test episodes of the main job's mix scored through the judge (0: skip)",
    )
    args = parser.parse_args()
    print(f"cores: {os.cpu_count()}; {reference_line()}")
    episode = handmade_episode(1, duration_s=60 * args.minutes, attack="ramp", rate=0.5)
    fit_ep = handmade_episode(2, duration_s=120.0)
    obs = episode.observations()
    print(f"{len(episode)} frames at {episode.rate_hz:g} Hz (hand-made, ramp 0.5 m/s)")
    fit_on = [fit_ep.observations()]
    detectors = {cls.name: make_detector(cls.name).fit(fit_on) for cls in BUILTIN_DETECTORS}
    # doppler on the same drive with a Doppler velocity (with_doppler: why).
    episodes = dict.fromkeys(detectors, episode)
    episodes["doppler"] = with_doppler(episode, 101)
    tables = {name: obs if ep is episode else ep.observations() for name, ep in episodes.items()}
    detectors["doppler"].fit([with_doppler(fit_ep, 102).observations()])
    seconds = batch_seconds(detectors, tables, args.rounds)
    # One table alone: a detector whose state runs frame by frame (liquid-HO's recurrence,
    # the bound's Kalman filter) cannot batch over time; the runner never scores one
    # episode alone, and issue 9's batch path is "one pass over all episodes" (below).
    print_table(len(obs), seconds, goal=args.judge_episodes == 0)
    if args.judge_episodes:
        calibration, test, attack, scenario = main_job_tables(args.judge_episodes)
        frames = sum(len(t) for t in calibration) + sum(len(t) for t in test)
        judged = {}  # told and fitted as the runner tells and fits them
        for cls in BUILTIN_DETECTORS:
            told = {}
            if cls.is_bound:  # the true attack and sensor context
                told = {**cls.params_for_attack(attack), **cls.params_for_context(scenario, None)}
            judged[cls.name] = make_detector(cls.name, **told).fit(calibration)
        seconds = judge_seconds(judged, calibration, test, max(1, args.rounds // 3))
        print(
            f"through the judge (score_all) on the main job's mix: {len(test)} test + "
            f"{len(calibration)} calibration episodes, {frames:,} frames"
        )
        print_table(frames, seconds, "judge frames/s")
    if args.no_stream:
        return
    print(f"{'detector':<12} {'stream µs/step':>15} {'stream frames/s':>16}")
    bare = stream_latency_us(SpoofEnv(episode))
    print(f"{'(bare env)':<12} {bare:>15.1f} {1e6 / bare:>16,.0f}")
    for name, det in detectors.items():
        step_us = stream_latency_us(det.wrap(SpoofEnv(episodes[name])))
        print(f"{name:<12} {step_us:>15.1f} {1e6 / step_us:>16,.0f}")


if __name__ == "__main__":
    main()

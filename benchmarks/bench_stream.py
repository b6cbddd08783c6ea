"""Per-call cost of the streamed frame: ``SensorSuite.step`` and ``Attack.step``.

The closed loop (``spoofbench.closed_loop``) calls both once per sensor frame, so their
per-call cost is most of what a closed-loop episode costs beyond an open-loop one (issue
14's goal: ≤ 1.5×, ``bench_closed_loop.py``). On the truth rows of one simulated drive,
in the closed loop's own form (the row dicts :meth:`Drive.step` returns, one GNSS
interval per call), this prints µs per call, best of ``--repeats``:

- ``SensorSuite.step`` per profile (a lane-camera profile also without its camera, so the
  camera's share shows), beside ``SensorSuite.run``'s cost per frame on the same rows;
- ``Attack.step`` per attack preset on the frames of the first profile, beside
  ``Attack.apply``'s cost per frame (``lane-following`` streams on the road map's
  one-point path, ``RoadMap.project_one``);
- the road map's projection of one point, ``RoadMap.project_one`` (the streamed frame's
  path: the lane-following attack, the ``lane`` and ``map-match`` detectors) beside
  ``RoadMap.project`` on a 1-element array, on the drive's true positions.

    python benchmarks/bench_stream.py --repeats 5
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import pandas as pd

from spoofbench import recipes
from spoofbench.episode import Episode
from spoofbench.sensors import SensorSuite, get_profile
from spoofbench.world import load_scenario, simulate
from spoofbench.world.roadmap_export import road_map


def best(fn: Callable[[], object], repeats: int) -> float:
    """Best wall seconds of ``repeats`` calls (the least disturbed by a neighbour's load)."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def sensor_costs(scenario, profiles: list[str], table: pd.DataFrame, repeats: int) -> None:
    rows = table.to_dict("records")
    ratio = scenario.policy_hz // scenario.gnss_hz
    chunks = [rows[:1]] + [rows[1 + k : 1 + k + ratio] for k in range(0, len(rows) - 1, ratio)]
    chunks = [c for c in chunks if len(c) == (1 if c is chunks[0] else ratio)]
    for name in profiles:
        prof = get_profile(name)
        variants = [(name, prof)]
        if prof.lane_camera:
            variants.append((f"{name} (no camera)", prof.replace(lane_camera=0)))
        for label, p in variants:
            suite = SensorSuite(p, scenario.gnss_hz, scenario.policy_hz, 0)

            def stream(suite: SensorSuite = suite) -> None:
                suite.reset()
                for c in chunks:
                    suite.step(c)

            step_us = best(stream, repeats) / len(chunks) * 1e6
            run_us = best(lambda suite=suite: suite.run(table), repeats) / len(chunks) * 1e6
            print(
                f"SensorSuite.step {label:<28} {step_us:7.1f} us/call   "
                f"(run {run_us:5.2f} us/frame, {len(chunks)} frames)"
            )


def attack_costs(scenario, profile: str, attacks: list[str], table: pd.DataFrame, repeats: int):
    rec = recipes.recipe(scenario, 0, profile=profile)
    clean = recipes.build(rec, trajectory=table)
    frames = clean.frame.to_dict("records")
    road = road_map(scenario)
    for name in attacks:
        attack = recipes.as_attack(name, onset_fraction=0.3)

        def stream(attack=attack) -> None:
            attack.reset(scenario.duration_s, episode_seed=(0, 0), road_map=road)
            for f in frames:
                attack.step(f)

        def batch(attack=attack) -> None:
            attack.apply(Episode(clean.frame, clean.meta, source="bench", road_map=road))

        step_us = best(stream, repeats) / len(frames) * 1e6
        apply_us = best(batch, repeats) / len(frames) * 1e6
        print(
            f"Attack.step      {name:<28} {step_us:7.1f} us/call   "
            f"(apply {apply_us:5.2f} us/frame, {len(frames)} frames)"
        )


def road_costs(scenario, table: pd.DataFrame, repeats: int) -> None:
    road = road_map(scenario)
    points = list(zip(table["true_e"].tolist(), table["true_n"].tolist(), strict=True))

    def one() -> None:
        for e, n in points:
            road.project_one(e, n)

    def array() -> None:
        for e, n in points:
            road.project(e, n)

    one_us = best(one, repeats) / len(points) * 1e6
    array_us = best(array, repeats) / len(points) * 1e6
    print(
        f"RoadMap.project_one {scenario.name:<25} {one_us:7.1f} us/call   "
        f"(project on 1 point {array_us:5.1f} us, {len(points)} points)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="highway")
    parser.add_argument("--profiles", nargs="+", default=["rtk", "automotive-lane"])
    parser.add_argument(
        "--attacks", nargs="+", default=["ramp", "longitudinal-ramp", "lane-following"]
    )
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    scenario = load_scenario(args.scenario)
    table = simulate(scenario, 0)
    sensor_costs(scenario, args.profiles, table, args.repeats)
    attack_costs(scenario, args.profiles[0], args.attacks, table, args.repeats)
    road_costs(scenario, table, args.repeats)


if __name__ == "__main__":
    main()

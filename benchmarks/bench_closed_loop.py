"""Closed-loop cost: a closed-loop episode against the open-loop one of the same recipe.

Prints the ``nn.LSTM`` reference line of ``benchmarks/bench_liquid.py`` first (machines
differ by up to 3×), then, per sensor profile, the seconds of one episode each way,
interleaved seed by seed so a neighbour's load biases both alike:

- **open loop**: the drive (``spoofbench.world.simulate``), the sensors in batch
  (``SensorSuite.run``) and the attack in batch (``Attack.apply``), as the main job builds
  an episode from a cached trajectory, but with the drive simulated, not read from the
  cache;
- **closed loop**: ``spoofbench.closed_loop.run_closed_loop`` (the drive, the sensors and
  the attack streamed frame by frame, the fused estimator and the controller hook), harm
  included.

The ratio closed / open is issue 14's figure (goal ≤ 1.5×). Then the lane camera's cost per
frame: the sensors with and without it (the camera profile against the same profile with
``lane_camera`` off), streamed (``SensorSuite.step``) and in batch (``SensorSuite.run``), on
the same truth rows; and the estimator's per-frame cost with and without fusing it. CPU
seconds of this process are printed beside wall seconds: on a shared machine they are the
steadier figure.

    python benchmarks/bench_closed_loop.py --seeds 3
"""

from __future__ import annotations

import argparse
import statistics
import time

import pandas as pd
from bench_liquid import reference_line

from spoofbench import recipes
from spoofbench.closed_loop import FusedEstimator, run_closed_loop
from spoofbench.sensors import SensorSuite, get_profile
from spoofbench.world import Drive, load_scenario, simulate
from spoofbench.world.roadmap_export import road_map


def timed(fn) -> tuple[float, float]:
    wall, cpu = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - wall, time.process_time() - cpu


def open_loop(rec: recipes.EpisodeRecipe) -> None:
    recipes.build(rec, trajectory=simulate(rec.scenario, rec.seed))


def episode_costs(scenario, profile: str, seeds: int, rate: float) -> None:
    attack = recipes.as_attack("ramp", rate=rate, onset_fraction=0.3)
    rows: dict[str, list[tuple[float, float]]] = {"open": [], "closed": []}
    open_loop(recipes.recipe(scenario, 0, profile=profile, attack=attack))  # warm imports
    run_closed_loop(recipes.recipe(scenario, 0, profile=profile, attack=attack))
    for seed in range(seeds):
        rec = recipes.recipe(scenario, seed, profile=profile, attack=attack)
        rows["open"].append(timed(lambda rec=rec: open_loop(rec)))
        rows["closed"].append(timed(lambda rec=rec: run_closed_loop(rec)))
    med = {
        k: (statistics.median(w for w, _ in v), statistics.median(c for _, c in v))
        for k, v in rows.items()
    }
    print(
        f"{scenario.name:<10} {profile:<16} open {med['open'][0]:6.3f} s "
        f"(CPU {med['open'][1]:6.3f})   closed {med['closed'][0]:6.3f} s "
        f"(CPU {med['closed'][1]:6.3f})   ratio {med['closed'][0] / med['open'][0]:4.2f}x "
        f"(CPU {med['closed'][1] / med['open'][1]:4.2f}x)"
    )


def camera_costs(scenario, profile: str, repeats: int) -> None:
    """Per-frame cost of the lane camera in the sensors and in the estimator."""
    with_cam = get_profile(profile)
    without = with_cam.replace(name=f"{profile}-no-camera", lane_camera=0)
    drive = Drive(scenario, 0)
    truth = [drive.reset()]
    while not drive.done:
        truth.append(drive.step())
    drive.close()
    table = pd.DataFrame(truth)
    ratio = scenario.policy_hz // scenario.gnss_hz
    chunks = [truth[:1]] + [truth[1 + k : 1 + k + ratio] for k in range(0, len(truth) - 1, ratio)]
    per_frame: dict[str, float] = {}
    for name, prof in (("camera", with_cam), ("none", without)):
        suite = SensorSuite(prof, scenario.gnss_hz, scenario.policy_hz, 0)

        def stream(suite=suite) -> None:
            suite.reset()
            for rows in chunks:
                suite.step(rows)

        per_frame[f"step {name}"] = min(timed(stream)[0] for _ in range(repeats)) / len(chunks)
        per_frame[f"run {name}"] = min(
            timed(lambda suite=suite: suite.run(table))[0] for _ in range(repeats)
        ) / len(chunks)
    frames = SensorSuite(with_cam, scenario.gnss_hz, scenario.policy_hz, 0).run(table)
    records = frames.to_dict("records")
    lane = road_map(scenario).lane_ids[0]
    for name, road in (("camera", road_map(scenario)), ("none", None)):
        est = FusedEstimator(with_cam, scenario.gnss_hz, road, lane if road else None)

        def fuse(est=est) -> None:
            est.reset(records[0])
            for frame in records[1:]:
                est.update(frame)

        per_frame[f"est {name}"] = min(timed(fuse)[0] for _ in range(repeats)) / len(records)
    us = {k: v * 1e6 for k, v in per_frame.items()}
    print(
        f"lane camera ({profile}, {scenario.name}) per frame: sensors streamed "
        f"{us['step camera'] - us['step none']:6.1f} us ({us['step none']:.1f} -> "
        f"{us['step camera']:.1f}), batch {us['run camera'] - us['run none']:5.2f} us "
        f"({us['run none']:.2f} -> {us['run camera']:.2f}); estimator fusing it "
        f"{us['est camera'] - us['est none']:6.1f} us ({us['est none']:.1f} -> "
        f"{us['est camera']:.1f})"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="highway")
    parser.add_argument("--profiles", nargs="+", default=["rtk", "automotive-lane"])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--rate", type=float, default=0.5, help="lateral ramp rate [m/s]")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    print(reference_line())
    scenario = load_scenario(args.scenario)
    for profile in args.profiles:
        episode_costs(scenario, profile, args.seeds, args.rate)
    camera = [p for p in args.profiles if get_profile(p).lane_camera]
    for profile in camera:
        camera_costs(scenario, profile, args.repeats)


if __name__ == "__main__":
    main()

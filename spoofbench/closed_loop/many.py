"""Many closed-loop drives at once (a run's episodes), and which profiles can drive one.

A closed-loop drive cannot come from the trajectory cache: the car's path depends on the
attack and on every sensor draw, so each recipe is simulated whole, over worker processes
(:func:`drive_many`). The same recipes give the same drives bit for bit, whatever the
number of workers.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

from spoofbench.closed_loop.loop import ClosedLoopRun, Monitor, run_closed_loop
from spoofbench.errors import ConfigError
from spoofbench.parallel import fork_map
from spoofbench.recipes import EpisodeRecipe
from spoofbench.sensors import SensorProfile, get_profile

#: The largest GNSS bias (1σ, m) with which a car without a lane camera keeps its lane on
#: GNSS alone: RTK's 0.01 m does (within 0.45 m of the centre on 20 drives,
#: tests/test_closed_loop.py); automotive's 1.5 m wanders out of the lane with no attack
#: (docs/closed-loop.md, 'What it shows, and limits').
LANE_KEEPING_BIAS_M = 0.1


def keeps_its_lane(profile: str | SensorProfile) -> bool:
    """Whether a closed-loop car with ``profile`` can keep its lane without an attack:
    it has a lane camera, or RTK-grade GNSS (bias ≤ :data:`LANE_KEEPING_BIAS_M`)."""
    p = get_profile(profile)
    return bool(p.lane_camera) or p.gnss_bias_sigma_m <= LANE_KEEPING_BIAS_M


def check_lane_keeping(profile: str | SensorProfile, scenario: str) -> None:
    """One line where a closed-loop run on ``profile`` would measure the sensors, not the
    attack: its car leaves the lane with no attack at all."""
    p = get_profile(profile)
    if not keeps_its_lane(p):
        raise ConfigError(
            f"--closed-loop on profile {p.name!r} ({scenario}): without a lane camera its "
            f"{p.gnss_bias_sigma_m:g} m GNSS bias takes the car out of its lane with no "
            "attack, so harm would measure the sensors; give --profile rtk (FusionRipper's "
            "victim grade) or --profile automotive-lane (a lane camera), or --force"
        )


def _drive(
    shared: tuple[Sequence[EpisodeRecipe], Monitor | None, bool], index: int
) -> ClosedLoopRun:
    recipes, monitor, mitigation = shared
    return run_closed_loop(recipes[index], monitor=monitor, mitigation=mitigation)


def drive_many(
    recipes: Sequence[EpisodeRecipe],
    *,
    monitor: Monitor | None = None,
    mitigation: bool = False,
    workers: int | None = None,
    progress: bool = False,
    desc: str = "driving in closed loop",
) -> list[ClosedLoopRun]:
    """:func:`run_closed_loop` of every recipe (in recipe order), over ``workers``
    processes (default: every core). ``monitor`` is used for every drive; it starts each
    one afresh (a :class:`~spoofbench.closed_loop.DetectorMonitor` resets its detector)."""
    return fork_map(
        _drive,
        (list(recipes), monitor, mitigation),
        len(recipes),
        workers=workers or os.cpu_count() or 1,
        desc=desc,
        unit="drive",
        progress=progress,
    )

"""A scenario's road map (:class:`~spoofbench.roadmap.RoadMap`) from highway-env's road network.

After ``env.reset`` the road network holds every lane of the scenario; each becomes a
:class:`~spoofbench.roadmap.Lane` named ``"from>to:index"``: a straight lane
(``StraightLane``) by its two ends, any other lane (circular, sine, polyline) by
``lane.position(s, 0)`` and ``lane.heading_at(s)`` every ``SAMPLE_M`` metres or less, with
its ``width_at``. Between samples the map follows the circular arc tangent to the first
sample's heading (docs/environment.md, 'The road map'), so circular lanes are exact and
sine lanes are followed to well under a millimetre.

The road of the packaged scenarios is built from the env config alone, not from the reset
seed (checked for two seeds in tests/test_roadmap.py), so the map is exported once per
scenario and process (:func:`road_map` is memoised on the scenario's name and spec hash).
"""

from __future__ import annotations

import copy
import math
import threading
from typing import Any

import numpy as np

from spoofbench.errors import ConfigError
from spoofbench.roadmap import Lane, RoadMap
from spoofbench.world.scenario import Scenario

#: Largest spacing (metres) of the samples of a curved lane.
SAMPLE_M = 1.0
#: Maps exported in this process, by (scenario name, spec hash).
_MAPS: dict[tuple[str, str], RoadMap] = {}
_LOCK = threading.Lock()


def road_map(scenario: Scenario) -> RoadMap:
    """The scenario's road map (memoised); one-line ConfigError if it has no road to export."""
    key = (scenario.name, scenario.spec_hash)
    with _LOCK:
        found = _MAPS.get(key)
    if found is None:
        found = export_road_map(scenario, seed=0)
        with _LOCK:
            _MAPS.setdefault(key, found)
    return found


def export_road_map(scenario: Scenario, seed: int = 0) -> RoadMap:
    """Export the road network of ``scenario``'s env after ``reset(seed=seed)`` (not memoised)."""
    from spoofbench.world.drive import _env_key, _give_back_env, _take_env

    config = copy.deepcopy(scenario.env_config)
    config.update(policy_frequency=scenario.policy_hz, offscreen_rendering=True)
    try:
        env, resolved = _take_env(scenario.env_id, config)
    except Exception as exc:  # gymnasium's own error for an unknown id, a bad config, ...
        raise ConfigError(
            f"scenario {scenario.name!r}: its road cannot be exported as a map: "
            f"{scenario.env_id!r} could not be made ({type(exc).__name__}); "
            f"use a highway-env scenario"
        ) from None
    try:
        env.reset(seed=seed)
        network = getattr(getattr(env, "road", None), "network", None)
        graph = getattr(network, "graph", None)
        if not isinstance(graph, dict):
            raise ConfigError(
                f"scenario {scenario.name!r}: its road cannot be exported as a map: "
                f"{scenario.env_id!r} has no highway-env road network; use a highway-env scenario"
            )
        lanes = tuple(_lanes(graph))
        if not lanes:
            raise ConfigError(
                f"scenario {scenario.name!r}: its road cannot be exported as a map: the road "
                f"network of {scenario.env_id!r} has no lanes"
            )
    finally:
        if env.config == resolved:
            _give_back_env(_env_key(scenario.env_id, config), env, resolved)
        else:
            env.close()
    return RoadMap(name=scenario.name, lanes=lanes)


def _lanes(graph: dict[str, dict[str, list[Any]]]) -> list[Lane]:
    """Every lane of the network in graph order (``RoadNetwork.lanes_list``'s order)."""
    from highway_env.road.lane import StraightLane

    lanes = []
    for start, ends in graph.items():
        for end, road_lanes in ends.items():
            for index, lane in enumerate(road_lanes):
                length = float(lane.length)
                if not (math.isfinite(length) and length > 0):
                    continue  # a lane of no length carries no map (none in the scenarios)
                lanes.append(_sampled(f"{start}>{end}:{index}", lane, type(lane) is StraightLane))
    return lanes


def _sampled(lane_id: str, lane: Any, straight: bool) -> Lane:
    """One lane, sampled so that consecutive samples are at most ``SAMPLE_M`` apart along
    the map's arcs (a sine lane's longitudinal coordinate runs along its base line, so its
    arc is longer: its sampling is refined until the spacing holds)."""
    length = float(lane.length)
    count = 2 if straight else max(2, math.ceil(length / SAMPLE_M) + 1)
    while True:
        s = np.linspace(0.0, length, count)
        points = np.array([lane.position(v, 0.0) for v in s], dtype=np.float64)
        headings = np.array([lane.heading_at(v) for v in s], dtype=np.float64)
        widths = np.array([lane.width_at(v) for v in s], dtype=np.float64)
        # A lane whose width varies (none in the scenarios) gets its mean.
        sampled = Lane(
            lane_id=lane_id, points=points, width=float(widths.mean()), headings=headings
        )
        step = float(np.diff(sampled.s).max())
        if straight or step <= SAMPLE_M:
            return sampled
        count = math.ceil((count - 1) * step / SAMPLE_M * 1.001) + 1

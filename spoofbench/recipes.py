"""Episode recipes: the world → sensors → attack stages composed for one seed (simulated).

Simulation is the slow stage, so trajectories come from the on-disk cache; sensor noise
and the attack are cheap and applied afterwards. That makes *paired* episodes free: the
same ``(scenario, seed, sensor_seed)`` with and without an attack differ only where the
attack acts. Every episode built here carries its scenario's road map
(:func:`spoofbench.world.roadmap_export.road_map`, exported once per process), the clean
one before the attack sees it and the attacked one after.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from spoofbench.attacks import Attack, make_attack
from spoofbench.episode import Episode
from spoofbench.errors import ConfigError
from spoofbench.parallel import fork_map
from spoofbench.sensors import emulate, get_profile
from spoofbench.world import Scenario, load_scenario, load_trajectories, load_trajectory
from spoofbench.world.roadmap_export import road_map


@dataclass(frozen=True)
class EpisodeRecipe:
    """Everything that determines one synthetic episode, bit for bit."""

    scenario: Scenario
    seed: int
    sensor_seed: int
    profile: str
    attack: Attack | None = None


def as_scenario(scenario: str | Path | Scenario) -> Scenario:
    return scenario if isinstance(scenario, Scenario) else load_scenario(scenario)


def as_attack(attack: str | Attack | None, **options: object) -> Attack | None:
    if attack is None or isinstance(attack, Attack):
        return attack
    return make_attack(attack, **options)


def recipe(
    scenario: str | Path | Scenario,
    seed: int,
    *,
    sensor_seed: int | None = None,
    profile: str | None = None,
    attack: Attack | None = None,
) -> EpisodeRecipe:
    """Check every part of an episode recipe before any simulation is spent on it."""
    sc = as_scenario(scenario)
    prof = get_profile(profile or sc.profile)
    if prof.lane_camera:
        try:
            road_map(sc)
        except ConfigError:
            raise ConfigError(
                f"sensor profile {prof.name!r} has a lane camera, but scenario {sc.name!r} "
                f"has no lanes to see; use a profile without a camera there"
            ) from None
    if attack is not None:
        attack.reset(sc.duration_s)  # an onset past the episode end fails here
    return EpisodeRecipe(
        sc,
        int(seed),
        int(seed if sensor_seed is None else sensor_seed),
        profile or sc.profile,
        attack,
    )


def build(rec: EpisodeRecipe, trajectory=None, cache_dir: str | Path | None = None) -> Episode:
    """Build one episode from its recipe (``trajectory`` skips the cache lookup)."""
    traj = (
        trajectory
        if trajectory is not None
        else load_trajectory(rec.scenario, rec.seed, cache_dir=cache_dir)
    )
    clean = emulate(
        traj, rec.scenario, profile=rec.profile, seed=rec.sensor_seed, traffic_seed=rec.seed
    )
    clean.road_map = road_map(rec.scenario)
    if rec.attack is None:
        return clean
    return _with_map(rec.attack.apply(clean), clean)


def _with_map(episode: Episode, clean: Episode) -> Episode:
    """``episode`` carrying the road map of the clean episode it was made from (an attack
    changes observations, never the road)."""
    episode.road_map = clean.road_map
    return episode


def make_episode(
    scenario: str | Path | Scenario,
    seed: int,
    *,
    sensor_seed: int | None = None,
    profile: str | None = None,
    attack: str | Attack | None = None,
    cache_dir: str | Path | None = None,
    **attack_options: object,
) -> Episode:
    """One synthetic episode; ``attack`` is a preset/family name or an :class:`Attack`."""
    rec = recipe(
        scenario,
        seed,
        sensor_seed=sensor_seed,
        profile=profile,
        attack=as_attack(attack, **attack_options),
    )
    return build(rec, cache_dir=cache_dir)


def build_many(
    recipes: Sequence[EpisodeRecipe],
    cache_dir: str | Path | None = None,
    workers: int | None = None,
    progress: bool = False,
) -> list[Episode]:
    """Build many episodes: missing trajectories are simulated first, then the sensors
    are emulated; both over ``workers`` processes (default: every core), same results.

    Recipes that differ only in their attack (an attacked episode and its clean twin, or
    one episode at several attack rates) share one sensor emulation: each attack is
    applied to that clean episode, exactly what :func:`build` does for each alone.
    """
    by_scenario: dict[str, tuple[Scenario, set[int]]] = {}
    for rec in recipes:
        by_scenario.setdefault(rec.scenario.spec_hash, (rec.scenario, set()))[1].add(rec.seed)
    trajectories = {}
    for key, (sc, seeds) in by_scenario.items():
        road_map(sc)  # exported once here, so that the forked workers inherit it
        ordered = sorted(seeds)
        trajs = load_trajectories(
            sc, ordered, cache_dir=cache_dir, workers=workers, progress=progress
        )
        trajectories.update({(key, s): tr for s, tr in zip(ordered, trajs, strict=True)})
    groups: dict[tuple[Scenario, int, int, str], list[int]] = {}
    for i, rec in enumerate(recipes):
        groups.setdefault((rec.scenario, rec.seed, rec.sensor_seed, rec.profile), []).append(i)
    tasks = [
        (
            [recipes[i] for i in members],
            trajectories[(recipes[members[0]].scenario.spec_hash, recipes[members[0]].seed)],
        )
        for members in groups.values()
    ]
    built = fork_map(
        _build_group,
        tasks,
        len(tasks),
        workers=workers or os.cpu_count() or 1,
        desc="emulating sensors",
        unit="episode",
        progress=progress,
    )
    out: list[Episode | None] = [None] * len(recipes)
    for members, episodes in zip(groups.values(), built, strict=True):
        for i, episode in zip(members, episodes, strict=True):
            out[i] = episode
    return out  # type: ignore[return-value]  # every slot is filled above


def _build_group(
    tasks: Sequence[tuple[Sequence[EpisodeRecipe], pd.DataFrame]], index: int
) -> list[Episode]:
    """The episodes of recipes that differ only in their attack, from one emulation; a
    clean recipe given twice gets its own copy (episodes never share a table)."""
    recs, traj = tasks[index]
    clean = build(dataclasses.replace(recs[0], attack=None), traj)
    episodes, given = [], False
    for rec in recs:
        if rec.attack is not None:
            episodes.append(_with_map(rec.attack.apply(clean), clean))
        elif given:
            episodes.append(
                Episode(
                    clean.frame.copy(),
                    dict(clean.meta),
                    source=clean.source,
                    road_map=clean.road_map,
                )
            )
        else:
            episodes.append(clean)
            given = True
    return episodes

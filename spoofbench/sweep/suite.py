"""Sweep suites: a TOML grid loaded, validated and expanded into calibration jobs and cells.

A suite (``suites/*.toml``, or a path to a ``.toml`` file) names the grid of a sweep:
scenarios × sensor profiles × attacks (a preset or family with its options) × rates ×
velocity models × seed blocks × detectors, and the settings every cell shares (episodes
per seed block, calibration hours, the false-alarm target, the MDR horizon). docs/sweeps.md
lists every key. Every key is checked here, before any simulation, each problem one
:class:`~spoofbench.errors.ConfigError` line naming the suite, the key and the fix.

The grid expands into (docs/sweeps.md, 'Cells'):

- **calibration jobs**: one per (scenario, profile, detector), and for the bound one per
  attack configuration too (family, options, rate, velocity), since it is told the attack;
- **cell tasks**: one per detector and (scenario, profile, attack, velocity, seed block):
  the detector judged on every rate of that attack at once (a bound: at its one rate),
  so its clean twins are scored once; a task writes one **cell** per rate.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from spoofbench import atomic, catalog
from spoofbench.errors import ConfigError, SpoofbenchError

#: Version of the results folder's layout and of the cell and calibration records. A
#: folder written under another version is refused (docs/sweeps.md, 'The results folder').
FORMAT = 1

#: Top-level suite keys and what each must be.
SUITE_KEYS: dict[str, str] = {
    "description": "a line saying what the suite is for",
    "scenarios": "a list of scenario names or .toml paths",
    "profiles": "a list of sensor profiles (empty or absent: each scenario's own)",
    "attacks": "a list of [[attacks]] tables",
    "velocities": 'a list of velocity models: "consistent", "truthful"',
    "seeds": "a list of first seeds, one per block of `episodes` test episodes",
    "episodes": "a whole number of test episodes per seed block (>= 1)",
    "detectors": "a list of detector names",
    "params": "a table {detector: {key: value}} of detector parameters",
    "plugins": "a list of modules or .py paths registering detectors or attacks",
    "calibration_hours": "a positive number of hours of clean calibration driving",
    "target_far_per_hour": "a positive number of false alarms per hour",
    "threshold_rule": 'how thresholds are set: "far" or "gamma"',
    "horizon_s": "a positive number of seconds after onset (the MDR horizon)",
    "mdr_probability": "a probability in (0, 1] (the MDR's detection probability)",
}
#: Keys of one ``[[attacks]]`` table besides the attack's own options.
ATTACK_KEYS: dict[str, str] = {
    "attack": "a preset, family or .toml path",
    "name": "the label of this attack in curves, MDR and figure names",
    "rates": "a list of attack rates in the family's unit",
}
#: Attack options a suite may not set in an ``[[attacks]]`` table: the grid sets them.
GRID_OWNED = {
    "rate": "give rates = [...] instead",
    "velocity": "velocity is a grid dimension: set the suite's velocities = [...]",
}
#: Velocity models of the grid (spoofbench.attacks.VELOCITIES).
VELOCITIES: tuple[str, ...] = ("consistent", "truthful")


@dataclass(frozen=True)
class AttackSpec:
    """One ``[[attacks]]`` entry: what to build and at which rates."""

    name: str
    attack: str
    rates: tuple[float, ...]
    options: dict[str, Any]
    family: str
    rate_unit: str

    def build(self, rate: float, velocity: str) -> Any:
        """The attack at ``rate`` with ``velocity`` (a fresh object each call)."""
        from spoofbench.attacks import make_attack

        return make_attack(self.attack, **{**self.options, "rate": rate, "velocity": velocity})


@dataclass(frozen=True)
class CalibrationJob:
    """Fit and threshold one detector on the clean calibration drives of a scenario."""

    key: str
    scenario: Any
    profile: str
    detector: str
    params: dict[str, Any]
    #: For the bound: the attack configuration it is told (name, rate, velocity).
    attack: tuple[str, float, str] | None
    coordinates: dict[str, Any]


@dataclass(frozen=True)
class Cell:
    """One (scenario, profile, attack, rate, velocity, seed block, detector) result."""

    key: str
    rate: float
    detector: str
    calibration: str
    coordinates: dict[str, Any]


@dataclass(frozen=True)
class CellTask:
    """One detector's cells of one (scenario, profile, attack, velocity, seed block): every
    rate it has there (a bound: its one rate), judged in one call with one calibration."""

    index: int
    scenario: Any
    profile: str
    attack: AttackSpec
    velocity: str
    seed: int
    detector: str
    calibration: str
    cells: tuple[Cell, ...] = ()

    @property
    def group(self) -> tuple[Any, ...]:
        """The episodes it shares with other tasks: same scenario, profile, attack,
        velocity and seed block."""
        return (self.scenario.spec_hash, self.profile, self.attack.name, self.velocity, self.seed)


@dataclass(frozen=True)
class Suite:
    """A validated suite. ``table`` is the TOML as parsed (recorded in sweep.json)."""

    name: str
    path: str
    description: str
    scenarios: tuple[Any, ...]
    profiles: tuple[str, ...]
    attacks: tuple[AttackSpec, ...]
    velocities: tuple[str, ...]
    seeds: tuple[int, ...]
    episodes: int
    detectors: tuple[str, ...]
    params: dict[str, dict[str, Any]]
    plugins: tuple[str, ...]
    calibration_hours: float
    target_far_per_hour: float
    threshold_rule: str
    horizon_s: float
    mdr_probability: float
    table: dict[str, Any] = field(default_factory=dict)

    # -- what the grid holds ----------------------------------------------------------------
    def scenario_profiles(self) -> list[tuple[Any, str]]:
        """Every (scenario, profile) pair: each profile given, else the scenario's own."""
        return [(sc, p) for sc in self.scenarios for p in (self.profiles or (sc.profile,))]

    def test_seeds(self, block: int) -> list[int]:
        """The test seeds of the block starting at ``block``."""
        return list(range(block, block + self.episodes))

    def calibration_pairs(self, scenario: Any) -> list[tuple[int, int]]:
        """``(traffic, sensor)`` seeds of the clean calibration drives of ``scenario``,
        disjoint from every test seed of every block (run_config.calibration_seeds)."""
        from spoofbench.run_config import calibration_seeds

        low = min(self.seeds)
        high = max(self.seeds) + self.episodes
        return calibration_seeds(low, high - low, self.calibration_hours, scenario.duration_s)

    def settings(self) -> dict[str, Any]:
        """The settings that change a cell's numbers (part of every key)."""
        return {
            "episodes": self.episodes,
            "calibration_hours": self.calibration_hours,
            "target_far_per_hour": self.target_far_per_hour,
            "threshold_rule": self.threshold_rule,
            "calibration_seeds": [min(self.seeds), max(self.seeds) + self.episodes],
        }

    def detector_params(self, name: str, attack: Any, scenario: Any, profile: str) -> dict:
        """A detector's parameters: the suite's, and for a bound the attack and sensor
        model it is told (runner.context_params)."""
        from spoofbench.runner import context_params

        return {**context_params(name, attack, scenario, profile), **self.params.get(name, {})}

    def plan(self) -> Plan:
        """Expand the grid into calibration jobs and test tasks with their cells."""
        from spoofbench.detectors import DETECTORS

        settings = self.settings()
        jobs: dict[str, CalibrationJob] = {}
        tasks: list[CellTask] = []
        for scenario, profile in self.scenario_profiles():
            place = {"scenario": scenario.name, "profile": profile}
            shared = {}
            for det in self.detectors:
                if DETECTORS.get(det).is_bound:
                    continue
                params = self.detector_params(det, None, scenario, profile)
                job = _job(scenario, profile, det, params, None, place, settings)
                jobs.setdefault(job.key, job)
                shared[det] = job.key
            for spec in self.attacks:
                for velocity in self.velocities:
                    bound_keys = {}
                    for rate in spec.rates:
                        attack = spec.build(rate, velocity)
                        for det in self.detectors:
                            if not DETECTORS.get(det).is_bound:
                                continue
                            params = self.detector_params(det, attack, scenario, profile)
                            job = _job(
                                scenario,
                                profile,
                                det,
                                params,
                                (spec.name, rate, velocity),
                                place,
                                settings,
                            )
                            jobs.setdefault(job.key, job)
                            bound_keys[(rate, det)] = job.key
                    for seed in self.seeds:
                        groups: dict[str, list[Cell]] = {}
                        for rate in spec.rates:
                            attack = spec.build(rate, velocity)
                            for det in self.detectors:
                                calibration = bound_keys.get((rate, det)) or shared[det]
                                coords = {
                                    **place,
                                    "family": spec.name,
                                    "velocity": velocity,
                                    "seed": seed,
                                    "rate": rate,
                                    "detector": det,
                                }
                                ident = {
                                    "format": FORMAT,
                                    "coordinates": coords,
                                    "scenario_hash": scenario.spec_hash,
                                    "attack": _plain(attack.get_params()),
                                    "attack_family": attack.family,
                                    "calibration": calibration,
                                    "settings": settings,
                                }
                                cell = Cell(_hash(ident), rate, det, calibration, coords)
                                groups.setdefault(calibration, []).append(cell)
                        for calibration, cells in groups.items():
                            tasks.append(
                                CellTask(
                                    len(tasks),
                                    scenario,
                                    profile,
                                    spec,
                                    velocity,
                                    seed,
                                    cells[0].detector,
                                    calibration,
                                    tuple(cells),
                                )
                            )
        return Plan(self, list(jobs.values()), tasks)


@dataclass(frozen=True)
class Plan:
    """The expanded grid of a suite."""

    suite: Suite
    jobs: list[CalibrationJob]
    tasks: list[CellTask]

    @property
    def cells(self) -> list[Cell]:
        return [c for t in self.tasks for c in t.cells]

    def size(self) -> dict[str, Any]:
        """Cells, episodes and frames this grid builds and scores (docs/sweeps.md, 'Size')."""
        suite = self.suite
        test_eps = cal_eps = test_frames = cal_frames = scored = 0
        for scenario, _profile in suite.scenario_profiles():
            n_rows = round(scenario.duration_s * scenario.gnss_hz) + 1
            pairs = len(suite.calibration_pairs(scenario))
            blocks = len(suite.seeds) * suite.episodes
            attacked = blocks * sum(len(a.rates) for a in suite.attacks) * len(suite.velocities)
            test_eps += blocks + attacked  # the clean twins once, every attacked episode
            cal_eps += pairs
            test_frames += (blocks + attacked) * n_rows
            cal_frames += pairs * n_rows
        for job in self.jobs:
            sc = job.scenario
            scored += len(suite.calibration_pairs(sc)) * (round(sc.duration_s * sc.gnss_hz) + 1)
        for task in self.tasks:
            sc = task.scenario
            per_episode = round(sc.duration_s * sc.gnss_hz) + 1
            groups: dict[str, int] = {}
            for c in task.cells:
                groups[c.calibration] = groups.get(c.calibration, 0) + 1
            # each calibrated detector scores its attacked episodes and the clean twins once
            scored += sum(suite.episodes * per_episode * (n + 1) for n in groups.values())
        return {
            "cells": len(self.cells),
            "tasks": len(self.tasks),
            "calibrations": len(self.jobs),
            "test_episodes": test_eps,
            "calibration_episodes": cal_eps,
            "episode_frames": test_frames + cal_frames,
            "scored_frames": scored,
        }


def _job(
    scenario: Any,
    profile: str,
    detector: str,
    params: dict[str, Any],
    attack: tuple[str, float, str] | None,
    place: dict[str, Any],
    settings: dict[str, Any],
) -> CalibrationJob:
    coords = {**place, "detector": detector}
    if attack is not None:
        coords.update(family=attack[0], rate=attack[1], velocity=attack[2])
    ident = {
        "format": FORMAT,
        "scenario": scenario.name,
        "scenario_hash": scenario.spec_hash,
        "profile": profile,
        "detector": detector,
        "params": _plain(params),
        "calibration": {k: settings[k] for k in settings if k != "episodes"},
    }
    return CalibrationJob(_hash(ident), scenario, profile, detector, params, attack, coords)


def _hash(ident: Mapping[str, Any]) -> str:
    """20 hex digits of a SHA-256 of ``ident`` as canonical JSON: a file name."""
    return hashlib.sha256(atomic.dumps_json(ident).encode()).hexdigest()[:20]


def _plain(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


# -- loading ----------------------------------------------------------------------------------
def suite_names() -> list[str]:
    """Names of the packaged suites (``suites/*.toml``)."""
    return catalog.catalog_names("suites")


def load_suite(name_or_path: str | Path) -> Suite:
    """Load and validate a suite by catalog name (``smoke``) or ``.toml`` path."""
    name, table, path = catalog.resolve("suites", name_or_path)
    where = f"suite {name!r} ({path})"
    return suite_from_table(name, table, path, where)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _list(table: Mapping[str, Any], key: str, where: str, default: Any = ()) -> list[Any]:
    value = table.get(key, default)
    if not isinstance(value, list | tuple):
        raise ConfigError(f"{where}: {key} must be {SUITE_KEYS[key]}, got {value!r}")
    return list(value)


def _nonempty(values: Sequence[Any], key: str, where: str) -> None:
    if not values:
        raise ConfigError(
            f"{where}: the grid is empty: {key} = []; give at least one ({SUITE_KEYS[key]})"
        )
    twice = sorted({str(v) for v in values if list(values).count(v) > 1})
    if twice:
        raise ConfigError(f"{where}: {key} lists {', '.join(twice)} twice; give each once")


def _number(table: Mapping[str, Any], key: str, where: str, default: float, ok: Any) -> float:
    value = table.get(key, default)
    if not _is_number(value) or not ok(value):
        raise ConfigError(f"{where}: {key} must be {SUITE_KEYS[key]}, got {value!r}")
    return float(value)


def suite_from_table(name: str, table: dict[str, Any], path: Path, where: str) -> Suite:
    """A validated :class:`Suite` from a parsed TOML table (``where`` names it in errors);
    also how a recorded suite (``sweep.json``) is read back."""
    from spoofbench.run_config import THRESHOLD_RULES, load_plugins

    for key in table:
        if key not in SUITE_KEYS:
            raise ConfigError(f"{where}: unknown key {key!r}; known keys: {', '.join(SUITE_KEYS)}")
    description = table.get("description", "")
    if not isinstance(description, str):
        raise ConfigError(f"{where}: description must be a string, got {description!r}")
    plugins_given = _list(table, "plugins", where)
    try:
        plugins = load_plugins(tuple(plugins_given))
    except SpoofbenchError as exc:
        raise ConfigError(f"{where}: plugins: {exc}") from None

    scenarios = _scenarios(_list(table, "scenarios", where), where)
    profiles = _profiles(_list(table, "profiles", where), where)
    velocities = _list(table, "velocities", where, ["consistent", "truthful"])
    _nonempty(velocities, "velocities", where)
    for v in velocities:
        if v not in VELOCITIES:
            raise ConfigError(
                f"{where}: velocities: unknown velocity model {v!r}; give "
                f"{' or '.join(map(repr, VELOCITIES))}"
            )
    episodes = table.get("episodes", 20)
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ConfigError(f"{where}: episodes must be {SUITE_KEYS['episodes']}, got {episodes!r}")
    seeds = _seeds(_list(table, "seeds", where, [0]), episodes, where)
    detectors = _detectors(_list(table, "detectors", where), where)
    params = _params(table.get("params", {}), detectors, where)
    hours = _number(table, "calibration_hours", where, 2.0, lambda v: v > 0)
    far = _number(table, "target_far_per_hour", where, 1.0, lambda v: v > 0)
    rule = table.get("threshold_rule", "far")
    if rule not in THRESHOLD_RULES:
        raise ConfigError(
            f"{where}: threshold_rule must be {SUITE_KEYS['threshold_rule']}, got {rule!r}"
        )
    from spoofbench.curves import DEFAULT_HORIZON_S, MDR_PROBABILITY

    horizon = _number(table, "horizon_s", where, DEFAULT_HORIZON_S, lambda v: v > 0)
    p = _number(table, "mdr_probability", where, MDR_PROBABILITY, lambda v: 0 < v <= 1)
    attacks = _attacks(table.get("attacks"), scenarios, velocities, where)
    for sc in scenarios:
        _check_onsets(attacks, velocities, sc, where)
    suite = Suite(
        name=name,
        path=str(path),
        description=description,
        scenarios=tuple(scenarios),
        profiles=tuple(profiles),
        attacks=tuple(attacks),
        velocities=tuple(velocities),
        seeds=tuple(seeds),
        episodes=episodes,
        detectors=tuple(detectors),
        params=params,
        plugins=plugins,
        calibration_hours=hours,
        target_far_per_hour=far,
        threshold_rule=rule,
        horizon_s=horizon,
        mdr_probability=p,
        table=table,
    )
    return suite


def _scenarios(names: list[Any], where: str) -> list[Any]:
    from spoofbench.world import load_scenario

    _nonempty(names, "scenarios", where)
    out = []
    for text in names:
        if not isinstance(text, str):
            raise ConfigError(f"{where}: scenarios must be {SUITE_KEYS['scenarios']}, got {text!r}")
        try:
            out.append(load_scenario(text))
        except ConfigError as exc:
            raise ConfigError(f"{where}: scenarios: {exc}") from None
    return out


def _profiles(names: list[Any], where: str) -> list[str]:
    from spoofbench.sensors import get_profile

    if names:
        _nonempty(names, "profiles", where)
    for text in names:
        try:
            get_profile(text)
        except ConfigError as exc:
            raise ConfigError(f"{where}: profiles: {exc}") from None
    return list(names)


def _seeds(values: list[Any], episodes: int, where: str) -> list[int]:
    _nonempty(values, "seeds", where)
    for v in values:
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ConfigError(f"{where}: seeds: {v!r} is not a whole number >= 0")
    ordered = sorted(values)
    for a, b in zip(ordered, ordered[1:], strict=False):
        if b < a + episodes:
            raise ConfigError(
                f"{where}: seeds {a} and {b} overlap: each block holds {episodes} episodes "
                f"({a}..{a + episodes - 1}); give first seeds at least {episodes} apart"
            )
    return list(values)


def _detectors(names: list[Any], where: str) -> list[str]:
    from spoofbench.detectors import DETECTORS, builtin_detectors

    names = names or builtin_detectors()
    _nonempty(names, "detectors", where)
    for text in names:
        if not isinstance(text, str):
            raise ConfigError(f"{where}: detectors must be {SUITE_KEYS['detectors']}, got {text!r}")
        try:
            DETECTORS.get(text)
        except ConfigError as exc:
            raise ConfigError(f"{where}: detectors: {exc}") from None
    return list(names)


def _params(value: Any, detectors: list[str], where: str) -> dict[str, dict[str, Any]]:
    from spoofbench.run_config import check_params

    if not isinstance(value, Mapping):
        raise ConfigError(f"{where}: params must be {SUITE_KEYS['params']}, got {value!r}")
    try:
        return check_params(value, tuple(detectors))
    except ConfigError as exc:
        raise ConfigError(f"{where}: params: {exc}") from None


def _attacks(value: Any, scenarios: list[Any], velocities: list[str], where: str) -> list:
    from spoofbench.attacks import attack_class
    from spoofbench.run_config import RATE_LIMITS, check_attack_options

    if value is None:
        raise ConfigError(f"{where}: the grid is empty: no [[attacks]]; give at least one")
    if not isinstance(value, list) or not all(isinstance(a, dict) for a in value):
        raise ConfigError(f"{where}: attacks must be {SUITE_KEYS['attacks']}, got {value!r}")
    if not value:
        raise ConfigError(f"{where}: the grid is empty: attacks = []; give at least one")
    out: list[AttackSpec] = []
    for i, entry in enumerate(value):
        here = f"{where}: attacks[{i}]"
        text = entry.get("attack")
        if not isinstance(text, str) or not text:
            raise ConfigError(f'{here}: needs attack = "..." ({ATTACK_KEYS["attack"]})')
        here = f"{where}: attacks[{i}] ({text})"
        try:
            cls = attack_class(text)
        except ConfigError as exc:
            raise ConfigError(f"{here}: {exc}") from None
        label = entry.get("name", Path(text).stem)
        if not isinstance(label, str) or not label or "/" in label:
            raise ConfigError(f"{here}: name must be a label without '/', got {label!r}")
        rates = entry.get("rates")
        if not isinstance(rates, list):
            raise ConfigError(
                f"{here}: rates must be a list of numbers in {cls.rate_unit}, got {rates!r}"
            )
        if not rates:
            raise ConfigError(
                f"{here}: the grid is empty: rates = []; give at least one rate in {cls.rate_unit}"
            )
        for r in rates:
            if not _is_number(r):
                raise ConfigError(
                    f"{here}: rates: {r!r} is not a number; give rates in {cls.rate_unit}, "
                    "e.g. rates = [0.1, 0.2]"
                )
            if r <= 0:
                raise ConfigError(f"{here}: rates: {r!r} must be > 0 ({cls.rate_unit})")
            limit = RATE_LIMITS.get(cls.rate_unit)
            if limit is not None and r > limit:
                raise ConfigError(
                    f"{here}: rates: {r:g} is beyond the plausible {limit:g} {cls.rate_unit}; "
                    "give a smaller rate"
                )
        twice = sorted({float(r) for r in rates if rates.count(r) > 1})
        if twice:
            raise ConfigError(f"{here}: rates lists {', '.join(f'{r:g}' for r in twice)} twice")
        options = {k: v for k, v in entry.items() if k not in ATTACK_KEYS}
        for key, why in GRID_OWNED.items():
            if key in options:
                raise ConfigError(f"{here}: {key} is set by the grid; {why}")
        try:
            check_attack_options(text, options)
        except ConfigError as exc:
            raise ConfigError(f"{here}: {exc}") from None
        spec = AttackSpec(
            label, text, tuple(float(r) for r in rates), options, cls.family, cls.rate_unit
        )
        for velocity in velocities:
            try:
                spec.build(spec.rates[0], velocity)
            except ConfigError as exc:
                raise ConfigError(f"{here}: {exc}") from None
        out.append(spec)
    labels = [a.name for a in out]
    twice = sorted({n for n in labels if labels.count(n) > 1})
    if twice:
        raise ConfigError(
            f"{where}: attacks: the name {', '.join(map(repr, twice))} is used twice; give "
            'each [[attacks]] its own name = "..."'
        )
    return out


def _check_onsets(attacks: list[AttackSpec], velocities: list[str], scenario: Any, where: str):
    """Every attack's onset (range) lies before the end of ``scenario``'s drives."""
    for spec in attacks:
        try:
            spec.build(spec.rates[0], velocities[0]).reset(scenario.duration_s)
        except ConfigError as exc:
            raise ConfigError(
                f"{where}: attack {spec.name!r} on scenario {scenario.name!r}: {exc}"
            ) from None

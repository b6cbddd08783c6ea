"""The main job: score detectors on attacked synthetic episodes at a calibrated FAR.

One run is:

1. **episodes** — ``episodes`` test seeds of one scenario, each built twice (paired):
   attacked and clean, from the same cached traffic and the same sensor noise;
2. **calibration** — ``calibration_hours`` of clean driving, every episode its own drive,
   whose traffic and sensor seeds are never test seeds
   (:func:`~spoofbench.run_config.calibration_seeds`), so the held-out clean twins are
   never calibration data. Each detector is fitted
   (reference statistics such as Σ) and thresholded there by the run's threshold rule
   (``threshold_rule``: "far", the default, calibrates every detector to
   ``target_far_per_hour``; "gamma" leaves probabilities at γ = 0.5). Labels are never
   used;
3. **scoring** — every detector scores the same frames of each test episode: by default
   through its batch path (equal to streaming, which :func:`~spoofbench.check_detector`
   proves for every built-in), or with ``stream=True`` stacked as gymnasium wrappers on
   a :class:`~spoofbench.env.SpoofEnv` replaying the episode, one frame per step;
4. **metrics** — per step (AUCs time-matched against the clean twins), per attack event
   (with 95 % intervals and the share alarmed before harm), and false alarms per hour on
   the paired clean episodes (held out from calibration), written to a run folder.

The run folder is locked from the start, written whole into a temporary folder beside it
and renamed into place only when complete (:class:`~spoofbench.atomic.RunFolderWriter`;
docs/ARCHITECTURE.md, 'Run folders'): it holds either the previous result or the new one,
never a mix, and a failed run leaves nothing that looks like a result.

Steps 2–4 are the evaluation core (:mod:`spoofbench.evaluation`, docs/evaluation.md):
each detector is judged on its own copies of the frames, and one that fails is reported
by name and step without touching the others' numbers.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from spoofbench import atomic
from spoofbench.atomic import TABLE_ID_PREFIX, RunFolderWriter, scores_header_name
from spoofbench.detectors import DETECTORS, Detector, make_detector
from spoofbench.detectors.check import quick_check
from spoofbench.episode import Episode
from spoofbench.errors import ConfigError
from spoofbench.evaluation import (
    CalibrationSet,
    DetectorResult,
    Preflight,
    TestSet,
    judge_all,
    offset_norm,
    run_rule,
    score_stack,
)
from spoofbench.evaluation.compare import bound_beaten, span
from spoofbench.harm import OFF_ROAD_M
from spoofbench.provenance import plugin_versions, provenance
from spoofbench.recipes import EpisodeRecipe, as_attack, build_many, recipe
from spoofbench.run_config import (
    CALIBRATION_SEED_BASE,
    RUN_OWNED_PARAMS,
    RunConfig,
    calibration_seeds,
    check_plausible,
    estimate_cost,
    run_detectors,
    say_seconds,
)
from spoofbench.scoring import CONFIDENCE, resolves
from spoofbench.world import load_scenario

__all__ = [
    "CALIBRATION_SEED_BASE",
    "DetectorResult",
    "RunConfig",
    "RunResult",
    "run",
    "score_stack",
]


@dataclass
class RunResult:
    config: RunConfig
    folder: Path
    detectors: list[DetectorResult]
    calibration_hours: float
    timings: dict[str, float]
    #: Clean calibration episodes behind ``calibration_hours``.
    calibration_episodes: int = 0
    #: This execution's id, recorded in every file of its run folder.
    run_id: str = ""

    @property
    def calibration_resolved(self) -> bool:
        """Whether the calibration hours can resolve the target false-alarm rate
        (:func:`~spoofbench.scoring.resolves`); if not, every calibrated threshold was set
        from zero observed alarms."""
        return resolves(self.config.target_far_per_hour, self.calibration_hours)

    def calibration_summary(self) -> dict[str, Any]:
        """The calibration behind every threshold, for the table's note and the JSON."""
        target = self.config.target_far_per_hour
        return {
            "hours": self.calibration_hours,
            "episodes": self.calibration_episodes,
            "target_per_hour": target,
            "hours_needed": 1.0 / target,
            "resolved": self.calibration_resolved,
        }

    def bound_beaten(self) -> list[dict[str, str]]:
        """Detectors that beat a bound by more than the sampling error
        (:func:`spoofbench.evaluation.compare.bound_beaten`): any entry means the bound is
        wrong for this run."""
        return bound_beaten(self.detectors)

    def bound_note(self) -> str | None:
        """One line: what the bound says is possible at this attack and rate."""
        for b in self.detectors:
            if not b.is_bound:
                continue
            if b.error:
                return f"bound: {b.name} failed: {b.error}"
            ev, harm = b.events, b.harm
            said = (
                f"detects {span(ev, 'detection_rate')} of these attacks"
                + (
                    f", median delay {span(ev, 'median_delay_s')} s"
                    if math.isfinite(ev.get("median_delay_s", math.nan))
                    else ""
                )
                + (
                    f", {harm['before_off_road']:.2f} before {OFF_ROAD_M:g} m off the truth"
                    if math.isfinite(harm.get("before_off_road", math.nan) or math.nan)
                    else ""
                )
            )
            if b.bound_status == "bound":
                return (
                    f"bound: the generator's own model of every channel, told the attack but "
                    f"not its onset, {said}: no detector can do significantly better"
                )
            return f"{b.name} is only a reference here ({b.bound_status}); it {said}"
        return None

    def notes(self) -> list[str]:
        """The lines printed and written under the table (one place: add a note here)."""
        cal = self.calibration_summary()
        lines = [
            f"calibration: {cal['hours']:.2f} h of clean driving ({cal['episodes']} episodes, "
            f"traffic and sensor seeds disjoint from the test's), thresholds to "
            f"{cal['target_per_hour']:g} false alarm/h"
        ]
        if not cal["resolved"]:
            lines.append(
                f"warning: {cal['hours']:.2f} h cannot resolve {cal['target_per_hour']:g} "
                f"false alarm/h (needs >= {cal['hours_needed']:.3g} h): calibrated thresholds "
                "are set from zero observed alarms; give more --calibration-hours"
            )
        bases = {d.auc_basis for d in self.detectors if d.auc_basis}
        basis = (
            "; roc_auc time-matched against the clean twins" if bases == {"time-matched"} else ""
        )
        lines.append(
            f"[low,high]: {CONFIDENCE:.0%} intervals (Wilson for rates, bootstrap over episodes "
            f"for the median delay); before_off_road / before_lane_exit: share of attacked "
            f"episodes alarmed before the offset reaches {OFF_ROAD_M:g} m / the spoofed fix "
            f"leaves the lane{basis}"
        )
        bound = self.bound_note()
        if bound:
            lines.append(bound)
        for beaten in self.bound_beaten():
            lines.append(
                f"BOUND BEATEN: {beaten['detector']} beats {beaten['bound']} ({beaten['why']}): "
                "the bound's model misses something this detector uses; its numbers cannot "
                "be trusted as a bound (docs/scoring.md, 'The bound')"
            )
        return lines

    def table(self) -> pd.DataFrame:
        """One row per detector, ranked: within the false-alarm budget first (detection
        rate, then delay, then ROC-AUC), then those over it, then bounds, never ranked,
        then detectors that failed or were refused (their error in the last column)."""
        rows = [d.row() for d in self.detectors]
        beaten = {b["detector"] for b in self.bound_beaten()}
        for row, d in zip(rows, self.detectors, strict=True):
            if d.name in beaten:
                row["detector"] += " (BEATS THE BOUND)"
        frame = pd.DataFrame(rows)
        frame["_failed"] = [d.error is not None for d in self.detectors]
        frame["_bound"] = [d.is_bound for d in self.detectors]
        frame["_over"] = ~(frame["false_alarms_per_h"] <= self.over_budget_far)
        frame = frame.sort_values(
            ["_failed", "_bound", "_over", "detection_rate", "median_delay_s", "roc_auc"],
            ascending=[True, True, True, False, True, False],
            na_position="last",
            kind="stable",
        )
        return frame.drop(columns=["_failed", "_bound", "_over"]).reset_index(drop=True)

    @property
    def over_budget_far(self) -> float:
        """False alarms per hour above which a detector is ranked after the others: twice
        the calibration target (a calibrated threshold lands near the target on held-out
        clean driving; a fixed γ = 0.5 may land anywhere)."""
        return 2.0 * self.config.target_far_per_hour

    def to_json(self) -> dict[str, Any]:
        """``metrics.json`` (one place: add a field here)."""
        return {
            "run_id": self.run_id,
            "config": asdict(self.config),
            "folder": str(self.folder),
            "calibration_hours": self.calibration_hours,
            "calibration": self.calibration_summary(),
            "detectors": [d.to_dict() for d in self.detectors],
            "bound_beaten": self.bound_beaten(),
            "timings_s": self.timings,
        }


def resolve_detectors(names: Iterable[str]) -> list[str]:
    """The detectors to score, each once (default: the built-ins); unknown names fail here,
    listing the known ones."""
    names = list(dict.fromkeys(run_detectors(tuple(names))))
    for name in names:
        DETECTORS.get(name)
    return names


def check_writable(folder: Path) -> None:
    """Fail early, before any work, if an output folder cannot be written (creates it; a
    run's own folder is checked and locked by :class:`~spoofbench.atomic.RunFolderWriter`
    instead)."""
    probe = folder / ".spoofbench-write-test"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise ConfigError(
            f"--out {folder}: cannot write there ({exc.strerror}); choose a writable folder"
        ) from None


def run(
    config: RunConfig,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
    *,
    preflight: Preflight | None | str = "quick",
) -> RunResult:
    """Execute one run and write its folder; see the module docstring for the steps.

    ``preflight(detector)`` runs on each detector before it is fitted; a message refuses
    the detector, which is then reported with that error and not ranked. The default,
    ``"quick"``, is :func:`quick_check_uncertified` at the scenario's
    sensor rate (truth-blind, reset, batch = streaming on short episodes); ``None`` skips it.

    Every option is checked before any work (an implausible rate or cost is refused unless
    ``config.force``), then the run folder is locked. Ctrl-C raises
    :class:`~spoofbench.atomic.RunInterrupted`, which says whether the new folder was
    already complete.
    """
    say = log or (lambda _msg: None)
    scenario = load_scenario(config.env)
    attack = as_attack(config.attack, **config.attack_options)
    rule = run_rule(config.threshold_rule, config.target_far_per_hour)
    names = resolve_detectors(config.detectors)
    cost = estimate_cost(config, scenario.n_rows, scenario.duration_s, len(names))
    check_plausible(
        config,
        rate=getattr(attack, "rate", None),
        rate_unit=getattr(attack, "rate_unit", ""),
        cost=cost,
    )
    folder = Path(config.out) if config.out else Path("results") / "runs" / config.run_name
    with RunFolderWriter(folder) as writer:  # checked and locked; Ctrl-C: RunInterrupted
        timings: dict[str, float] = {}
        clock = time.perf_counter()
        _preload()
        if preflight == "quick":
            preflight = functools.partial(quick_check_uncertified, rate_hz=float(scenario.gnss_hz))
        seeds = list(range(config.seed, config.seed + config.episodes))

        test = [recipe(scenario, s, profile=config.profile, attack=attack) for s in seeds]
        clean = [recipe(scenario, s, profile=config.profile) for s in seeds]
        calib = [
            recipe(scenario, traffic, sensor_seed=sensor, profile=config.profile)
            for traffic, sensor in calibration_seeds(
                config.seed, config.episodes, config.calibration_hours, scenario.duration_s
            )
        ]
        say(
            f"building {len(test)} attacked + {len(clean)} clean test episodes and "
            f"{len(calib)} clean calibration episodes ({scenario.name}; {cost.frames:.3g} frames, "
            f"at most about {say_seconds(cost.seconds)} with a cold cache)"
        )
        built = build_many(
            [*test, *clean, *calib],
            cache_dir=config.cache_dir,
            workers=config.workers,
            progress=progress,
        )
        test_eps, clean_eps = built[: len(test)], built[len(test) : 2 * len(test)]
        calibration = CalibrationSet(fit=built[2 * len(test) :])
        timings["episodes"] = time.perf_counter() - clock

        clock = time.perf_counter()
        detectors = [
            make_detector(
                n,
                **{
                    **_context_params(n, attack, scenario, config.profile),
                    **config.params.get(n, {}),
                },
            )
            for n in names
        ]
        # Batch: each detector is judged on its own, in parallel processes. Streaming stacks
        # every fitted detector on one env, so they are fitted here, one after another.
        results = judge_all(
            detectors,
            calibration,
            TestSet(test_eps, clean=clean_eps),
            rule,
            workers=1 if config.stream else config.workers,
            stream=config.stream,
            preflight=preflight,
            progress=progress,
            timeout_s=config.detector_timeout_s,
        )
        timings["detectors"] = time.perf_counter() - clock  # fit, threshold, score, measure

        result = RunResult(
            config, folder, results, calibration.hours(), timings, len(calib), writer.run_id
        )
        plugins = plugin_versions([type(d) for d in detectors] + ([type(attack)] if attack else []))
        described = attack.describe() if attack is not None else None
        say(f"writing the run folder {folder}")
        with writer.publish() as tmp:
            _write_folder(result, tmp, test, calib, test_eps, clean_eps, plugins, described)
        return result


def quick_check_uncertified(det: Detector, *, rate_hz: float) -> str | None:
    """:func:`~spoofbench.detectors.check.quick_check`, except for a built-in detector
    with its default parameters: the test suite certifies exactly that object with the
    full conformance check (``tests/test_check.py``), so checking it again would only cost
    the run time. A plugin, or a built-in given other parameters (``--param``, a bound's
    attack shape), is checked."""
    cls = type(det)
    if cls.__module__.startswith("spoofbench.") and _scoring_params(det) == _scoring_params(cls()):
        return None
    return quick_check(det, rate_hz=rate_hz)


def _scoring_params(det: Detector) -> dict[str, Any]:
    """The parameters that can change a detector's scores (not its ``key`` or ``strict``)."""
    return {k: v for k, v in det.get_params().items() if k not in RUN_OWNED_PARAMS}


def _preload() -> None:
    """Import here, once, the libraries that every forked worker of a run needs and that
    the package loads lazily (the sensors' filterpy, scikit-learn's metrics): the workers
    then inherit them instead of each importing its own (about a second apiece)."""
    import filterpy.kalman  # noqa: F401
    import sklearn.metrics  # noqa: F401


def _context_params(name: str, attack: Any, scenario: Any, profile: str | None) -> dict[str, Any]:
    """Bounds are told the true attack and sensor models; competitors are told nothing."""
    cls = DETECTORS.get(name)
    if not cls.is_bound:
        return {}
    params = {}
    if attack is not None and hasattr(cls, "params_for_attack"):
        params.update(cls.params_for_attack(attack))
    if hasattr(cls, "params_for_context"):
        params.update(cls.params_for_context(scenario, profile))
    return params


def _write_folder(
    result: RunResult,
    folder: Path,
    recipes: Sequence[EpisodeRecipe],
    calibration: Sequence[EpisodeRecipe],
    test_eps: Sequence[Episode],
    clean_eps: Sequence[Episode],
    plugins: dict[str, str],
    attack: dict[str, Any] | None,
) -> None:
    """config.json (``attack`` is the attack's own description: options, onset range),
    metrics.json, table.txt and scores.csv.gz, into ``folder`` (the temporary one), each
    recording the run id."""
    config = {
        "run_id": result.run_id,
        "options": asdict(result.config),
        "scenario": {"name": recipes[0].scenario.name, "spec_hash": recipes[0].scenario.spec_hash},
        "seeds": {
            "traffic": [r.seed for r in recipes],
            "sensor": [r.sensor_seed for r in recipes],
            "calibration_traffic": [r.seed for r in calibration],
            "calibration_sensor": [r.sensor_seed for r in calibration],
        },
        "attack": attack,
        "detectors": {
            d.name: {
                "params": d.params,
                "threshold": d.threshold,
                "threshold_rule": d.threshold_rule,
                "calibration": d.calibration,
                "error": d.error,
            }
            for d in result.detectors
        },
        "plugins": plugins,
        "provenance": provenance(),
    }
    atomic.write_json(folder / "config.json", config)
    n = len(test_eps)
    frames = []
    for kind, eps, first in (("attacked", test_eps, 0), ("clean", clean_eps, n)):
        for i, (rec, ep) in enumerate(zip(recipes, eps, strict=True)):
            table = pd.DataFrame(
                {
                    "kind": kind,
                    "seed": rec.seed,
                    "t": ep.frame["t"],
                    "label": ep.labels,
                    "offset_m": offset_norm(ep),
                }
            )
            for det in result.detectors:
                table[det.name] = det.scores[first + i]
            frames.append(table)
    scores_table = pd.concat(frames, ignore_index=True)
    atomic.write_csv_gz(
        folder / "scores.csv.gz", scores_table, header_name=scores_header_name(result.run_id)
    )
    atomic.write_json(folder / "metrics.json", result.to_json())
    atomic.write_text(
        folder / "table.txt", f"{format_report(result)}\n{TABLE_ID_PREFIX}{result.run_id}\n"
    )


#: How the table shows each numeric column; a column with ``COL_low``/``COL_high`` beside
#: it in :meth:`DetectorResult.row` is shown as ``value [low,high]``.
TABLE_FORMATS: dict[str, str] = {
    "detection_rate": "{:.2f}",
    "median_delay_s": "{:.1f}",
    "median_offset_m": "{:.2f}",
    "before_off_road": "{:.2f}",
    "before_lane_exit": "{:.2f}",
    "false_alarms_per_h": "{:.2f}",
    "f1": "{:.3f}",
    "roc_auc": "{:.3f}",
}


def _cell(value: Any, fmt: str) -> str:
    return (
        "-"
        if value is None or (isinstance(value, float) and math.isnan(value))
        else fmt.format(value)
    )


def format_table(table: pd.DataFrame) -> str:
    """A fixed-width table a person can read (NaN shown as '-', intervals compact)."""
    shown = table.copy()
    if not shown["error"].astype(bool).any():
        shown = shown.drop(columns="error")
    for col, fmt in TABLE_FORMATS.items():
        cells = [_cell(v, fmt) for v in shown[col]]
        low, high = f"{col}_low", f"{col}_high"
        if low in shown and high in shown:
            cells = [
                c if c == "-" or math.isnan(lo) else f"{c} [{_cell(lo, fmt)},{_cell(hi, fmt)}]"
                for c, lo, hi in zip(cells, shown[low], shown[high], strict=True)
            ]
            shown = shown.drop(columns=[low, high])
        shown[col] = cells
    return shown.to_string(index=False)


def format_report(result: RunResult) -> str:
    """The table and the notes under it: what ``spoofbench run`` prints and ``table.txt``
    holds."""
    return "\n".join([format_table(result.table()), *result.notes()])

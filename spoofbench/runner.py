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
import hashlib
import io
import json
import math
import os
import re
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from spoofbench import atomic
from spoofbench.atomic import TABLE_ID_PREFIX, RunFolderWriter, scores_header_name
from spoofbench.curves import DEFAULT_HORIZON_S, MDR_PROBABILITY, curve_rows
from spoofbench.curves import minimum_detectable_rate as mdr_of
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
    judge_grid,
    offset_norm,
    run_rule,
    score_stack,
)
from spoofbench.evaluation.compare import bound_beaten, span
from spoofbench.harm import OFF_ROAD_M
from spoofbench.parallel import fork_map
from spoofbench.provenance import code_fingerprint, plugin_versions, provenance
from spoofbench.recipes import EpisodeRecipe, as_attack, build_many, recipe
from spoofbench.run_config import (
    CALIBRATION_SEED_BASE,
    RUN_OWNED_PARAMS,
    RunConfig,
    attack_options_at,
    calibration_seeds,
    check_plausible,
    estimate_cost,
    run_detectors,
    say_seconds,
)
from spoofbench.scoring import CONFIDENCE, resolves
from spoofbench.world import load_scenario, trajectory_cache_dir

__all__ = [
    "CALIBRATION_SEED_BASE",
    "CurveResult",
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
    #: A closed-loop run's drives: clean ones that left their lane with no attack, of all.
    clean_departures: tuple[int, int] | None = None
    #: ``--mitigate``'s table (:func:`spoofbench.mitigation.mitigation_table`).
    mitigation: pd.DataFrame | None = None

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
        return self.calibration_notes() + self.rate_notes() + self.closed_loop_notes()

    def closed_loop_notes(self) -> list[str]:
        """A closed-loop run's: how often the car left its lane with no attack at all."""
        if self.clean_departures is None:
            return []
        gone, total = self.clean_departures
        line = (
            f"closed loop ({self.profile}): {gone} of {total} clean drives (calibration and "
            f"twins) left their lane ({OFF_ROAD_M:g} m) with no attack"
        )
        if gone:
            line += "; part of the harm below is the sensors', not the attack's"
        return [line]

    @property
    def profile(self) -> str:
        """The sensor profile the run's episodes were made with."""
        return self.config.profile or load_scenario(self.config.env).profile

    def calibration_notes(self) -> list[str]:
        """The notes that hold for every rate of a run: the calibration and what the
        columns mean."""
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
        harm = (
            f"the car deviates {OFF_ROAD_M:g} m from its lane's centre / its centre leaves the "
            "lane (closed loop: the real car's harm)"
            if self.config.closed_loop
            else f"the offset reaches {OFF_ROAD_M:g} m / the spoofed fix leaves the lane"
        )
        lines.append(
            f"[low,high]: {CONFIDENCE:.0%} intervals (Wilson for rates, bootstrap over episodes "
            f"for the median delay); before_off_road / before_lane_exit: share of attacked "
            f"episodes alarmed before {harm}{basis}"
        )
        return lines

    def rate_notes(self) -> list[str]:
        """The notes of this attack rate: what the bound detects, and who beats it."""
        lines = []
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
            "config": self.config.recorded(),
            "folder": str(self.folder),
            "calibration_hours": self.calibration_hours,
            "calibration": self.calibration_summary(),
            "detectors": [d.to_dict() for d in self.detectors],
            "bound_beaten": self.bound_beaten(),
            "timings_s": self.timings,
            **(
                {}
                if self.clean_departures is None
                else {"closed_loop": {"clean_departures": list(self.clean_departures)}}
            ),
            **(
                {}
                if self.mitigation is None
                else {"mitigation": self.mitigation.to_dict(orient="records")}
            ),
        }


#: The figures a curve run writes into its folder, each with its CSV beside it
#: (:func:`spoofbench.figures.plot_curve`): what → PNG name (atomic.CURVE_FILES).
CURVE_FIGURES: dict[str, str] = {
    "delay": "curve.png",
    "detection": "curve-detection.png",
    "offset": "curve-offset.png",
}


@dataclass
class CurveResult:
    """A run at several attack rates (``--rate 0.05,0.1,0.2``): one :class:`RunResult`
    per rate, ascending, all on the same paired episodes (the same seeds, the same clean
    twins) and the same calibration; every detector but a bound has the same threshold at
    every rate (fitted and thresholded once), a bound is told each rate and calibrated
    for it (docs/scoring.md, 'Curves')."""

    config: RunConfig
    folder: Path
    rates: list[float]
    runs: list[RunResult]
    calibration_hours: float
    timings: dict[str, float]
    calibration_episodes: int = 0
    run_id: str = ""
    #: The attack's rate unit (m/s, m/s², m), for the tables' headings and the figures.
    rate_unit: str = ""
    #: Seconds after onset a detection must come within to count for the MDR.
    horizon_s: float = DEFAULT_HORIZON_S
    _curve: pd.DataFrame | None = field(default=None, init=False, repr=False, compare=False)

    def curve(self) -> pd.DataFrame:
        """:func:`~spoofbench.curves.curve_rows` of every rate (computed once)."""
        if self._curve is None:
            by_rate = {r: run.detectors for r, run in zip(self.rates, self.runs, strict=True)}
            self._curve = curve_rows(by_rate, horizon_s=self.horizon_s)
        return self._curve

    def mdr(self) -> dict[str, float | None]:
        """Each detector's minimum detectable rate on this curve (bounds included)."""
        return mdr_of(self.curve(), p=MDR_PROBABILITY)

    def bound_beaten(self) -> list[dict[str, Any]]:
        """:meth:`RunResult.bound_beaten` of every rate, each entry with its ``rate``."""
        return [
            {"rate": rate, **beaten}
            for rate, run in zip(self.rates, self.runs, strict=True)
            for beaten in run.bound_beaten()
        ]

    @property
    def over_budget_far(self) -> float:
        return self.runs[0].over_budget_far

    def heading(self, rate: float) -> str:
        """The line above one rate's table."""
        return f"== rate {rate:g} {self.rate_unit} ==".replace("  ", " ")

    def notes(self) -> list[str]:
        """The lines under the last table: calibration and columns (as at one rate), then
        the curve and each detector's MDR."""
        unit = f" {self.rate_unit}" if self.rate_unit else ""
        mdr = self.mdr()
        bounds = {d.name for d in self.runs[0].detectors if d.is_bound}
        said = ", ".join(
            f"{name} "
            + ("-" if rate is None else f"{rate:g}{unit}")
            + (" (bound, not ranked)" if name in bounds else "")
            for name, rate in mdr.items()
        )
        files = ", ".join(CURVE_FIGURES.values())
        return [
            *self.runs[0].calibration_notes(),
            *self.runs[0].closed_loop_notes(),
            f"curves: median delay, share detected within {self.horizon_s:g} s and offset at "
            f"detection against rate in {files} (the CSV beside each); every rate on the "
            "same episodes, clean twins and thresholds",
            f"minimum detectable rate (detected within {self.horizon_s:g} s of onset with "
            f"probability >= {MDR_PROBABILITY:g} at it and at every larger rate; - none): "
            f"{said}",
        ]

    def to_json(self) -> dict[str, Any]:
        """``metrics.json`` of a curve run: the one-rate fields, per rate under ``rates``."""
        first = self.runs[0]
        return {
            "run_id": self.run_id,
            "config": self.config.recorded(),
            "folder": str(self.folder),
            "calibration_hours": self.calibration_hours,
            "calibration": first.calibration_summary(),
            "rates": [
                {
                    "rate": rate,
                    "detectors": [d.to_dict() for d in run.detectors],
                    "bound_beaten": run.bound_beaten(),
                }
                for rate, run in zip(self.rates, self.runs, strict=True)
            ],
            "curve": {
                "horizon_s": self.horizon_s,
                "p": MDR_PROBABILITY,
                "rate_unit": self.rate_unit,
                "mdr": self.mdr(),
                "figures": dict(CURVE_FIGURES),
            },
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
) -> RunResult | CurveResult:
    """Execute one run and write its folder; see the module docstring for the steps. A
    run with several ``config.rates`` is a curve run (:class:`CurveResult`): every rate on
    the same episodes and thresholds, one table per rate and the curve figures.

    ``preflight(detector)`` runs on each detector before it is fitted; a message refuses
    the detector, which is then reported with that error and not ranked. The default,
    ``"quick"``, is :func:`quick_check_uncertified` at the scenario's
    sensor rate (truth-blind, reset, batch = streaming on short episodes); ``None`` skips it.

    Every option is checked before any work (an implausible rate or cost is refused unless
    ``config.force``; every rate of a curve run is checked), then the run folder is locked.
    Ctrl-C raises :class:`~spoofbench.atomic.RunInterrupted`, which says whether the new
    folder was already complete.
    """
    say = log or (lambda _msg: None)
    scenario = load_scenario(config.env)
    if config.closed_loop:  # the closed loop's modules load only for a closed-loop run
        from spoofbench.closed_loop.many import check_lane_keeping, drive_many
        from spoofbench.mitigation import mitigation_table

        if not config.force:
            check_lane_keeping(config.profile or scenario.profile, scenario.name)
    rates: list[float | None] = list(config.rates) or [None]
    attacks = [as_attack(config.attack, **attack_options_at(config, r)) for r in rates]
    rule = run_rule(config.threshold_rule, config.target_far_per_hour)
    names = resolve_detectors(config.detectors)
    cost = estimate_cost(config, scenario.n_rows, scenario.duration_s, len(names))
    for attack in attacks:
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
        if preflight == "quick":
            preflight = functools.partial(
                quick_check_uncertified,
                rate_hz=float(scenario.gnss_hz),
                cache_dir=config.cache_dir,
            )
        seeds = list(range(config.seed, config.seed + config.episodes))

        # One attacked episode per seed and rate, one clean twin per seed: every rate's
        # episodes share the traffic, the sensor noise, the onset and the twins.
        tests = [
            [recipe(scenario, s, profile=config.profile, attack=a) for s in seeds] for a in attacks
        ]
        clean = [recipe(scenario, s, profile=config.profile) for s in seeds]
        calib = [
            recipe(scenario, traffic, sensor_seed=sensor, profile=config.profile)
            for traffic, sensor in calibration_seeds(
                config.seed, config.episodes, config.calibration_hours, scenario.duration_s
            )
        ]
        attacked = f"{len(tests)} × {len(seeds)}" if len(tests) > 1 else f"{len(seeds)}"
        say(
            f"building {attacked} attacked + {len(clean)} clean test episodes and "
            f"{len(calib)} clean calibration episodes ({scenario.name}; {cost.frames:.3g} frames, "
            f"at most about {say_seconds(cost.seconds)} with a cold cache)"
        )
        every = [*(r for per_rate in tests for r in per_rate), *clean, *calib]
        drives: list[Any] = []  # a closed-loop run's drives (closed_loop.ClosedLoopRun)
        if config.closed_loop:  # every drive reacts to its own attack: none is cached
            drives = drive_many(every, workers=config.workers, progress=progress)
            built = [d.episode for d in drives]
        else:
            built = build_many(
                every, cache_dir=config.cache_dir, workers=config.workers, progress=progress
            )
        n, k = len(seeds), len(tests)
        test_eps = [built[i * n : (i + 1) * n] for i in range(k)]
        clean_eps = built[k * n : (k + 1) * n]
        calibration = CalibrationSet(fit=built[(k + 1) * n :])
        timings["episodes"] = time.perf_counter() - clock

        clock = time.perf_counter()
        detectors = [_make(name, attacks[0], scenario, config) for name in names]
        test_sets = [TestSet(eps, clean=clean_eps) for eps in test_eps]
        judge_options: dict[str, Any] = {
            # Batch: each detector is judged on its own, in parallel processes. Streaming
            # stacks every fitted detector on one env, so they are fitted here, in turn.
            "workers": 1 if config.stream else config.workers,
            "stream": config.stream,
            "preflight": preflight,
            "progress": progress,
            "timeout_s": config.detector_timeout_s,
        }
        if k == 1:
            per_rate = [judge_all(detectors, calibration, test_sets[0], rule, **judge_options)]
        else:
            # A bound is told the attack: one instance per rate (the first is built above).
            bounds = {
                i: [det, *(_make(names[i], a, scenario, config) for a in attacks[1:])]
                for i, det in enumerate(detectors)
                if det.is_bound
            }
            per_rate = _judge_rates(detectors, bounds, calibration, test_sets, rule, judge_options)
        timings["detectors"] = time.perf_counter() - clock  # fit, threshold, score, measure

        mitigation = None
        if config.mitigate:
            clock = time.perf_counter()
            say(f"driving the {n} attacked episodes again, mitigating on each alarm")
            mitigators = _mitigators(per_rate[0], attacks[0], scenario, config, calibration)
            mitigation = mitigation_table(
                mitigators, tests[0], drives[:n], workers=config.workers, progress=progress
            )
            timings["mitigation"] = time.perf_counter() - clock
        clean_departures = (
            (
                sum(not math.isnan(d.harm.lane_departure_s) for d in drives[k * n :]),
                len(drives) - k * n,
            )
            if config.closed_loop
            else None
        )
        runs = [
            RunResult(
                config,
                folder,
                results,
                calibration.hours(),
                timings,
                len(calib),
                writer.run_id,
                clean_departures=clean_departures,
                mitigation=mitigation,
            )
            for results in per_rate
        ]
        plugins = plugin_versions(
            [type(d) for d in detectors] + ([type(attacks[0])] if attacks[0] else [])
        )
        described = [a.describe() if a is not None else None for a in attacks]
        say(f"writing the run folder {folder}")
        if k == 1:
            with writer.publish() as tmp:
                _write_folder(
                    runs[0], tmp, tests[0], calib, test_eps[0], clean_eps, plugins, described[0]
                )
            return runs[0]
        result = CurveResult(
            config,
            folder,
            [float(r) for r in config.rates],
            runs,
            calibration.hours(),
            timings,
            len(calib),
            writer.run_id,
            rate_unit=str(getattr(attacks[0], "rate_unit", "")),
        )
        with writer.publish() as tmp:
            _write_curve_folder(result, tmp, tests, calib, test_eps, clean_eps, plugins, described)
        return result


def _mitigators(
    results: Sequence[DetectorResult],
    attack: Any,
    scenario: Any,
    config: RunConfig,
    calibration: CalibrationSet,
) -> dict[str, Any]:
    """The detectors ``--mitigate`` names, and the run's bounds, each refitted on the
    calibration data (fitting is deterministic: the judged detector's state) at the
    threshold the run set for it; one that failed is left out (its row says why)."""
    from spoofbench.mitigation import Mitigator

    judged = {r.name: r for r in results}
    wanted = [
        *config.mitigate,
        *(r.name for r in results if r.is_bound and r.name not in config.mitigate),
    ]
    out = {}
    fit_on = [ep.observations() for ep in calibration.fit]
    for name in wanted:
        result = judged[name]
        if result.error is not None or not math.isfinite(result.threshold):
            continue
        det = _make(name, attack, scenario, config)
        det.fit(fit_on)
        out[name] = Mitigator(det, float(result.threshold), bool(result.is_bound))
    return out


def _make(name: str, attack: Any, scenario: Any, config: RunConfig) -> Detector:
    """Detector ``name`` as the run scores it: its context (a bound is told ``attack``),
    then the user's ``--param`` values."""
    params = context_params(name, attack, scenario, config.profile)
    return make_detector(name, **{**params, **config.params.get(name, {})})


def _judge_rates(
    detectors: Sequence[Detector],
    bounds: dict[int, list[Detector]],
    calibration: CalibrationSet,
    tests: Sequence[TestSet],
    rule: Any,
    options: dict[str, Any],
) -> list[list[DetectorResult]]:
    """The results of a curve run, ``[rate][detector]`` in the order of ``detectors``.

    Every detector but a bound is fitted and thresholded once and judged at every rate
    (:func:`~spoofbench.evaluation.judge_grid`: the shared clean twins scored once). A
    bound is told the attack, so it has one instance per rate (``bounds[i]``, in place of
    ``detectors[i]``), each calibrated and judged at its rate alone (:func:`judge_all`),
    the rates spread over the run's worker processes.
    """
    shared = [i for i in range(len(detectors)) if i not in bounds]
    grid = (
        judge_grid([detectors[i] for i in shared], calibration, tests, rule, **options)
        if shared
        else [[] for _ in tests]
    )
    judged: list[list[DetectorResult]] = [[] for _ in tests]
    if bounds:
        alone = {**options, "workers": 1, "progress": False}

        def at_rate(_: None, k: int) -> list[DetectorResult]:
            at_k = [per_rate[k] for per_rate in bounds.values()]
            return judge_all(at_k, calibration, tests[k], rule, **alone)

        judged = fork_map(
            at_rate,
            None,
            len(tests),
            workers=options["workers"],
            desc="the bound at each rate",
            unit="rate",
            progress=options["progress"],
            on_failure=lambda k, why: [_crashed(b[k], tests[k], why) for b in bounds.values()],
        )
    out = []
    for k in range(len(tests)):
        by_index = dict(zip(shared, grid[k], strict=True))
        by_index.update(zip(bounds, judged[k], strict=True))
        out.append([by_index[i] for i in range(len(detectors))])
    return out


def _crashed(det: Detector, test: TestSet, reason: str) -> DetectorResult:
    """The row of a bound whose worker process died (the core isolates every other
    failure, time limits included, inside that process)."""
    return DetectorResult(
        name=det.info_key,
        description=getattr(type(det), "description", ""),
        score_kind=det.score_kind,
        is_bound=True,
        bound_status=str(getattr(det, "status", "bound")),
        error=f"detector {det.info_key!r} crashed: {reason}",
        scores=[np.full(len(ep), np.nan) for ep in test.all_episodes],
    )


def quick_check_uncertified(
    det: Detector, *, rate_hz: float, cache_dir: str | Path | None = None
) -> str | None:
    """:func:`~spoofbench.detectors.check.quick_check`, except for a built-in detector
    with its default parameters: the test suite certifies exactly that object with the
    full conformance check (``tests/test_check.py``), so checking it again would only cost
    the run time. A plugin, or a built-in given other parameters (``--param``, a bound's
    attack shape), is checked; a built-in's verdict is cached (:func:`_cached_check`)."""
    cls = type(det)
    if not cls.__module__.startswith("spoofbench."):
        return quick_check(det, rate_hz=rate_hz)
    if _scoring_params(det) == _scoring_params(cls()):
        return None
    return _cached_check(det, rate_hz, cache_dir)


def _cached_check(det: Detector, rate_hz: float, cache_dir: str | Path | None) -> str | None:
    """A built-in's quick-check verdict, kept under the cache folder's ``checks/`` keyed
    by spoofbench's code fingerprint, the class, its parameters and the rate: the same
    code and parameters check the same way, so a second run need not spend the second
    again (any code edit re-checks; a plugin's code is not fingerprinted: never cached)."""
    cls = type(det)
    key = atomic.dumps_json(
        [code_fingerprint(), cls.__module__, cls.__qualname__, _jsonable(det.get_params()), rate_hz]
    )
    path = (
        trajectory_cache_dir(cache_dir).parent
        / "checks"
        / f"{hashlib.sha256(key.encode()).hexdigest()[:24]}.json"
    )
    try:
        return json.loads(path.read_text())["verdict"]
    except (OSError, ValueError, KeyError, TypeError):
        pass
    verdict = quick_check(det, rate_hz=rate_hz)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic.write_text(path, atomic.dumps_json({"key": key, "verdict": verdict}))
    except OSError:  # a read-only cache only costs the check next time
        pass
    return verdict


def _jsonable(value: Any) -> Any:
    """Parameters as JSON values (others by their repr) for a cache key."""
    if value is None or isinstance(value, bool | int | float | str):
        return value
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in sorted(value.items(), key=lambda kv: str(kv[0]))}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return repr(value)


def _scoring_params(det: Detector) -> dict[str, Any]:
    """The parameters that can change a detector's scores (not its ``key`` or ``strict``)."""
    return {k: v for k, v in det.get_params().items() if k not in RUN_OWNED_PARAMS}


def context_params(name: str, attack: Any, scenario: Any, profile: str | None) -> dict[str, Any]:
    """The parameters detector ``name`` is told about this run: a bound the true attack
    and sensor models; competitors nothing. One helper for every caller (the runner, the
    sweep, the adaptive track)."""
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
    config = _config_json(result.run_id, result.config, recipes, calibration, plugins)
    config["attack"] = attack
    config["detectors"] = {d.name: _detector_json(d) for d in result.detectors}
    config["plugins"], config["provenance"] = plugins, provenance()
    atomic.write_json(folder / "config.json", config)
    scores_table = _scores_table(result.detectors, recipes, test_eps, clean_eps)
    write_scores(folder / "scores.csv.gz", scores_table, result.run_id)
    atomic.write_json(folder / "metrics.json", result.to_json())
    atomic.write_text(
        folder / "table.txt", f"{format_report(result)}\n{TABLE_ID_PREFIX}{result.run_id}\n"
    )


def _write_curve_folder(
    result: CurveResult,
    folder: Path,
    recipes: Sequence[Sequence[EpisodeRecipe]],
    calibration: Sequence[EpisodeRecipe],
    test_eps: Sequence[Sequence[Episode]],
    clean_eps: Sequence[Episode],
    plugins: dict[str, str],
    attacks: Sequence[dict[str, Any] | None],
) -> None:
    """A curve run's folder: the one-rate files (config.json's ``attack`` one description
    per rate, a bound's ``detectors`` entry per rate; scores.csv.gz a ``rate`` column
    first, each rate's attacked rows then its clean ones), and the curve figures, each
    with its CSV (:data:`CURVE_FIGURES`)."""
    from spoofbench.figures import plot_curve

    config = _config_json(result.run_id, result.config, recipes[0], calibration, plugins)
    config["attack"] = list(attacks)
    detectors: dict[str, Any] = {}
    for i, det in enumerate(result.runs[0].detectors):
        if det.is_bound:
            detectors[det.name] = {
                "by_rate": [
                    {"rate": rate, **_detector_json(run.detectors[i])}
                    for rate, run in zip(result.rates, result.runs, strict=True)
                ]
            }
        else:  # fitted and thresholded once: the same at every rate
            detectors[det.name] = _detector_json(det)
    config["detectors"] = detectors
    config["plugins"], config["provenance"] = plugins, provenance()
    atomic.write_json(folder / "config.json", config)
    tables = [
        _scores_table(run.detectors, recs, eps, clean_eps).assign(rate=rate)
        for rate, run, recs, eps in zip(result.rates, result.runs, recipes, test_eps, strict=True)
    ]
    scores_table = pd.concat(tables, ignore_index=True)
    scores_table = scores_table[["rate", *(c for c in scores_table.columns if c != "rate")]]
    write_scores(folder / "scores.csv.gz", scores_table, result.run_id)
    atomic.write_json(folder / "metrics.json", result.to_json())
    atomic.write_text(
        folder / "table.txt", f"{format_report(result)}\n{TABLE_ID_PREFIX}{result.run_id}\n"
    )
    curve = result.curve()
    scenario = recipes[0][0].scenario.name
    what_of = {
        "delay": "median detection delay",
        "detection": f"detected within {result.horizon_s:g} s of onset",
        "offset": "offset at detection",
    }
    family = Path(result.config.attack).stem
    for what, name in CURVE_FIGURES.items():
        title = (
            f"{family} on {scenario}: {what_of[what]} against rate "
            f"({result.rate_unit or 'the attack unit'}); {result.config.episodes} episodes, "
            f"thresholds at {result.config.target_far_per_hour:g} false alarm/h"
        )
        plot_curve(curve, what, folder / name, title)


def _config_json(
    run_id: str,
    options: RunConfig,
    recipes: Sequence[EpisodeRecipe],
    calibration: Sequence[EpisodeRecipe],
    plugins: dict[str, str],
) -> dict[str, Any]:
    """config.json's run id, options, scenario and seeds (the rest is filled by the
    caller, in this key order)."""
    return {
        "run_id": run_id,
        "options": options.recorded(),
        "scenario": {"name": recipes[0].scenario.name, "spec_hash": recipes[0].scenario.spec_hash},
        "seeds": {
            "traffic": [r.seed for r in recipes],
            "sensor": [r.sensor_seed for r in recipes],
            "calibration_traffic": [r.seed for r in calibration],
            "calibration_sensor": [r.sensor_seed for r in calibration],
        },
    }


def _detector_json(d: DetectorResult) -> dict[str, Any]:
    """A detector's entry in config.json: how it was set up and thresholded."""
    return {
        "params": d.params,
        "threshold": d.threshold,
        "threshold_rule": d.threshold_rule,
        "calibration": d.calibration,
        "error": d.error,
    }


def _scores_table(
    detectors: Sequence[DetectorResult],
    recipes: Sequence[EpisodeRecipe],
    test_eps: Sequence[Episode],
    clean_eps: Sequence[Episode],
) -> pd.DataFrame:
    """Every scored frame: the attacked episodes, then their clean twins, with the truth
    offset and each detector's score."""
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
            for det in detectors:
                table[det.name] = det.scores[first + i]
            frames.append(table)
    return pd.concat(frames, ignore_index=True)


def write_scores(path: Path, table: pd.DataFrame, run_id: str) -> None:
    """scores.csv.gz, byte for byte what :func:`spoofbench.atomic.write_csv_gz` writes for
    ``table`` (gzip level 1, no time stamp, the run's name in the header), with the rows
    from :func:`csv_rows` where it can make them: pandas' ``to_csv`` spends about half a
    second of every main job on its 36k × 16 scores, this about half that.

    Each row goes to the same text stream as pandas' csv writer hands it over, one write
    per row: deflate's blocks depend on how its input arrives, so the same writes are what
    give the same compressed bytes."""
    rows = csv_rows(table)
    header_name = scores_header_name(run_id)
    if rows is None:
        atomic.write_csv_gz(path, table, header_name=header_name)
        return

    def fill(text: io.TextIOWrapper) -> None:
        for row in rows:  # one write per row, as pandas' writer makes them
            text.write(row)

    atomic.write_gz_text(path, fill, header_name=header_name)


#: A column name or text cell that CSV writes as it is (no quoting, nothing to escape).
_PLAIN_CELL = re.compile(r'[^,"\r\n]+')


def csv_rows(table: pd.DataFrame) -> list[str] | None:
    """The lines of ``table.to_csv(index=False)``, each with its line end, character for
    character: each column formatted at once (a float as ``repr`` gives it, the shortest
    text that reads back to the same bits, which is what pandas writes; NaN as an empty
    cell), then joined row by row. None for a table this does not cover: a column that is
    not float64, integer, boolean or text, a missing text cell, a name or text that CSV
    would quote, or a single column; the caller then lets pandas write it."""
    names = list(table.columns)
    if (
        len(names) < 2  # a row of one empty cell is written as ""
        or len(set(names)) != len(names)
        or not all(isinstance(c, str) and _PLAIN_CELL.fullmatch(c) for c in names)
    ):
        return None
    cells: list[list[str]] = []
    for name in names:
        values = table[name].to_numpy()
        if values.dtype == np.float64:
            # Each distinct bit pattern formatted once (times, zero scores and labels
            # repeat); bits, not values, so that -0.0 keeps its sign.
            bits, inverse = np.unique(values.view(np.int64), return_inverse=True)
            distinct = bits.view(np.float64)
            texts = np.array(list(map(float.__repr__, distinct.tolist())), dtype=object)
            texts[np.isnan(distinct)] = ""
            column = texts[inverse].tolist()
        elif values.dtype.kind in "iub":
            column = list(map(str, values.tolist()))
        elif values.dtype.kind == "O":
            column = values.tolist()
            if not all(isinstance(v, str) and _PLAIN_CELL.fullmatch(v) for v in set(column)):
                return None
        else:
            return None
        cells.append(column)
    end = os.linesep
    return [",".join(names) + end, *(",".join(row) + end for row in zip(*cells, strict=True))]


#: How the table shows each numeric column; a column with ``COL_low``/``COL_high`` beside
#: it in :meth:`DetectorResult.row` is shown as ``value [low,high]``.
TABLE_FORMATS: dict[str, str] = {
    "detection_rate": "{:.2f}",
    "median_delay_s": "{:.1f}",
    "median_offset_m": "{:.2f}",
    "before_off_road": "{:.2f}",
    "margin_s": "{:.1f}",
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


def format_report(result: RunResult | CurveResult) -> str:
    """The table and the notes under it: what ``spoofbench run`` prints and ``table.txt``
    holds. A curve run gives one such table per rate, each under its heading with the
    notes of its rate (the bound's), then the notes that hold for every rate and the
    curve's. A closed-loop run with ``--mitigate`` ends with the mitigation table."""
    if isinstance(result, CurveResult):
        lines = []
        for rate, run in zip(result.rates, result.runs, strict=True):
            lines += [result.heading(rate), format_table(run.table()), *run.rate_notes()]
        return "\n".join([*lines, *result.notes()])
    lines = [format_table(result.table()), *result.notes()]
    if result.mitigation is not None:
        from spoofbench.mitigation import format_mitigation

        lines += [
            "mitigation (the attacked drives again, the car falling back to dead reckoning"
            " from each monitor's first alarm; docs/closed-loop.md, 'Mitigation in a run'):",
            format_mitigation(result.mitigation),
        ]
    return "\n".join(lines)

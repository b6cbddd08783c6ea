"""A sweep's curves, minimum detectable rates and figures, read from its finished cells.

- ``curves.csv``: every cell's curve row (:func:`spoofbench.curves.curve_rows`) with the
  cell's coordinates before it: ``scenario, profile, family, velocity, seed``;
- ``mdr.csv``: per (scenario, profile, family, velocity, detector) the minimum detectable
  rate (:func:`spoofbench.curves.minimum_detectable_rate`) on the curve pooled over the
  seed blocks, with the horizon and probability it was read at;
- figures (:func:`spoofbench.figures.plot_curve`, each PNG with its CSV): per family ×
  velocity × what (delay, detection, offset) with every detector, and the same per
  detector (the detector and the bound) in a folder of its own.

``family`` is the suite's name of the attack (its ``name``, by default the preset or
family it builds). Nothing here computes a score: the numbers are the cells'.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from spoofbench import atomic
from spoofbench.sweep.cells import pool_results, result_from_record
from spoofbench.sweep.suite import Plan

#: The coordinates before the curve columns in curves.csv.
COORDINATES: tuple[str, ...] = ("scenario", "profile", "family", "velocity", "seed")
#: The columns of mdr.csv.
MDR_COLUMNS: tuple[str, ...] = (
    "scenario",
    "profile",
    "family",
    "velocity",
    "detector",
    "mdr",
    "horizon_s",
    "p",
)
#: What each figure plots (spoofbench.figures.WHAT) and its title phrase.
FIGURES: dict[str, str] = {
    "delay": "median delay",
    "detection": "detection within the horizon",
    "offset": "offset at detection",
}


def curves_table(plan: Plan, records: Mapping[str, dict[str, Any]]) -> pd.DataFrame:
    """Every finished cell's curve row, coordinates first: per (scenario, profile, attack,
    velocity, seed block) in grid order, rates ascending, detectors in the suite's order."""
    from spoofbench.curves import CURVE_COLUMNS, curve_rows

    suite = plan.suite
    grouped: dict[tuple, tuple[dict[str, Any], dict[float, dict[str, Any]]]] = {}
    for task in plan.tasks:
        coords = {
            "scenario": task.scenario.name,
            "profile": task.profile,
            "family": task.attack.name,
            "velocity": task.velocity,
            "seed": task.seed,
        }
        _, by_rate = grouped.setdefault(task.group, (coords, {}))
        for cell in task.cells:
            record = records.get(cell.key)
            if record is not None:
                by_rate.setdefault(cell.rate, {})[cell.detector] = result_from_record(record)
    frames = []
    for coords, by_rate in grouped.values():
        if not by_rate:
            continue
        ordered = {
            rate: [per[d] for d in suite.detectors if d in per] for rate, per in by_rate.items()
        }
        curve = curve_rows(ordered, horizon_s=suite.horizon_s)
        for i, (name, value) in enumerate(coords.items()):
            curve.insert(i, name, value)
        frames.append(curve)
    if not frames:
        return pd.DataFrame(columns=[*COORDINATES, *CURVE_COLUMNS])
    return pd.concat(frames, ignore_index=True)


def pooled_curves(plan: Plan, records: Mapping[str, dict[str, Any]]) -> dict[tuple, pd.DataFrame]:
    """Per (scenario, profile, family, velocity): the curve over every seed block."""
    from spoofbench.curves import curve_rows

    suite = plan.suite
    grouped: dict[tuple, dict[float, dict[str, list[Any]]]] = {}
    for task in plan.tasks:
        group = (task.scenario.name, task.profile, task.attack.name, task.velocity)
        rates = grouped.setdefault(group, {})
        for cell in task.cells:
            record = records.get(cell.key)
            if record is not None:
                per = rates.setdefault(cell.rate, {})
                per.setdefault(cell.detector, []).append(result_from_record(record))
    out = {}
    for group, rates in grouped.items():
        if not rates:
            continue
        by_rate = {
            rate: [pool_results(per[d]) for d in suite.detectors if d in per]
            for rate, per in rates.items()
        }
        out[group] = curve_rows(by_rate, horizon_s=suite.horizon_s)
    return out


def mdr_table(plan: Plan, pooled: Mapping[tuple, pd.DataFrame]) -> pd.DataFrame:
    from spoofbench.curves import minimum_detectable_rate

    suite = plan.suite
    rows = []
    for (scenario, profile, family, velocity), curve in pooled.items():
        for detector, mdr in minimum_detectable_rate(curve, p=suite.mdr_probability).items():
            rows.append(
                {
                    "scenario": scenario,
                    "profile": profile,
                    "family": family,
                    "velocity": velocity,
                    "detector": detector,
                    "mdr": mdr,
                    "horizon_s": suite.horizon_s,
                    "p": suite.mdr_probability,
                }
            )
    return pd.DataFrame(rows, columns=list(MDR_COLUMNS))


def figure_paths(plan: Plan, pooled: Mapping[tuple, pd.DataFrame], figures: Path) -> list[tuple]:
    """``(curve, what, path, title)`` of every figure: all detectors per family ×
    velocity × what, then each detector with the bound in ``<detector>/``. With more
    than one (scenario, profile) in the suite, each pair gets a folder of its own."""
    suite = plan.suite
    pairs = {(g[0], g[1]) for g in pooled}
    out = []
    for (scenario, profile, family, velocity), curve in pooled.items():
        base = figures if len(pairs) == 1 else figures / f"{scenario}-{profile}"
        n = suite.episodes * len(suite.seeds)
        for what, phrase in FIGURES.items():
            name = f"{family}-{velocity}-{what}.png"
            title = (
                f"{suite.name}: {phrase} against rate, {family} ({velocity} velocity) on "
                f"{scenario} ({profile}); {n} episodes per rate, thresholds at "
                f"{suite.target_far_per_hour:g} false alarm/h, horizon {suite.horizon_s:g} s"
            )
            out.append((curve, what, base / name, title))
            bounds = curve["is_bound"].to_numpy(dtype=bool)
            for detector in dict.fromkeys(curve["detector"]):
                mine = (curve["detector"] == detector).to_numpy() | bounds
                out.append(
                    (
                        curve[mine].reset_index(drop=True),
                        what,
                        base / str(detector) / name,
                        f"{detector}: {title}",
                    )
                )
    return out


def write_report(
    plan: Plan,
    records: Mapping[str, dict[str, Any]],
    folder: Path,
    figures: Path | None,
) -> dict[str, Any]:
    """curves.csv and mdr.csv into ``folder``, the figures under ``figures`` (None: no
    figures); returns what was written."""
    curves = curves_table(plan, records)
    atomic.write_text(folder / "curves.csv", curves.to_csv(index=False))
    pooled = pooled_curves(plan, records)
    mdr = mdr_table(plan, pooled)
    atomic.write_text(folder / "mdr.csv", mdr.to_csv(index=False))
    written: list[Path] = []
    if figures is not None:
        from spoofbench.figures import plot_curve

        for curve, what, path, title in figure_paths(plan, pooled, figures):
            written.append(plot_curve(curve, what, path, title))
    return {
        "curves": folder / "curves.csv",
        "mdr": folder / "mdr.csv",
        "figures": written,
        "rows": len(curves),
        "mdr_rows": mdr,
    }


def missing_cells(plan: Plan, records: Mapping[str, Any]) -> Sequence[str]:
    return [c.key for c in plan.cells if records.get(c.key) is None]

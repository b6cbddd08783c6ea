"""``spoofbench leaderboard submit``: score a user's detector on a sweep's grid, rank it.

The detector joins the sweep's own grid through the sweep's code
(:func:`spoofbench.sweep.run_sweep` on the suite recorded in the folder's
``sweep.json``, with the detector added): the same scenarios, profiles, attacks, rates,
velocities, seed blocks and calibration drives, thresholds frozen by the suite's rule
before any test cell. Every cell already in the folder keys on its coordinates, the
suite's settings and the code fingerprint, none of which adding a detector changes, so
only the new detector's calibrations and cells are computed; the sweep then rewrites
``curves.csv``, ``mdr.csv`` and the figures with it. Its entry gets a fresh conformance
check and the board is re-rendered (docs/leaderboard.md, 'Submitting a detector').
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from spoofbench.errors import ConfigError
from spoofbench.leaderboard.board import DEFAULT_OUT, DEFAULT_SWEEP, Published, refresh
from spoofbench.leaderboard.entries import Sweep, read_sweep, resolve_detector

__all__ = ["score_on_sweep", "submit", "suite_with"]


def suite_with(sweep: Sweep, name: str, params: Mapping[str, Any], plugins: Sequence[str]) -> Any:
    """The sweep's suite (as ``sweep.json`` recorded it) with detector ``name`` added,
    with ``params``, and ``plugins`` (script paths or modules that register it) added to
    the suite's own, so a rerun of the recorded suite finds the detector again."""
    from spoofbench.sweep.suite import suite_from_table

    table = copy.deepcopy(sweep.meta.get("suite"))
    if not isinstance(table, dict):
        raise ConfigError(f"{sweep.folder / 'sweep.json'}: records no suite table; rerun the sweep")
    where = f"suite {sweep.suite!r} (as recorded in {sweep.folder / 'sweep.json'})"
    recorded = suite_from_table(sweep.suite, table, sweep.folder / "sweep.json", where)
    table["detectors"] = [*recorded.detectors, name]
    if params:
        table["params"] = {**table.get("params", {}), name: dict(params)}
    extra = [p for p in plugins if p not in table.get("plugins", [])]
    if extra:
        table["plugins"] = [*table.get("plugins", []), *extra]
    return suite_from_table(sweep.suite, table, sweep.folder / "sweep.json", where)


def score_on_sweep(
    sweep: Sweep,
    name: str,
    params: Mapping[str, Any],
    *,
    plugins: Sequence[str] = (),
    workers: int | None = None,
    progress: bool = True,
    cache_dir: str | None = None,
) -> Any:
    """Compute ``name``'s cells of the sweep (and only those) and rewrite its report;
    the :class:`~spoofbench.sweep.SweepResult`."""
    from spoofbench.sweep import run_sweep

    suite = suite_with(sweep, name, params, plugins)
    return run_sweep(
        suite,
        out=sweep.folder,
        figures=sweep.figures_dir,
        workers=workers,
        progress=progress,
        cache_dir=cache_dir,
        log=print if progress else None,
    )


def submit(
    detector: str,
    *,
    sweep_dir: str | Path = DEFAULT_SWEEP,
    out: str | Path = DEFAULT_OUT,
    velocity: str | None = None,
    av_gps_track: str = "normal",
    av_gps_path: str | Path | None = None,
    plugins: Sequence[str] = (),
    params: Mapping[str, Any] | None = None,
    training_protocol: str | None = None,
    workers: int | None = None,
    progress: bool = True,
    cache_dir: str | None = None,
) -> tuple[Published, str]:
    """Score ``detector`` (a registered name or ``module:Class``) on the sweep in
    ``sweep_dir`` unless it is in it already, write its entry and re-render the board;
    the board and the detector's name."""
    cls = resolve_detector(detector)
    name = cls.name
    params = dict(params or {})
    if params:
        unknown = sorted(set(params) - set(cls.param_names()))
        if unknown:
            raise ConfigError(
                f"--param {unknown[0]}: detector {name!r} has no such parameter; its "
                f"parameters: {', '.join(cls.param_names())}"
            )
    sweep = read_sweep(sweep_dir)
    if name in sweep.detectors:
        if params:
            raise ConfigError(
                f"--param: detector {name!r} is in the sweep already, scored with the suite's "
                "parameters; submit it under another name (a subclass) to score others"
            )
    else:
        score_on_sweep(
            sweep,
            name,
            params,
            plugins=plugins,
            workers=workers,
            progress=progress,
            cache_dir=cache_dir,
        )
    published = refresh(
        sweep_dir,
        out,
        velocity=velocity,
        av_gps_track=av_gps_track,
        av_gps_path=av_gps_path,
        plugins=plugins,
        extra={name: {"params": params, "training_protocol": training_protocol}},
        fresh=(name,),
    )
    return published, name

"""Refresh the board: an entry for every detector of a sweep, ranked and rendered.

:func:`refresh` is ``spoofbench leaderboard``: it reads the sweep folder, builds (or
refreshes) each detector's entry under ``<out>/leaderboard/entries/``, keeps the entries
of earlier submissions to the same sweep and track, ranks them all and writes
``<out>/leaderboard.md`` and ``<out>/leaderboard/index.html`` (docs/leaderboard.md).
"""

from __future__ import annotations

import shlex
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from spoofbench.leaderboard.entries import (
    Sweep,
    build_entry,
    load_entries,
    read_av_gps,
    read_sweep,
    write_entry,
)
from spoofbench.leaderboard.rank import Board, rank_entries
from spoofbench.leaderboard.render import BoardInfo, write_board

__all__ = ["DEFAULT_OUT", "DEFAULT_SWEEP", "Published", "command_line", "refresh"]

#: Where ``spoofbench leaderboard`` reads and writes by default.
DEFAULT_SWEEP = Path("results/sweeps/default")
DEFAULT_OUT = Path("results")


@dataclass
class Published:
    """What :func:`refresh` wrote: the board, the two pages, the entries and the
    entries it left off the board (another sweep's or track's), with why."""

    board: Board
    markdown: Path
    page: Path
    entries: dict[str, Path]
    left_off: list[str] = field(default_factory=list)


def command_line(
    sweep: Path,
    out: Path,
    velocity: str | None,
    av_gps_track: str,
    plugins: Sequence[str] = (),
    av_gps_path: str | Path | None = None,
) -> str:
    """The ``spoofbench leaderboard`` line that regenerates this board."""
    words = ["spoofbench", "leaderboard", "--sweep", str(sweep)]
    if out != DEFAULT_OUT:
        words += ["--out", str(out)]
    if velocity is not None:
        words += ["--velocity", velocity]
    if av_gps_track != "normal":
        words += ["--av-gps-track", av_gps_track]
    if av_gps_path is not None:
        words += ["--av-gps", str(av_gps_path)]
    for plugin in plugins:
        words += ["--plugin", plugin]
    return shlex.join(words)


def _suite_params(sweep: Sweep, name: str) -> Mapping[str, Any]:
    params = sweep.setting("params")
    own = params.get(name) if isinstance(params, dict) else None
    return own if isinstance(own, dict) else {}


def refresh(
    sweep_dir: str | Path = DEFAULT_SWEEP,
    out: str | Path = DEFAULT_OUT,
    *,
    velocity: str | None = None,
    av_gps_track: str = "normal",
    av_gps_path: str | Path | None = None,
    rebuild: bool = False,
    plugins: Sequence[str] = (),
    extra: Mapping[str, Mapping[str, Any]] | None = None,
    fresh: Sequence[str] = (),
) -> Published:
    """Build every entry of the sweep in ``sweep_dir``, rank them with the earlier
    submissions to it, and write the pages under ``out``.

    ``av_gps_path`` defaults to ``<out>/av-gps/results.json`` (absent: no AV-GPS
    metrics). A detector's check and latency are reused from its earlier entry unless
    ``rebuild`` (or its name is in ``fresh``) or its class, parameters or spoofbench's
    code changed. ``extra`` maps detector names to build options (``params``,
    ``training_protocol``) a submission set.
    """
    sweep_dir, out = Path(sweep_dir), Path(out)
    sweep = read_sweep(sweep_dir)
    track = sweep.track(velocity)
    av_gps = read_av_gps(out / "av-gps" / "results.json" if av_gps_path is None else av_gps_path)
    entries_dir = out / "leaderboard" / "entries"
    previous = load_entries(entries_dir)
    extra = dict(extra or {})
    written: dict[str, Path] = {}
    board_entries = []
    for name in sweep.detectors:
        before = previous.get(name)
        options = dict(extra.get(name, {}))
        if before is not None and "training_protocol" not in options:
            options["training_protocol"] = before.get("training_protocol")
        entry = build_entry(
            name,
            sweep,
            velocity=track,
            av_gps_track=av_gps_track,
            av_gps=av_gps,
            previous=None if rebuild or name in fresh else before,
            params={**_suite_params(sweep, name), **options.get("params", {})},
            training_protocol=options.get("training_protocol"),
        )
        written[name] = write_entry(entry, entries_dir)
        board_entries.append(entry)
    left_off = []
    for name, entry in previous.items():
        if name in written:
            continue
        same = entry["source"].get("sweep") == sweep.suite and entry["track"] == {
            "av_gps": av_gps_track,
            "velocity": track,
        }
        if same:
            board_entries.append(entry)
        else:
            left_off.append(
                f"{name}: measured on sweep {entry['source'].get('sweep')!r}, track "
                f"{entry['track']}; this board is sweep {sweep.suite!r}, velocity {track}, "
                f"AV-GPS {av_gps_track}"
            )
    board = rank_entries(board_entries)
    horizons = {m["horizon_s"] for e in board_entries for m in e["synthetic"].values()}
    probabilities = {m["p"] for e in board_entries for m in e["synthetic"].values()}
    target = sweep.setting("target_far_per_hour")
    info = BoardInfo(
        suite=sweep.suite,
        velocity=track,
        av_gps_track=av_gps_track,
        horizon_s=horizons.pop() if len(horizons) == 1 else None,
        p=probabilities.pop() if len(probabilities) == 1 else None,
        target_far_per_hour=float(target) if isinstance(target, int | float) else None,
        command=command_line(sweep_dir, out, velocity, av_gps_track, plugins, av_gps_path),
        units=sweep.units,
        figure_folders=tuple(sweep.settings_pairs) if len(sweep.settings_pairs) > 1 else (),
    )
    md, page = write_board(board, info, sweep.figures_dir, out)
    return Published(board, md, page, written, left_off)

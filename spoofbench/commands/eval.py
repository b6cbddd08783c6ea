"""``spoofbench eval av-gps``: detectors on the AV-GPS recordings, with the paper's protocol.

The evaluation itself is :mod:`spoofbench.datasets.protocol`; this module turns its
result (the JSON-ready dict) into the paper-style tables, as fixed-width text on the
terminal and as markdown in ``--out DIR/README.md`` (with ``results.json`` beside it).
"""

from __future__ import annotations

import argparse
import math
import shlex
import sys
import textwrap
from pathlib import Path
from typing import Any

from spoofbench.commands.common import (
    add_data_dir_option,
    add_plugin_option,
    nonnegative_int,
    positive_float,
    positive_int,
)

#: Table columns: heading and key of the metrics dict (paper order).
METRIC_COLUMNS: tuple[tuple[str, str], ...] = (
    ("F1", "f1"),
    ("FAR", "far"),
    ("FNR", "fnr"),
    ("Acc", "accuracy"),
    ("Prec", "precision"),
    ("ROC-AUC", "roc_auc"),
    ("PR-AUC", "pr_auc"),
)
ONSET_COLUMNS: tuple[str, ...] = (
    "detector",
    "onset window (row)",
    "detected window (row)",
    "delay (steps)",
    "delay (s)",
    "score at detection",
)
EPILOG = """\
protocols:
  a  with D1: D1's segments are split by --seed into train/validation/test (paper
     21/5/3); detectors are fitted on the training segments' normal stretches and
     thresholded on the validation segments'; test sets: D1 test segments, D2, D3
  b  without D1: for D3, fit and thresholds on D2's normal stretches; for D2, on D3's
     (rows whose clock stamp also occurs in the test file are dropped)
  auto (default): a when D1 is in the data folder or given with --d1, else b

Windows of L rows inside a segment are scored at their endpoint (last row) and
labelled by it; the paper's window index is the window's first row (D3: windows 133
and 403 end at the onset rows 142 and 412). Probabilities alarm at gamma; statistic
thresholds come from clean calibration data, never from test labels. The recorded EKF
Detector (ekf-recorded, D3 only) is always a row. See docs/avgps.md.

examples:
  spoofbench eval av-gps --dataset 3 --detector cusum --detector nis
  spoofbench eval av-gps --blind --json
  spoofbench eval av-gps --protocol b --track both --out results/av-gps
"""


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "eval",
        help="evaluate detectors on real recordings (AV-GPS, the paper's protocol)",
        description="Evaluate detectors on real recordings with a fixed protocol.",
    )
    actions = parser.add_subparsers(
        title="benchmarks", metavar="BENCHMARK", parser_class=type(parser)
    )
    parser.set_defaults(func=lambda args: parser.print_help() or 2)
    av = actions.add_parser(
        "av-gps",
        help="the AV-GPS datasets with the GPS-IDS paper's protocol",
        description=textwrap.fill(
            "Score detectors on AV-GPS Datasets 2 and 3 (and D1 where present) with the "
            "paper's protocol: causal windows of L rows scored at their endpoints, gamma = "
            "0.5, statistic thresholds on clean calibration data. Prints per-dataset tables "
            "(F1, FAR, FNR, accuracy, precision, ROC-AUC, PR-AUC) and the onset table, on "
            "the normal and the quality-blind track.",
            84,
        ),
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    av.add_argument(
        "--dataset",
        action="append",
        default=[],
        metavar="N",
        help="test set: 2, 3, or 1 (D1's test segments, protocol a); repeatable "
        "(default: every test set of the protocol)",
    )
    av.add_argument(
        "--detector",
        action="append",
        default=[],
        metavar="NAME",
        help="detector to score (repeatable; default: every built-in except the "
        "bound); the recorded EKF row is always included",
    )
    track = av.add_mutually_exclusive_group()
    track.add_argument(
        "--track",
        choices=("normal", "blind", "both"),
        default="both",
        help="normal: every column; blind: shortcut columns hidden (HDOP, "
        "satellites, fix flag, clock, EKF flag); default: both",
    )
    track.add_argument(
        "--blind", action="store_true", help="the quality-blind track only (same as --track blind)"
    )
    av.add_argument(
        "--protocol",
        choices=("auto", "a", "b"),
        default="auto",
        help="a: train on D1; b: without D1 (default: auto, see below)",
    )
    av.add_argument(
        "--d1",
        default=None,
        metavar="CSV",
        help="use this CSV as Dataset 1 (loaded unchecked; default: the verified "
        "AV-GPS-Dataset-1.csv in the data folder)",
    )
    av.add_argument(
        "--seed",
        type=nonnegative_int,
        default=0,
        help="seed of protocol a's segment split (default: 0)",
    )
    av.add_argument(
        "--target-far",
        type=positive_float,
        default=1.0,
        metavar="PER_HOUR",
        help="false alarms per hour of clean driving that statistic thresholds "
        "are set to (default: 1; AV-GPS has only ~1.4 h of normal driving)",
    )
    av.add_argument(
        "--thresholds",
        choices=("calibrated", "default"),
        default="calibrated",
        help="statistic thresholds: calibrated to --target-far on clean "
        "calibration data, or each detector's fixed default (default: "
        "calibrated)",
    )
    av.add_argument(
        "--window",
        type=positive_int,
        default=None,
        metavar="L",
        help="window length in rows (default: the paper's, 10)",
    )
    av.add_argument(
        "--gamma",
        type=positive_float,
        default=None,
        metavar="G",
        help="probability threshold in (0, 1) (default: the paper's, 0.5)",
    )
    add_data_dir_option(av, "; fetch the files with 'spoofbench data fetch av-gps'")
    add_plugin_option(av)
    av.add_argument("--json", action="store_true", help="print the results as JSON")
    av.add_argument(
        "--out",
        default=None,
        metavar="DIR",
        help="also write DIR/README.md (the tables) and DIR/results.json",
    )
    av.set_defaults(func=run_avgps)


def _tracks(args: argparse.Namespace) -> tuple[str, ...]:
    if args.blind:
        return ("blind",)
    return ("normal", "blind") if args.track == "both" else (args.track,)


def regenerate_command(args: argparse.Namespace, protocol: str) -> str:
    """The command line that reproduces these results (data folder left out)."""
    parts = ["spoofbench", "eval", "av-gps", "--protocol", protocol]
    for d in args.dataset:
        parts += ["--dataset", str(d)]
    for name in args.detector:
        parts += ["--detector", name]
    parts += ["--track", "both" if len(_tracks(args)) == 2 else _tracks(args)[0]]
    if protocol == "a":
        parts += ["--seed", str(args.seed)] + (["--d1", str(args.d1)] if args.d1 else [])
    if args.target_far != 1.0:
        parts += ["--target-far", f"{args.target_far:g}"]
    if args.thresholds != "calibrated":
        parts += ["--thresholds", args.thresholds]
    for option, value in (("--window", args.window), ("--gamma", args.gamma)):
        if value is not None:
            parts += [option, f"{value:g}"]
    if args.out:
        parts += ["--out", str(args.out)]
    return shlex.join(parts)


def run_avgps(args: argparse.Namespace) -> int:
    from spoofbench import atomic
    from spoofbench.datasets.avgps import PAPER_GAMMA, PAPER_WINDOW
    from spoofbench.datasets.protocol import ProtocolConfig, d1_available, evaluate_avgps

    if args.protocol == "auto":
        found = d1_available(args.data_dir, args.d1)
        protocol = "a" if found else "b"
        choice = "auto: " + ("D1 found" if found else "no D1 in the data folder")
    else:
        protocol, choice = args.protocol, "requested"
    config = ProtocolConfig(
        protocol=protocol,
        window=args.window or PAPER_WINDOW,
        gamma=PAPER_GAMMA if args.gamma is None else args.gamma,
        target_far_per_hour=args.target_far,
        thresholds=args.thresholds,
        seed=args.seed,
    )
    evaluation = evaluate_avgps(
        args.dataset or None,
        args.detector or None,
        config=config,
        tracks=_tracks(args),
        data_dir=args.data_dir,
        d1=args.d1,
    )
    report = {
        **evaluation.to_dict(),
        "protocol_choice": choice,
        "command": regenerate_command(args, protocol),
    }
    if args.out:
        out = Path(args.out)
        atomic.write_text(out / "README.md", format_markdown(report))
        atomic.write_json(out / "results.json", report)
    if args.json:
        print(atomic.dumps_json(report))
    else:
        print(format_text(report))
        if args.out:
            print(f"\nwrote {Path(args.out) / 'README.md'} and {Path(args.out) / 'results.json'}")
    for error in failures(report):  # the rows say it too; the others are unaffected
        print(f"warning: {error}", file=sys.stderr)
    return 0


def failures(report: dict[str, Any]) -> list[str]:
    """Each distinct error of a detector row, in table order."""
    errors = [d["error"] for r in report["results"] for d in r["detectors"] if d["error"]]
    return list(dict.fromkeys(errors))


# -- tables ----------------------------------------------------------------------------


def _num(value: Any, fmt: str = "{:.4f}") -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    return fmt.format(value)


def _stretches_text(part: dict[str, Any]) -> str:
    spans = ", ".join(f"{a}–{b - 1}" for a, b in part["stretches"])
    return f"{part['from']} (rows {spans}: {part['endpoints']:,} endpoints, {part['hours']:.2f} h)"


def calibration_text(result: dict[str, Any], protocol: dict[str, Any]) -> str:
    """What the statistic thresholds and fits of one table come from, in one phrase."""
    cal = result["calibration"]
    fit, thr = cal["fit"], cal["threshold"]
    if fit == thr:
        data = f"fit and thresholds on {_stretches_text(fit)}"
    else:
        data = f"fit on {_stretches_text(fit)}, thresholds on {_stretches_text(thr)}"
    rule = (
        f"statistics at {protocol['target_far_per_hour']:g} FA/h"
        if protocol["thresholds"] == "calibrated"
        else "statistics at their defaults"
    )
    dropped = cal["dropped_duplicate_rows"]
    return (
        f"{data}; {rule}, probabilities at γ; {dropped} calibration row"
        f"{'s' if dropped != 1 else ''} dropped as duplicate{'s' if dropped != 1 else ''}"
        " of the test file"
    )


def header_lines(result: dict[str, Any], report: dict[str, Any]) -> list[str]:
    """The header of one table: dataset, track, protocol, L, γ and calibration data."""
    protocol = report["protocol"]
    info = result["info"]
    track = "normal" if result["track"] == "normal" else "quality-blind (shortcut columns hidden)"
    where = (
        f"segments {', '.join(map(str, info['segments']))} of {info['source']}"
        if "segments" in info
        else info["source"]
    )
    return [
        f"{info['label']} · track: {track} · protocol ({protocol['protocol']}) · "
        f"L = {protocol['window']} · γ = {protocol['gamma']:g}",
        f"calibration: {calibration_text(result, protocol)}",
        f"{info['endpoints']:,} endpoints ({info['normal_endpoints']:,} normal / "
        f"{info['attack_endpoints']:,} attack) of {where}",
    ]


def metric_rows(result: dict[str, Any]) -> tuple[list[str], list[list[str]], list[str]]:
    """Headings, rows and footnotes of the paper-format table of one test set."""
    headings = ["detector", "kind", "threshold", *(h for h, _ in METRIC_COLUMNS), "note"]
    rows, notes = [], []
    for det in result["detectors"]:
        if not det["available"]:
            rows.append(
                [det["detector"], det["kind"], "n/a", *["n/a"] * len(METRIC_COLUMNS), det["note"]]
            )
            continue
        if det["error"]:
            rows.append(
                [
                    det["detector"],
                    det["kind"],
                    "–",
                    *["–"] * len(METRIC_COLUMNS),
                    "error: " + det["error"],
                ]
            )
            continue
        cal = det["calibration"]
        threshold = _num(det["threshold"], "{:.4g}")
        if cal is not None and not cal["resolved"]:
            threshold += "†"
            note = (
                f"† {cal['hours']:.2f} h of clean calibration data cannot resolve "
                f"{cal['target_per_hour']:g} FA/h: the threshold is just above the "
                "highest clean calibration score"
            )
            if note not in notes:
                notes.append(note)
        metrics = det["metrics"]
        rows.append(
            [
                det["detector"],
                det["kind"],
                threshold,
                *(_num(metrics[key]) for _, key in METRIC_COLUMNS),
                det["note"],
            ]
        )
    return headings, rows, notes


def onset_rows(result: dict[str, Any]) -> list[list[str]]:
    """The onset table: one row per detector and observed onset."""
    rows = []
    for ev in result["onsets"]:
        detected = (
            f"{ev['detection_window']} ({ev['detection_row']})" if ev["detected"] else "missed"
        )
        rows.append(
            [
                ev["detector"],
                f"{ev['onset_window']} ({ev['onset_row']})",
                detected,
                _num(ev["delay_steps"], "{:d}"),
                _num(ev["delay_s"], "{:g}"),
                _num(ev["score_at_detection"], "{:.4g}"),
            ]
        )
    return rows


def render_text(headings: list[str], rows: list[list[str]]) -> list[str]:
    widths = [max(len(r[i]) for r in [headings, *rows]) for i in range(len(headings))]
    return [
        "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()
        for r in [headings, *rows]
    ]


def render_markdown(headings: list[str], rows: list[list[str]]) -> list[str]:
    def line(cells: list[str]) -> str:
        return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"

    return [line(headings), line(["---"] * len(headings)), *(line(r) for r in rows)]


def _onset_caption(result: dict[str, Any]) -> str:
    return (
        f"onsets ({result['info']['label']}, {result['track']} track): window index = "
        "the window's first row (paper numbering), row = its endpoint; delay = "
        "detected row − onset row"
    )


def _no_onsets(result: dict[str, Any]) -> str:
    return (
        f"no onset inside a segment in {result['info']['label']}: every attack starts at "
        "a segment's first row, so there is no delay to measure"
    )


def format_text(report: dict[str, Any]) -> str:
    """The terminal version: per test set and track, the metric table then the onsets."""
    protocol = report["protocol"]
    lines = [
        f"spoofbench eval av-gps — protocol ({protocol['protocol']}): "
        f"{protocol['description']} [{report['protocol_choice']}]"
    ]
    if report["split"] is not None:
        lines.append(split_text(report["split"]))
    for result in report["results"]:
        headings, rows, notes = metric_rows(result)
        lines += ["", *header_lines(result, report), *render_text(headings, rows), *notes]
        if result["onsets"]:
            lines += [
                "",
                _onset_caption(result),
                *render_text(list(ONSET_COLUMNS), onset_rows(result)),
            ]
        else:
            lines += [_no_onsets(result)]
    return "\n".join(lines)


def split_text(split: dict[str, Any]) -> str:
    ratios = "/".join(map(str, split["ratios"]))
    return (
        f"D1 segment split (seed {split['seed']}, ratios {ratios}): train "
        f"{split['train']}, validation {split['validation']}, test {split['test']}"
    )


def generated_header(title: str, tool: str, command: str) -> list[str]:
    """The top of a generated AV-GPS results README: what made it, how to remake it."""
    return [
        f"# {title}",
        "",
        f"Generated by `{tool}`; do not edit by hand. Regenerate with",
        "",
        "```bash",
        "spoofbench data fetch av-gps --only 2,3   # once: the verified CSVs",
        command,
        "```",
        "",
    ]


def result_sections(report: dict[str, Any], heading: str = "##") -> list[str]:
    """Markdown of every dataset × track result: the metrics, their notes, the onsets."""
    lines: list[str] = []
    for result in report["results"]:
        headings, rows, notes = metric_rows(result)
        head = header_lines(result, report)
        lines += [f"{heading} {head[0]}", "", *head[1:], "", *render_markdown(headings, rows), ""]
        lines += [*notes, ""] if notes else []
        if result["onsets"]:
            lines += [
                _onset_caption(result) + ":",
                "",
                *render_markdown(list(ONSET_COLUMNS), onset_rows(result)),
                "",
            ]
        else:
            lines += [_no_onsets(result) + ".", ""]
    return lines


def format_markdown(report: dict[str, Any]) -> str:
    """``README.md`` of an ``--out`` folder: how to regenerate it, then every table."""
    protocol = report["protocol"]
    lines = [
        *generated_header("AV-GPS results", "spoofbench eval av-gps", report["command"]),
        f"- **Protocol ({protocol['protocol']})**: {protocol['description']} "
        f"({report['protocol_choice']}).",
        f"- **Windows**: L = {protocol['window']} rows inside a segment, scored at the "
        "endpoint (last row) and labelled by it. A detector's score at an endpoint is its "
        "causal streaming score over the segment up to that row. The paper's window index "
        "is the window's first row, so window *w* ends at row *w* + L − 1. Rows are 0-based "
        "data rows (file line = row + 2).",
        f"- **Thresholds**: probabilities alarm at γ = {protocol['gamma']:g}; statistics "
        + (
            f"at {protocol['target_far_per_hour']:g} false alarm per hour of clean "
            "calibration data (never the test labels)"
            if protocol["thresholds"] == "calibrated"
            else "at each detector's fixed default"
        )
        + ".",
        "- **Tracks**: *normal* shows every column; *quality-blind* hides the shortcut "
        "columns (HDOP, satellites, fix flag, clock, EKF flag; `docs/avgps.md`).",
        "- **Rows**: `ekf-recorded` is the autopilot's recorded EKF Detector (D3 only, "
        "the same on both tracks). The `bound` is not evaluated: it is told a "
        "synthetic attack's shape, and AV-GPS attacks have none.",
        "- Metrics: F1, FAR = FP/(FP+TN), FNR = FN/(FN+TP), accuracy and precision at the "
        "threshold; ROC-AUC and PR-AUC of the raw score. – = undefined.",
        "- What these numbers mean: `docs/avgps.md`, section *Evaluation protocol*.",
        "",
    ]
    if report["split"] is not None:
        lines += [split_text(report["split"]), ""]
    lines += result_sections(report)
    packages = ", ".join(f"{k} {v}" for k, v in report["packages"].items() if v)
    lines += [f"Package versions: {packages}.", ""]
    return "\n".join(lines)

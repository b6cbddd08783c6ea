"""A stand-in for AV-GPS Dataset 1 (not at hand here), built from real D2 rows.

D1 has D2's 44 columns and splits at recording discontinuities into ~29 segments. The
stand-in takes ``segments`` chunks of D2, each ``normal`` normal rows followed by
``attack`` attack rows (so every segment has an onset inside it), restamps them on one
day with 1 s steps and ``gap_s`` seconds between chunks, and keeps Run Time increasing,
so the loader's default rules split it exactly at the inserted gaps.
"""

from __future__ import annotations

from pathlib import Path

from avgps_support import D2, csv_lines, set_field, write_csv

#: D2's first normal row (its attack rows come first).
D2_FIRST_NORMAL = 1706


def _hms(seconds: int) -> str:
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


def write_standin_d1(
    path: Path, *, segments: int = 29, normal: int = 60, attack: int = 30, gap_s: int = 120
) -> Path:
    """Write the stand-in CSV to ``path``; segment k holds rows k·(normal+attack)…"""
    lines = csv_lines(D2)
    header, rows = lines[0], lines[1:]
    normal_rows, attack_rows = rows[D2_FIRST_NORMAL:], rows[:D2_FIRST_NORMAL]
    if segments * normal > len(normal_rows) or segments * attack > len(attack_rows):
        raise ValueError("D2 has too few rows for this stand-in")
    out = [header]
    clock, run = 12 * 3600, 0
    for k in range(segments):
        chunk = (
            normal_rows[k * normal : (k + 1) * normal] + attack_rows[k * attack : (k + 1) * attack]
        )
        for line in chunk:
            line = set_field(line, header, "Clock Date", "6/1/2022")
            line = set_field(line, header, "Clock Time", _hms(clock))
            out.append(set_field(line, header, "Run Time", _hms(run)))
            clock += 1
            run += 1
        clock += gap_s
    return write_csv(path, out)

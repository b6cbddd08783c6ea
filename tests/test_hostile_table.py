"""The hostile-input table (issue 11, item 7): its cases cover every bullet of the issue,
and the committed docs/hostile-inputs.md lists exactly the script's cases.

Whether each case passes is what the table measures, not what this test asserts.
"""

from __future__ import annotations

import importlib.util
import json
import re
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "benchmarks" / "hostile_inputs.py"
PAGE = REPO / "docs" / "hostile-inputs.md"

#: Issue 11's lists of what misbehaved, one key phrase per bullet, written out here
#: independently of the script (4 lost/mixed, 6 isolation, 7 tracebacks, 6 accepted).
ISSUE_11_BULLETS = (
    "interrupted rerun",
    "default folder name",
    "same --out",
    "failed run",
    "modifies its calibration tables",
    "score_batch returns",
    "--stream",
    "sleeps",
    '"0.75"',
    "broken entry point",
    "not UTF-8",
    "episode --out",
    "attack plugin",
    "Ctrl-C in the first seconds",
    "folder at a cache file",
    "SpoofEnv.reset(options",
    "Episode.read_csv",
    "--rate 1e300",
    "--calibration-hours 1e7",
    "no frame",
    "latitude 0",
    "step() before reset",
    "seed=True",
)


@pytest.fixture(scope="module")
def hostile():
    spec = importlib.util.spec_from_file_location("hostile_inputs", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules["hostile_inputs"] = module
    spec.loader.exec_module(module)
    return module


def test_case_ids_are_unique_and_plenty(hostile) -> None:
    ids = [c.id for c in hostile.CASES]
    assert len(ids) == len(set(ids)), [i for i in ids if ids.count(i) > 1]
    assert len(ids) >= 100
    assert all(re.fullmatch(r"[a-z0-9][a-z0-9.+-]*", i) for i in ids), ids


def test_every_bullet_of_issue_11_has_cases(hostile) -> None:
    ids = {c.id for c in hostile.CASES}
    bullets = list(hostile.ISSUE_11)
    for phrase in ISSUE_11_BULLETS:
        assert any(phrase in b for b in bullets), f"no bullet of ISSUE_11 mentions {phrase!r}"
    assert len(bullets) == len(ISSUE_11_BULLETS)
    for bullet, cases in hostile.ISSUE_11.items():
        assert cases, f"bullet {bullet!r} has no case"
        unknown = [c for c in cases if c not in ids]
        assert not unknown, f"bullet {bullet!r} names unknown cases {unknown}"


def test_committed_table_lists_the_script_cases(hostile) -> None:
    text = PAGE.read_text(encoding="utf-8")
    assert hostile.table_ids(text) == [c.id for c in hostile.CASES], (
        "docs/hostile-inputs.md is out of date; regenerate it with "
        "'python benchmarks/hostile_inputs.py --out docs/hostile-inputs.md'"
    )
    for bullet, cases in hostile.ISSUE_11.items():
        row = f"| {bullet} | " + ", ".join(f"`{c}`" for c in cases) + " |"
        assert row in text, f"the page's issue-11 table lacks {row!r}"
    summary = re.search(r"\*\*(\d+) cases, (\d+) OK, (\d+) FAIL", text)
    assert summary, "the page has no summary line"
    total, ok, failed = map(int, summary.groups())
    assert total == len(hostile.CASES) and ok + failed == total
    assert text.count("| **FAIL** |") == failed


def _run_folder(folder: Path, seed: int, f1: float) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "config.json").write_text(json.dumps({"seed": seed}))
    metrics = {"detectors": [{"name": "cusum", "f1": f1, "step": {"us": seed}}], "timings_s": {}}
    (folder / "metrics.json").write_text(json.dumps(metrics))
    (folder / "table.txt").write_text(f"cusum {f1}\n")
    (folder / "scores.csv.gz").write_bytes(bytes([seed]) * 10)


def test_lost_check_tells_intact_new_and_mixed_folders(hostile, tmp_path) -> None:
    """The 'lost' column's judge: a mix of two runs' files is caught, whole runs pass."""
    old = tmp_path / "old"
    _run_folder(old, seed=0, f1=0.6)
    before, result = hostile.snapshot(old), hostile._result_json(old)
    assert hostile.folder_state(old, before, result) == "intact"

    new = tmp_path / "new"
    _run_folder(new, seed=1, f1=0.8)
    assert hostile.folder_state(new, before, result) == "replaced"

    mixed = tmp_path / "mixed"
    _run_folder(mixed, seed=0, f1=0.6)
    (mixed / "config.json").write_text(json.dumps({"seed": 1}))  # the new run's config only
    assert hostile.folder_state(mixed, before, result).startswith("MIXED")

    (mixed / "scores.csv.gz").unlink()
    assert hostile.folder_state(mixed, before, result).startswith("INCOMPLETE")
    for f in list(mixed.iterdir()):
        f.unlink()
    assert hostile.folder_state(mixed, before, result) == "absent"


def test_observed_line_is_the_error_not_the_progress(hostile) -> None:
    proc = hostile.Proc(
        2,
        "",
        "building 2 attacked + 2 clean test episodes\n"
        "x.py:1: CalibrationWarning: few hours\n  cal = f(\n"
        "spoofbench: error: --rate 1e300 is implausible\n",
        0.1,
    )
    assert proc.summary() == "exit 2: spoofbench: error: --rate 1e300 is implausible"
    crash = hostile.Proc(1, "", "Traceback (most recent call last):\n  ...\nKeyError: 'x'\n", 0.1)
    assert crash.traceback and crash.summary() == "exit 1: Traceback … KeyError: 'x'"
    assert not hostile.one_line(crash)

"""The command line end to end: --help everywhere, the main job, episode export, bad input."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

import spoofbench
from spoofbench.cli import COMMANDS, main

SPOOFBENCH = [sys.executable, "-m", "spoofbench.cli"]


def cli(*args: str, cache: Path, check: bool = True) -> subprocess.CompletedProcess:
    env = {**os.environ, "SPOOFBENCH_CACHE": str(cache)}
    proc = subprocess.run(
        [*SPOOFBENCH, *args], capture_output=True, text=True, env=env, timeout=600
    )
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


def test_public_api_resolves() -> None:
    for name in spoofbench.__all__:
        assert getattr(spoofbench, name) is not None, name


@pytest.mark.parametrize("command", ["", *COMMANDS])
def test_every_command_has_help(command, capsys) -> None:
    with pytest.raises(SystemExit) as exit_:
        main([command, "--help"] if command else ["--help"])
    assert exit_.value.code == 0
    assert "usage:" in capsys.readouterr().out


def test_main_job_table_and_json(tmp_path, highway_short, cache_dir) -> None:
    args = [
        "run",
        "--env",
        str(highway_short),
        "--attack",
        "ramp",
        "--rate",
        "0.5",
        "--onset",
        "5",
        "--episodes",
        "3",
        "--calibration-hours",
        "0.2",
        "--detector",
        "cusum",
        "--detector",
        "null",
        "--no-progress",
    ]
    proc = cli(*args, "--out", str(tmp_path / "run"), cache=cache_dir)
    lines = proc.stdout.splitlines()
    header = next(line for line in lines if line.split()[:1] == ["detector"])
    assert header.split() == [
        "detector",
        "detection_rate",
        "median_delay_s",
        "median_offset_m",
        "false_alarms_per_h",
        "f1",
        "roc_auc",
    ]
    assert any(line.split()[0] == "cusum" for line in lines)
    folder = tmp_path / "run"
    assert {"config.json", "metrics.json", "scores.csv.gz", "table.txt"} <= {
        p.name for p in folder.iterdir()
    }
    config = json.loads((folder / "config.json").read_text())
    assert config["options"]["episodes"] == 3
    assert config["seeds"]["traffic"] == [0, 1, 2]
    assert config["provenance"]["packages"]["highway-env"]
    scores = pd.read_csv(folder / "scores.csv.gz")
    assert {"cusum", "null", "label", "kind"} <= set(scores)

    proc = cli(*args, "--json", "--out", str(tmp_path / "run2"), cache=cache_dir)
    data = json.loads(proc.stdout)
    by_name = {d["name"]: d for d in data["detectors"]}
    assert by_name["null"]["events"]["detection_rate"] == 0
    assert by_name["cusum"]["events"]["detection_rate"] > 0
    # same command and seed, same numbers
    first = json.loads((folder / "metrics.json").read_text())["detectors"]
    assert [d["step"] for d in first] == [d["step"] for d in data["detectors"]]


def test_episode_export(tmp_path, highway_short, cache_dir) -> None:
    out = tmp_path / "ep.csv"
    cli(
        "episode",
        "--env",
        str(highway_short),
        "--seed",
        "7",
        "--attack",
        "ramp",
        "--rate",
        "0.2",
        "--onset",
        "5",
        "--out",
        str(out),
        cache=cache_dir,
    )
    frame = pd.read_csv(out)
    assert frame["t"].iloc[0] == 0
    first = frame.index[frame["label"] == 1][0]
    assert frame["t"][first] >= 5 and frame["t"][first - 1] < 5
    assert {"gnss_e", "true_e", "offset_e", "label"} <= set(frame)
    assert json.loads(out.with_suffix(".csv.json").read_text())["seed"] == 7


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["run", "--detector", "nope"], "unknown detector 'nope'; known:"),
        (["run", "--rate", "0"], "must be > 0"),
        (["run", "--rate", "nan"], "not a finite number"),
        (["run", "--cap", "-1"], "must be >= 0"),
        (["run", "--episodes", "0"], "must be >= 1"),
        (["run", "--env", "moon"], "unknown scenario 'moon'; known:"),
        (["run", "--attack", "laser"], "unknown attack"),
        (["run", "--profile", "military"], "unknown sensor profile"),
        (["run", "--out", "/proc/spoofbench-run"], "cannot write"),
        (["episode", "--onset", "1e6", "--attack", "ramp", "--out", "x.csv"], "onset"),
    ],
)
def test_bad_input_is_one_line(args, needle, tmp_path, cache_dir) -> None:
    proc = cli(*args, cache=cache_dir, check=False)
    assert proc.returncode == 2
    err = proc.stderr.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    assert needle in err

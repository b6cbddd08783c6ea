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
        "before_off_road",
        "margin_s",
        "before_lane_exit",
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
        (["run", "--detector", "mine"], "an entry point in 'spoofbench.detectors'"),
        (["run", "--attack", "zigzag"], "a family of your own needs --plugin FILE.py"),
        (["run", "--plugin", "nowhere/mine.py"], "--plugin nowhere/mine.py: no such file"),
        (["eval", "av-gps", "--plugin", "nowhere/x.py"], "--plugin nowhere/x.py: no such file"),
        (["detectors", "--plugin", "no_such_mod"], "no module named 'no_such_mod'"),
        (["check", "mine", "--plugin", "nowhere/x.py"], "--plugin nowhere/x.py: no such file"),
        (["run", "--param", "nope.k=1"], "--param nope.KEY: unknown detector 'nope'; known:"),
        (
            ["run", "--detector", "cusum", "--param", "cusum.kk=1"],
            "--param cusum.kk: detector 'cusum' has no parameter 'kk'; its parameters: k, ",
        ),
        (
            ["run", "--detector", "cusum", "--param", "cusum.k=fast"],
            "--param cusum.k=\"fast\": detector 'cusum' takes a number for k, not a string; "
            "its parameters: k, ",
        ),
        (
            ["run", "--detector", "cusum", "--param", "nis.window=3"],
            "detector 'nis' is not in this run (its detectors: cusum); add it with --detector +nis",
        ),
        (["run", "--param", "ramp.foo=1"], "attack 'ramp' has no option 'foo'; its options: rate"),
        (["run", "--param", "attack.rate=fast"], "attack 'ramp' takes a number for rate"),
        (["run", "--param", "ramp.rate=0.2", "--rate", "0.3"], "are both given; give one"),
        (["run", "--param", "k=1"], "is not NAME.KEY=VALUE"),
        (["run", "--detector", "+cusum"], "--detector cusum is given twice"),
        (["run", "--threshold", "median"], "invalid choice: 'median'"),
        (["run", "--config", "nowhere/config.json"], "--config nowhere/config.json: no such file"),
    ],
)
def test_bad_input_is_one_line(args, needle, tmp_path, cache_dir) -> None:
    proc = cli(*args, cache=cache_dir, check=False)
    assert proc.returncode == 2
    err = proc.stderr.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    assert needle in err


# -- choosing, tuning and rerunning ---------------------------------------------------------
def parsed_config(*argv: str):
    from spoofbench.cli import build_parser
    from spoofbench.commands.run import config_from_args

    return config_from_args(build_parser().parse_args(["run", *argv]))[0]


def test_detector_plus_param_and_threshold_options() -> None:
    from spoofbench.detectors import builtin_detectors

    assert parsed_config().detectors == ()
    assert parsed_config("--detector", "cusum").detectors == ("cusum",)
    plus = parsed_config("--detector", "+lstm", "--param", "cusum.k=0.3")
    assert plus.detectors == (*builtin_detectors(), "lstm")
    assert plus.params == {"cusum": {"k": 0.3}}
    assert parsed_config("--detector", "cusum", "--detector", "+nis").detectors == ("cusum", "nis")
    assert parsed_config("--threshold", "gamma").threshold_rule == "gamma"
    assert parsed_config().threshold_rule == "far"
    meander = parsed_config("--attack", "meander", "--param", "meander.period_s=20", "--rate", "1")
    assert meander.attack_options == {"period_s": 20, "rate": 1.0}
    assert parsed_config("--param", "attack.direction=longitudinal").attack_options == {
        "direction": "longitudinal"
    }


def test_help_documents_plus_param_plugin_and_config(capsys) -> None:
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for needle in (
        "--detector +NAME NAME in addition to the default set",
        "--param NAME.KEY=VALUE",
        "--plugin MODULE_OR_FILE.py",
        "--threshold {far,gamma}",
        "Options given beside --config override the recorded ones",
    ):
        assert needle in text, needle


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        ("{not json", "not valid JSON (line 1, column 2"),
        ("[1, 2]", "not a run's config (no 'options' table; found list)"),
        ('{"config": {}, "detectors": []}', "a run's metrics.json, not its config.json"),
        ('{"options": {"episodes": 2, "colour": "red"}}', "unknown option(s) colour"),
        ('{"options": {"episodes": "two"}}', "--episodes must be a whole number, got 'two'"),
        ('{"options": {"params": {"cusum": {"kk": 1}}}}', "cusum' has no parameter 'kk'"),
    ],
)
def test_config_that_is_not_a_runs_config_is_one_line(tmp_path, cache_dir, content, needle):
    path = tmp_path / "config.json"
    path.write_text(content)
    proc = cli("run", "--config", str(path), cache=cache_dir, check=False)
    assert proc.returncode == 2
    err = proc.stderr.strip()
    assert len(err.splitlines()) == 1 and err.startswith(f"spoofbench: error: --config {path}: ")
    assert needle in err, err


def test_rerun_from_config_reports_identical_then_differences(
    tmp_path, highway_short, cache_dir
) -> None:
    first = tmp_path / "run"
    cli(
        "run",
        "--env",
        str(highway_short),
        "--onset",
        "5",
        "--rate",
        "0.5",
        "--episodes",
        "2",
        "--calibration-hours",
        "0.05",
        "--detector",
        "cusum",
        "--detector",
        "null",
        "--param",
        "cusum.k=0.2",
        "--no-progress",
        "--out",
        str(first),
        cache=cache_dir,
    )
    config = json.loads((first / "config.json").read_text())
    assert config["options"]["params"] == {"cusum": {"k": 0.2}}
    assert config["options"]["detectors"] == ["cusum", "null"]
    same = cli("run", "--config", str(first / "config.json"), "--no-progress", cache=cache_dir)
    rerun = tmp_path / "run-rerun"
    assert f"run folder: {rerun}" in same.stdout
    assert f"rerun of {first / 'config.json'}: identical (2 detectors, every metric)" in same.stdout
    assert json.loads((rerun / "config.json").read_text())["options"]["out"] == str(rerun)

    changed = cli(
        "run",
        "--config",
        str(first),
        "--param",
        "cusum.k=0.5",
        "--json",
        cache=cache_dir,
    )
    data = json.loads(changed.stdout)
    assert data["folder"] == str(tmp_path / "run-rerun2")
    assert data["config"]["params"] == {"cusum": {"k": 0.5}}
    report = data["rerun"]["report"]
    assert report[0].endswith(f"{len(report) - 1} difference(s)") and len(report) > 1
    assert all(line.startswith("cusum ") for line in report[1:]), report
    recorded = json.loads((first / "metrics.json").read_text())["detectors"]
    old = next(d for d in recorded if d["name"] == "cusum")["threshold"]
    new = next(d for d in data["detectors"] if d["name"] == "cusum")["threshold"]
    assert old != new and f"cusum threshold: {old!r} -> {new!r}" in report


# -- one line instead of a traceback (issue 11) ---------------------------------------------
def _one_line(proc: subprocess.CompletedProcess, status: int = 2) -> str:
    err = proc.stderr.strip()
    assert proc.returncode == status, err
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    return err


def test_attack_toml_that_is_not_utf8_is_one_line(tmp_path, cache_dir) -> None:
    preset = tmp_path / "latin1.toml"
    preset.write_bytes(b'family = "ramp"\ndescription = "caf\xe9"\nrate = 0.2\nonset_s = 5\n')
    args = ("episode", "--attack", str(preset), "--out", str(tmp_path / "ep.csv"))
    err = _one_line(cli(*args, cache=cache_dir, check=False))
    assert f"{preset}: line 2: not UTF-8 (byte 0xe9)" in err and "re-save the file as UTF-8" in err
    # SPOOFBENCH_DEBUG=1 shows the developer the traceback, then the same line
    env = {**os.environ, "SPOOFBENCH_CACHE": str(cache_dir), "SPOOFBENCH_DEBUG": "1"}
    debug = subprocess.run([*SPOOFBENCH, *args], capture_output=True, text=True, env=env)
    assert debug.returncode == 2
    assert "Traceback (most recent call last)" in debug.stderr
    assert debug.stderr.strip().splitlines()[-1] == err


def test_episode_out_at_a_folder_is_one_line_before_simulating(tmp_path) -> None:
    folder = tmp_path / "out"
    folder.mkdir()
    cache = tmp_path / "cold-cache"
    err = _one_line(cli("episode", "--out", str(folder), cache=cache, check=False))
    assert err == (
        f"spoofbench: error: {folder}: is a folder; give a CSV file path for the episode, "
        f"e.g. {folder / 'episode.csv'}"
    )
    assert list(folder.iterdir()) == [] and not cache.exists()  # nothing simulated or written


PLUGIN = """
import numpy as np
from spoofbench.attacks import Ramp, register_attack

class Boom(Ramp):
    def magnitude(self, tau):
        raise KeyError("tau")

class Halves(Ramp):
    def magnitude(self, tau):
        return np.asarray(tau)[::2]

class Blank(Ramp):
    def magnitude(self, tau):
        return np.full_like(tau, np.nan)

register_attack("boom", Boom)
register_attack("halves", Halves)
register_attack("blank", Blank)
"""


@pytest.mark.parametrize(
    ("attack", "needle"),
    [
        ("boom", "attack 'boom' (myattacks.Boom): magnitude(tau) raised KeyError: 'tau'"),
        (
            "halves",
            "attack 'halves' (myattacks.Halves): magnitude(tau) returned shape (101,) for tau "
            "of shape (201,)",
        ),
        ("blank", "attack 'blank' (myattacks.Blank): offset is nan at t = 5 s"),
    ],
)
def test_a_broken_attack_plugin_is_one_line_naming_it(
    attack, needle, tmp_path, highway_short, cache_dir
) -> None:
    plugin = tmp_path / "myattacks.py"
    plugin.write_text(PLUGIN)
    proc = cli(
        "episode",
        *("--env", str(highway_short), "--plugin", str(plugin), "--attack", attack),
        *("--rate", "0.2", "--onset", "5", "--out", str(tmp_path / "ep.csv")),
        cache=cache_dir,
        check=False,
    )
    err = _one_line(proc)
    assert needle in err and "row" not in err  # the attack is blamed, not the data
    assert not (tmp_path / "ep.csv").exists()


@pytest.mark.usefixtures("interruptible")
def test_ctrl_c_while_the_command_line_is_read_is_one_line_and_130(tmp_path) -> None:
    """A real SIGINT while a --plugin imports (parse time, before the command runs)."""
    started = tmp_path / "started"
    plugin = tmp_path / "slow.py"
    plugin.write_text(
        f"import pathlib, time\npathlib.Path({str(started)!r}).touch()\ntime.sleep(60)\n"
    )
    import signal
    import time

    proc = subprocess.Popen(
        [*SPOOFBENCH, "detectors", "--plugin", str(plugin)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 60
    while not started.exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert started.exists(), proc.communicate()[1]
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert err.strip() == "spoofbench: interrupted"


def test_a_folder_at_the_cache_file_path_is_one_line(tmp_path, highway_short) -> None:
    from spoofbench.world import load_scenario, trajectory_path

    cache = tmp_path / "cache"
    path = trajectory_path(load_scenario(highway_short), 3, cache)
    path.mkdir(parents=True)
    proc = cli(
        "episode",
        *("--env", str(highway_short), "--seed", "3", "--out", str(tmp_path / "ep.csv")),
        cache=cache,
        check=False,
    )
    err = _one_line(proc)
    assert f"{path}: a folder sits where this trajectory cache file goes; remove it" in err
    assert path.is_dir()

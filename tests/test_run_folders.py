"""Run folders that never lie: written whole and renamed into place, locked, named by the
full config, never a user's folder, and nothing left by a failed run (issue 11, item 1);
implausible run options refused with their estimate (item 5)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from spoofbench.atomic import (
    RUN_FILES,
    RunFolderWriter,
    RunInterrupted,
    check_target,
    leftovers,
    lock_path,
    recover,
    run_ids,
)
from spoofbench.errors import ConfigError
from spoofbench.run_config import (
    COST_LIMIT_S,
    RunConfig,
    check_plausible,
    estimate_cost,
)
from spoofbench.runner import run

pytestmark = pytest.mark.filterwarnings("ignore::spoofbench.scoring.CalibrationWarning")


def _fake_run(folder: Path, tag: str) -> None:
    """The four files of a run, each saying ``tag`` (a folder the writer must treat as a
    run folder: it has a run's config.json)."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "config.json").write_text(json.dumps({"options": {}, "tag": tag}))
    for name in RUN_FILES[1:]:
        (folder / name).write_text(tag)


def _tags(folder: Path) -> set[str]:
    config = json.loads((folder / "config.json").read_text())["tag"]
    return {config, *((folder / n).read_text() for n in RUN_FILES[1:])}


def _beside(target: Path) -> list[str]:
    """Everything beside ``target`` that belongs to its writers (temp, set-aside, lock)."""
    return sorted(p.name for p in target.parent.iterdir() if p.name != target.name)


def test_a_run_replaces_the_previous_one_only_when_complete(tmp_path):
    target = tmp_path / "run"
    _fake_run(target, "old")
    with RunFolderWriter(target) as writer:
        assert lock_path(target).exists()
        with writer.publish() as tmp:
            assert tmp.parent == tmp_path and tmp.name.startswith("run.tmp-")
            _fake_run(tmp, "new")
            assert _tags(target) == {"old"}  # still the old result while the new is written
        assert _tags(target) == {"new"} and writer.published
    assert _beside(target) == []  # no temp, no set-aside folder, no lock


@pytest.mark.parametrize("interrupt", [RuntimeError("disk full"), KeyboardInterrupt()])
def test_a_failed_write_leaves_the_previous_result_or_nothing(tmp_path, interrupt):
    old, new = tmp_path / "old" / "run", tmp_path / "new" / "run"
    _fake_run(old, "old")
    for target in (old, new):
        writer = RunFolderWriter(target)
        with pytest.raises(type(interrupt)), writer, writer.publish() as tmp:
            _fake_run(tmp, "new")
            (tmp / "metrics.json").write_text("half")
            raise interrupt
        assert not writer.published
        assert _beside(target) == []
    assert _tags(old) == {"old"}
    assert not new.exists()  # no empty folder either


def test_a_second_writer_is_refused_in_one_line_naming_the_holder(tmp_path):
    target = tmp_path / "run"
    with RunFolderWriter(target):
        with pytest.raises(ConfigError) as err, RunFolderWriter(target):
            pass
        message = str(err.value)
        assert f"pid {os.getpid()} on {socket.gethostname()}" in message
        assert message.startswith(f"--out {target}: another spoofbench run is writing")
        assert "\n" not in message
    with RunFolderWriter(target):  # released: the next writer gets it
        pass


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_a_dead_writers_lock_and_leftovers_are_taken_over_a_live_or_remote_one_is_not(
    tmp_path,
):
    target = tmp_path / "run"
    _fake_run(target, "old")
    lock = lock_path(target)
    dead = {"pid": _dead_pid(), "host": socket.gethostname(), "started": "then"}
    lock.write_text(json.dumps(dead))
    _fake_run(tmp_path / f"run.tmp-{dead['pid']}-ab12", "half")
    with RunFolderWriter(target) as writer, writer.publish() as tmp:
        _fake_run(tmp, "new")
    assert _tags(target) == {"new"} and _beside(target) == []

    for holder in (
        {"pid": os.getpid(), "host": socket.gethostname(), "started": "now"},
        {"pid": dead["pid"], "host": "elsewhere.example", "started": "now"},
    ):
        lock.write_text(json.dumps(holder))
        with pytest.raises(ConfigError, match=f"pid {holder['pid']} on {holder['host']}"):
            RunFolderWriter(target).__enter__()
        assert json.loads(lock.read_text()) == holder  # left to its holder
    lock.write_text("")  # a writer killed between creating its lock and filling it
    os.utime(lock, (0, 0))
    with RunFolderWriter(target):
        pass
    assert not lock.exists()


def test_a_swap_cut_between_its_renames_is_undone_by_the_next_writer(tmp_path):
    target = tmp_path / "run"
    _fake_run(tmp_path / "run.old-4242-00ff", "old")  # the previous result, set aside
    _fake_run(tmp_path / "run.tmp-4242-00ff", "new")  # the new one, not yet in place
    assert len(leftovers(target)) == 2
    assert recover(target) == ["restored " + str(target) + " from run.old-4242-00ff",
                               "deleted run.tmp-4242-00ff"]  # fmt: skip
    assert _tags(target) == {"old"} and _beside(target) == []


def test_a_folder_that_is_not_a_run_is_never_written(tmp_path, monkeypatch):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "table.txt").write_text("my own table")
    (mine / "notes.md").write_text("my notes")
    with pytest.raises(ConfigError, match=r"holds files that are not a spoofbench run \(notes"):
        check_target(mine)
    (mine / "notes.md").unlink()  # only run file names, but no run's config.json
    with pytest.raises(ConfigError, match="no run's config.json"):
        check_target(mine)
    with pytest.raises(ConfigError, match="is a file, not a folder"):
        check_target(mine / "table.txt")
    empty = tmp_path / "empty"
    empty.mkdir()
    check_target(empty)  # an empty folder is fine, unless it is where the user works
    monkeypatch.chdir(empty)
    with pytest.raises(ConfigError, match="is the working folder or holds it"):
        check_target(empty)
    assert (mine / "table.txt").read_text() == "my own table"


def _config(**options) -> RunConfig:
    return RunConfig(
        **{"attack_options": {"rate": 0.5}, "detectors": ("cusum",), "episodes": 2, **options}
    )


def test_the_default_folder_name_holds_a_hash_of_every_option_that_changes_a_result():
    base = _config()
    assert base.run_name.startswith("highway-ramp-r0.5-seed0-")
    different = [
        _config(profile="rtk"),
        _config(detectors=("cusum", "nis")),
        _config(attack_options={"rate": 0.5, "onset_s": 20.0}),
        _config(calibration_hours=1.0),
        _config(target_far_per_hour=2.0),
        _config(threshold_rule="gamma"),
        _config(params={"cusum": {"k": 0.3}}),
        _config(detector_timeout_s=30.0),
    ]
    names = {base.run_name, *(c.run_name for c in different)}
    assert len(names) == 1 + len(different)
    same = [_config(), _config(workers=1, out="x", cache_dir="y", stream=True, force=True)]
    assert {c.run_name for c in same} == {base.run_name}


def test_implausible_rate_and_cost_are_refused_with_the_estimate_unless_forced():
    # highway: 901 frames per 90 s episode, two detectors
    def refuse(config: RunConfig, rate: float = 0.5, unit: str = "m/s") -> str:
        cost = estimate_cost(config, 901, 90.0, 2)
        with pytest.raises(ConfigError) as err:
            check_plausible(config, rate=rate, rate_unit=unit, cost=cost)
        check_plausible(  # --force runs it anyway
            replace(config, force=True), rate=rate, rate_unit=unit, cost=cost
        )
        assert "\n" not in str(err.value) and "--force" in str(err.value)
        return str(err.value)

    assert refuse(_config(), 1e300).startswith("--rate 1e+300: beyond the plausible 100 m/s")
    assert refuse(_config(), 20.0, "m/s²").startswith("--rate 20: beyond the plausible 10 m/s²")
    hours = refuse(_config(calibration_hours=1e7))
    assert hours.startswith("--calibration-hours 1e+07: about 3.6e+11 frames")
    assert "h of work" in hours
    assert refuse(_config(episodes=100_000)).startswith("--episodes 100000: about 1.8e+08 frames")
    # the default run and a long study are plausible
    for config in (RunConfig(), _config(episodes=100, calibration_hours=20.0)):
        cost = estimate_cost(config, 901, 90.0, 8)
        assert 0 < cost.seconds < COST_LIMIT_S
        check_plausible(config, rate=100.0, rate_unit="m/s", cost=cost)


def _fail_at(stage: str, exc: BaseException):
    """A run's log that raises ``exc`` when the run reaches ``stage``."""

    def log(message: str) -> None:
        if message.startswith(stage):
            raise exc

    return log


def test_a_refused_or_failed_run_leaves_nothing(tmp_path, highway_short, cache_dir):
    out = tmp_path / "runs" / "x"
    with pytest.raises(ConfigError, match="--rate 1e"):
        run(_config(env=str(highway_short), attack_options={"rate": 1e300}, out=str(out)))
    assert not out.parent.exists()  # refused before touching the disk
    config = _config(
        env=str(highway_short), calibration_hours=0.02, out=str(out), cache_dir=str(cache_dir)
    )
    for stage, exc in (("building", KeyboardInterrupt()), ("writing", RuntimeError("disk"))):
        with pytest.raises(RunInterrupted if isinstance(exc, KeyboardInterrupt) else RuntimeError):
            run(config, progress=False, log=_fail_at(stage, exc))
        assert not out.exists() and _beside(out) == []  # no folder, no temp, no lock


def test_ctrl_c_while_the_folder_is_written_keeps_the_previous_run(
    tmp_path, highway_short, cache_dir
):
    out = tmp_path / "run"
    config = _config(env=str(highway_short), calibration_hours=0.02, out=str(out),
                     cache_dir=str(cache_dir))  # fmt: skip
    first = run(config, progress=False)
    ids = run_ids(out)
    assert set(ids.values()) == {first.run_id} and len(first.run_id) == 16

    with pytest.raises(RunInterrupted) as stop:
        run(config, progress=False, log=_fail_at("writing", KeyboardInterrupt()))
    assert not stop.value.published
    assert run_ids(out) == ids and _beside(out) == []
    second = run(config, progress=False)
    assert set(run_ids(out).values()) == {second.run_id} != {first.run_id}


def test_the_cli_refuses_in_one_line_and_takes_force_and_detector_timeout(
    tmp_path, monkeypatch, capsys
):
    from spoofbench.cli import build_parser, main
    from spoofbench.commands.run import config_from_args

    monkeypatch.chdir(tmp_path)
    (tmp_path / "config.json").write_text('{"mine": true}')
    (tmp_path / "table.txt").write_text("my table")
    for argv, needle in (
        (["--rate", "1e300"], "--rate 1e+300: beyond the plausible 100 m/s"),
        (["--calibration-hours", "1e7"], "--calibration-hours 1e+07: about 3.6e+11 frames"),
        (["--out", "."], "holds config.json, table.txt but no run's config.json"),
    ):
        assert main(["run", "--detector", "cusum", *argv]) == 2
        err = capsys.readouterr().err
        assert needle in err and err.count("\n") == 1, err
    with pytest.raises(SystemExit) as exit_:
        main(["run", "--detector-timeout", "0"])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and "--detector-timeout: '0' must be > 0" in err
    assert (tmp_path / "table.txt").read_text() == "my table"
    args = build_parser(["run"]).parse_args(
        ["run", "--rate", "1e300", "--force", "--detector-timeout", "30"]
    )
    config, _ = config_from_args(args)
    assert config.force and config.detector_timeout_s == 30.0
    assert config_from_args(build_parser(["run"]).parse_args(["run"]))[0].force is False


def test_a_cache_dir_that_is_a_file_is_refused_before_any_work(tmp_path):
    from spoofbench.errors import ConfigError
    from spoofbench.run_config import RunConfig

    not_a_folder = tmp_path / "cache"
    not_a_folder.write_text("mine")
    with pytest.raises(ConfigError) as info:
        RunConfig(cache_dir=str(not_a_folder))
    assert str(info.value).startswith(f"--cache-dir {not_a_folder}: is a file")
    assert not_a_folder.read_text() == "mine"

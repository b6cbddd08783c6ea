"""The leaderboard: entries built from a sweep folder, the ranking, the pages, bad input.

The sweep folder is hand-made in the sweep's format (tests/leaderboard_data.py); the
detectors are real (built-ins and tests/leaderboard_plugin.py), and so are their
conformance checks and latencies.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import leaderboard_plugin  # noqa: F401  (registers toy-bound, flaky, cheat)
import pandas as pd
import pytest
from leaderboard_data import FLAGGED_ORDER, HONEST_ORDER, SHARES, make_sweep

from spoofbench.cli import main
from spoofbench.errors import ConfigError, DataError
from spoofbench.leaderboard import load_entries, rank_entries, read_sweep, validate_entry
from spoofbench.leaderboard.board import refresh
from spoofbench.leaderboard.entries import av_gps_metrics, read_av_gps, resolve_detector

REPO = Path(__file__).resolve().parents[1]
PLUGIN = str(Path(__file__).with_name("leaderboard_plugin.py"))


@pytest.fixture(scope="module")
def board(tmp_path_factory):
    """The toy sweep's board, built once (every entry's check and latency run once)."""
    results = tmp_path_factory.mktemp("results")
    sweep = make_sweep(results)
    return sweep, results, refresh(sweep, results)


def copy_board(board, tmp_path: Path) -> tuple[Path, Path]:
    """A private copy of the built board (entries included) to change."""
    _, results, _ = board
    shutil.copytree(results, tmp_path / "results")
    return tmp_path / "results" / "sweeps" / "toy", tmp_path / "results"


def test_ranking_is_mdr_then_delay_with_the_bound_apart_and_flagged_last(board):
    _, _, published = board
    b = published.board
    assert [r.name for r in b.ranked] == HONEST_ORDER
    assert [r.name for r in b.flagged] == FLAGGED_ORDER
    assert [r.name for r in b.bounds] == ["toy-bound"] and b.bounds[0].rank is None
    ranks = [r.rank for r in [*b.ranked, *b.flagged]]
    assert ranks == list(range(1, len(ranks) + 1))
    flags = {r.name: r.flags for r in b.flagged}
    assert flags["flaky"] == ["failed check (determinism)"]
    assert flags["cheat"] == ["beats the bound"]
    # Flagged entries have better numbers than every honest one, and still rank after.
    assert all(f.key < h.key for f in b.flagged for h in b.ranked)


def test_entries_hold_the_sweeps_numbers(board):
    sweep_dir, _, published = board
    sweep = read_sweep(sweep_dir)
    entries = {name: json.loads(path.read_text()) for name, path in published.entries.items()}
    assert set(entries) == set(SHARES)
    cusum = entries["cusum"]
    for family, metrics in cusum["synthetic"].items():
        rows = sweep.curves[
            (sweep.curves["detector"] == "cusum")
            & (sweep.curves["family"] == family)
            & (sweep.curves["velocity"] == "consistent")
        ]
        mdr = sweep.mdr[
            (sweep.mdr["detector"] == "cusum")
            & (sweep.mdr["family"] == family)
            & (sweep.mdr["velocity"] == "consistent")
        ]["mdr"]
        assert metrics["mdr"] == float(mdr.iloc[0])
        got = {float(r): d for r, d in metrics["median_delay_s_at"].items()}
        assert got == dict(zip(rows["rate"], rows["median_delay_s"], strict=True))
        got = {float(r): d for r, d in metrics["detection_rate_at"].items()}
        assert got == dict(zip(rows["rate"], rows["detection_rate"], strict=True))
    assert cusum["version"].startswith("spoofbench ") and len(cusum["config_hash"]) == 8
    assert cusum["track"] == {"av_gps": "normal", "velocity": "consistent"}
    assert cusum["check"] == {"passed": True, "failures": []}
    assert cusum["step_latency_us"] > 0 and cusum["training_protocol"] is None
    assert entries["toy-bound"]["is_bound"] and entries["toy-bound"]["av_gps"] is None
    assert entries["cheat"]["beats_bound"] and not entries["cusum"]["beats_bound"]
    assert entries["cheat"]["bound_beaten_in"][0].startswith("highway/automotive/ramp/")
    assert entries["flaky"]["check"]["failures"][0]["check"] == "determinism"
    for entry in entries.values():
        assert validate_entry(entry, "test") == entry


def test_detection_before_harm_is_a_column_read_at_the_delays_rate(board):
    sweep_dir, results, published = board
    sweep = read_sweep(sweep_dir)
    cusum = json.loads(published.entries["cusum"].read_text())["synthetic"]["ramp"]
    rows = sweep.curves[
        (sweep.curves["detector"] == "cusum")
        & (sweep.curves["family"] == "ramp")
        & (sweep.curves["velocity"] == "consistent")
    ]
    got = {float(r): v for r, v in cusum["before_harm_at"].items()}
    assert got == dict(zip(rows["rate"], rows["before_harm"], strict=True))
    score = published.board.rank_of("cusum").families["ramp"]
    at = rows[rows["rate"] == score.delay_rate].iloc[0]
    assert score.before_harm == at["before_harm"]
    assert score.harm_margin_s == at["median_harm_margin_s"]
    text = (results / "leaderboard.md").read_text()
    head = next(line for line in text.splitlines() if line.startswith("| rank"))
    assert "ramp before harm" in head
    row = next(line for line in text.splitlines() if "[cusum]" in line)
    assert f"{100 * at['before_harm']:.0f} % (+{at['median_harm_margin_s']:.1f} s)" in row


def test_null_mdr_ranks_last_and_shows_beyond_the_grid(board):
    _, results, published = board
    null = published.board.rank_of("null")
    assert null.families["ramp"].mdr is None and null.missed_share == 1.0
    row = next(
        line for line in (results / "leaderboard.md").read_text().splitlines() if "[null]" in line
    )
    assert "> 1 |" in row and "> 0.2 |" in row


def test_markdown_puts_the_bound_row_first_and_links_what_exists(board):
    _, results, _ = board
    text = (results / "leaderboard.md").read_text()
    table = [line for line in text.splitlines() if line.startswith("| ")]
    assert table[2].startswith("| bound (not ranked) | [toy-bound]")
    assert table[3].startswith("| 1 | [cusum]")
    for link in pd.Series(text.split("](")[1:]).str.split(")").str[0]:
        assert (results / link).is_file(), link
    assert "No figures under" in text  # this sweep drew none


def test_a_rerun_reuses_checks_and_gives_the_same_bytes(board, tmp_path):
    sweep_dir, results = copy_board(board, tmp_path)

    def files() -> dict[Path, bytes]:
        return {p.relative_to(results): p.read_bytes() for p in results.rglob("*") if p.is_file()}

    refresh(sweep_dir, results)  # the pages name the folders: write them at this place
    before = files()
    refresh(sweep_dir, results)
    assert files() == before  # entries (check and latency reused) and both pages
    # A check is reused only while the code that ran it is the code now.
    path = results / "leaderboard" / "entries" / "flaky.json"
    entry = json.loads(path.read_text())
    doctored = {**entry, "check": {"passed": True, "failures": []}}
    path.write_text(json.dumps(doctored))
    assert refresh(sweep_dir, results).board.rank_of("flaky").flags == []  # reused as written
    path.write_text(json.dumps({**doctored, "source": {**entry["source"], "code": "stale"}}))
    assert refresh(sweep_dir, results).board.rank_of("flaky").flags == [
        "failed check (determinism)"
    ]
    # What --rebuild does for every entry, a submission does for its own: run it again.
    path.write_text(json.dumps(doctored))
    assert refresh(sweep_dir, results, fresh=("flaky",)).board.rank_of("flaky").flags != []


def test_the_truthful_track_ranks_its_own_cells(board, tmp_path):
    sweep_dir, results = copy_board(board, tmp_path)
    published = refresh(sweep_dir, results, velocity="truthful")
    assert published.board.families == ["ramp"]
    assert {
        e["track"]["velocity"] for e in load_entries(results / "leaderboard" / "entries").values()
    } == {"truthful"}
    # Every honest entry has the same truthful numbers: the order falls to the names.
    names = [r.name for r in published.board.ranked]
    assert names == sorted(names)


def test_an_entry_that_dominates_never_ranks_below():
    def entry(name: str, ramp: float | None, drift: float | None) -> dict:
        rates = {"ramp": ["0.05", "0.2", "1"], "drift": ["0.01", "0.05", "0.2"]}
        synthetic = {
            f: {
                "mdr": m,
                "median_delay_s_at": dict.fromkeys(rates[f], 5.0),
                "detection_rate_at": dict.fromkeys(rates[f], 1.0),
            }
            for f, m in (("ramp", ramp), ("drift", drift))
        }
        return {
            "name": name,
            "is_bound": False,
            "synthetic": synthetic,
            "check": {"passed": True, "failures": []},
            "beats_bound": False,
        }

    # An MDR is always one of the family's rates (or None).
    ramps, drifts = [0.05, 0.2, 1.0, None], [0.01, 0.05, 0.2, None]
    entries = [entry(f"d{i}-{j}", a, b) for i, a in enumerate(ramps) for j, b in enumerate(drifts)]
    order = [r.name for r in rank_entries(entries).ranked]
    by_name = {e["name"]: e for e in entries}

    def le(x: float | None, y: float | None) -> bool:
        return y is None or (x is not None and x <= y)

    for a in entries:
        for b in entries:
            sa, sb = a["synthetic"], b["synthetic"]
            if all(le(sa[f]["mdr"], sb[f]["mdr"]) for f in sa) and a is not b:
                strictly = any(sa[f]["mdr"] != sb[f]["mdr"] for f in sa)
                if strictly:
                    assert order.index(a["name"]) < order.index(b["name"]), (a, b)
    assert by_name[order[-1]]["synthetic"]["ramp"]["mdr"] is None


def test_av_gps_metrics_come_from_results_json():
    results = read_av_gps(REPO / "results" / "av-gps" / "results.json")
    normal = av_gps_metrics(results, "cusum", "normal")
    blind = av_gps_metrics(results, "cusum", "quality-blind")
    assert set(normal) == {"D2", "D3"}
    rows = {
        (block["dataset"], block["track"]): next(
            d for d in block["detectors"] if d["detector"] == "cusum"
        )
        for block in results["results"]
    }
    assert normal["D2"]["f1"] == rows[("2", "normal")]["metrics"]["f1"]
    assert blind["D3"]["roc_auc"] == rows[("3", "blind")]["metrics"]["roc_auc"]
    assert av_gps_metrics(results, "no-such-detector", "normal") == {"D2": None, "D3": None}
    assert av_gps_metrics(None, "cusum", "normal") == {}


def test_module_class_resolves_and_registers_once():
    cls = resolve_detector("leaderboard_plugin:Speedy")
    assert cls.name == "speedy" and resolve_detector("leaderboard_plugin:Speedy") is cls
    assert resolve_detector("speedy") is cls
    with pytest.raises(ConfigError, match="no Detector subclass 'Nope'"):
        resolve_detector("leaderboard_plugin:Nope")
    with pytest.raises(ConfigError, match="unknown detector|no detector"):
        resolve_detector("no-such-detector")


def _cli_error(args: list[str], capsys) -> str:
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def test_bad_sweep_folders_are_one_line(board, tmp_path, capsys):
    sweep_dir, results = copy_board(board, tmp_path)
    args = ["leaderboard", "--sweep", str(sweep_dir), "--out", str(results)]
    meta = json.loads((sweep_dir / "sweep.json").read_text())
    (sweep_dir / "sweep.json").write_text(json.dumps({**meta, "format": 99}))
    assert "incompatible version" in _cli_error(args, capsys)
    (sweep_dir / "sweep.json").write_text(json.dumps(meta))
    mdr = pd.read_csv(sweep_dir / "mdr.csv", keep_default_na=False)
    mdr.drop(columns=["horizon_s"]).to_csv(sweep_dir / "mdr.csv", index=False)
    assert "lacks column(s) horizon_s" in _cli_error(args, capsys)
    mdr.assign(p="abc").to_csv(sweep_dir / "mdr.csv", index=False)
    assert "'abc' is not a positive number" in _cli_error(args, capsys)
    (sweep_dir / "mdr.csv").unlink()
    assert "the sweep has not finished" in _cli_error(args, capsys)
    assert "no such folder" in _cli_error(["leaderboard", "--sweep", str(tmp_path / "x")], capsys)


def test_bad_entries_and_tracks_are_one_line(board, tmp_path, capsys):
    sweep_dir, results = copy_board(board, tmp_path)
    args = ["leaderboard", "--sweep", str(sweep_dir), "--out", str(results)]
    path = results / "leaderboard" / "entries" / "cusum.json"
    entry = json.loads(path.read_text())
    path.write_text(json.dumps({**entry, "format": 0}))
    assert "cusum.json: format 0" in _cli_error(args, capsys)
    path.write_text(json.dumps({**entry, "beats_bound": "no"}))
    assert "beats_bound is a str" in _cli_error(args, capsys)
    path.write_text("{")
    assert "cusum.json: not readable JSON" in _cli_error(args, capsys)
    path.write_text(json.dumps(entry))
    curves = pd.read_csv(sweep_dir / "curves.csv", keep_default_na=False)
    curves[curves["velocity"] == "truthful"].to_csv(sweep_dir / "curves.csv", index=False)
    assert "--velocity consistent: the sweep" in _cli_error(
        [*args, "--velocity", "consistent"], capsys
    )
    with pytest.raises(DataError, match="not JSON object|not a JSON object"):
        validate_entry([], "x")


def test_the_command_prints_the_ranking_and_shows_av_gps(board, tmp_path, capsys):
    sweep_dir, results = copy_board(board, tmp_path)
    av_gps = REPO / "results" / "av-gps" / "results.json"
    args = ["leaderboard", "--sweep", str(sweep_dir), "--out", str(results)]
    assert main([*args, "--av-gps", str(av_gps)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split()[:2] == ["bound", "toy-bound"]
    assert [line.split()[1] for line in out[1:5]] == HONEST_ORDER
    assert "[beats the bound]" in out[5] and out[-1].startswith("wrote ")
    assert not math.isnan(float(out[1].split()[0]))
    text = (results / "leaderboard.md").read_text()
    assert f"--av-gps {av_gps}" in text  # the line that regenerates it says so
    head = next(line for line in text.splitlines() if line.startswith("| rank |"))
    cusum = next(line for line in text.splitlines() if "[cusum]" in line)
    column = head.split(" | ").index("AV-GPS D3 F1")
    f1 = av_gps_metrics(read_av_gps(av_gps), "cusum", "normal")["D3"]["f1"]
    assert cusum.split(" | ")[column] == f"{f1:.3f}"


def test_submitting_a_detector_of_the_sweep_rebuilds_its_entry_only(board, tmp_path, capsys):
    sweep_dir, results = copy_board(board, tmp_path)
    curves = (sweep_dir / "curves.csv").read_bytes()
    args = ["leaderboard", "submit", "--detector", "cusum", "--sweep", str(sweep_dir)]
    assert main([*args, "--out", str(results)]) == 0
    out = capsys.readouterr().out
    assert "cusum: rank 1 of 6, honest" in out and "<- yours" in out
    assert (sweep_dir / "curves.csv").read_bytes() == curves  # nothing rescored
    assert "is in the sweep already" in _cli_error([*args, "-p", "k=0.3"], capsys)
    assert "has no such parameter" in _cli_error([*args, "-p", "nope=1"], capsys)


TINY_SUITE = """\
description = "the leaderboard test's sweep: one short drive, two ramp rates"
scenarios = [{scenario!r}]
velocities = ["consistent"]
seeds = [0]
episodes = 2
detectors = ["cusum"]
calibration_hours = 0.03
target_far_per_hour = 1.0

[[attacks]]
attack = "ramp"
rates = [0.5, 2.0]
"""


@pytest.mark.filterwarnings("ignore:.*cannot resolve")
def test_submit_scores_only_the_new_detectors_cells_and_ranks_it(
    tmp_path, highway_short, cache_dir, capsys
):
    """A real (tiny) sweep, then a user's module:Class submitted to it: its cells are
    computed through the sweep's code, every earlier cell is left as it was, and the
    board ranks it."""
    from spoofbench.sweep import run_sweep

    suite = tmp_path / "tiny.toml"
    suite.write_text(TINY_SUITE.format(scenario=str(highway_short)))
    results = tmp_path / "results"
    folder = results / "sweeps" / "tiny"
    run_sweep(str(suite), out=folder, workers=1, progress=False, cache_dir=str(cache_dir))
    before = {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in (folder / "cells").iterdir()}
    assert len(before) == 2  # cusum at two rates
    args = ["leaderboard", "submit", "--detector", "leaderboard_plugin:Speedy"]
    args += ["--sweep", str(folder), "--out", str(results), "--cache-dir", str(cache_dir)]
    assert main([*args, "--workers", "1", "--no-progress"]) == 0
    out = capsys.readouterr().out
    after = {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in (folder / "cells").iterdir()}
    assert {k: after[k] for k in before} == before and len(after) == 4
    sweep = read_sweep(folder)
    assert sweep.detectors == ["cusum", "speedy"]
    assert sorted(sweep.curves[sweep.curves["detector"] == "speedy"]["rate"]) == [0.5, 2.0]
    entry = load_entries(results / "leaderboard" / "entries")["speedy"]
    assert entry["check"]["passed"] and entry["version"].startswith("script ")
    assert set(entry["synthetic"]["ramp"]["median_delay_s_at"]) == {"0.5", "2"}
    row = published_rank(out, "speedy")
    assert row.startswith("speedy: rank ") and row.endswith(" of 2, honest")
    assert (
        "(sweeps/tiny/figures/ramp-consistent-delay.png)"
        in (results / "leaderboard.md").read_text()
    )


def published_rank(out: str, name: str) -> str:
    return next(line for line in out.splitlines() if line.startswith(f"{name}: rank "))

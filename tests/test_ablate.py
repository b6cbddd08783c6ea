"""``spoofbench ablate``: the grid, sharing of the adopted cell, resuming, corrupt cells,
the paper's table layout, and the command line (tiny budgets on a 20 s highway)."""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict, fields
from pathlib import Path

import numpy as np
import pytest

from spoofbench.cli import main
from spoofbench.errors import ConfigError
from spoofbench.learned.ablation import (
    DEFAULTS,
    TABLES,
    Ablation,
    CellStore,
    cells,
    grid,
    parse_tables,
    render_markdown,
    render_table,
    run_ablation,
    unique_jobs,
)
from spoofbench.learned.jobs import TrainJob
from spoofbench.scoring import STEP_METRICS

TINY = dict(episodes=2, val_episodes=1, attacked_per_seed=1, epochs=1, patience=1)


def _differences(a: TrainJob, b: TrainJob) -> set[str]:
    return {f.name for f in fields(TrainJob) if getattr(a, f.name) != getattr(b, f.name)}


def test_grid_is_one_factor_at_a_time_and_shares_the_adopted_cell() -> None:
    base = TrainJob("liquid-ho", **TINY)
    rows = grid(base, ["all"])
    assert [sum(r.table == t for r in rows) for t in TABLES] == [4, 3, 11]
    adopted = {r.job for r in rows if r.adopted}
    assert len(adopted) == 1 and sum(r.adopted for r in rows) == 5  # 1 + 1 + 3 groups
    center = adopted.pop()
    assert {k: getattr(center, k) for k in DEFAULTS} == DEFAULTS
    assert center.episodes == 2 and center.epochs == 1  # data/training options kept
    for row in rows:
        assert len(_differences(row.job, center)) == (0 if row.adopted else 1), row
    assert len(unique_jobs(rows)) == 14
    sens = [(r.group, r.label) for r in rows if r.table == "sensitivity"]
    assert sens[:4] == [("Window length L", v) for v in ("5", "10", "20", "30")]
    assert [v for g, v in sens if g == "τ_min"] == ["0.05", "0.10", "0.50", "1.00"]
    assert [r.job.window for r in rows if r.group == "Window length L"] == [5, 10, 20, 30]
    assert [r.job.inputs for r in rows if r.table == "inputs"] == [
        "full",
        "aux-only",
        "level-only",
        "level+first",
    ]
    blind = [r.job.inputs for r in grid(base, ["inputs"], blind=True)]
    assert blind == ["blind", "aux-only-blind", "level-only-blind", "level+first-blind"]


def test_parse_tables() -> None:
    assert parse_tables(None) == TABLES == parse_tables(["all", "inputs"])
    assert parse_tables(["sensitivity", "inputs"]) == ("inputs", "sensitivity")
    with pytest.raises(ConfigError, match="--table 'bogus'"):
        parse_tables(["bogus"])
    with pytest.raises(ConfigError, match="train liquid-ho, not lstm"):
        grid(TrainJob("lstm"), ["inputs"])


def _counting(monkeypatch) -> list[TrainJob]:
    """Record every training the ablation starts."""
    calls: list[TrainJob] = []
    real = cells.train_model

    def counted(job, *args, **kwargs):
        calls.append(job)
        return real(job, *args, **kwargs)

    monkeypatch.setattr(cells, "train_model", counted)
    return calls


@pytest.fixture(scope="module")
def base(highway_short) -> TrainJob:
    return TrainJob("liquid-ho", env=str(highway_short), **TINY)


@pytest.fixture(scope="module")
def finished(base, cache_dir, tmp_path_factory) -> tuple[Path, Ablation]:
    """An output folder holding the finished encoder table."""
    out = tmp_path_factory.mktemp("ablation")
    with pytest.MonkeyPatch.context() as mp:
        calls = _counting(mp)
        result = run_ablation(base, ["encoder"], out=out, test_episodes=1, cache_dir=cache_dir)
    assert [j.encoder for j in calls] == ["lstm", "gru", "liquid"]
    assert result.trained == 3 and result.reused == 0
    return out, result


@pytest.fixture
def resumed(finished, tmp_path, monkeypatch) -> tuple[Ablation, Path, list[TrainJob]]:
    """A copy of the finished folder to rerun in, and the trainings a rerun starts."""
    src, first = finished
    out = tmp_path / "out"
    shutil.copytree(src, out)
    return first, out, _counting(monkeypatch)


def test_cells_are_scored_on_the_test_split(finished) -> None:
    _, result = finished
    rec = result.adopted()
    assert rec["test_data"]["traffic_seeds"] == [0, 0]
    assert rec["test_data"]["sensor_seeds"][0] == 4_000_000
    assert rec["test"]["windows"] == 2 * (201 - DEFAULTS["window"] + 1)  # full windows only
    m = rec["test"]["metrics"]
    assert set(STEP_METRICS) <= set(m) and m["n"] == rec["test"]["windows"]
    assert m["tp"] + m["fn"] > 0 and m["tn"] + m["fp"] > 0
    assert 0.0 <= m["f1"] <= 1.0 and m["fnr"] == pytest.approx(m["fn"] / (m["fn"] + m["tp"]))


def test_resume_skips_finished_cells_and_recomputes_a_corrupt_one(resumed, base, cache_dir) -> None:
    first, out, calls = resumed
    again = run_ablation(base, ["encoder"], out=out, test_episodes=1, cache_dir=cache_dir)
    assert calls == [] and again.reused == 3 and again.trained == 0

    gru = next(r.job for r in first.rows if r.job.encoder == "gru")
    key = first.keys[gru]
    CellStore(out).path(key).write_text('{"key": "trunc')
    lstm = next(r.job for r in first.rows if r.job.encoder == "lstm")
    wrong = json.loads(CellStore(out).path(first.keys[lstm]).read_text())
    wrong["job"]["window"] = 99  # a file that does not belong to its key
    CellStore(out).path(first.keys[lstm]).write_text(json.dumps(wrong))
    messages: list[str] = []
    fixed = run_ablation(
        base, ["encoder"], out=out, test_episodes=1, cache_dir=cache_dir, say=messages.append
    )
    assert [j.encoder for j in calls] == ["lstm", "gru"]
    assert sorted(fixed.recomputed) == sorted([key, first.keys[lstm]]) and fixed.reused == 1
    assert len(messages) == 2 and all("recomputing" in m for m in messages)
    for job in (gru, lstm):  # same seed, same data: the same numbers again
        assert fixed.records[fixed.keys[job]]["test"] == first.records[first.keys[job]]["test"]
    assert CellStore(out).load(key, gru)[1] == "done"


def test_a_code_change_retrains_instead_of_reusing_stale_cells(
    resumed, base, cache_dir, monkeypatch
) -> None:
    first, out, calls = resumed
    monkeypatch.setattr(cells, "code_fingerprint", lambda: "edited-code")
    again = run_ablation(base, ["encoder"], out=out, test_episodes=1, cache_dir=cache_dir)
    assert len(calls) == 3 and again.reused == 0 and again.trained == 3
    assert set(again.keys.values()).isdisjoint(first.keys.values())
    for job, key in again.keys.items():  # same code underneath: the same numbers again
        assert again.records[key]["test"] == first.records[first.keys[job]]["test"]


def test_the_adopted_cell_is_shared_across_tables(resumed, base, cache_dir) -> None:
    first, out, calls = resumed
    both = run_ablation(base, ["inputs", "encoder"], out=out, test_episodes=1, cache_dir=cache_dir)
    assert [j.inputs for j in calls] == ["aux-only", "level-only", "level+first"]
    assert both.reused == 3 and both.trained == 3
    proposed = next(r for r in both.rows if r.label == "Proposed")
    liquid = next(r for r in both.rows if r.label == "Adaptive Liquid Encoder")
    assert both.keys[proposed.job] == both.keys[liquid.job] == first.keys[liquid.job]


def test_a_failing_cell_is_reported_and_the_others_go_on(resumed, base, cache_dir, monkeypatch):
    first, out, calls = resumed
    by_encoder = {r.job.encoder: r.job for r in first.rows}
    for encoder in ("lstm", "gru"):
        CellStore(out).path(first.keys[by_encoder[encoder]]).unlink()
    counted = cells.train_model

    def gru_breaks(job, *args, **kwargs):
        if job.encoder == "gru":
            raise RuntimeError("out of memory")
        return counted(job, *args, **kwargs)

    monkeypatch.setattr(cells, "train_model", gru_breaks)
    messages: list[str] = []
    again = run_ablation(
        base, ["encoder"], out=out, test_episodes=1, cache_dir=cache_dir, say=messages.append
    )
    gru, lstm = by_encoder["gru"], by_encoder["lstm"]
    key = first.keys[gru]
    assert again.failed == {
        key: f"cell {key} (full gru L=10 d_h=64 τ_min=0.1) failed to train: out of memory"
    }
    assert messages == [f"spoofbench ablate: {again.failed[key]}"]
    assert [j.encoder for j in calls] == ["lstm"] and again.trained == 1 and again.reused == 1
    # the other cells are exactly what they are without the failing one
    assert again.records[first.keys[lstm]]["test"] == first.records[first.keys[lstm]]["test"]
    assert not CellStore(out).path(key).exists()  # not stored: a rerun tries it again
    text = render_markdown(again)
    gru_line = next(ln for ln in text.splitlines() if ln.startswith("| GRU Replacement"))
    assert gru_line.count("error") == 6
    assert "**" in next(ln for ln in text.splitlines() if ln.startswith("| LSTM Replacement"))


def test_a_cell_whose_scores_are_not_finite_fails_to_score(resumed, base, cache_dir, monkeypatch):
    first, out, _ = resumed
    gru = next(r.job for r in first.rows if r.job.encoder == "gru")
    CellStore(out).path(first.keys[gru]).unlink()
    monkeypatch.setattr(
        cells, "predict_proba", lambda model, windows: np.full(len(windows), np.nan)
    )
    again = run_ablation(base, ["encoder"], out=out, test_episodes=1, cache_dir=cache_dir)
    message = again.failed[first.keys[gru]]
    assert (
        "failed to score: 'full gru L=10 d_h=64 τ_min=0.1' returned a non-finite score" in message
    )
    assert "(scoring)" in message and again.reused == 2


def _fake(rows_of: str, values: list[float]) -> Ablation:
    """An Ablation whose cells have F1 ``values`` (other metrics derived), no training."""
    rows = grid(TrainJob("liquid-ho"), [rows_of])
    jobs = unique_jobs(rows)
    keys = {job: f"k{i}" for i, job in enumerate(jobs)}
    records = {}
    for job, f1 in zip(jobs, values, strict=True):
        metrics = dict.fromkeys(STEP_METRICS, 0.5) | {
            "f1": f1,
            "far": 1 - f1,
            "roc_auc": float("nan"),
        }
        records[keys[job]] = {"job": asdict(job), "test": {"metrics": metrics}}
    return Ablation(rows, keys, records, {})


def test_rendered_tables_have_the_papers_rows_and_columns() -> None:
    text = render_table(_fake("inputs", [0.9, 0.7, 0.8, 0.6]), "inputs", "D")
    lines = text.splitlines()
    assert lines[0] == "| Dataset | Variant | F1↑ | FAR↓ | FNR↓ | Acc.↑ | Prec.↑ | ROC-AUC↑ |"
    assert [ln.split(" | ")[1] for ln in lines[2:]] == [
        "Proposed",
        "Auxiliary Evidence Only",
        "Residual Level Only",
        "Level + First Order",
    ]
    assert lines[2].startswith("| D | Proposed | **0.9000** | **0.1000** | ")
    assert lines[3].startswith("|  | Auxiliary Evidence Only | 0.7000 | 0.3000 | ")
    assert lines[2].endswith("| n/a |")

    enc = render_table(_fake("encoder", [0.5, 0.6, 0.4]), "encoder", "D").splitlines()
    assert enc[0].startswith("| Encoder | F1↑ |")
    assert [ln.split(" | ")[0] for ln in enc[2:]] == [
        "| LSTM Replacement",
        "| GRU Replacement",
        "| **Adaptive Liquid Encoder**",
    ]
    assert "**0.6000**" in enc[3]

    sens = _fake("sensitivity", [0.1 * i for i in range(1, 10)])
    lines = render_table(sens, "sensitivity", "D").splitlines()[2:]
    assert [ln.split(" | ")[:2] for ln in lines] == [
        ["| Window length L", "5"],
        ["| ", "10†"],
        ["| ", "20"],
        ["| ", "30"],
        ["| Hidden dimension d_h", "32"],
        ["| ", "64†"],
        ["| ", "128"],
        ["| τ_min", "0.05"],
        ["| ", "0.10†"],
        ["| ", "0.50"],
        ["| ", "1.00"],
    ]
    # the adopted cell (second job, F1 0.2) is the same number in every block
    assert [ln.split(" | ")[2] for ln in lines if "†" in ln] == ["0.2000"] * 3


def test_cli_reuses_cells_and_writes_readme_and_json(
    finished, highway_short, cache_dir, tmp_path, capsys
) -> None:
    src, first = finished
    out = tmp_path / "out"
    shutil.copytree(src, out)
    args = [
        "ablate",
        "--table",
        "encoder",
        "--env",
        str(highway_short),
        "--episodes",
        "2",
        "--val-episodes",
        "1",
        "--attacked-per-seed",
        "1",
        "--epochs",
        "1",
        "--patience",
        "1",
        "--test-episodes",
        "1",
        "--cache-dir",
        str(cache_dir),
        "--out",
        str(out),
        "--json",
    ]
    assert main(args) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["run"] == {"trained": 0, "reused": 3, "recomputed": [], "failed": {}}
    assert [r["label"] for r in summary["tables"]["encoder"]] == [
        "LSTM Replacement",
        "GRU Replacement",
        "Adaptive Liquid Encoder",
    ]
    assert summary["tables"]["encoder"][2]["metrics"] == first.adopted()["test"]["metrics"]
    assert "held-out synthetic test split" in summary["protocol"]
    readme = (out / "README.md").read_text()
    command = readme.split("```sh\n")[1].split("\n")[0]
    assert command.startswith("spoofbench ablate --on synthetic --env ")
    assert "--table encoder --test-episodes 1 --out " in command
    assert "| **Adaptive Liquid Encoder** |" in readme
    assert json.loads((out / "results.json").read_text())["command"] == command


@pytest.mark.parametrize(
    "bad, message",
    [
        (["--table", "bogus"], "spoofbench: error: --table 'bogus': give one of inputs, "),
        (["--epochs", "0"], "ablate: error: argument --epochs"),
    ],
)
def test_bad_options_are_one_line_errors(bad, message, tmp_path, capsys) -> None:
    try:
        code = main(["ablate", *bad, "--out", str(tmp_path)])
    except SystemExit as exc:
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1

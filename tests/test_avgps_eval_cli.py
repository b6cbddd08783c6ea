"""``spoofbench eval av-gps`` on the real D2/D3: tables, JSON, --out, protocol (a), errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from avgps_d1_standin import write_standin_d1
from avgps_support import D2, D3, needs_data
from detector_data import BreaksOnTest

from spoofbench.cli import main
from spoofbench.detectors import register_detector

pytestmark = needs_data


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory) -> str:
    """A data folder holding (links to) the verified D2 and D3, and no D1."""
    root = tmp_path_factory.mktemp("data")
    (root / "av-gps").mkdir()
    for path in (D2, D3):
        (root / "av-gps" / path.name).symlink_to(path.resolve())
    return str(root)


def _run(argv: list[str], capsys) -> tuple[int, str, str]:
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse errors and --help
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def test_tables_in_the_paper_format(data_dir: str, capsys) -> None:
    code, out, err = _run(
        [
            "eval",
            "av-gps",
            "--data-dir",
            data_dir,
            "--dataset",
            "3",
            "--detector",
            "quality",
            "--detector",
            "cusum",
        ],
        capsys,
    )
    assert code == 0, err
    lines = out.splitlines()
    assert "D3 · track: normal · protocol (b) · L = 10 · γ = 0.5" in lines
    assert any(line.startswith("D3 · track: quality-blind") for line in lines)
    assert (
        sum(
            line.startswith(
                "calibration: fit and thresholds on D2 normal stretches (rows 1706–3963, 3964–6889"
            )
            for line in lines
        )
        == 2
    )
    heading = next(line for line in lines if line.startswith("detector  "))
    assert heading.split() == [
        "detector",
        "kind",
        "threshold",
        "F1",
        "FAR",
        "FNR",
        "Acc",
        "Prec",
        "ROC-AUC",
        "PR-AUC",
        "note",
    ]
    ekf = next(line for line in lines if line.startswith("ekf-recorded  recorded"))
    assert ekf.split()[3:5] == ["0.9342", "0.0000"]
    rows = [
        line.split()[0] for line in lines if line.split()[1:2] in (["statistic"], ["probability"])
    ]
    assert rows == ["quality", "cusum", "quality", "cusum"]
    onsets = [
        line.split()
        for line in lines
        if line.startswith("ekf-recorded  13") or line.startswith("ekf-recorded  40")
    ]
    assert [o[1:7] for o in onsets[:2]] == [
        ["133", "(142)", "155", "(164)", "22", "22"],
        ["403", "(412)", "431", "(440)", "28", "29"],
    ]


def test_json_blind_track(data_dir: str, capsys) -> None:
    code, out, err = _run(
        [
            "eval",
            "av-gps",
            "--data-dir",
            data_dir,
            "--dataset",
            "3",
            "--detector",
            "quality",
            "--blind",
            "--json",
        ],
        capsys,
    )
    assert code == 0, err
    report = json.loads(out)
    assert report["tracks"] == ["blind"] and report["protocol"]["protocol"] == "b"
    assert report["protocol_choice"] == "auto: no D1 in the data folder"
    assert report["protocol"]["window"] == 10 and report["protocol"]["gamma"] == 0.5
    (result,) = report["results"]
    assert (
        result["track"] == "blind" and result["calibration"]["description"] == "D2 normal stretches"
    )
    ekf, quality = result["detectors"]
    assert round(ekf["metrics"]["f1"], 4) == 0.9342 and ekf["metrics"]["far"] == 0
    assert quality["metrics"]["f1"] == 0 and quality["metrics"]["roc_auc"] == 0.5
    assert report["command"] == (
        "spoofbench eval av-gps --protocol b --dataset 3 --detector quality --track blind"
    )


def test_out_writes_readme_and_json_reproducibly(data_dir: str, tmp_path: Path, capsys) -> None:
    out_dir = tmp_path / "av-gps"
    argv = [
        "eval",
        "av-gps",
        "--data-dir",
        data_dir,
        "--protocol",
        "b",
        "--track",
        "both",
        "--out",
        str(out_dir),
    ]
    code, out, err = _run(argv, capsys)
    assert code == 0, err
    readme = (out_dir / "README.md").read_text()
    results = json.loads((out_dir / "results.json").read_text())
    assert f"spoofbench eval av-gps --protocol b --track both --out {out_dir}" in readme
    for title in (
        "## D2 · track: normal",
        "## D2 · track: quality-blind",
        "## D3 · track: normal",
        "## D3 · track: quality-blind",
    ):
        assert any(line.startswith(title) for line in readme.splitlines())
    assert "| ekf-recorded | recorded | n/a |" in readme
    assert "| ekf-recorded | 133 (142) | 155 (164) | 22 |" in readme
    assert [(r["dataset"], r["track"]) for r in results["results"]] == [
        ("2", "normal"),
        ("2", "blind"),
        ("3", "normal"),
        ("3", "blind"),
    ]
    first = [(out_dir / n).read_bytes() for n in ("README.md", "results.json")]
    assert _run(argv, capsys)[0] == 0
    assert [(out_dir / n).read_bytes() for n in ("README.md", "results.json")] == first


def test_protocol_a_with_a_standin_d1(data_dir: str, tmp_path: Path, capsys) -> None:
    d1 = write_standin_d1(tmp_path / "d1.csv")
    code, out, err = _run(
        [
            "eval",
            "av-gps",
            "--data-dir",
            data_dir,
            "--d1",
            str(d1),
            "--seed",
            "5",
            "--detector",
            "quality",
            "--track",
            "normal",
            "--json",
        ],
        capsys,
    )
    assert code == 0, err
    report = json.loads(out)
    assert report["protocol"]["protocol"] == "a" and report["protocol_choice"] == "auto: D1 found"
    split = report["split"]
    assert split["seed"] == 5 and split["ratios"] == [21, 5, 3]
    assert [len(split[k]) for k in ("train", "validation", "test")] == [21, 5, 3]
    assert [r["dataset"] for r in report["results"]] == ["1", "2", "3"]
    assert report["results"][0]["info"]["segments"] == split["test"]
    code, text, _ = _run(
        [
            "eval",
            "av-gps",
            "--data-dir",
            data_dir,
            "--d1",
            str(d1),
            "--seed",
            "5",
            "--detector",
            "quality",
            "--track",
            "normal",
        ],
        capsys,
    )
    assert code == 0 and "D1 segment split (seed 5, ratios 21/5/3)" in text
    assert "D1 test segments · track: normal · protocol (a)" in text


def test_missing_data_is_one_line(tmp_path: Path, capsys) -> None:
    code, out, err = _run(["eval", "av-gps", "--data-dir", str(tmp_path), "--dataset", "3"], capsys)
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert "spoofbench data fetch av-gps" in err


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--dataset", "1", "--protocol", "b"], "only in protocol (a)"),
        (["--protocol", "a"], "spoofbench data fetch av-gps --only 1"),
        (["--detector", "bound"], "'bound' is a bound"),
        (["--detector", "nope"], "unknown detector 'nope'"),
        (["--dataset", "7"], "give 1, 2 or 3"),
        (["--gamma", "1.5"], "gamma=1.5"),
        (["--target-far", "0"], "must be > 0"),
        (["--blind", "--track", "normal"], "not allowed with argument"),
    ],
)
def test_bad_options_are_one_line(data_dir: str, args: list[str], needle: str, capsys) -> None:
    code, out, err = _run(["eval", "av-gps", "--data-dir", data_dir, *args], capsys)
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and needle in err, err


def test_help_documents_the_protocol(capsys) -> None:
    code, out, _ = _run(["eval", "av-gps", "--help"], capsys)
    assert code == 0
    for needle in (
        "--dataset",
        "--detector",
        "--blind",
        "--track",
        "--protocol",
        "--d1",
        "--target-far",
        "--thresholds",
        "--json",
        "--out",
        "--data-dir",
        "windows 133",
        "ekf-recorded",
    ):
        assert needle in out


def test_a_broken_detector_is_a_row_with_its_error_not_a_crash(data_dir: str, capsys) -> None:
    register_detector(BreaksOnTest.name, BreaksOnTest, overwrite=True)
    base = ["eval", "av-gps", "--data-dir", data_dir, "--dataset", "3", "--track", "normal"]
    code, out, err = _run([*base, "--detector", "cusum", "--json"], capsys)
    alone = json.loads(out)["results"][0]["detectors"]
    code, out, err = _run(
        [*base, "--detector", "breaks-on-test", "--detector", "cusum", "--json"], capsys
    )
    assert code == 0
    message = "detector 'breaks-on-test' failed to score: boom (scoring)"
    assert err == f"warning: {message}\n"
    rows = {d["detector"]: d for d in json.loads(out)["results"][0]["detectors"]}
    assert rows["breaks-on-test"]["error"] == message and rows["breaks-on-test"]["metrics"] == {}
    assert [rows[d["detector"]] for d in alone] == alone  # the other rows are untouched
    code, out, _ = _run([*base, "--detector", "breaks-on-test"], capsys)
    assert any(
        line.startswith("breaks-on-test") and f"error: {message}" in line
        for line in out.splitlines()
    )

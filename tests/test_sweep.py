"""``spoofbench sweep``: suites and their one-line errors, the grid, frozen thresholds,
one file per cell, resume, and the curves, MDR and figures read from the cells.

Every sweep here is tiny (a 20 s highway, two episodes, two rates) and runs in this
process (one worker); tests/test_sweep_kill.py kills a real multi-process sweep, and
tests/test_sweep_dask.py runs one on a Dask LocalCluster.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pandas as pd
import pytest
from sweep_support import tiny_table, write_suite

from spoofbench import atomic
from spoofbench.cli import main
from spoofbench.curves import CURVE_COLUMNS, curve_rows
from spoofbench.errors import ConfigError
from spoofbench.sweep import FORMAT, load_suite, run_sweep, suite_names
from spoofbench.sweep.cells import pool_results, result_from_record
from spoofbench.sweep.report import COORDINATES, MDR_COLUMNS

# --------------------------------------------------------------------------- suites


def test_packaged_suites_load_and_the_default_has_the_issues_rate_grid():
    assert {"default", "smoke", "paper"} <= set(suite_names())
    default = load_suite("default")
    by_family = {a.name: a for a in default.attacks}  # the presets of the same names
    assert set(by_family) == {"ramp", "drift", "meander", "longitudinal-ramp", "lane-following"}
    assert {by_family[n].family for n in ("longitudinal-ramp", "lane-following")} == {"ramp"}
    assert {0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0} <= set(by_family["ramp"].rates)
    assert len(by_family["drift"].rates) == len(by_family["meander"].rates) == 8
    assert by_family["drift"].rate_unit == "m/s²" and by_family["meander"].rate_unit == "m/s"
    # Long drives for the slow rates: 0.01 m/s for five minutes is 3 m.
    assert all(sc.duration_s >= 600 for sc in default.scenarios)
    assert set(default.velocities) == {"consistent", "truthful"}
    assert "bound" in default.detectors
    smoke = load_suite("smoke")
    assert len(smoke.scenarios) == 1 and smoke.episodes <= 3
    assert sum(len(a.rates) for a in smoke.attacks) == 4  # a ramp at 2, the road ramps at 1
    paper = load_suite("paper")
    assert paper.threshold_rule == "gamma" and "liquid-ho-paper" in paper.detectors
    assert paper.scenarios[0].gnss_hz == 1


def test_the_grid_is_every_combination_and_the_bound_is_calibrated_per_attack(
    tmp_path, highway_short
):
    table = tiny_table(highway_short)
    table["attacks"].append({"attack": "drift", "rates": [0.05]})
    plan = load_suite(write_suite(tmp_path, "grid", table)).plan()
    coords = [tuple(sorted(c.coordinates.items())) for c in plan.cells]
    assert len(coords) == len(set(coords)) == (2 + 1) * 2 * 3  # rates x velocities x detectors
    assert len({c.key for c in plan.cells}) == len(plan.cells)
    # cusum and residual: one calibration each; the bound: one per (attack, rate, velocity).
    assert sorted(j.detector for j in plan.jobs).count("bound") == 3 * 2
    assert len(plan.jobs) == 2 + 6
    # A bound task holds one rate; the others hold every rate of their attack.
    assert {len(t.cells) for t in plan.tasks if t.detector == "bound"} == {1}
    assert {len(t.cells) for t in plan.tasks if t.detector == "cusum"} == {1, 2}


def _bad(tmp_path, highway_short, **changes) -> str:
    path = write_suite(tmp_path, "bad", tiny_table(highway_short, **changes))
    with pytest.raises(ConfigError) as info:
        load_suite(path)
    message = str(info.value)
    assert "\n" not in message and "bad" in message, message
    return message


@pytest.mark.parametrize(
    "changes, needle",
    [
        ({"colour": "red"}, "unknown key 'colour'"),
        ({"scenarios": ["motorway-on-mars"]}, "unknown scenario 'motorway-on-mars'"),
        ({"profiles": ["military"]}, "unknown sensor profile 'military'"),
        ({"detectors": ["cusum", "psychic"]}, "unknown detector 'psychic'"),
        ({"attacks": [{"attack": "teleport", "rates": [1.0]}]}, "unknown attack 'teleport'"),
        ({"attacks": [{"attack": "ramp", "rates": [0.1, "abc"]}]}, "'abc' is not a number"),
        ({"attacks": [{"attack": "ramp", "rates": []}]}, "the grid is empty: rates = []"),
        ({"attacks": []}, "the grid is empty: no [[attacks]]"),
        ({"scenarios": []}, "the grid is empty: scenarios = []"),
        ({"detectors": ["cusum", "cusum"]}, "detectors lists cusum twice"),
        ({"velocities": []}, "the grid is empty: velocities = []"),
        ({"velocities": ["honest"]}, "unknown velocity model 'honest'"),
        ({"attacks": [{"attack": "ramp", "rates": [0.1], "velocity": "x"}]}, "set by the grid"),
        ({"attacks": [{"attack": "ramp", "rates": [0.1], "colour": 1}]}, "no option 'colour'"),
        ({"attacks": [{"attack": "ramp", "rates": [0.1, 0.1]}]}, "rates lists 0.1 twice"),
        ({"attacks": [{"attack": "ramp", "rates": [-1.0]}]}, "must be > 0"),
        ({"attacks": [{"attack": "ramp", "rates": [1e9]}]}, "beyond the plausible"),
        ({"seeds": [0, 1]}, "seeds 0 and 1 overlap"),
        ({"episodes": 0}, "episodes must be"),
        ({"threshold_rule": "vibes"}, "threshold_rule must be"),
        ({"params": {"cusum": {"nonsense": 1}}}, "no parameter 'nonsense'"),
        ({"attacks": [{"attack": "ramp", "rates": [0.1], "onset_s": 50.0}]}, "past the episode"),
    ],
)
def test_a_bad_suite_is_one_line_naming_what_is_wrong(tmp_path, highway_short, changes, needle):
    assert needle in _bad(tmp_path, highway_short, **changes)


def test_plan_prints_the_size_and_report_needs_a_sweep(tmp_path, highway_short, capsys):
    path = write_suite(tmp_path, "tiny", tiny_table(highway_short))
    assert main(["sweep", "--suite", str(path), "--plan"]) == 0
    shown = {
        key.strip(): int(value.replace(",", ""))
        for key, value in (line.split(":") for line in capsys.readouterr().out.splitlines())
    }
    assert shown["cells"] == 12 and shown["calibrations"] == 6 and shown["tasks"] == 8
    assert not (tmp_path / "results").exists()
    out = tmp_path / "nothing"
    assert main(["sweep", "--suite", str(path), "--report", "--out", str(out)]) == 2
    assert "holds no sweep (no sweep.json); run the sweep first" in capsys.readouterr().err
    assert not out.exists()


def test_the_command_prints_a_bad_suite_in_one_line(tmp_path, highway_short, capsys):
    path = write_suite(tmp_path, "bad", tiny_table(highway_short, scenarios=["nowhere"]))
    assert main(["sweep", "--suite", str(path), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("spoofbench: error: suite 'bad'") and "\n" not in err
    assert main(["sweep", "--suite", "no-such-suite"]) == 2
    assert "unknown suite 'no-such-suite'; known: default" in capsys.readouterr().err


# --------------------------------------------------------------------------- a sweep


@pytest.fixture(scope="module")
def swept(tmp_path_factory, highway_short, cache_dir):
    """One tiny sweep, run in this process: (suite, folder, cell bytes by file name)."""
    folder = tmp_path_factory.mktemp("sweep")
    suite = load_suite(write_suite(folder, "tiny", tiny_table(highway_short)))
    result = run_sweep(
        suite, out=folder / "out", workers=1, cache_dir=str(cache_dir), progress=False
    )
    assert result.cells_computed == 12 and result.missing == 0
    cells = {p.name: p.read_bytes() for p in (folder / "out" / "cells").glob("*.json")}
    return suite, folder / "out", cells


def test_one_file_per_cell_with_the_frozen_threshold_written_first(swept):
    suite, out, cells = swept
    plan = suite.plan()
    assert set(cells) == {f"{c.key}.json" for c in plan.cells}
    header = json.loads((out / "sweep.json").read_text())
    assert header["format"] == FORMAT and header["suite"]["episodes"] == 2
    assert header["code_fingerprint"] and header["versions"]["numpy"]
    first_cell = min(p.stat().st_mtime_ns for p in (out / "cells").glob("*.json"))
    for job in plan.jobs:
        path = out / "calibration" / f"{job.key}.json"
        assert path.stat().st_mtime_ns <= first_cell  # every threshold before any cell
        assert (out / "calibration" / f"{job.key}.pkl").is_file()
    for cell in plan.cells:
        record = json.loads(cells[f"{cell.key}.json"])
        calibration = json.loads((out / "calibration" / f"{cell.calibration}.json").read_text())
        assert record["coordinates"] == cell.coordinates
        assert record["result"]["threshold"] == calibration["threshold"]
        assert record["result"]["calibration"] == calibration["calibration"]
        assert record["result"]["error"] is None, record["result"]["error"]


def test_a_cell_is_what_the_core_gives_with_the_calibrated_threshold(swept, cache_dir):
    """Rebuild one cell by hand through the evaluation core: same bytes."""
    from spoofbench.attacks import make_attack
    from spoofbench.detectors import make_detector
    from spoofbench.evaluation import (
        CalibrationSet,
        FrozenThreshold,
        TargetFalseAlarmRate,
        TestSet,
        calibrate,
        judge,
    )
    from spoofbench.recipes import build_many, recipe

    suite, out, cells = swept
    sc = suite.scenarios[0]
    cal = build_many(
        [recipe(sc, t, sensor_seed=s) for t, s in suite.calibration_pairs(sc)],
        cache_dir=cache_dir,
    )
    det = make_detector("cusum")
    frozen = FrozenThreshold.of(calibrate(det, CalibrationSet(fit=cal), TargetFalseAlarmRate(20.0)))
    attack = make_attack("ramp", rate=2.0, onset_fraction=[0.2, 0.4], velocity="truthful")
    test = build_many([recipe(sc, s, attack=attack) for s in (0, 1)], cache_dir=cache_dir)
    clean = build_many([recipe(sc, s) for s in (0, 1)], cache_dir=cache_dir)
    direct = judge(det, None, TestSet(test, clean=clean), frozen)
    (cell,) = [
        c
        for c in suite.plan().cells
        if (c.rate, c.detector, c.coordinates["velocity"]) == (2.0, "cusum", "truthful")
    ]
    stored = json.loads(cells[f"{cell.key}.json"])["result"]
    assert stored == json.loads(atomic.dumps_json(direct.to_dict()))
    assert stored["events"]["n_events"] == 2


def test_a_detector_that_cannot_be_pickled_is_refitted_to_the_same_cells(swept, cache_dir):
    """The fallback for an unpicklable detector: refit on the same calibration drives,
    threshold still frozen; it gives the cells the pickled detector gave."""
    from spoofbench.provenance import code_fingerprint
    from spoofbench.sweep.cells import dumps_detector, score_task
    from spoofbench.sweep.driver import task_payload
    from spoofbench.sweep.store import SweepStore

    suite, out, cells = swept
    plan = suite.plan()
    task = next(t for t in plan.tasks if t.detector == "cusum")
    store = SweepStore(out)
    found = store.read_calibration(task.calibration, code_fingerprint())
    assert found is not None and found["blob"] is not None
    refit = {task.calibration: {**found, "blob": None}}  # as if pickling had failed
    todo = {c.key for c in task.cells}
    payload = task_payload(plan, task, todo, refit, str(cache_dir), code_fingerprint())
    records = score_task(payload)
    assert sorted(r["key"] for r in records) == sorted(todo)
    for record in records:
        assert atomic.dumps_json(record) + "\n" == cells[f"{record['key']}.json"].decode()
    assert dumps_detector(lambda: None) is None  # what "cannot be pickled" means here


def test_curves_mdr_and_figures_come_from_the_cells(swept):
    suite, out, cells = swept
    curves = pd.read_csv(out / "curves.csv")
    assert list(curves.columns) == [*COORDINATES, *CURVE_COLUMNS]
    assert len(curves) == len(cells) == 12
    records = [json.loads(b) for b in cells.values()]
    (record,) = [
        r
        for r in records
        if (r["coordinates"]["detector"], r["coordinates"]["rate"], r["coordinates"]["velocity"])
        == ("cusum", 0.5, "consistent")
    ]
    expected = curve_rows({0.5: [result_from_record(record)]}, horizon_s=suite.horizon_s)
    row = curves[
        (curves.detector == "cusum") & (curves.rate == 0.5) & (curves.velocity == "consistent")
    ]
    for col in ("detection_rate", "median_delay_s", "false_alarms_per_h", "threshold"):
        assert row[col].iloc[0] == pytest.approx(expected[col].iloc[0], nan_ok=True)
    assert set(curves["bound_status"].dropna()) <= {"bound"}
    mdr = pd.read_csv(out / "mdr.csv")
    assert list(mdr.columns) == list(MDR_COLUMNS) and len(mdr) == 2 * 3
    assert set(mdr["horizon_s"]) == {suite.horizon_s} and set(mdr["p"]) == {0.9}
    figures = out / "figures"
    for what in ("delay", "detection", "offset"):
        for base in (figures, figures / "cusum", figures / "bound"):
            png = base / f"ramp-consistent-{what}.png"
            assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
            assert "bound" in png.with_suffix(".csv").read_text()


def test_a_rerun_skips_finished_cells_and_recomputes_only_what_is_missing_or_stale(
    swept, cache_dir
):
    suite, out, cells = swept
    again = run_sweep(suite, out=out, workers=1, cache_dir=str(cache_dir), progress=False)
    assert again.cells_computed == 0 and again.cells_reused == 12
    assert again.calibrations_computed == 0
    names = sorted(cells)
    (out / "cells" / names[0]).unlink()  # lost
    (out / "cells" / names[1]).write_text('{"format": 1, "key": "trunc')  # half a file
    stale = json.loads(cells[names[2]])
    stale["code_fingerprint"] = "0123456789abcdef"  # written by other code
    stale["result"]["threshold"] = 123.0
    atomic.write_json(out / "cells" / names[2], stale)
    (out / "cells" / ".x.json.abc.tmp").write_text("a killed writer's temporary file")
    resumed = run_sweep(suite, out=out, workers=1, cache_dir=str(cache_dir), progress=False)
    assert resumed.cells_computed == 3 and resumed.cells_reused == 9
    assert {p.name: p.read_bytes() for p in (out / "cells").glob("*.json")} == cells
    assert not list((out / "cells").glob(".*.tmp"))
    before = (out / "curves.csv").read_bytes()
    report = run_sweep(suite, out=out, report_only=True, figures=False)
    assert report.missing == 0 and (out / "curves.csv").read_bytes() == before
    # Cells of other code are not reported as this code's: a report of none is refused
    # and the curves stay as they were.
    other = out.parent / "other-code"
    shutil.copytree(out, other)
    for path in (other / "cells").glob("*.json"):
        record = json.loads(path.read_text())
        atomic.write_json(path, {**record, "code_fingerprint": "0" * 16})
    with pytest.raises(ConfigError, match="computed by other spoofbench code"):
        run_sweep(suite, out=other, report_only=True, figures=False)
    assert (other / "curves.csv").read_bytes() == before


def test_pooled_seed_blocks_add_their_events(swept):
    suite, out, cells = swept
    records = [json.loads(b) for b in cells.values()]
    same = [
        result_from_record(r)
        for r in records
        if (r["coordinates"]["detector"], r["coordinates"]["rate"]) == ("cusum", 2.0)
    ]
    pooled = pool_results(same)
    assert pooled.events["n_events"] == sum(r.events["n_events"] for r in same)
    hits = sum(r.events["n_detected"] for r in same)
    assert pooled.events["detection_rate"] == hits / pooled.events["n_events"]
    assert pooled.clean_hours == pytest.approx(sum(r.clean_hours for r in same))
    assert pool_results(same[:1]) is same[0]


# --------------------------------------------------------------------------- the folder


def test_an_incompatible_or_foreign_folder_is_refused_in_one_line(tmp_path, highway_short):
    suite = load_suite(write_suite(tmp_path, "tiny", tiny_table(highway_short)))
    old = tmp_path / "old"
    old.mkdir()
    (old / "sweep.json").write_text(json.dumps({"format": FORMAT + 1}))
    with pytest.raises(ConfigError, match="give a new folder with --out") as info:
        run_sweep(suite, out=old, workers=1, progress=False)
    assert "\n" not in str(info.value) and f"format {FORMAT + 1}" in str(info.value)
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("precious")
    with pytest.raises(ConfigError, match="not a sweep's"):
        run_sweep(suite, out=mine, workers=1, progress=False)
    assert (mine / "thesis.tex").read_text() == "precious"


def test_a_folder_another_live_sweep_writes_is_refused(tmp_path, highway_short):
    suite = load_suite(write_suite(tmp_path, "tiny", tiny_table(highway_short)))
    out = tmp_path / "busy"
    lock = atomic.RunLock(out)
    lock.acquire()  # held by this (live) process
    try:
        with pytest.raises(ConfigError, match="another spoofbench run is writing"):
            run_sweep(suite, out=out, workers=1, progress=False)
    finally:
        lock.release()
    assert not Path(f"{out}.lock").exists() and os.getpid()

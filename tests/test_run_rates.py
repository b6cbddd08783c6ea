"""``spoofbench run --rate A,B,C``: every rate on the same paired episodes and thresholds.

A curve run must give, at each rate, exactly the numbers of a run at that rate alone
(the same seeds, clean twins, calibration and thresholds; the bound told each rate),
one table per rate, and the curve files whose CSV is those tables' numbers. A run at one
rate keeps its folder and table as they were.
"""

from __future__ import annotations

import argparse
import json
import math

import matplotlib.image
import pandas as pd
import pytest

from spoofbench.atomic import CURVE_FILES, RUN_FILES, dumps_json
from spoofbench.cli import main
from spoofbench.commands.run import BOUND_BEATEN_EXIT, EPILOG, _report, config_from_args
from spoofbench.curves import DEFAULT_HORIZON_S, curve_rows, minimum_detectable_rate, read_curve
from spoofbench.errors import ConfigError
from spoofbench.evaluation import DetectorResult
from spoofbench.runner import CurveResult, RunConfig, RunResult, format_report, format_table, run

RATES = (0.2, 1.0)
DETECTORS = ("cusum", "nis", "bound")

# The runs here calibrate on minutes, not hours, of clean driving: the warning is expected.
pytestmark = pytest.mark.filterwarnings("ignore::spoofbench.scoring.CalibrationWarning")


def _plain(obj):
    """As written to metrics.json (NaN as None), so that results compare with ==."""
    return json.loads(dumps_json(obj))


def _config(spec, cache, out, **options) -> RunConfig:
    return RunConfig(
        env=str(spec),
        attack="ramp",
        episodes=2,
        calibration_hours=0.05,
        detectors=DETECTORS,
        cache_dir=str(cache),
        out=str(out),
        **options,
    )


@pytest.fixture(scope="module")
def runs(tmp_path_factory, highway_short, cache_dir):
    """One curve run at RATES (listed out of order) and one run at each rate alone.

    Without the pre-flight check, which these numbers do not depend on (the rerun below
    runs it, and must still give identical numbers)."""
    base = tmp_path_factory.mktemp("rates")
    curve = run(
        _config(
            highway_short,
            cache_dir,
            base / "curve",
            rates=(1.0, 0.2),  # out of order: recorded ascending
            attack_options={"onset_s": 5},
        ),
        progress=False,
        preflight=None,
    )
    singles = {
        rate: run(
            _config(
                highway_short,
                cache_dir,
                base / f"r{rate:g}",
                attack_options={"rate": rate, "onset_s": 5},
            ),
            progress=False,
            preflight=None,
        )
        for rate in RATES
    }
    return curve, singles


def test_every_rate_equals_a_run_at_that_rate_alone(runs):
    curve, singles = runs
    assert isinstance(curve, CurveResult) and curve.rates == list(RATES)
    scores = pd.read_csv(curve.folder / "scores.csv.gz")
    for rate, per_rate in zip(curve.rates, curve.runs, strict=True):
        alone = singles[rate]
        assert [d.name for d in per_rate.detectors] == list(DETECTORS)
        for mine, theirs in zip(per_rate.detectors, alone.detectors, strict=True):
            assert mine.error is None
            assert _plain(mine.to_dict()) == _plain(theirs.to_dict()), (rate, mine.name)
        # the scored frames too, bit for bit
        at_rate = scores[scores["rate"] == rate].drop(columns="rate").reset_index(drop=True)
        pd.testing.assert_frame_equal(at_rate, pd.read_csv(alone.folder / "scores.csv.gz"))
        # the table at this rate is the table of the run at this rate alone
        block = format_table(per_rate.table())
        assert block == format_table(alone.table())
    # the same thresholds at every rate, but for the bound, which is told each rate
    by_rate = [{d.name: d for d in r.detectors} for r in curve.runs]
    assert len({d["cusum"].threshold for d in by_rate}) == 1
    assert [d["bound"].params["attack"]["rate"] for d in by_rate] == list(RATES)


def test_cusum_is_faster_on_faster_ramps(runs):
    curve, _ = runs
    delays = [
        {d.name: d for d in r.detectors}["cusum"].events["median_delay_s"] for r in curve.runs
    ]
    assert all(math.isfinite(d) for d in delays), delays
    assert delays == sorted(delays, reverse=True) and delays[0] > delays[-1], delays


def test_the_curve_files_hold_the_tables_numbers(runs):
    curve, _ = runs
    folder = curve.folder
    names = sorted(p.name for p in folder.iterdir())
    assert names == sorted(RUN_FILES + CURVE_FILES)
    expected = curve_rows(
        {r: run.detectors for r, run in zip(curve.rates, curve.runs, strict=True)},
        horizon_s=DEFAULT_HORIZON_S,
    )
    for png in ("curve.png", "curve-detection.png", "curve-offset.png"):
        assert matplotlib.image.imread(folder / png).shape[:2] == (480, 800)
        pd.testing.assert_frame_equal(read_curve((folder / png).with_suffix(".csv")), expected)
    written = read_curve(folder / "curve.csv")
    for rate, per_rate in zip(curve.rates, curve.runs, strict=True):
        table = per_rate.table().set_index("detector")
        rows = written[written["rate"] == rate].set_index("detector")
        for name, row in rows.iterrows():
            shown = table.loc[name + (" (bound)" if row["is_bound"] else "")]
            for col in (
                "detection_rate",
                "median_delay_s",
                "median_offset_m",
                "false_alarms_per_h",
            ):
                assert row[col] == pytest.approx(shown[col], nan_ok=True), (rate, name, col)
    metrics = json.loads((folder / "metrics.json").read_text())
    assert [r["rate"] for r in metrics["rates"]] == list(RATES)
    assert metrics["curve"]["horizon_s"] == DEFAULT_HORIZON_S
    assert metrics["curve"]["mdr"] == minimum_detectable_rate(written)
    text = (folder / "table.txt").read_text()
    assert [line for line in text.splitlines() if line.startswith("== rate")] == [
        f"== rate {r:g} m/s ==" for r in RATES
    ]
    assert text == f"{format_report(curve)}\nrun id: {curve.run_id}\n"
    assert "minimum detectable rate" in text
    config = json.loads((folder / "config.json").read_text())
    assert [a["rate"] for a in config["attack"]] == list(RATES)
    assert (
        config["options"]["rates"] == list(RATES)
        and "rate" not in config["options"]["attack_options"]
    )


def test_a_run_at_one_rate_keeps_its_folder_and_table(runs, tmp_path):
    _, singles = runs
    alone = singles[1.0]
    assert isinstance(alone, RunResult)
    assert sorted(p.name for p in alone.folder.iterdir()) == sorted(RUN_FILES)
    text = (alone.folder / "table.txt").read_text()
    assert text == f"{format_report(alone)}\nrun id: {alone.run_id}\n"
    assert not any(line.startswith(("== rate", "curves:", "minimum")) for line in text.splitlines())
    config = json.loads((alone.folder / "config.json").read_text())
    metrics = json.loads((alone.folder / "metrics.json").read_text())
    assert "rates" not in config["options"] and "rates" not in metrics["config"]
    assert "detectors" in metrics and "rates" not in metrics and "curve" not in metrics
    # --rate 1 on the command line is that same config: same name, same hash
    args = _parse("--env", alone.config.env, "--rate", "1", "--onset", "5", "--episodes", "2")
    given, _ = config_from_args(args)
    assert given.rates == () and given.attack_options["rate"] == 1.0
    assert given.run_name.split("-seed")[0].endswith("-r1")
    assert (
        RunConfig(rates=(0.5,)).config_hash == RunConfig(attack_options={"rate": 0.5}).config_hash
    )


def _parse(*argv: str) -> argparse.Namespace:
    from spoofbench.cli import build_parser

    return build_parser(["run"]).parse_args(["run", *argv])


def test_a_curve_run_reruns_from_its_config(runs, capsys):
    curve, _ = runs
    recorded = curve.folder / "config.json"
    status = main(["run", "--config", str(recorded), "--no-progress"])
    out = capsys.readouterr().out
    assert status == 0
    assert (
        f"rerun of {recorded}: identical ({len(DETECTORS)} detectors at {len(RATES)} rates" in out
    )
    # a changed number is named with its rate
    from spoofbench.commands.run import metric_differences

    metrics = json.loads((curve.folder / "metrics.json").read_text())
    changed = json.loads(json.dumps(metrics))
    changed["rates"][1]["detectors"][0]["threshold"] += 1.0
    assert metric_differences(metrics, changed) == [
        f"rate 1: cusum threshold: {metrics['rates'][1]['detectors'][0]['threshold']!r} -> "
        f"{changed['rates'][1]['detectors'][0]['threshold']!r}"
    ]
    # and a new --rate beside --config replaces the recorded rates
    given, _ = config_from_args(_parse("--config", str(recorded), "--rate", "0.1,2"))
    assert given.rates == (0.1, 2.0) and "rate" not in given.attack_options
    given, _ = config_from_args(_parse("--config", str(recorded), "--rate", "0.3"))
    assert given.rates == () and given.attack_options["rate"] == 0.3


@pytest.mark.parametrize(
    ("rates", "needle"),
    [
        ("0.1,abc", "argument --rate: 'abc' is not a number (in '0.1,abc')"),
        ("0.1,,0.2", "'0.1,,0.2' has an empty item"),
        ("0.1,0.2,0.1", "gives the rate 0.1 twice"),
        ("0.1,-0.2", "'-0.2' must be > 0 (in '0.1,-0.2')"),
        ("0,0.1", "'0' must be > 0"),
        ("0.1,nan", "'nan' is not a finite number"),
    ],
)
def test_a_bad_rate_list_is_one_line_naming_the_item(rates, needle, capsys):
    with pytest.raises(SystemExit) as stop:
        main(["run", "--rate", rates])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and needle in err and len(err.strip().splitlines()) == 1, err


def test_the_help_states_the_horizon_the_curves_use():
    assert f"share detected within {DEFAULT_HORIZON_S:g} s" in " ".join(EPILOG.split())


def test_plausibility_and_config_checks_apply_per_rate(tmp_path, highway_short, cache_dir):
    config = _config(highway_short, cache_dir, tmp_path / "big", rates=(0.5, 150.0))
    with pytest.raises(ConfigError, match=r"^--rate 150: beyond the plausible 100 m/s"):
        run(config, progress=False)
    assert not (tmp_path / "big").exists()  # refused before any work
    for bad, needle in (
        ({"rates": (0.1, 0.1)}, "--rate 0.1 is given twice"),
        ({"rates": (0.1, -1.0)}, "--rate -1.0: every rate must be a finite number > 0"),
        ({"rates": (0.1, "x")}, "--rate must be numbers"),
        ({"rates": (0.1, 0.2), "attack_options": {"rate": 0.3}}, "give one"),
    ):
        with pytest.raises(ConfigError, match=needle.replace("(", r"\(")):
            RunConfig(**bad)
    assert RunConfig(rates=[2, 0.1]).rates == (0.1, 2.0)  # recorded ascending
    assert "-r0.1to2-" in RunConfig(rates=[2, 0.1]).run_name


def _beaten_at(rate_beaten: bool) -> list[DetectorResult]:
    """A bound and a detector whose intervals lie clear above it when ``rate_beaten``."""
    bound = DetectorResult(
        name="bound",
        is_bound=True,
        bound_status="bound",
        events={"detection_rate": 0.2, "detection_rate_low": 0.1, "detection_rate_high": 0.3},
        false_alarms_per_hour=0.0,
    )
    rate = 0.9 if rate_beaten else 0.2
    det = DetectorResult(
        name="cheat",
        events={
            "detection_rate": rate,
            "detection_rate_low": rate - 0.1,
            "detection_rate_high": rate + 0.05,
        },
        false_alarms_per_hour=0.0,
    )
    return [det, bound]


def test_a_bound_beaten_at_any_rate_exits_3(tmp_path, capsys):
    config = RunConfig(rates=(0.1, 0.2), detectors=("cusum", "bound"))
    runs = [RunResult(config, tmp_path, _beaten_at(b), 2.0, {}) for b in (False, True)]
    result = CurveResult(config, tmp_path, [0.1, 0.2], runs, 2.0, {}, rate_unit="m/s")
    assert [b["rate"] for b in result.bound_beaten()] == [0.2]
    args = argparse.Namespace(json=False)
    assert _report(args, config, None, result) == BOUND_BEATEN_EXIT
    captured = capsys.readouterr()
    assert "cheat at rate 0.2 beat the bound" in captured.err
    assert "cheat (BEATS THE BOUND)" in captured.out
    clean = CurveResult(config, tmp_path, [0.1, 0.2], [runs[0], runs[0]], 2.0, {}, rate_unit="m/s")
    assert _report(args, config, None, clean) == 0

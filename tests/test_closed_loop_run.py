"""``spoofbench run --closed-loop`` (and ``--mitigate``): detection before the real car's harm,
and the harm a detector's alarm avoids against no mitigation and against the bound's.

Drives are the 20 s highway spec on RTK (FusionRipper's victim grade: its car keeps its
lane on GNSS alone, docs/closed-loop.md), a 0.5 m/s lateral ramp, few episodes and a
short calibration: the runs are small, the properties are not statistics.
"""

from __future__ import annotations

import json

import pytest

from spoofbench.cli import main
from spoofbench.errors import ConfigError
from spoofbench.run_config import RunConfig

RUN = [
    "run",
    "--closed-loop",
    "--profile",
    "rtk",
    "--attack",
    "ramp",
    "--rate",
    "0.5",
    "--episodes",
    "4",
    "--calibration-hours",
    "0.1",
    "--detector",
    "cusum",
    "--detector",
    "bound",
    "--mitigate",
    "cusum",
    "--no-progress",
]


@pytest.fixture(scope="module")
def closed_run(tmp_path_factory, highway_short):
    out = tmp_path_factory.mktemp("closed") / "run"
    assert main([*RUN, "--env", str(highway_short), "--out", str(out)]) == 0
    return out, json.loads((out / "metrics.json").read_text())


def test_a_closed_loop_run_times_alarms_against_the_real_cars_harm(closed_run):
    out, metrics = closed_run
    assert metrics["config"]["closed_loop"] is True
    gone, total = metrics["closed_loop"]["clean_departures"]
    assert gone == 0 and total > 4  # RTK keeps its lane with no attack
    bound = next(d for d in metrics["detectors"] if d["is_bound"])
    for record in bound["event_records"]:
        # The car reacts: at 0.5 m/s it deviates 0.895 m from its lane at about
        # onset + 0.895/0.5 s plus the loop's lag (docs/closed-loop.md), and the bound,
        # alarming within a frame of onset, is before it.
        assert record["onset_s"] + 0.895 / 0.5 <= record["off_road_s"] <= record["onset_s"] + 8
        assert record["before_off_road"] and record["margin_off_road_s"] > 1.5
    table = (out / "table.txt").read_text()
    assert "the car deviates 0.895 m from its lane's centre" in table
    assert "closed loop (rtk): 0 of" in table and "mitigation (" in table


def test_mitigation_lowers_the_peak_deviation_and_the_bound_is_its_reference(closed_run):
    _, metrics = closed_run
    rows = {r["monitor"]: r for r in metrics["mitigation"]}
    assert list(rows) == ["none", "cusum", "bound"]
    none, bound = rows["none"], rows["bound"]
    assert none["alarmed"] == 0 and none["lane_departures"] == 4  # every attacked car leaves
    assert bound["is_bound"] and bound["alarmed_before_harm"] == 4
    assert bound["median_peak_deviation_m"] < 0.5 * none["median_peak_deviation_m"]
    assert bound["median_deviation_avoided_m"] > 0
    cusum = rows["cusum"]
    judged = next(d for d in metrics["detectors"] if d["name"] == "cusum")
    assert cusum["threshold"] == judged["threshold"]
    # An alarm can only help as much as the earliest one: never below the bound's peak by
    # more than the drives' spread.
    assert cusum["median_peak_deviation_m"] >= bound["median_peak_deviation_m"] - 0.5


def test_a_closed_loop_run_reruns_bit_for_bit(closed_run, tmp_path, capsys):
    out, metrics = closed_run
    rerun = tmp_path / "rerun"
    assert main(["run", "--config", str(out / "config.json"), "--out", str(rerun)]) == 0
    assert "identical" in capsys.readouterr().out
    again = json.loads((rerun / "metrics.json").read_text())
    assert again["mitigation"] == metrics["mitigation"]


def test_bad_closed_loop_options_are_one_line(highway_short):
    with pytest.raises(
        ConfigError, match="--mitigate makes the car fall back .* add --closed-loop"
    ):
        RunConfig(detectors=("cusum",), mitigate=("cusum",))
    with pytest.raises(ConfigError, match="--mitigate nis: not a detector this run scores"):
        RunConfig(detectors=("cusum",), closed_loop=True, mitigate=("nis",))
    with pytest.raises(ConfigError, match="--mitigate measures harm at one attack rate"):
        RunConfig(closed_loop=True, mitigate=("cusum",), rates=(0.1, 0.2))
    # The default highway profile's car wanders out of its lane by its GNSS bias alone.
    from spoofbench.runner import run

    with pytest.raises(ConfigError, match="--closed-loop on profile 'automotive'.*--profile rtk"):
        run(RunConfig(env=str(highway_short), closed_loop=True, detectors=("cusum",)))

"""The main job's three scoring paths give the same numbers, bit for bit."""

from __future__ import annotations

from dataclasses import asdict

import pandas as pd

from spoofbench.runner import RunConfig, run

DETECTORS = ("null", "random", "cusum", "nis", "oracle")


def _run(tmp_path, spec, cache, name: str, **options) -> tuple[list[dict], pd.DataFrame]:
    config = RunConfig(env=str(spec), attack="ramp", attack_options={"rate": 0.5, "onset_s": 5},
                       episodes=2, detectors=DETECTORS, calibration_hours=0.05,
                       out=str(tmp_path / name), cache_dir=str(cache), **options)
    result = run(config, progress=False)
    metrics = [asdict(d) for d in result.detectors]
    return metrics, pd.read_csv(tmp_path / name / "scores.csv.gz")


def test_batch_on_any_number_of_workers_equals_the_streamed_wrapper_stack(
        tmp_path, highway_short, cache_dir):
    serial, serial_scores = _run(tmp_path, highway_short, cache_dir, "serial", workers=1)
    forked, forked_scores = _run(tmp_path, highway_short, cache_dir, "forked", workers=2)
    stream, stream_scores = _run(tmp_path, highway_short, cache_dir, "stream", stream=True)
    assert serial == forked == stream
    pd.testing.assert_frame_equal(serial_scores, forked_scores)
    pd.testing.assert_frame_equal(serial_scores, stream_scores)
    assert {d["name"] for d in serial} == set(DETECTORS)
    assert all(d["error"] is None for d in serial)
    # the numbers are real: cusum catches a 0.5 m/s ramp, null never alarms
    by_name = {d["name"]: d for d in serial}
    assert by_name["cusum"]["events"]["detection_rate"] > 0
    assert by_name["null"]["events"]["detection_rate"] == 0

"""The main job: its three scoring paths agree bit for bit; a broken detector sinks only
itself."""

from __future__ import annotations

import gzip
import json
import math
import time

import pandas as pd
import pytest
from detector_data import TruthPeeker

from spoofbench.atomic import dumps_json, run_ids
from spoofbench.detectors import Detector, make_detector, register_detector
from spoofbench.runner import DetectorResult, RunConfig, RunResult, run

DETECTORS = ("null", "random", "cusum", "nis", "bound")

# The runs here calibrate on minutes, not hours, of clean driving: the warning is expected.
pytestmark = pytest.mark.filterwarnings("ignore::spoofbench.scoring.CalibrationWarning")


def _plain(obj):
    """As written to metrics.json (NaN as None), so that runs compare with ==."""
    return json.loads(dumps_json(obj))


def _run(tmp_path, spec, cache, name: str, **options) -> tuple[list[dict], pd.DataFrame]:
    options = {"detectors": DETECTORS, **options}
    config = RunConfig(
        env=str(spec),
        attack="ramp",
        attack_options={"rate": 0.5, "onset_s": 5},
        episodes=2,
        calibration_hours=0.05,
        out=str(tmp_path / name),
        cache_dir=str(cache),
        **options,
    )
    result = run(config, progress=False)
    metrics = _plain([d.to_dict() for d in result.detectors])
    return metrics, pd.read_csv(tmp_path / name / "scores.csv.gz")


def _raw_scores(metrics: list[dict]) -> list[float]:
    return [
        ev["score_at_detection"]
        for d in metrics
        for ev in d["event_records"]
        if ev["score_at_detection"] is not None
    ]


def _without_raw_scores(metrics: list[dict]) -> list[dict]:
    return [
        {
            **d,
            "event_records": [
                {k: v for k, v in ev.items() if k != "score_at_detection"}
                for ev in d["event_records"]
            ],
        }
        for d in metrics
    ]


def test_batch_on_any_number_of_workers_equals_the_streamed_wrapper_stack(
    tmp_path, highway_short, cache_dir
):
    serial, serial_scores = _run(tmp_path, highway_short, cache_dir, "serial", workers=1)
    forked, forked_scores = _run(tmp_path, highway_short, cache_dir, "forked", workers=2)
    stream, stream_scores = _run(tmp_path, highway_short, cache_dir, "stream", stream=True)
    assert serial == forked
    # Streaming equals batch in every measured number; raw scores agree to float rounding
    # (a batch path may vectorise what streaming does frame by frame).
    assert _without_raw_scores(serial) == _without_raw_scores(stream)
    assert _raw_scores(serial) == pytest.approx(_raw_scores(stream), rel=1e-9)
    pd.testing.assert_frame_equal(serial_scores, forked_scores)
    # the same run writes the same bytes (no temporary name or time in the gzip header),
    # except the header's name, which carries each execution's own run id
    written = [tmp_path / n / "scores.csv.gz" for n in ("serial", "forked")]
    ids = [run_ids(p.parent)["scores.csv.gz"] for p in written]
    assert ids[0] != ids[1] and all(len(i) == 16 for i in ids)
    stripped = [p.read_bytes().replace(i.encode(), b"") for p, i in zip(written, ids, strict=True)]
    assert stripped[0] == stripped[1]
    assert gzip.decompress(written[0].read_bytes()) == gzip.decompress(written[1].read_bytes())
    pd.testing.assert_frame_equal(serial_scores, stream_scores)
    assert {d["name"] for d in serial} == set(DETECTORS)
    assert all(d["error"] is None for d in serial)
    # the numbers are real: cusum catches a 0.5 m/s ramp, null never alarms
    by_name = {d["name"]: d for d in serial}
    assert by_name["cusum"]["events"]["detection_rate"] > 0
    assert by_name["null"]["events"]["detection_rate"] == 0


class NaNAtStep30(Detector):
    """Scores 0 until its 31st frame of an episode, then NaN (a detector bug)."""

    name = "nan-at-30"
    description = "test detector that breaks at step 30"

    def begin_episode(self) -> None:
        super().begin_episode()
        self.n = 0

    def update(self, frame) -> float:
        self.n += 1
        return math.nan if self.n > 30 else 0.0


class FailsToFit(Detector):
    name = "fails-to-fit"
    description = "test detector whose fit raises"

    def fit(self, clean):
        raise RuntimeError("boom")

    def update(self, frame) -> float:
        return 0.0


@pytest.mark.parametrize("workers", [1, 2])
def test_a_broken_detector_is_named_with_its_step_and_the_others_are_kept(
    tmp_path, highway_short, cache_dir, workers
):
    for cls in (NaNAtStep30, FailsToFit):
        register_detector(cls.name, cls, overwrite=True)
    config = RunConfig(
        env=str(highway_short),
        attack="ramp",
        attack_options={"rate": 0.5, "onset_s": 5},
        episodes=2,
        detectors=("cusum", "nan-at-30", "fails-to-fit"),
        calibration_hours=0.05,
        out=str(tmp_path / "broken"),
        cache_dir=str(cache_dir),
        workers=workers,
    )
    # No pre-flight: this is the core's isolation of failures during the run itself.
    result = {d.name: d for d in run(config, progress=False, preflight=None).detectors}
    assert "detector 'nan-at-30' failed at step 30" in result["nan-at-30"].error
    assert "non-finite" in result["nan-at-30"].error
    assert result["fails-to-fit"].error == "detector 'fails-to-fit' failed to fit: boom"
    alone, _ = _run(
        tmp_path, highway_short, cache_dir, f"alone{workers}", workers=workers, detectors=("cusum",)
    )
    assert _plain(result["cusum"].to_dict()) == alone[0]


def _result(
    name: str, rate: float, delay: float, far: float, auc: float, bound: bool = False
) -> DetectorResult:
    return DetectorResult(
        name=name,
        description="",
        score_kind="statistic",
        is_bound=bound,
        threshold=1.0,
        calibration=None,
        step={"f1": 0.0, "roc_auc": auc},
        events={"detection_rate": rate, "median_delay_s": delay},
        false_alarms_per_hour=far,
    )


def test_table_ranks_within_the_false_alarm_budget_first_and_bounds_last(tmp_path):
    rows = [
        _result("noisy", 1.0, 1.0, 800.0, 0.6),
        _result("slow", 0.8, 20.0, 1.0, 0.9),
        _result("fast", 0.8, 10.0, 1.5, 0.8),
        _result("blind", 0.0, math.nan, 0.0, 0.5),
        _result("sharp", 0.0, math.nan, 0.0, 0.7),
        _result("bound", 1.0, 5.0, 0.0, 1.0, bound=True),
    ]
    result = RunResult(RunConfig(target_far_per_hour=1.0), tmp_path, rows, 2.0, {})
    assert result.table()["detector"].tolist() == [
        "fast",
        "slow",
        "sharp",
        "blind",
        "noisy",
        "bound (bound)",
    ]


def test_run_refuses_a_detector_that_fails_the_quick_check_and_records_plugins(
    tmp_path, highway_short, cache_dir
):
    register_detector(TruthPeeker.name, TruthPeeker, overwrite=True)
    config = RunConfig(
        env=str(highway_short),
        attack="ramp",
        attack_options={"rate": 0.5, "onset_s": 5},
        episodes=2,
        detectors=("cusum", "truth-peeker"),
        calibration_hours=0.05,
        out=str(tmp_path / "refused"),
        cache_dir=str(cache_dir),
    )
    result = run(config, progress=False)
    by_name = {d.name: d for d in result.detectors}
    error = by_name["truth-peeker"].error
    assert error.startswith("detector 'truth-peeker' refused: failed the quick check ")
    assert "truth-blind" in error and "\n" not in error
    assert result.table()["detector"].tolist()[-1] == "truth-peeker"  # never ranked
    alone, _ = _run(tmp_path, highway_short, cache_dir, "alone", detectors=("cusum",))
    assert _plain(by_name["cusum"].to_dict()) == alone[0]
    recorded = json.loads((tmp_path / "refused" / "config.json").read_text())
    assert recorded["plugins"] == {
        "spoofbench.attacks:Ramp": "built-in",
        "spoofbench.detectors.residual:Cusum": "built-in",
        "detector_data:TruthPeeker": "script",
    }


def test_the_quick_check_is_skipped_only_for_builtins_with_default_parameters(monkeypatch):
    import spoofbench.runner as runner

    checked = []
    monkeypatch.setattr(runner, "quick_check", lambda det, rate_hz: checked.append(det.info_key))
    assert runner.quick_check_uncertified(make_detector("cusum"), rate_hz=10.0) is None
    assert checked == []  # certified by tests/test_check.py
    runner.quick_check_uncertified(make_detector("cusum", k=0.3), rate_hz=10.0)
    runner.quick_check_uncertified(TruthPeeker(key="mine"), rate_hz=10.0)
    assert checked == ["cusum", "mine"]


class Sleepy(Detector):
    """Takes 20 ms a frame: a run's detectors take milliseconds in all."""

    name = "sleepy"
    description = "test detector that sleeps every step"

    def update(self, frame) -> float:
        time.sleep(0.02)
        return 0.0


@pytest.mark.parametrize("workers", [1, 2])
def test_detector_timeout_marks_the_slow_detector_and_keeps_the_others(
    tmp_path, highway_short, cache_dir, workers
):
    register_detector(Sleepy.name, Sleepy, overwrite=True)
    config = RunConfig(
        env=str(highway_short),
        attack="ramp",
        attack_options={"rate": 0.5, "onset_s": 5},
        episodes=2,
        detectors=("cusum", "sleepy"),
        calibration_hours=0.05,
        out=str(tmp_path / "slow"),
        cache_dir=str(cache_dir),
        workers=workers,
        detector_timeout_s=1.0,
    )
    start = time.perf_counter()
    result = {d.name: d for d in run(config, progress=False, preflight=None).detectors}
    assert time.perf_counter() - start < 30  # unlimited, sleepy alone takes ~40 s
    assert "timed out" in result["sleepy"].error and "1 s" in result["sleepy"].error
    alone, _ = _run(
        tmp_path, highway_short, cache_dir, f"alone{workers}", workers=workers, detectors=("cusum",)
    )
    assert _plain(result["cusum"].to_dict()) == alone[0]

"""The evaluation core: failure isolation (serial, forked, streamed), threshold rules, the
pre-flight hook, the one clean-hour count, and run / eval av-gps going through it.

Fast: curvy-road episodes (no simulator) at 10 Hz for the core itself."""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import signal
import time

import numpy as np
import pandas as pd
import pytest
from avgps_support import D2, D3, needs_data
from detector_data import BreaksOnTest

from spoofbench.atomic import dumps_json
from spoofbench.datasets.avgps import endpoint_mask, load_avgps
from spoofbench.datasets.protocol import ProtocolConfig, calibration_data, evaluate_sources
from spoofbench.detectors import Cusum, Detector, register_detector
from spoofbench.detectors.curvy_road import handmade_episode
from spoofbench.errors import ConfigError
from spoofbench.evaluation import (
    PAPER_GAMMA,
    ByScoreKind,
    CalibrationSet,
    DetectorDefault,
    FixedThreshold,
    FrozenThreshold,
    TargetFalseAlarmRate,
    TestSet,
    ThresholdRule,
    calibrate,
    judge,
    judge_all,
    judge_grid,
    judge_scores,
    run_rule,
)
from spoofbench.evaluation.judge import default_timeout
from spoofbench.runner import RunConfig, run
from spoofbench.scoring import calibrate_threshold, clean_hours

# Minutes of clean calibration driving cannot resolve 1 FA/h: the warning is expected.
pytestmark = pytest.mark.filterwarnings("ignore::spoofbench.scoring.CalibrationWarning")

RATE = 10.0


@pytest.fixture(scope="module")
def calibration() -> CalibrationSet:
    return CalibrationSet([handmade_episode(100 + i, duration_s=60.0) for i in range(4)])


@pytest.fixture(scope="module")
def test_set() -> TestSet:
    attacked = [handmade_episode(i, duration_s=60.0, attack="ramp", rate=0.5) for i in range(3)]
    clean = [handmade_episode(i, duration_s=60.0) for i in range(3)]
    return TestSet(attacked, clean=clean)


def _plain(obj):
    """As written to JSON (NaN as None), so that results compare with ==."""
    return json.loads(dumps_json(obj))


# -- broken detectors: one per failure kind ---------------------------------------------


class Broken(Detector):
    """Scores 0 everywhere; subclasses break one rule of the contract."""

    description = "a test detector that breaks the contract"
    score_kind = "statistic"

    def update(self, frame) -> float:
        return 0.0

    def score_batch(self, obs: pd.DataFrame):
        self.begin_episode()
        return self.scores(obs)

    def scores(self, obs: pd.DataFrame):
        return np.zeros(len(obs))

    def scoring_test(self) -> bool:
        """True once the threshold is set, i.e. when the test episodes are scored."""
        return self.threshold is not None


class RaisesInFit(Broken):
    def fit(self, clean):
        raise RuntimeError("boom")


class RaisesInCalibration(Broken):
    def scores(self, obs):
        if not self.scoring_test():
            raise RuntimeError("boom")
        return super().scores(obs)


class RaisesInScoring(Broken):
    def scores(self, obs):
        if self.scoring_test():
            raise RuntimeError("boom")
        return super().scores(obs)


class ReturnsNaN(Broken):
    def scores(self, obs):
        out = np.zeros(len(obs))
        out[5] = np.nan
        return out


class ReturnsScalar(Broken):
    def scores(self, obs):
        return 0.0


class ReturnsTooFew(Broken):
    def scores(self, obs):
        return np.zeros(len(obs) - 1)


class ReturnsTwoColumns(Broken):
    def scores(self, obs):
        return np.zeros((len(obs), 2))


class MutatesCalibrationTables(Broken):
    """The plugin of issue 9: it shifts its calibration tables in place while fitting."""

    def fit(self, clean):
        for table in clean:
            table["gnss_e"] += 50.0
        return self


class DropsATable(Broken):
    def fit(self, clean):
        clean.pop()
        return self


class MutatesBatchInput(Broken):
    def scores(self, obs):
        obs["gnss_e"] = 0.0
        return super().scores(obs)


#: (detector class, the error it must get: who, what, which step).
FAILURES: list[tuple[type[Broken], str]] = [
    (RaisesInFit, "detector 'broken' failed to fit: boom"),
    (RaisesInCalibration, "detector 'broken' failed to score: boom (calibration)"),
    (RaisesInScoring, "detector 'broken' failed to score: boom (scoring)"),
    (ReturnsNaN, "detector 'broken' returned a non-finite score (nan) at frame 5 (calibration)"),
    (ReturnsScalar, "detector 'broken' returned a scalar for 601 frames (calibration)"),
    (ReturnsTooFew, "detector 'broken' returned 600 scores for 601 frames (calibration)"),
    (
        ReturnsTwoColumns,
        "detector 'broken' returned an array of shape (601, 2) for 601 frames (calibration)",
    ),
    (
        MutatesCalibrationTables,
        "detector 'broken' modified its input table in fit (table 1 of 4)",
    ),
    (DropsATable, "detector 'broken' modified the list of tables it was given in fit"),
    (
        MutatesBatchInput,
        "detector 'broken' modified its input table in score_batch (calibration)",
    ),
]


@pytest.fixture(scope="module")
def cusum_alone(calibration, test_set):
    return judge(Cusum(key="cusum"), calibration, test_set)


def _same_result(a, b) -> None:
    """Bit-identical: threshold, calibration, every score, every metric."""
    assert a.threshold == b.threshold and a.calibration == b.calibration
    assert len(a.scores) == len(b.scores)
    assert all(np.array_equal(x, y) for x, y in zip(a.scores, b.scores, strict=True))
    assert _plain(a.to_dict()) == _plain(b.to_dict())


@pytest.mark.parametrize("workers", [1, 2])
@pytest.mark.parametrize(("cls", "message"), FAILURES, ids=[c.__name__ for c, _ in FAILURES])
def test_a_broken_detector_is_named_with_its_step_and_the_others_are_untouched(
    calibration, test_set, cusum_alone, cls, message, workers
):
    # The broken detector comes first: in a serial run, anything it changed in a shared
    # table would reach cusum's fit, threshold and scores.
    broken, cusum = judge_all(
        [cls(key="broken"), Cusum(key="cusum")], calibration, test_set, workers=workers
    )
    assert broken.error is not None and broken.error.startswith(message), broken.error
    assert broken.error.count("\n") == 0
    assert broken.step == {} and broken.events == {} and math.isnan(broken.false_alarms_per_hour)
    assert all(np.isnan(s).all() for s in broken.scores)
    assert cusum.error is None
    _same_result(cusum, cusum_alone)


def test_the_mutating_plugin_no_longer_moves_cusums_threshold(calibration, test_set, cusum_alone):
    """Without copies, cusum would be fitted and thresholded on tables shifted by 50 m."""
    shifted = CalibrationSet(
        [
            type(ep)(ep.frame.assign(gnss_e=ep.frame["gnss_e"] + 50.0), ep.meta)
            for ep in calibration.fit
        ]
    )
    moved = judge(Cusum(key="cusum"), shifted, test_set)
    assert moved.threshold != cusum_alone.threshold  # the harm a shared table would do
    _, cusum = judge_all(
        [MutatesCalibrationTables(key="broken"), Cusum(key="cusum")], calibration, test_set
    )
    assert cusum.threshold == cusum_alone.threshold


class NaNInStreaming(Detector):
    description = "scores 0, then NaN from its 31st frame of a test episode"

    def begin_episode(self) -> None:
        super().begin_episode()
        self.n = 0

    def update(self, frame) -> float:
        self.n += 1
        return math.nan if self.threshold is not None and self.n > 30 else 0.0


def test_streaming_isolates_a_detector_that_fails_mid_episode(calibration, test_set, cusum_alone):
    nan, cusum, fit_fails = judge_all(
        [NaNInStreaming(key="nan"), Cusum(key="cusum"), RaisesInFit(key="fit")],
        calibration,
        test_set,
        stream=True,
    )
    assert (
        nan.error == "detector 'nan' failed at step 30: returned a non-finite score (nan) (scoring)"
    )
    assert fit_fails.error == "detector 'fit' failed to fit: boom"
    assert cusum.error is None
    assert cusum.threshold == cusum_alone.threshold and cusum.step == cusum_alone.step
    for streamed, batch in zip(cusum.scores, cusum_alone.scores, strict=True):
        np.testing.assert_allclose(streamed, batch, rtol=1e-9)


def test_duplicate_names_are_one_line_config_errors(calibration, test_set):
    with pytest.raises(ConfigError, match="'cusum' given twice"):
        judge_all([Cusum(key="cusum"), Cusum(key="cusum")], calibration, test_set)


# -- read-only views, time limits, hard crashes, Ctrl-C -------------------------------------


class WritesThroughNumpy(Broken):
    """Writes the shared memory itself, not a pandas view of it (what copy-on-write alone
    would not stop): the arrays are read-only, so the write raises and is reported."""

    def fit(self, clean):
        block = clean[0]._mgr.blocks[0].values
        block[0, 0] = 1e9
        return self


def test_tables_are_read_only_views_and_a_raw_write_is_reported(calibration, test_set, cusum_alone):
    broken, cusum = judge_all(
        [WritesThroughNumpy(key="broken"), Cusum(key="cusum")], calibration, test_set
    )
    assert broken.error.startswith(
        "detector 'broken' modified its input table in fit (it is read-only: "
    ), broken.error
    _same_result(cusum, cusum_alone)


class SleepsWhenScoring(Broken):
    def scores(self, obs):
        if self.scoring_test():
            time.sleep(60)
        return super().scores(obs)


class ExitsInFit(Broken):
    def fit(self, clean):
        os._exit(3)


class SegfaultsInFit(Broken):
    def fit(self, clean):
        os.kill(os.getpid(), signal.SIGSEGV)


class InterruptedInFit(Broken):
    def fit(self, clean):
        raise KeyboardInterrupt


@pytest.mark.parametrize("workers", [1, 2])
def test_a_detector_past_its_time_limit_is_stopped_and_the_others_are_untouched(
    calibration, test_set, cusum_alone, workers
):
    start = time.monotonic()
    slow, cusum = judge_all(
        [SleepsWhenScoring(key="slow"), Cusum(key="cusum")],
        calibration,
        test_set,
        workers=workers,
        timeout_s=3,
    )
    assert time.monotonic() - start < 30  # not the 60 s it sleeps
    assert slow.error.startswith("detector 'slow' timed out after 3 s"), slow.error
    assert slow.step == {} and all(np.isnan(s).all() for s in slow.scores)
    _same_result(cusum, cusum_alone)


@pytest.mark.parametrize("cls", [ExitsInFit, SegfaultsInFit])
def test_a_worker_that_dies_hard_is_reported_and_the_pool_finishes(
    calibration, test_set, cusum_alone, cls
):
    dead, cusum = judge_all([cls(key="dead"), Cusum(key="cusum")], calibration, test_set, workers=2)
    how = "exit code 3" if cls is ExitsInFit else "SIGSEGV"
    assert dead.error == f"detector 'dead' crashed: its worker process died ({how})"
    _same_result(cusum, cusum_alone)


@pytest.mark.parametrize("workers", [1, 2])
def test_ctrl_c_while_judging_raises_and_leaves_no_worker(calibration, test_set, workers):
    start = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        judge_all(
            [Cusum(key="cusum"), InterruptedInFit(key="ctrl-c")],
            calibration,
            test_set,
            workers=workers,
        )
    assert time.monotonic() - start < 30
    assert multiprocessing.active_children() == []


def test_the_default_limit_grows_with_the_frames_and_a_bad_limit_is_refused(calibration, test_set):
    assert default_timeout(10) == 60.0  # the floor
    assert default_timeout(1_000_000) == pytest.approx(2000.0)
    with pytest.raises(ConfigError, match="timeout_s must be a positive number"):
        judge_all([Cusum(key="cusum")], calibration, test_set, timeout_s=0)


# -- streaming: wrong types, no truth, time limits ----------------------------------------


class SaysAString(Detector):
    """Returns its score as text."""

    def update(self, frame):
        return "0.75"


@pytest.mark.parametrize("stream", [False, True])
def test_a_string_score_is_refused_not_coerced(calibration, test_set, cusum_alone, stream):
    text, cusum = judge_all(
        [SaysAString(key="text"), Cusum(key="cusum")], calibration, test_set, stream=stream
    )
    assert text.error.startswith(
        "detector 'text' failed at step 0: returned a str ('0.75'), not a number"
    ), text.error
    assert cusum.threshold == cusum_alone.threshold


class ReadsTruth(Detector):
    """Scores 0, but overrides step to report the frame's true label (the cheat of issue
    11): with ``strict`` it indexes info["truth"], else it takes what is there."""

    score_kind = "probability"

    def update(self, frame):
        return 0.0

    def _cheat(self, info):
        truth = info["truth"] if self.strict else info.get("truth", {})
        info["spoof_score"][self.info_key] = float(truth.get("label", 0.0))
        return info

    def reset(self, **kwargs):
        obs, info = super().reset(**kwargs)
        return obs, self._cheat(info)

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, reward, terminated, truncated, self._cheat(info)


def test_stream_gives_a_detector_no_truth_to_read(calibration, test_set, cusum_alone):
    from spoofbench.env import SpoofEnv

    # The cheat works on a plain env: it would score F1 1.0.
    ep = test_set.episodes[0]
    cheat = ReadsTruth(key="cheat").wrap(SpoofEnv(ep))
    _, info = cheat.reset()
    labels = [info["spoof_score"]["cheat"]]
    for _ in range(len(ep) - 1):
        labels.append(cheat.step(0)[-1]["spoof_score"]["cheat"])
    assert np.array_equal(labels, ep.labels)

    soft, cusum_streamed = judge_all(
        [ReadsTruth(key="cheat"), Cusum(key="cusum")], calibration, test_set, stream=True
    )
    assert soft.error is None and soft.step["f1"] == 0.0  # no truth, nothing detected
    strict, cusum = judge_all(
        [ReadsTruth(key="cheat", strict=True), Cusum(key="cusum")],
        calibration,
        test_set,
        stream=True,
    )
    assert strict.error == (
        "detector 'cheat' failed while streaming: KeyError: 'truth' (scoring)"
    ), strict.error
    (alone,) = judge_all([Cusum(key="cusum")], calibration, test_set, stream=True)
    _same_result(cusum, alone)
    _same_result(cusum_streamed, alone)


class SleepsWhenStreamed(Detector):
    """Sleeps 50 ms a frame on the test episodes."""

    def update(self, frame):
        if self.threshold is not None:
            time.sleep(0.05)
        return 0.0


def test_stream_stops_a_detector_past_its_limit_and_keeps_the_others(calibration, test_set):
    (alone,) = judge_all([Cusum(key="cusum")], calibration, test_set, stream=True, timeout_s=20)
    start = time.monotonic()
    slow, cusum = judge_all(
        [SleepsWhenStreamed(key="slow"), Cusum(key="cusum")],
        calibration,
        test_set,
        stream=True,
        timeout_s=3,
    )
    assert time.monotonic() - start < 30  # 6 episodes x 601 frames x 50 ms = 180 s
    assert slow.error.startswith("detector 'slow' timed out after 3 s"), slow.error
    _same_result(cusum, alone)


# -- pre-flight ----------------------------------------------------------------------


class CountsFits(Cusum):
    fits = 0

    def fit(self, clean):
        type(self).fits += 1
        return super().fit(clean)


def test_preflight_refuses_a_detector_before_it_is_fitted(calibration, test_set, cusum_alone):
    seen: list[str] = []

    def preflight(det) -> str | None:
        seen.append(det.info_key)
        return "it fails the truth-blind check" if det.info_key == "refused" else None

    CountsFits.fits = 0
    refused, cusum = judge_all(
        [CountsFits(key="refused"), Cusum(key="cusum")], calibration, test_set, preflight=preflight
    )
    assert seen == ["refused", "cusum"]
    assert refused.error == "detector 'refused' refused: it fails the truth-blind check"
    assert CountsFits.fits == 0 and refused.step == {}
    _same_result(cusum, cusum_alone)

    def crashes(det):
        raise RuntimeError("check crashed")

    crashed = judge(Cusum(key="c"), calibration, test_set, preflight=crashes)
    assert crashed.error == "detector 'c' refused: the pre-flight check failed: check crashed"


# -- threshold rules -----------------------------------------------------------------------


class Quantile(ThresholdRule):
    """A user's rule: the q-quantile of every clean calibration score."""

    def __init__(self, q: float) -> None:
        self.q = q

    def find(self, clean):
        return float(np.quantile(clean.pooled(), self.q))

    def describe(self) -> str:
        return f"{self.q:g} quantile of clean scores"


def test_a_user_defined_threshold_rule(calibration, test_set):
    det = Cusum(key="cusum")
    result = judge(det, calibration, test_set, Quantile(0.99))
    ref = Cusum().fit([ep.observations() for ep in calibration.fit])
    pooled = np.concatenate([ref.score_batch(ep.observations()) for ep in calibration.fit])
    assert result.threshold == det.threshold == float(np.quantile(pooled, 0.99))
    assert result.threshold_rule == "0.99 quantile of clean scores"
    assert result.calibration is None and result.error is None
    # a lower quantile alarms more on the held-out clean episodes
    lower = judge(Cusum(key="cusum"), calibration, test_set, Quantile(0.5))
    assert lower.false_alarms_per_hour > result.false_alarms_per_hour


class GivesNaN(ThresholdRule):
    def find(self, clean):
        return math.nan


class Crashes(ThresholdRule):
    def find(self, clean):
        raise ValueError("bad rule")


def test_a_broken_rule_is_reported_on_the_detectors_row(calibration, test_set):
    nan = judge(Cusum(key="c"), calibration, test_set, GivesNaN())
    assert (
        nan.error
        == "detector 'c': threshold rule 'GivesNaN' gave nan; a rule must give a number or None"
    )
    crash = judge(Cusum(key="c"), calibration, test_set, Crashes())
    assert crash.error == "detector 'c': threshold rule 'Crashes' failed: bad rule"


def test_built_in_rules(calibration, test_set, cusum_alone):
    # the default is the target false-alarm rate of scoring.calibrate_threshold
    ref = Cusum().fit([ep.observations() for ep in calibration.fit])
    cal = calibrate_threshold(
        [ref.score_batch(ep.observations()) for ep in calibration.fit],
        [ep.frame["t"].to_numpy() for ep in calibration.fit],
        1.0,
        dt=1 / RATE,
    )
    assert cusum_alone.threshold == cal.threshold
    assert cusum_alone.threshold_rule == "1 FA/h on clean calibration data"
    fixed = judge(Cusum(key="c"), calibration, test_set, FixedThreshold(3.0))
    assert (fixed.threshold, fixed.threshold_rule, fixed.calibration) == (
        3.0,
        "fixed threshold = 3",
        None,
    )
    default = judge(Cusum(key="c"), calibration, test_set, DetectorDefault())
    assert default.threshold == Cusum.default_threshold
    # the paper's protocol: probabilities at gamma, statistics calibrated
    paper = ByScoreKind(probability=PAPER_GAMMA, statistic=TargetFalseAlarmRate(1.0))
    quality, cusum = judge_all([make_quality(), Cusum(key="cusum")], calibration, test_set, paper)
    assert (quality.threshold, quality.threshold_rule) == (0.5, "gamma = 0.5")
    assert cusum.threshold == cusum_alone.threshold
    # the run's names
    assert run_rule("far", 2.0) == TargetFalseAlarmRate(2.0)
    assert run_rule("gamma", 1.0) == paper
    with pytest.raises(ConfigError, match="threshold rule 'tuned'"):
        run_rule("tuned", 1.0)
    with pytest.raises(ConfigError, match="per_hour=0"):
        TargetFalseAlarmRate(0)


def make_quality():
    from spoofbench.detectors import Quality

    return Quality(key="quality")


# -- the one clean-hour count ----------------------------------------------------------------


def test_clean_hours_are_the_sum_of_stretch_durations_plus_one_period():
    ep = handmade_episode(0, duration_s=60.0, segments=2)  # 601 rows, two segments
    t, seg = ep.frame["t"].to_numpy(), ep.frame["segment"].to_numpy()
    by_hand = sum(t[seg == s][-1] - t[seg == s][0] + 1 / RATE for s in (0, 1)) / 3600
    assert CalibrationSet([ep]).hours() == pytest.approx(by_hand, rel=1e-12)
    assert TestSet([], clean=[ep]).clean_hours() == CalibrationSet([ep]).hours()
    # scored rows only: the endpoints of 10-row windows drop 9 rows per segment
    scored = lambda e: endpoint_mask(e, 10)  # noqa: E731
    ends = sum(t[seg == s][-1] - t[seg == s][9] + 1 / RATE for s in (0, 1)) / 3600
    assert CalibrationSet([ep], scored=scored).hours() == pytest.approx(ends, rel=1e-12)
    # unscored rows inside a segment split it: the gap is not clean driving observed
    holes = lambda e: ~((e.frame["t"] >= 10.0) & (e.frame["t"] < 20.0)).to_numpy()  # noqa: E731
    gap = CalibrationSet([ep], scored=holes).hours()
    assert gap == pytest.approx(by_hand - 10.0 / 3600, rel=1e-9)
    assert clean_hours([t[seg == 0], t[seg == 1]], dt=1 / RATE) == CalibrationSet([ep]).hours()


def test_calibration_and_false_alarms_count_the_same_hours(calibration, test_set, cusum_alone):
    assert cusum_alone.calibration["hours"] == pytest.approx(calibration.hours(), rel=1e-12)
    assert cusum_alone.clean_hours == pytest.approx(test_set.clean_hours(), rel=1e-12)
    assert cusum_alone.clean_hours == pytest.approx(3 * 60.1 / 3600, rel=1e-12)


def test_run_counts_hours_like_the_core(tmp_path, highway_short, cache_dir):
    register_detector(RaisesInScoring.__name__.lower(), RaisesInScoring, overwrite=True)
    refused = "cusum"
    result = run(
        RunConfig(
            env=str(highway_short),
            attack="ramp",
            attack_options={"rate": 0.5, "onset_s": 5},
            episodes=2,
            detectors=("cusum", "raisesinscoring", "nis"),
            calibration_hours=0.05,
            out=str(tmp_path / "run"),
            cache_dir=str(cache_dir),
        ),
        progress=False,
        preflight=lambda det: "refused here" if det.info_key == refused else None,
    )
    by_name = {d.name: d for d in result.detectors}
    nis = by_name["nis"]
    assert nis.error is None and nis.calibration["hours"] == pytest.approx(result.calibration_hours)
    assert by_name["cusum"].error == "detector 'cusum' refused: refused here"
    assert by_name["raisesinscoring"].error == (
        "detector 'raisesinscoring' failed to score: boom (scoring)"
    )
    # failed and refused detectors are listed last, the others ranked
    assert result.table()["detector"].tolist()[-2:] == ["cusum", "raisesinscoring"]
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["detectors"]["nis"]["params"] == _plain(nis.params)
    assert config["detectors"]["nis"]["params"]["key"] == "nis"
    assert config["detectors"]["cusum"]["error"] == "detector 'cusum' refused: refused here"


# -- precomputed scores --------------------------------------------------------------------


def test_judge_scores_checks_and_measures_precomputed_scores(test_set):
    flat = [np.zeros(len(ep)) for ep in test_set.all_episodes]
    ok = judge_scores("flag", flat, test_set, 0.5)
    assert ok.error is None and ok.step["tp"] == 0 and ok.false_alarms_per_hour == 0.0
    bad = [*flat[:-1], np.zeros(3)]
    assert judge_scores("flag", bad, test_set, 0.5).error == (
        "'flag' returned 3 scores for 601 frames (scoring)"
    )


# -- eval av-gps through the core ------------------------------------------------------------


@needs_data
def test_a_broken_detector_no_longer_sinks_the_avgps_table():
    register_detector(BreaksOnTest.name, BreaksOnTest, overwrite=True)
    sources = {"2": load_avgps(D2), "3": load_avgps(D3)}
    alone = evaluate_sources(sources, ["3"], ["cusum", "quality"], tracks=("normal",))
    both = evaluate_sources(
        sources, ["3"], ["breaks-on-test", "cusum", "quality"], tracks=("normal",)
    )
    rows = {r.detector: r for r in both.results[0].detectors}
    assert (
        rows["breaks-on-test"].error == "detector 'breaks-on-test' failed to score: boom (scoring)"
    )
    kept = {r.detector: r.to_dict() for r in alone.results[0].detectors}
    assert {n: rows[n].to_dict() for n in kept} == kept
    # the protocol's calibration counts the hours its table header prints
    cal = calibration_data("3", sources["3"], sources, ProtocolConfig())
    assert rows["cusum"].calibration["hours"] == pytest.approx(cal.summary["fit"]["hours"])


# -- the package cycle ------------------------------------------------------------------------


def test_learned_and_data_selection_do_not_import_the_detectors():
    """detectors → learned → datasets → detectors was a cycle; now learned and the data
    selection stand below the detectors (checked at run time, in a fresh interpreter)."""
    import pkgutil
    import subprocess
    import sys

    import spoofbench.learned

    modules = [
        "spoofbench.learned",
        *(
            m.name
            for m in pkgutil.walk_packages(spoofbench.learned.__path__, "spoofbench.learned.")
        ),
        "spoofbench.datasets.selection",
        "spoofbench.evaluation",
    ]
    code = (
        "import importlib, sys\n"
        f"for m in {modules!r}: importlib.import_module(m)\n"
        "print(sorted(k for k in sys.modules if k.startswith('spoofbench.detectors')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "spoofbench.learned.ablation.cells" in modules
    assert out.stdout.strip() == "[]"


# -- one calibration, many test sets (a rate sweep) ---------------------------------------


@pytest.fixture(scope="module")
def rate_tests() -> list[TestSet]:
    """Three rates on the same drives, sharing one list of clean twins."""
    clean = [handmade_episode(i, duration_s=60.0) for i in range(3)]
    return [
        TestSet(
            [handmade_episode(i, duration_s=60.0, attack="ramp", rate=r) for i in range(3)],
            clean=clean,
        )
        for r in (0.2, 0.5, 2.0)
    ]


@pytest.mark.parametrize("stream", [False, True])
def test_judge_grid_equals_judging_each_test_set_alone(calibration, rate_tests, stream):
    grid = judge_grid(
        [Cusum(), BreaksOnTest(key="broken")], calibration, rate_tests, stream=stream, workers=2
    )
    assert len(grid) == len(rate_tests) and all(len(row) == 2 for row in grid)
    for test, (cusum, broken) in zip(rate_tests, grid, strict=True):
        alone = judge_all([Cusum()], calibration, test, stream=stream)[0]
        assert _plain(cusum.to_dict()) == _plain(alone.to_dict())
        assert all(np.array_equal(a, b) for a, b in zip(cusum.scores, alone.scores, strict=True))
        assert broken.error and "broken" in broken.error and math.isnan(broken.threshold) is False
    # Faster attacks are found sooner: the rates really were scored apart.
    delays = [row[0].events["median_delay_s"] for row in grid]
    assert delays[0] > delays[1] > delays[2]
    # Each test set gets its own score arrays, even for the clean twins they share.
    assert grid[0][0].scores[-1] is not grid[1][0].scores[-1]


def test_calibrate_then_frozen_threshold_equals_judge(calibration, test_set):
    det = Cusum()
    prepared = calibrate(det, calibration)
    assert prepared.error is None and prepared.events == {}
    assert "1 FA/h" in prepared.threshold_rule and prepared.calibration
    later = judge(det, None, test_set, FrozenThreshold.of(prepared))
    alone = judge(Cusum(), calibration, test_set)
    # Only the recorded params differ: the frozen detector already holds its threshold.
    assert later.params["threshold"] == alone.threshold
    later.params, alone.params = {}, {}
    assert _plain(later.to_dict()) == _plain(alone.to_dict())


def test_calibrate_reports_a_failing_fit_without_raising(calibration):
    class NoFit(Cusum):
        name = "no-fit"

        def fit(self, clean):
            raise RuntimeError("boom")

    prepared = calibrate(NoFit(), calibration)
    assert prepared.error == "detector 'no-fit' failed to fit: boom"


def test_judge_grid_needs_a_test_set(calibration):
    with pytest.raises(ConfigError, match="at least one test set"):
        judge_grid([Cusum()], calibration, [])

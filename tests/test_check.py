"""The conformance check: every built-in passes, and each broken detector is caught by
the check that names its defect (the checks that depend on a broken property are
skipped, not failed)."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest
from detector_data import TruthPeeker

from spoofbench.detectors import BUILTIN_DETECTORS, Detector
from spoofbench.detectors.check import CheckReport, check_detector, default_episodes, quick_check
from spoofbench.detectors.curvy_road import handmade_episode
from spoofbench.errors import ConfigError

CLI = str(Path(sys.executable).parent / "spoofbench")
CHECKS = [
    "api",
    "latency",
    "finite",
    "inputs",
    "determinism",
    "causality",
    "episode-reset",
    "segment-reset",
    "truth-blind",
    "batch-stream",
    "uses",
]


def statuses(report: CheckReport) -> dict[str, str]:
    return {r.name: r.status for r in report.results}


@pytest.mark.alone  # the latency check's budget is wall-clock: no other test beside it
@pytest.mark.parametrize("cls", BUILTIN_DETECTORS, ids=lambda c: c.name)
def test_every_builtin_detector_passes(cls):
    report = check_detector(cls.name)
    assert report.passed, str(report)
    assert [r.name for r in report.results] == CHECKS
    assert report.latency_us is not None and 0 < report.latency_us < 50_000


# -- deliberately broken detectors -----------------------------------------------------------
class Base(Detector):
    description = "a deliberately broken detector"
    uses: ClassVar[tuple[str, ...]] = ("speed",)

    def update(self, frame):
        return frame["speed"]


class FuturePeeker(Base):
    """Scores each frame with the speed five frames ahead: from the table in batch, from
    the environment's episode when stepped as a wrapper."""

    name = "future-peeker"
    _table = None

    def score_batch(self, obs):
        self._table = obs
        try:
            return super().score_batch(obs)
        finally:
            self._table = None

    def update(self, frame):
        table = self._table if self._table is not None else self.unwrapped.episode.frame
        return float(table["speed"].iloc[min(self._step + 4, len(table) - 1)])


class GlobalRandom(Base):
    name = "global-random"

    def update(self, frame):
        return frame["speed"] + np.random.random()  # unseeded global state


class EpisodeLeak(Base):
    """Counts frames since construction: never reset."""

    name = "episode-leak"

    def __init__(self, env=None, **kwargs):
        super().__init__(env, **kwargs)
        self._count = 0

    def update(self, frame):
        self._count += 1
        return float(self._count)


class SegmentLeak(Base):
    """Resets at each episode but sums speed straight across segment boundaries."""

    name = "segment-leak"

    def begin_episode(self):
        super().begin_episode()
        self._sum = 0.0

    def update(self, frame):
        self._sum += frame["speed"]
        return self._sum


class BatchDiffers(Base):
    name = "batch-differs"

    def score_batch(self, obs):
        return 1.01 * super().score_batch(obs)


class UndeclaredColumn(Base):
    name = "undeclared"

    def update(self, frame):
        return frame["speed"] + frame["gnss_hdop"]


class NanAtStep(Base):
    name = "nan-at-step"
    uses = ("speed", "t")

    def update(self, frame):
        return np.nan if frame["t"] > 2.0 else frame["speed"]


class NoDescription(Base):
    name = "no-description"
    description = ""


class SaysAString(Base):
    """The hostile case of issue 11: a score that only reads as a number."""

    name = "says-a-string"

    def update(self, frame):
        return "0.75"


class ShiftsFitTables(Base):
    name = "shifts-fit-tables"

    def fit(self, clean):
        for table in clean:
            table["gnss_e"] += 50.0
        return self


class ZeroesBatchInput(Base):
    name = "zeroes-batch-input"

    def score_batch(self, obs):
        out = super().score_batch(obs)
        obs["gnss_e"] = 0.0
        return out


class EditsItsFrame(Base):
    name = "edits-its-frame"

    def update(self, frame):
        frame["speed"] = 0.0
        return 0.0


class SleepsPerStep(Base):
    """Sleeps a second every step: without a latency budget the check took hours."""

    name = "sleeps-per-step"

    def update(self, frame):
        time.sleep(1.0)
        return frame["speed"]


@pytest.mark.parametrize(
    "cls, failing",
    [
        (FuturePeeker, {"causality"}),
        (GlobalRandom, {"determinism"}),
        (EpisodeLeak, {"episode-reset", "segment-reset"}),
        (SegmentLeak, {"segment-reset"}),
        (TruthPeeker, {"truth-blind", "batch-stream"}),
        (BatchDiffers, {"batch-stream"}),
        (UndeclaredColumn, {"uses"}),
        (NanAtStep, {"finite"}),
        (NoDescription, {"api"}),
        (SaysAString, {"finite"}),
        (ShiftsFitTables, {"inputs"}),
        (ZeroesBatchInput, {"inputs"}),
        (EditsItsFrame, {"inputs"}),
        (SleepsPerStep, {"latency"}),
    ],
    ids=lambda x: x.__name__ if isinstance(x, type) else "",
)
def test_the_right_check_catches_each_broken_detector(cls, failing):
    report = check_detector(cls)
    status = statuses(report)
    assert not report.passed
    assert {name for name, s in status.items() if s == "fail"} == failing, str(report)
    needs_determinism = {
        "causality",
        "episode-reset",
        "segment-reset",
        "truth-blind",
        "batch-stream",
        "uses",
    }
    if "determinism" in failing:
        assert all(status[name] == "skip" for name in needs_determinism)
    if "api" in failing:
        assert all(s == "skip" for name, s in status.items() if name != "api")
    if "latency" in failing:  # a slow detector is not run through the long checks
        assert all(s == "skip" for name, s in status.items() if name not in ("api", "latency"))
    assert all(s == "pass" for name, s in status.items() if name not in failing and s != "skip")


def test_failure_reasons_are_specific():
    causality = check_detector(FuturePeeker)["causality"].reason
    assert "perturbing frames after step" in causality and "first difference at step" in causality
    assert "unseeded" in check_detector(GlobalRandom)["determinism"].reason
    truth = check_detector(TruthPeeker)["truth-blind"].reason
    assert "truth was" in truth
    finite = check_detector(NanAtStep)["finite"].reason
    assert "'nan-at-step' failed at step 21" in finite
    assert "gnss_hdop" in check_detector(UndeclaredColumn)["uses"].reason


def test_inputs_non_numeric_scores_and_latency_reasons_name_the_fault():
    assert check_detector(SaysAString)["finite"].reason == (
        "batch: detector 'says-a-string' failed at step 0: returned a str ('0.75'), not a number"
    )
    assert "fit modified its input table 1 of 1" in check_detector(ShiftsFitTables)["inputs"].reason
    assert (
        "score_batch modified its input table" in check_detector(ZeroesBatchInput)["inputs"].reason
    )
    frame = check_detector(EditsItsFrame)["inputs"].reason
    assert frame.startswith("update modified the frame it was given at step 0 (speed)"), frame
    start = time.monotonic()
    slow = check_detector(SleepsPerStep)
    assert time.monotonic() - start < 10  # one step is timed, then everything else skips
    assert (
        slow["latency"].status == "fail" and "over the budget of 2000 µs" in slow["latency"].reason
    )
    assert slow.latency_us > 900_000
    # The budget is the caller's: a generous one passes the same detector's latency.
    assert check_detector("null", max_step_us=1e7)["latency"].status == "pass"
    assert check_detector("bound", max_step_us=0.001)["latency"].status == "fail"
    with pytest.raises(ConfigError, match="max_step_us must be a positive number"):
        check_detector("null", max_step_us=0)


# -- the report and the options --------------------------------------------------------------
def test_report_prints_a_table_with_a_verdict():
    good, bad = str(check_detector("null")), str(check_detector(EpisodeLeak))
    assert good.splitlines()[0] == "spoofbench check: null"
    assert all(f"  {name}" in good for name in CHECKS)
    assert "µs per step" in good and good.rstrip().endswith("PASSED")
    assert "FAIL" in bad and bad.rstrip().endswith("FAILED (episode-reset, segment-reset)")


def test_user_episodes_parameters_and_seed():
    clean = handmade_episode(11, duration_s=30)
    attacked = handmade_episode(12, duration_s=30, attack="drift", rate=0.05, onset_s=10)
    report = check_detector("nis-window", episodes=[clean.observations(), attacked], window=4)
    assert report.passed, str(report)
    assert check_detector("random", seed=3).passed
    eps_a, fit_a = default_episodes(5)
    eps_b, _ = default_episodes(5)
    assert eps_a[1].frame.equals(eps_b[1].frame) and eps_a[1].labels.any()
    assert not eps_a[0].labels.any() and not fit_a[0].empty


def test_bad_requests_are_one_line_errors():
    with pytest.raises(ConfigError, match="unknown detector 'nope'; known: .*cusum"):
        check_detector("nope")
    with pytest.raises(ConfigError, match="no parameter.*kk; its parameters: k, "):
        check_detector("cusum", kk=1)
    with pytest.raises(ConfigError, match="option k must be"):
        check_detector("cusum", k=-1)
    with pytest.raises(ConfigError, match="Detector subclass"):
        check_detector(dict)
    with pytest.raises(ConfigError, match=r"episodes\[0\] is a str"):
        check_detector("null", episodes=["x"])


# -- the CLI ---------------------------------------------------------------------------------
def test_cli_check_and_detectors():
    ok = subprocess.run(
        [CLI, "check", "cusum", "--seed", "2", "-p", "k=0.2"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert "spoofbench check: cusum" in ok.stdout and "PASSED" in ok.stdout
    unknown = subprocess.run([CLI, "check", "nope"], capture_output=True, text=True, timeout=60)
    assert unknown.returncode == 2 and unknown.stderr.count("\n") == 1
    assert unknown.stderr.startswith("spoofbench: error: unknown detector 'nope'")
    bad = subprocess.run(
        [CLI, "check", "cusum", "-p", "k"], capture_output=True, text=True, timeout=60
    )
    assert bad.returncode == 2 and "KEY=VALUE" in bad.stderr
    listed = subprocess.run([CLI, "detectors"], capture_output=True, text=True, timeout=60)
    assert listed.returncode == 0
    lines = listed.stdout.splitlines()
    assert lines[0].split() == ["detector", "kind", "bound", "description"]
    rows = {ln.split()[0]: ln for ln in lines[1:]}
    for cls in BUILTIN_DETECTORS:
        assert cls.score_kind in rows[cls.name] and cls.description in rows[cls.name]
        assert ("  bound  " in rows[cls.name]) == cls.is_bound


# -- the pre-flight ----------------------------------------------------------------------------
@pytest.mark.alone  # a wall-clock limit: no other test beside it
@pytest.mark.parametrize("cls", BUILTIN_DETECTORS, ids=lambda c: c.name)
def test_quick_check_admits_every_builtin_in_seconds(cls):
    from spoofbench.detectors import make_detector

    quick_check(cls.name)  # warm: imports (torch, highway-env) are not the check's cost
    det = make_detector(cls.name)
    before = det.get_params()
    start = time.perf_counter()
    assert quick_check(det) is None
    assert time.perf_counter() - start < 10.0
    assert det.get_params() == before and not hasattr(det, "normalizer_")  # untouched


@pytest.mark.parametrize(
    "cls, failing",
    [
        (GlobalRandom, "determinism"),
        (TruthPeeker, "truth-blind"),
        (EpisodeLeak, "episode-reset"),
        (BatchDiffers, "batch-stream"),
    ],
    ids=lambda x: x.__name__ if isinstance(x, type) else x,
)
def test_quick_check_names_the_detector_and_the_failed_check(cls, failing):
    line = quick_check(cls(key="mine"))
    assert line is not None and "\n" not in line
    assert line.startswith(f"detector 'mine' failed the quick check ({failing}): ")
    assert line.endswith("see 'spoofbench check mine' for the full report")
    by_class = quick_check(cls)
    assert by_class is not None
    assert by_class.startswith(f"detector '{cls.name}' failed the quick check ({failing}): ")


def test_quick_check_leaves_the_long_checks_to_spoofbench_check():
    # causality, segment reset, finiteness and uses need the full check's perturbations
    for cls in (FuturePeeker, SegmentLeak, NanAtStep, UndeclaredColumn):
        assert quick_check(cls) is None, cls.name
        assert not check_detector(cls).passed


def test_a_detector_that_needs_the_map_is_checked_on_drives_with_map_and_camera(capsys):
    from spoofbench.cli import main
    from spoofbench.detectors.check import LANE_CHECK_SEGMENT_S, lane_episodes
    from spoofbench.episode import CAMERA_COLUMNS

    episodes, fit_on = lane_episodes(0)
    for ep in episodes:
        assert ep.road_map is not None and set(CAMERA_COLUMNS) <= set(ep.frame)
        assert sorted(set(ep.frame["segment"])) == [0, 1]
        assert ep.frame["t"].max() == LANE_CHECK_SEGMENT_S
    assert not episodes[0].labels.any() and episodes[1].labels.any()
    assert fit_on[0].attrs["road_map"] == episodes[0].road_map
    # The command line checks 'lane' on them (the hand-made road has no map: it used to
    # stop with "needs the episode's road map").
    assert main(["check", "lane"]) == 0
    assert "PASSED" in capsys.readouterr().out

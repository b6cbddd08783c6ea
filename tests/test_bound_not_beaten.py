"""No detector beats the bound; one that reads the truth does, and is flagged.

Issue 10's yardstick test: on every attack family, on the ``automotive`` and ``rtk``
profiles, at 0.1, 0.5 and 2 (m/s, m/s² or m) — the realistic consistent-velocity spoofer,
plus the naive truthful ramp that a position-versus-Doppler check catches — no built-in
detector beats the bound by more than the sampling error, at thresholds set on the same
clean calibration driving (traffic the test never sees). A detector that cheats (it
rebuilds each episode's clean twin through a side channel and fires where the frames
differ) must be flagged: in the table, in metrics.json and by the exit status.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from spoofbench.attacks import make_attack
from spoofbench.detectors import builtin_detectors, make_detector
from spoofbench.evaluation import (
    CalibrationSet,
    TargetFalseAlarmRate,
    TestSet,
    bound_beaten,
    judge,
    judge_grid,
)
from spoofbench.recipes import build_many, recipe
from spoofbench.run_config import calibration_seeds
from spoofbench.world import load_scenario

FAMILIES = ("ramp", "drift", "meander", "step")
RATES = (0.1, 0.5, 2.0)
EPISODES = 6
#: 0.4 h of calibration resolves a target of 5 false alarms per hour.
CALIBRATION_HOURS, TARGET = 0.4, 5.0


def _cells():
    for family in FAMILIES:
        for rate in RATES:
            yield family, rate, "consistent"
    for rate in RATES:
        yield "ramp", rate, "truthful"


CELLS = list(_cells())


def _attack(family: str, rate: float, velocity: str):
    return make_attack(family, rate=rate, velocity=velocity, onset_s=[20.0, 45.0])


@pytest.fixture(scope="class")
def world(request):
    """One profile's calibration, every cell's test set, and every built-in competitor
    fitted and thresholded once on the calibration and judged on all the cells in one
    :func:`judge_grid` (the clean twins, shared by the cells, scored once)."""
    profile = request.cls.PROFILE
    sc = load_scenario("highway")
    cal = [
        recipe(sc, traffic, sensor_seed=sensor, profile=profile)
        for traffic, sensor in calibration_seeds(0, EPISODES, CALIBRATION_HOURS, sc.duration_s)
    ]
    clean = [recipe(sc, s, profile=profile) for s in range(EPISODES)]
    attacked = [
        recipe(sc, s, profile=profile, attack=_attack(*cell))
        for cell in CELLS
        for s in range(EPISODES)
    ]
    built = build_many([*clean, *cal, *attacked], progress=False)
    twins, built = built[:EPISODES], built[EPISODES:]
    calibration = CalibrationSet(fit=built[: len(cal)])
    tests = {
        cell: TestSet(built[len(cal) + k * EPISODES : len(cal) + (k + 1) * EPISODES], clean=twins)
        for k, cell in enumerate(CELLS)
    }
    competitors = [make_detector(n) for n in builtin_detectors()]
    competitors = [det for det in competitors if not det.is_bound]
    rule = TargetFalseAlarmRate(TARGET)
    grid = judge_grid(competitors, calibration, list(tests.values()), rule)
    return profile, calibration, tests, dict(zip(CELLS, grid, strict=True))


class Matrix:
    """The matrix on one sensor profile (a class per profile: ``--dist loadscope`` gives
    each to one worker, and each builds only its own profile's world)."""

    PROFILE = ""

    @pytest.mark.parametrize(("family", "rate", "velocity"), CELLS)
    def test_no_builtin_detector_beats_the_bound(self, world, family, rate, velocity):
        profile, calibration, tests, competitors = world
        cell = family, rate, velocity
        attack, test = _attack(*cell), tests[cell]
        bound = make_detector(
            "bound", profile=profile, **type(make_detector("bound")).params_for_attack(attack)
        )
        results = [judge(bound, calibration, test, TargetFalseAlarmRate(TARGET))]
        assert results[0].error is None and results[0].bound_status == "bound"
        assert competitors[cell], "no built-in competitor"
        results += competitors[cell]
        assert all(r.error is None for r in results), [r.error for r in results if r.error]
        assert bound_beaten(results) == []
        if rate >= 0.5 and family != "step":
            assert results[0].events["detection_rate"] == 1.0  # the bound sees what is there


class TestAutomotive(Matrix):
    PROFILE = "automotive"


class TestRtk(Matrix):
    PROFILE = "rtk"


CHEAT = '''
    """Reads the truth through a side channel: it rebuilds the clean twins and fires where
    the frames differ from them (a cheat the run must flag)."""
    import numpy as np

    import spoofbench
    from spoofbench.recipes import build_many, recipe
    from spoofbench.world import load_scenario

    class Cheat(spoofbench.Detector):
        """Fires where the GNSS differs from the clean twin (it knows the truth)."""

        uses = ("gnss_e", "gnss_n")

        def __init__(self, env=None, **kwargs):
            super().__init__(env, **kwargs)
            sc = load_scenario("highway")
            eps = build_many([recipe(sc, s) for s in range(6)], workers=1, progress=False)
            # East and north: a lateral ramp on a road along east moves only the north fix.
            self.twins = [e.frame[["gnss_e", "gnss_n"]].to_numpy().ravel() for e in eps]

        def update(self, frame):
            return 0.0

        def score_batch(self, obs):
            g = obs[["gnss_e", "gnss_n"]].to_numpy().ravel()
            for twin in self.twins:
                if len(twin) == len(g) and np.array_equal(twin[:50], g[:50], equal_nan=True):
                    moved = ~((twin == g) | (np.isnan(twin) & np.isnan(g)))
                    moved = moved.reshape(-1, 2).any(axis=1)
                    return 100.0 * np.maximum.accumulate(moved).astype(float)
            return np.zeros(len(obs))

    spoofbench.register_detector("cheat", Cheat)
'''


def test_a_detector_that_reads_the_truth_is_flagged(tmp_path):
    plugin = tmp_path / "cheat.py"
    plugin.write_text(textwrap.dedent(CHEAT))
    out = tmp_path / "run"
    command = [
        str(Path(sys.executable).parent / "spoofbench"), "run", "--attack", "ramp",
        "--rate", "0.05", "--velocity", "truthful", "--episodes", "6", "--calibration-hours", "0.3",
        "--plugin", str(plugin), "--detector", "bound", "--detector", "cheat", "--out",
        str(out), "--no-progress",
    ]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert done.returncode == 3, done.stderr
    assert "cheat beat the bound" in done.stderr
    table = (out / "table.txt").read_text()
    assert "cheat (BEATS THE BOUND)" in table and "BOUND BEATEN: cheat beats bound" in table
    beaten = json.loads((out / "metrics.json").read_text())["bound_beaten"]
    assert [b["detector"] for b in beaten] == ["cheat"]
    # It detects every attack at once: as often as the bound, and far earlier.
    assert "median delay" in beaten[0]["why"] or "detection rate" in beaten[0]["why"]

"""The evaluation core: one fit → threshold → score → metrics path for every caller.

``spoofbench run`` (:mod:`spoofbench.runner`), ``spoofbench eval av-gps``
(:mod:`spoofbench.datasets.protocol`), ``spoofbench ablate``
(:mod:`spoofbench.learned.ablation`) and ``benchmarks/learned_results.py`` all judge
detectors here, so they share one result type, one set of threshold rules, one way to
count clean hours and one failure isolation. docs/evaluation.md is the reference.

- :mod:`~spoofbench.evaluation.data`: :class:`CalibrationSet` and :class:`TestSet`, the
  scored rows, stretches and clean hours;
- :mod:`~spoofbench.evaluation.rules`: the threshold rules (:class:`ThresholdRule` and
  the built-ins);
- :mod:`~spoofbench.evaluation.judge`: :func:`judge`, :func:`judge_all`, :func:`judge_grid`
  (one calibration, many test sets), :func:`calibrate`, :func:`judge_scores`,
  :func:`measure` and :class:`DetectorResult`.

It imports no detector: anything with the :class:`DetectorLike` attributes can be judged.
"""

from spoofbench.evaluation.compare import beats_bound, bound_beaten
from spoofbench.evaluation.data import CalibrationSet, RowSelector, TestSet, scored_rows, stretches
from spoofbench.evaluation.judge import (
    DetectorLike,
    DetectorResult,
    Measurement,
    Preflight,
    calibrate,
    judge,
    judge_all,
    judge_grid,
    judge_scores,
    measure,
    offset_norm,
    score_stack,
)
from spoofbench.evaluation.rules import (
    PAPER_GAMMA,
    RUN_RULES,
    ByScoreKind,
    CleanScores,
    DetectorDefault,
    FixedThreshold,
    FrozenThreshold,
    TargetFalseAlarmRate,
    Threshold,
    ThresholdRule,
    run_rule,
)

__all__ = [
    "beats_bound",
    "bound_beaten",
    "PAPER_GAMMA",
    "RUN_RULES",
    "ByScoreKind",
    "CalibrationSet",
    "CleanScores",
    "DetectorDefault",
    "DetectorLike",
    "DetectorResult",
    "FixedThreshold",
    "FrozenThreshold",
    "Measurement",
    "Preflight",
    "calibrate",
    "judge_grid",
    "RowSelector",
    "TargetFalseAlarmRate",
    "TestSet",
    "Threshold",
    "ThresholdRule",
    "judge",
    "judge_all",
    "judge_scores",
    "measure",
    "offset_norm",
    "run_rule",
    "score_stack",
    "scored_rows",
    "stretches",
]

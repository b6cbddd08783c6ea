"""Threshold rules: how a detector's alarm threshold is set, from clean data only.

A rule is an object, in the spirit of TimeEval's ``ThresholdingStrategy``: the core
(:func:`spoofbench.evaluation.judge`) asks it for the rule that applies to one detector
(:meth:`ThresholdRule.rule_for`), scores the clean threshold data when that rule needs
scores (:attr:`ThresholdRule.needs_scores`), and calls :meth:`ThresholdRule.find` with
those scores. A rule never sees a label: its input is :class:`CleanScores`.

Built in (docs/evaluation.md, 'Threshold rules'):

- :class:`TargetFalseAlarmRate` — the default for every detector: the smallest threshold
  with at most ``per_hour`` alarm onsets per hour of clean calibration driving
  (:func:`spoofbench.scoring.calibrate_threshold`);
- :class:`FixedThreshold` — one fixed value; :data:`PAPER_GAMMA` is the paper's γ = 0.5;
- :class:`DetectorDefault` — the detector's own ``default_threshold``;
- :class:`ByScoreKind` — one rule for probabilities, another for statistics (the paper's
  protocol: probabilities at γ, statistics calibrated).

A user's rule subclasses :class:`ThresholdRule` and implements :meth:`~ThresholdRule.find`.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass
from typing import Any, ClassVar

import numpy as np

from spoofbench.errors import ConfigError
from spoofbench.scoring import CalibrationWarning, calibrate_threshold, clean_hours

__all__ = [
    "PAPER_GAMMA",
    "RUN_RULES",
    "ByScoreKind",
    "CleanScores",
    "DetectorDefault",
    "FixedThreshold",
    "FrozenThreshold",
    "TargetFalseAlarmRate",
    "Threshold",
    "ThresholdRule",
    "run_rule",
]


@dataclass(frozen=True)
class CleanScores:
    """A detector's scores on the scored rows of clean threshold data, per stretch.

    ``values[i]`` and ``times[i]`` are one stretch (a maximal run of consecutive scored
    rows inside one segment); ``dt`` is the frame period. No labels: the data are clean.
    """

    values: tuple[np.ndarray, ...]
    times: tuple[np.ndarray, ...]
    dt: float

    @property
    def hours(self) -> float:
        """Clean hours these scores stand for (docs/evaluation.md, 'Clean hours')."""
        return clean_hours(list(self.times), self.dt) if self.times else 0.0

    def pooled(self) -> np.ndarray:
        """Every score in one array (for rules that ignore the time order)."""
        return np.concatenate(self.values) if self.values else np.zeros(0)


@dataclass(frozen=True)
class Threshold:
    """What a rule decided: a value (None = the detector's own default) and the evidence."""

    value: float | None
    #: Text for tables and JSON, e.g. ``"1 FA/h on clean calibration data"``.
    rule: str
    #: :class:`spoofbench.scoring.Calibration` as a dict, when the rule calibrated.
    calibration: dict[str, Any] | None = None


class ThresholdRule:
    """Base class of the threshold rules; subclass it and implement :meth:`find`.

    ``find`` gets the detector's :class:`CleanScores` on the clean threshold data (or
    None when :attr:`needs_scores` is False) and returns a number, None (keep the
    detector's own default) or a :class:`Threshold`. It must not raise for ordinary
    data; if it does, the core reports the detector's row with that error and goes on.
    """

    #: Whether :meth:`find` needs the detector's scores on clean data (False spares the
    #: core a scoring pass over the calibration data).
    needs_scores: ClassVar[bool] = True

    def rule_for(self, detector: Any) -> ThresholdRule:
        """The rule that sets ``detector``'s threshold (a composite picks one)."""
        return self

    def find(self, clean: CleanScores | None) -> float | Threshold | None:
        """The threshold, from clean scores only."""
        raise NotImplementedError(f"{type(self).__name__} must implement find(clean)")

    def describe(self) -> str:
        """One phrase for tables: how the threshold is set."""
        return type(self).__name__


@dataclass(frozen=True)
class TargetFalseAlarmRate(ThresholdRule):
    """At most ``per_hour`` false-alarm onsets per hour of clean calibration driving.

    Wraps :func:`spoofbench.scoring.calibrate_threshold` (its exact rule, on the clean
    scores' stretches and clean hours). With too little clean data to resolve the target
    the calibration says ``resolved: False``; ``warn`` also issues the
    :class:`~spoofbench.scoring.CalibrationWarning`.
    """

    per_hour: float = 1.0
    warn: bool = True

    def __post_init__(self) -> None:
        far = self.per_hour
        if (
            not (isinstance(far, int | float) and not isinstance(far, bool) and math.isfinite(far))
            or not far > 0
        ):
            raise ConfigError(
                f"TargetFalseAlarmRate(per_hour={far!r}): give a positive number of "
                "false alarms per hour"
            )

    def find(self, clean: CleanScores | None) -> Threshold:
        if clean is None or not clean.values:
            raise ConfigError(
                "TargetFalseAlarmRate needs clean calibration data with at least one "
                "scored row; give calibration episodes"
            )
        with warnings.catch_warnings():
            if not self.warn:
                warnings.simplefilter("ignore", CalibrationWarning)
            cal = calibrate_threshold(
                list(clean.values), list(clean.times), self.per_hour, dt=clean.dt
            )
        return Threshold(cal.threshold, self.describe(), asdict(cal))

    def describe(self) -> str:
        return f"{self.per_hour:g} FA/h on clean calibration data"


@dataclass(frozen=True)
class FixedThreshold(ThresholdRule):
    """One fixed threshold for every detector it applies to (no calibration data read).

    ``name`` labels it in tables: ``FixedThreshold(0.5, "gamma")`` reads "gamma = 0.5".
    """

    value: float
    name: str = ""
    needs_scores: ClassVar[bool] = False

    def __post_init__(self) -> None:
        if (
            isinstance(self.value, bool)
            or not isinstance(self.value, int | float)
            or math.isnan(self.value)
        ):
            raise ConfigError(f"FixedThreshold({self.value!r}): give a number")

    def find(self, clean: CleanScores | None) -> Threshold:
        return Threshold(float(self.value), self.describe())

    def describe(self) -> str:
        return f"{self.name or 'fixed threshold'} = {self.value:g}"


@dataclass(frozen=True)
class FrozenThreshold(ThresholdRule):
    """A threshold decided earlier, kept with its evidence: what a sweep's test cells use
    once the thresholds were set on clean calibration data before any test ran
    (``FrozenThreshold.of(calibrate(...))``). It reads no data."""

    threshold: Threshold
    needs_scores: ClassVar[bool] = False

    @classmethod
    def of(cls, result: Any) -> FrozenThreshold:
        """The threshold of a calibrated result (:func:`~spoofbench.evaluation.calibrate`)."""
        return cls(Threshold(float(result.threshold), result.threshold_rule, result.calibration))

    def find(self, clean: CleanScores | None) -> Threshold:
        return self.threshold

    def describe(self) -> str:
        return self.threshold.rule


#: The paper's rule for probabilities: alarm where P(attack) ≥ γ = 0.5.
PAPER_GAMMA = FixedThreshold(0.5, "gamma")


@dataclass(frozen=True)
class DetectorDefault(ThresholdRule):
    """The detector's own fixed threshold (``default_threshold``; 0.5 for probabilities)."""

    needs_scores: ClassVar[bool] = False

    def find(self, clean: CleanScores | None) -> Threshold:
        return Threshold(None, self.describe())

    def describe(self) -> str:
        return "detector default"


@dataclass(frozen=True)
class ByScoreKind(ThresholdRule):
    """``probability`` for probability detectors, ``statistic`` for every other one."""

    probability: ThresholdRule
    statistic: ThresholdRule

    def rule_for(self, detector: Any) -> ThresholdRule:
        kind = getattr(detector, "score_kind", "statistic")
        return (self.probability if kind == "probability" else self.statistic).rule_for(detector)

    def find(self, clean: CleanScores | None) -> float | Threshold | None:
        raise TypeError("ByScoreKind picks a rule per detector; call rule_for(detector) first")

    def describe(self) -> str:
        return (
            f"probabilities: {self.probability.describe()}; statistics: {self.statistic.describe()}"
        )


#: ``RunConfig.threshold_rule`` names (docs/evaluation.md, 'Threshold rules').
RUN_RULES: dict[str, str] = {
    "far": "every detector calibrated to the target false alarms per hour",
    "gamma": "probabilities at the paper's γ = 0.5, statistics calibrated",
}


def run_rule(name: str, target_per_hour: float) -> ThresholdRule:
    """The rule object of a run's ``threshold_rule`` name."""
    target = TargetFalseAlarmRate(target_per_hour)
    if name == "far":
        return target
    if name == "gamma":
        return ByScoreKind(probability=PAPER_GAMMA, statistic=target)
    raise ConfigError(f"threshold rule {name!r}: give one of {', '.join(RUN_RULES)}")

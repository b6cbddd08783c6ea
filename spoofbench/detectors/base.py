"""The detector API: a detector is a ``gymnasium.Wrapper`` around a SpoofEnv.

On every ``reset``/``step`` the wrapper hands the *observation* (never ``info``) to
:meth:`Detector.update`, which advances the detector's causal state and returns a score.
The wrapper writes it to ``info["spoof_score"][key]`` and the alarm ``score >= threshold``
to ``info["spoof_alarm"][key]``. Wrappers stack, so one pass scores many detectors on
identical frames.

Score semantics are explicit in :attr:`Detector.score_kind`:

- ``"probability"``: a probability of attack; the threshold is γ = 0.5.
- ``"statistic"``: a test statistic; the harness calibrates its threshold on clean
  episodes to a target false-alarm rate. :attr:`default_threshold` is only a prior for
  users who stack a detector by hand.

The base class also resets the state at every segment change, so no detector can carry
state across a segment boundary, and offers :meth:`score_batch`, the batch path over a
whole observation table, which must equal streaming (the conformance check holds it).

A detector is also usable unbound (``Cusum()``) for fitting and batch scoring; ``wrap``
binds it to an environment. Constructor keywords are its parameters, scikit-learn style
(:meth:`get_params`), so a run can record and rebuild every detector exactly.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar, Literal, Self

import gymnasium as gym
import numpy as np
import pandas as pd

from spoofbench.errors import DetectorError
from spoofbench.registry import Registry

ScoreKind = Literal["probability", "statistic"]
SCORE_KEY = "spoof_score"
ALARM_KEY = "spoof_alarm"
ERROR_KEY = "spoof_error"


class Detector(gym.Wrapper):
    """Base class of every detector; subclasses implement ``reset_state`` and ``update``."""

    #: Registry name, and the default ``info`` key.
    name: ClassVar[str] = ""
    #: One line for ``spoofbench detectors``.
    description: ClassVar[str] = ""
    score_kind: ClassVar[ScoreKind] = "statistic"
    default_threshold: ClassVar[float] = 0.5
    #: A bound (e.g. an oracle told the truth attack shape) is reported, never ranked.
    is_bound: ClassVar[bool] = False
    #: Observation columns the detector reads; the quality-blind track checks it.
    uses: ClassVar[tuple[str, ...]] = ()

    def __init__(
        self,
        env: gym.Env | None = None,
        *,
        threshold: float | None = None,
        key: str | None = None,
        strict: bool = False,
    ) -> None:
        if env is not None:
            super().__init__(env)
        self.threshold = threshold
        self.key = key
        self.strict = strict
        self.error_: DetectorError | None = None
        self._segment: float | None = None
        self._step = 0

    # -- what a subclass writes ----------------------------------------------------------
    def fit(self, clean: Sequence[pd.DataFrame]) -> Self:
        """Learn reference statistics from *clean* observation tables (no labels)."""
        return self

    def reset_state(self) -> None:
        """Forget everything: called on reset and at every segment change."""

    def update(self, frame: Mapping[str, float]) -> float:
        """Consume one observation frame (past and present only) and return its score."""
        raise NotImplementedError

    # -- derived -------------------------------------------------------------------------
    @property
    def info_key(self) -> str:
        return self.key or self.name or type(self).__name__

    @property
    def alarm_threshold(self) -> float:
        if self.score_kind == "probability" and self.threshold is None:
            return 0.5
        return self.default_threshold if self.threshold is None else float(self.threshold)

    @classmethod
    def param_names(cls) -> list[str]:
        names = []
        for klass in cls.__mro__:
            if klass is gym.Wrapper:
                break
            sig = inspect.signature(klass.__init__)
            names += [
                p.name
                for p in sig.parameters.values()
                if p.kind is p.KEYWORD_ONLY and p.name not in names
            ]
        return names

    def get_params(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in self.param_names()}

    def clone(self) -> Self:
        """An unfitted, unbound copy with the same parameters."""
        return type(self)(**self.get_params())

    def wrap(self, env: gym.Env) -> Self:
        """Bind this (possibly fitted) detector to ``env`` and return it."""
        gym.Wrapper.__init__(self, env)
        return self

    # -- one frame -----------------------------------------------------------------------
    def begin_episode(self) -> None:
        self.error_ = None
        self._segment = None
        self._step = 0

    def observe(self, frame: Mapping[str, float]) -> float:
        """Score one frame, resetting state at segment changes and trapping failures."""
        step = self._step
        self._step += 1
        if self.error_ is not None:
            return math.nan
        if frame["segment"] != self._segment:
            self._segment = frame["segment"]
            self.reset_state()
        try:
            score = float(self.update(frame))
            if not math.isfinite(score):
                raise ValueError(f"returned a non-finite score ({score})")
        except DetectorError:
            raise
        except Exception as exc:
            self.error_ = DetectorError(f"detector {self.info_key!r} failed at step {step}: {exc}")
            if self.strict:
                raise self.error_ from exc
            return math.nan
        return score

    def score_batch(self, obs: pd.DataFrame) -> np.ndarray:
        """Scores of a whole observation table (the batch path; equals streaming)."""
        self.begin_episode()
        return np.array([self.observe(f) for f in obs.to_dict("records")], dtype=float)

    # -- gymnasium plumbing --------------------------------------------------------------
    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        self.begin_episode()
        return obs, self._annotate(obs, info)

    def step(self, action: Any):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, self._annotate(obs, info)

    def _annotate(self, obs: Mapping[str, Any], info: dict[str, Any]) -> dict[str, Any]:
        frame = {k: float(v) for k, v in obs.items()}
        score = self.observe(frame)
        key = self.info_key
        info.setdefault(SCORE_KEY, {})[key] = score
        info.setdefault(ALARM_KEY, {})[key] = bool(score >= self.alarm_threshold)
        if self.error_ is not None:
            info.setdefault(ERROR_KEY, {})[key] = str(self.error_)
        return info


DETECTORS: Registry[type[Detector]] = Registry("detector", "spoofbench.detectors")


def register_detector(name: str, cls: type[Detector], *, overwrite: bool = False) -> type[Detector]:
    """Make ``cls`` available by ``name`` (CLI ``--detector name``, leaderboards)."""
    if not (isinstance(cls, type) and issubclass(cls, Detector)):
        raise DetectorError(
            f"cannot register {cls!r} as detector {name!r}: it must be a "
            "subclass of spoofbench.detectors.Detector"
        )
    if not cls.name:
        cls.name = name
    return DETECTORS.register(name, cls, overwrite=overwrite)


def make_detector(name: str, env: gym.Env | None = None, **params: Any) -> Detector:
    """Instantiate a registered detector by name (optionally bound to ``env``)."""
    cls = DETECTORS.get(name)
    det = cls(**params)
    det.key = det.key or name
    return det.wrap(env) if env is not None else det

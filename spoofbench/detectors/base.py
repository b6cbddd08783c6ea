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
(:meth:`get_params`), so a run can record and rebuild every detector exactly, and
gymnasium can rebuild a wrapper stack from ``env.spec`` (the detector is a
``gymnasium.utils.RecordConstructorArgs``).

A plugin needs only ``update`` (and a docstring): ``name`` comes from the registry,
``description`` from the docstring's first paragraph, and ``threshold``/``key``/``strict``
work even when the subclass's ``__init__`` does not take them. Where a detector may stand
in a wrapper stack: docs/environment.md, "Detector wrappers".
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Mapping, Sequence
from functools import partial
from typing import Any, ClassVar, Literal, Self

import gymnasium as gym
import numpy as np
import pandas as pd
from gymnasium import spaces

from spoofbench.errors import DetectorError
from spoofbench.registry import Registry
from spoofbench.roadmap import RoadMap

ScoreKind = Literal["probability", "statistic"]
SCORE_KEY = "spoof_score"
ALARM_KEY = "spoof_alarm"
ERROR_KEY = "spoof_error"
#: Parameters every detector has, whether or not its own ``__init__`` names them.
BASE_PARAMS: tuple[str, ...] = ("threshold", "key", "strict")

Frame = dict[str, float]


class NotBoundError(DetectorError, AttributeError):
    """An unbound detector was used as an environment (``observation_space``, ``reset``…).

    Also an ``AttributeError``, so ``hasattr``/``getattr(det, name, default)`` and copying
    keep working on unbound detectors.
    """


def _summary(doc: str | None) -> str:
    """A docstring's first paragraph on one line (PEP 257's summary, even when wrapped)."""
    lines: list[str] = []
    for line in inspect.cleandoc(doc or "").splitlines():
        if not line.strip():
            if lines:
                break
            continue
        lines.append(line.strip())
    return " ".join(lines)


def _dict_frame(obs: Mapping[str, Any]) -> Frame:
    return {k: float(v) for k, v in obs.items()}


def _vector_frame(columns: tuple[str, ...], obs: np.ndarray) -> Frame:
    return dict(zip(columns, np.asarray(obs, dtype=np.float64).tolist(), strict=True))


class _DetectorMeta(type):
    """Builds every detector the same way, whatever its subclass's ``__init__`` accepts.

    Why: ``make_detector``, ``clone``, the conformance check and ``gym.make`` (rebuilding a
    wrapper stack from ``env.spec``) all call ``cls(env=..., threshold=..., key=...,
    strict=..., **own)``, while a plugin written from the README may define
    ``__init__(self, *, window=5)`` alone. The base parameters it does not take are set
    after construction, and an ``env`` it does not take is bound with :meth:`Detector.wrap`.
    """

    def __call__(cls, *args: Any, **kwargs: Any) -> Any:
        sig = inspect.signature(cls.__init__)
        accepts = sig.parameters
        var_kw = any(p.kind is p.VAR_KEYWORD for p in accepts.values())
        base = {k: kwargs[k] for k in BASE_PARAMS if k in kwargs}
        for k in base:
            if k not in accepts and not var_kw:
                del kwargs[k]
        env = kwargs.get("env")
        if "env" not in accepts:
            if args and isinstance(args[0], gym.Env):
                env, args = args[0], args[1:]
            elif not var_kw:
                env = kwargs.pop("env", None)
        det = super().__call__(*args, **kwargs)
        for k, v in base.items():
            setattr(det, k, v)
        if env is not None and not det.bound:
            det.wrap(env)
        return det


class Detector(gym.Wrapper, gym.utils.RecordConstructorArgs, metaclass=_DetectorMeta):
    """Base class of every detector; subclasses implement ``update`` (and ``reset_state``)."""

    #: Registry name, and the default ``info`` key (set by :func:`register_detector`).
    name: ClassVar[str] = ""
    #: One line for ``spoofbench detectors``; defaults to the docstring's first paragraph.
    description: ClassVar[str] = ""
    score_kind: ClassVar[ScoreKind] = "statistic"
    default_threshold: ClassVar[float] = 0.5
    #: A bound (told the true attack and sensor models) is reported, never ranked.
    is_bound: ClassVar[bool] = False
    #: A scheduling hint: judging starts detectors with a higher cost first, so the
    #: slowest one is not started last. It never changes a number.
    relative_cost: ClassVar[float] = 1.0
    #: Observation columns the detector reads; the quality-blind track checks it.
    uses: ClassVar[tuple[str, ...]] = ()

    # Instance defaults, so a subclass whose __init__ skips super().__init__() still works,
    # and gym.Wrapper's properties of an unbound detector reach __getattr__("env").
    threshold: float | None = None
    key: str | None = None
    strict: bool = False
    error_: DetectorError | None = None
    _segment: float | None = None
    _step: int = 0
    #: The static road map of the episode being scored (docs/ARCHITECTURE.md, 'The road
    #: map'): from the table's ``attrs["road_map"]`` in the batch path, from the env's
    #: ``road_map`` at each reset in streaming; None where the episode has none (AV-GPS).
    road_map: RoadMap | None = None
    #: Whether the detector cannot score without the episode's road map (the conformance
    #: check then checks it on synthetic episodes that have one, not hand-made ones).
    needs_road_map: ClassVar[bool] = False
    _read: Callable[[Any], Frame] = staticmethod(_dict_frame)
    _action_space = None
    _observation_space = None
    _metadata = None
    _cached_spec = None
    _auto_description: ClassVar[bool] = False

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "description" in cls.__dict__:  # set by the class itself, even to "": keep it
            cls._auto_description = False
            return
        summary = _summary(cls.__dict__.get("__doc__"))
        if summary:
            cls.description, cls._auto_description = summary, False
        elif not cls.description or cls._auto_description:
            cls.description = (
                f"{cls.__name__} (undocumented: give the class a docstring or a description)"
            )
            cls._auto_description = True

    def __init__(
        self,
        env: gym.Env | None = None,
        *,
        threshold: float | None = None,
        key: str | None = None,
        strict: bool = False,
    ) -> None:
        self.threshold = threshold
        self.key = key
        self.strict = strict
        self.error_ = None
        self._segment = None
        self._step = 0
        if env is not None:
            self._bind(env)

    # -- what a subclass writes ----------------------------------------------------------
    def fit(self, clean: Sequence[pd.DataFrame]) -> Self:
        """Learn reference statistics from *clean* observation tables (no labels)."""
        return self

    def reset_state(self) -> None:
        """Forget everything: called on reset and at every segment change."""

    def update(self, frame: Mapping[str, float]) -> float:
        """Consume one observation frame (past and present only) and return its score."""
        raise NotImplementedError(f"{type(self).__name__} does not implement update(frame)")

    def require_road_map(self, fix: str = "run it on a synthetic scenario's episodes") -> RoadMap:
        """The episode's road map, for a detector that cannot work without one: a
        one-line DetectorError where the episode has none, ending with ``fix``."""
        if self.road_map is None:
            raise DetectorError(
                f"detector {self.info_key!r} needs the episode's road map, and this episode "
                f"has none (AV-GPS and hand-made episodes have no map); {fix}"
            )
        return self.road_map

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
    def constructor_parameters(cls) -> dict[str, inspect.Parameter]:
        """Constructor keywords of the class and its bases (``self`` and ``env`` aside), by
        name, the most derived definition first: what ``get_params`` stores and what
        ``--param`` may set and type-check."""
        found: dict[str, inspect.Parameter] = {}
        kinds = (inspect.Parameter.KEYWORD_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
        for klass in cls.__mro__:
            if klass is gym.Wrapper:
                break
            for p in inspect.signature(klass.__init__).parameters.values():
                if p.kind in kinds and p.name not in ("self", "env"):
                    found.setdefault(p.name, p)
        return found

    @classmethod
    def param_names(cls) -> list[str]:
        """Constructor keywords of the class and its bases (``self`` and ``env`` aside)."""
        return list(cls.constructor_parameters())

    def get_params(self) -> dict[str, Any]:
        names = self.param_names()
        missing = [n for n in names if n not in self.__dict__ and not hasattr(type(self), n)]
        if missing:
            raise DetectorError(
                f"detector {type(self).__name__}: constructor keyword(s) {', '.join(missing)} "
                "not stored under their own name; set self.<name> = <name> in __init__ so "
                "get_params() and clone() can rebuild it"
            )
        return {name: getattr(self, name) for name in names}

    @property
    def _saved_kwargs(self) -> dict[str, Any]:
        """What ``RecordConstructorArgs`` records and ``env.spec`` rebuilds the wrapper
        from: the parameters, read live so a ``key`` set after construction counts."""
        return self.get_params()

    def clone(self) -> Self:
        """An unfitted, unbound copy with the same parameters."""
        return type(self)(**self.get_params())

    @property
    def bound(self) -> bool:
        """Whether the detector wraps an environment (see :meth:`wrap`)."""
        return "env" in self.__dict__

    def wrap(self, env: gym.Env) -> Self:
        """Bind this (possibly fitted) detector to ``env`` and return it."""
        self._bind(env)
        return self

    def _bind(self, env: gym.Env) -> None:
        if not isinstance(env, gym.Env):
            raise DetectorError(
                f"detector {self.info_key!r} can only wrap a gymnasium.Env (a SpoofEnv), "
                f"got {type(env).__name__}"
            )
        read = self._frame_reader(env)
        gym.Wrapper.__init__(self, env)
        self._read = read

    def _frame_reader(self, env: gym.Env) -> Callable[[Any], Frame]:
        """How to turn ``env``'s observations into named frames, or a one-line error.

        A ``Dict`` is read by key. A ``Box`` is read only when it is the inner env's own
        observation (the flat variant, named by ``env.unwrapped.columns``) or its exact
        ``FlattenObservation``: anything else (``NormalizeObservation``, a crop, a frame
        stack) has changed the values, and a detector must score the sensor frame itself.
        """
        space, inner = env.observation_space, env.unwrapped
        if isinstance(space, spaces.Dict):
            return _dict_frame
        inner_space = inner.observation_space
        columns = getattr(inner, "columns", None)
        if (
            isinstance(space, spaces.Box)
            and space == inner_space
            and columns is not None
            and space.shape == (len(columns),)
        ):
            return partial(_vector_frame, tuple(columns))
        if (
            isinstance(inner_space, spaces.Dict)
            and all(spaces.flatdim(s) == 1 for s in inner_space.spaces.values())
            and space == spaces.flatten_space(inner_space)
        ):
            return partial(_vector_frame, tuple(inner_space.spaces))
        raise DetectorError(
            f"detector {self.info_key!r} cannot read the {type(space).__name__} observation "
            "of a wrapper that changes it; stack detectors directly on the SpoofEnv, below "
            "NormalizeObservation and other observation wrappers, e.g. "
            "NormalizeObservation(FlattenObservation(det.wrap(env)))"
        )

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
            value = self.update(frame)
            if isinstance(value, str | bytes):  # float("0.75") would pass it as a score
                raise TypeError(f"returned a {type(value).__name__} ({value!r}), not a number")
            score = float(value)
            if not math.isfinite(score):
                raise ValueError(f"returned a non-finite score ({score})")
        except Exception as exc:
            # A DetectorError is the user's to fix (e.g. not fitted) and propagates; an
            # update() that reaches for the env of an unbound detector is the detector's bug.
            if isinstance(exc, DetectorError) and not isinstance(exc, NotBoundError):
                raise
            self.error_ = DetectorError(f"detector {self.info_key!r} failed at step {step}: {exc}")
            if self.strict:
                raise self.error_ from exc
            return math.nan
        return score

    def score_batch(self, obs: pd.DataFrame) -> np.ndarray:
        """Scores of a whole observation table (the batch path; equals streaming)."""
        self.road_map = obs.attrs.get("road_map")
        self.begin_episode()
        return np.array([self.observe(f) for f in obs.to_dict("records")], dtype=float)

    # -- gymnasium plumbing --------------------------------------------------------------
    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        self.road_map = getattr(self.env.unwrapped, "road_map", None)
        self.begin_episode()
        return obs, self._annotate(obs, info)

    def step(self, action: Any):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, self._annotate(obs, info)

    def _annotate(self, obs: Any, info: dict[str, Any]) -> dict[str, Any]:
        score = self.observe(self._read(obs))
        key = self.info_key
        info.setdefault(SCORE_KEY, {})[key] = score
        info.setdefault(ALARM_KEY, {})[key] = bool(score >= self.alarm_threshold)
        if self.error_ is not None:
            info.setdefault(ERROR_KEY, {})[key] = str(self.error_)
        return info

    # -- unbound -------------------------------------------------------------------------
    def __getattr__(self, name: str) -> Any:
        # Only reached when normal lookup fails: for "env" (or a gym.Wrapper property that
        # read it, since a property raising AttributeError lands here), it is unbound.
        if name == "env" or ("env" not in self.__dict__ and hasattr(gym.Wrapper, name)):
            raise NotBoundError(
                f"detector {self.info_key!r} is not bound to an environment; bind it with "
                f"det.wrap(env) or make_detector({self.info_key!r}, env) first"
            )
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    @property
    def spec(self) -> gym.envs.registration.EnvSpec | None:
        """The env's spec plus this wrapper (None while unbound: there is no env)."""
        return gym.Wrapper.spec.fget(self) if self.bound else None

    def __repr__(self) -> str:
        if self.bound:
            return gym.Wrapper.__str__(self)
        names = self.param_names()
        params = ", ".join(f"{n}={getattr(self, n, '?')!r}" for n in names)
        return f"<unbound detector {self.info_key!r}: {type(self).__name__}({params})>"

    __str__ = __repr__


DETECTORS: Registry[type[Detector]] = Registry("detector", "spoofbench.detectors")


def validate_detector_class(name: str, cls: Any, *, claim_name: bool = True) -> type[Detector]:
    """Check that ``cls`` can be detector ``name``; give it the name if it has none.

    One-line :class:`DetectorError` for a non-Detector or a class without ``update``.
    :func:`register_detector` uses it, and so can entry-point loading.
    """
    if not (isinstance(cls, type) and issubclass(cls, Detector)):
        raise DetectorError(
            f"cannot register {cls!r} as detector {name!r}: it must be a "
            "subclass of spoofbench.detectors.Detector"
        )
    if cls.update is Detector.update:
        raise DetectorError(
            f"cannot register detector {name!r}: class {cls.__qualname__} does not implement "
            "update(frame); define update(self, frame) -> float, the score of one "
            "observation frame"
        )
    if claim_name and not cls.__dict__.get("name"):
        cls.name = name
    return cls


def register_detector(name: str, cls: type[Detector], *, overwrite: bool = False) -> type[Detector]:
    """Make ``cls`` available by ``name`` (CLI ``--detector name``, leaderboards).

    A class without its own ``name`` takes ``name``; one that does not implement
    ``update`` is refused with a one-line :class:`DetectorError`.
    """
    validate_detector_class(name, cls, claim_name=False)
    DETECTORS.register(name, cls, overwrite=overwrite)  # a refused duplicate keeps its name
    return validate_detector_class(name, cls)


def make_detector(name: str, env: gym.Env | None = None, **params: Any) -> Detector:
    """Instantiate a registered detector by name (optionally bound to ``env``)."""
    cls = DETECTORS.get(name)
    if params.get("key") is None:
        params["key"] = name
    det = cls(**params)
    return det.wrap(env) if env is not None else det

"""Learned detectors as gym wrappers: liquid-HO and the sequence baselines, from checkpoints.

Two protocols train them (docs/learned.md), and each registered name says which one its
checkpoint came from:

- **deployment** (the plain names: ``liquid-ho``, ``liquid-ho-blind``, ``lstm``, ``gru``,
  …): a stream-memory model that carries its state over the whole segment, trained on
  hours of clean driving per attacked one and selected at 1 false alarm per hour. Its
  score is the calibrated logit (``score_kind = "statistic"``), thresholded at the run's
  false-alarm rate like every classical detector; 0 is a calibrated P(attack) of 0.5.
- **paper** (``liquid-ho-paper``, ``lstm-paper``, …): the paper's protocol reproduced,
  the probability of attack at each frame's window of L rows, alarm at γ = 0.5
  (``score_kind = "probability"``); kept for the reproduction tables.

Which checkpoint: ``checkpoint=PATH``, or by default the one shipped in
``spoofbench/checkpoints/`` for the architecture, the input set, the protocol and the
*sensor rate of the data*. The rate is read from the clean calibration tables the harness
always hands to :meth:`LearnedDetector.fit` (median time step inside segments), so one
registered name serves the 10 Hz highway scenarios and the 1 Hz rover / AV-GPS data
alike. A checkpoint trained for another rate, input set or protocol is refused unless
``allow_mismatch=True``; a missing one is a one-line error that names the path and the
``spoofbench train`` command that makes it.

``uses`` follows the input set (:attr:`InputSpec.uses
<spoofbench.learned.features.InputSpec.uses>`), so the quality-blind variants honestly
declare that they never read HDOP, satellites or the fix flag as a cue.

Streaming (:meth:`LearnedDetector.update`) runs the fast
:class:`~spoofbench.learned.inference.StreamingScorer`; :meth:`score_batch` scores all
windows (paper) or the whole segment's recurrence (deployment) of a table at once, and a
deployment detector's ``score_many`` steps every segment of many tables together. Both
paths run a float64 copy of the float32 weights, so they agree to float64 rounding (far
below the conformance check's 1e-9), not just to 1e-5.

A detector only scores with its checkpoint, so it loads it ``scoring=True``: a deployment
liquid-HO (``liquid-ho``, ``liquid-ho-blind``, any ``inputs``) then scores in numpy and
never imports torch (:mod:`spoofbench.learned.numpy_liquid`; docs/learned.md, 'Scoring
without torch'); every other model is its torch model.

The GPS-IDS snapshot classifiers (scikit-learn MLP and random forest) are *not*
registered: a scikit-learn model persists only as a pickle, which spoofbench refuses to
load. :func:`snapshot_detector` turns an in-memory :class:`TrainedSnapshot` (trained on
the fly, e.g. by ``benchmarks/learned_results.py``) into a detector class that the harness
can run by name.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import pandas as pd

from spoofbench.detectors.base import Detector
from spoofbench.detectors.residual import finish_batch
from spoofbench.episode import segment_slices
from spoofbench.errors import ConfigError, DataError, DetectorError
from spoofbench.evidence import ResidualNormalizer
from spoofbench.learned.features import (
    FeatureScaler,
    FeatureStream,
    InputSpec,
    build_features,
    get_input_spec,
)

if TYPE_CHECKING:  # torch and scikit-learn load only when a model of theirs is loaded
    from spoofbench.learned.baselines import SnapshotClassifier
    from spoofbench.learned.checkpoint import Checkpoint

#: Where the shipped checkpoints live (package data).
CHECKPOINT_DIR = Path(__file__).resolve().parents[1] / "checkpoints"


def sampling_rate(tables: Sequence[pd.DataFrame]) -> float:
    """The frame rate in Hz of observation tables: 1 / median time step inside segments."""
    steps = []
    for obs in tables:
        t = obs["t"].to_numpy(dtype=float)
        for _, rows in segment_slices(obs["segment"].to_numpy()):
            steps.append(np.diff(t[rows]))
    dt = np.concatenate(steps) if steps else np.zeros(0)
    dt = dt[dt > 0]
    if not len(dt):
        raise DataError(
            "cannot tell the sensor rate: the clean tables given to fit() have "
            "no segment with two frames; give longer clean episodes"
        )
    return float(f"{1.0 / float(np.median(dt)):.6g}")


def checkpoint_name(arch: str, inputs: str, rate_hz: float, protocol: str = "paper") -> str:
    """The file name of a shipped checkpoint, e.g. ``liquid-ho-full-10hz.safetensors``
    (paper) or ``liquid-ho-full-10hz-deployment.safetensors``."""
    suffix = "" if protocol == "paper" else f"-{protocol}"
    return f"{arch}-{inputs}-{rate_hz:g}hz{suffix}.safetensors"


def shipped_checkpoint(arch: str, inputs: str, rate_hz: float, protocol: str = "paper") -> Path:
    return CHECKPOINT_DIR / checkpoint_name(arch, inputs, rate_hz, protocol)


#: A catalog scenario at each rate the shipped checkpoints cover (for error messages).
SCENARIO_AT_RATE: dict[float, str] = {10.0: "highway", 1.0: "rover"}


def train_command(
    arch: str, inputs: str, rate_hz: float, out: Path | str, protocol: str = "paper"
) -> str:
    """The ``spoofbench train`` command line that writes a checkpoint to ``out``."""
    env = SCENARIO_AT_RATE.get(rate_hz, f"SCENARIO_AT_{rate_hz:g}HZ")
    return (
        f"spoofbench train {arch} --on synthetic --env {env} --inputs {inputs} "
        f"--protocol {protocol} --out {out}"
    )


class FeatureModelDetector(Detector):
    """A trained model over the learned feature rows: the streaming and batch plumbing.

    ``fit`` (in a subclass) sets ``rate_hz_``, the streaming pair ``_features`` /
    ``_scorer``, and what the batch path needs (:meth:`_statistics`,
    :meth:`_score_segment`); both paths then score the same rows.
    """

    score_kind = "probability"
    #: A neural network over every window: the slowest kind of detector to judge.
    relative_cost = 10.0
    #: What ``fit`` does, for the not-fitted message.
    fit_hint: ClassVar[str] = ""

    def _statistics(self) -> tuple[ResidualNormalizer, InputSpec, FeatureScaler]:
        raise NotImplementedError

    def _score_segment(self, rows: np.ndarray, segment: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _require_fitted(self) -> None:
        if not hasattr(self, "rate_hz_"):
            raise DetectorError(
                f"detector {self.info_key!r} is not fitted; call "
                f"fit(clean_observation_tables) first{self.fit_hint}"
            )

    def reset_state(self) -> None:
        if hasattr(self, "rate_hz_"):
            self._features.reset()
            self._scorer.reset()

    def update(self, frame: Mapping[str, float]) -> float:
        self._require_fitted()
        return self._scorer.update(self._features.update(frame), frame["segment"])

    def score_batch(self, obs: pd.DataFrame) -> np.ndarray:
        self._require_fitted()
        self.begin_episode()
        normalizer, spec, scaler = self._statistics()
        rows, bad = _finite_rows(build_features(obs, normalizer, spec))
        scores = per_segment(self._score_segment, scaler.transform(rows), obs["segment"].to_numpy())
        return finish_batch(self, _poison(scores, bad))


class LearnedDetector(FeatureModelDetector):
    """Base of the checkpoint-backed detectors; a subclass names ``arch`` and ``inputs``."""

    #: Architecture in :data:`spoofbench.learned.models.MODELS`.
    arch: ClassVar[str] = ""
    #: Default input set (``full`` or ``blind``); the ``inputs`` parameter overrides it.
    default_inputs: ClassVar[str] = "full"
    #: The protocol its checkpoints were trained under (docs/learned.md).
    protocol: ClassVar[str] = "paper"
    fit_hint = " (it picks the checkpoint)"

    def __init__(
        self,
        env=None,
        *,
        checkpoint: str | None = None,
        inputs: str | None = None,
        allow_mismatch: bool = False,
        **kwargs: Any,
    ) -> None:
        super().__init__(env, **kwargs)
        if checkpoint is not None and not isinstance(checkpoint, str | Path):
            raise ConfigError(
                f"{self.name}: option checkpoint must be a path to a "
                f".safetensors file, got {checkpoint!r}"
            )
        if not isinstance(allow_mismatch, bool):
            raise ConfigError(
                f"{self.name}: option allow_mismatch must be True or False, got {allow_mismatch!r}"
            )
        self.checkpoint = None if checkpoint is None else str(checkpoint)
        self.inputs = self.default_inputs if inputs is None else inputs
        self._spec: InputSpec = get_input_spec(self.inputs)
        self.allow_mismatch = allow_mismatch
        self.uses = self._spec.uses

    # -- fitting: pick and load the checkpoint ---------------------------------------------
    def checkpoint_path(self, rate_hz: float) -> Path:
        """``checkpoint`` if given, else the shipped one for this rate and input set."""
        if self.checkpoint is not None:
            return Path(self.checkpoint)
        return shipped_checkpoint(self.arch, self.inputs, rate_hz, self.protocol)

    def fit(self, clean: Sequence[pd.DataFrame]) -> LearnedDetector:
        """Read the sensor rate off the clean tables and load the matching checkpoint (for
        scoring: in float64, a stream liquid-HO in numpy)."""
        from spoofbench.learned.checkpoint import load_checkpoint

        rate = sampling_rate(clean)
        path = self.checkpoint_path(rate)
        if not path.is_file():
            shipped = (
                ""
                if self.checkpoint
                else (f" (none shipped for {self.inputs} inputs at {rate:g} Hz)")
            )
            command = train_command(self.arch, self.inputs, rate, path, self.protocol)
            raise DataError(
                f"detector {self.info_key!r}: no checkpoint at {path}{shipped}; "
                f"make one with `{command}`"
                + ("" if self.checkpoint else " and pass checkpoint=PATH")
            )
        ck = load_checkpoint(
            path,
            arch=self.arch,
            rate_hz=rate,
            inputs=self._spec,
            protocol=self.protocol,
            allow_mismatch=self.allow_mismatch,
            scoring=True,
        )
        self.checkpoint_: Checkpoint = ck
        self.rate_hz_ = rate
        self.uses = ck.spec.uses
        self._features, self._scorer = ck.streamers()
        return self

    def _statistics(self) -> tuple[ResidualNormalizer, InputSpec, FeatureScaler]:
        ck = self.checkpoint_
        return ck.normalizer, ck.spec, ck.scaler

    def _score_segment(self, rows: np.ndarray, segment: np.ndarray) -> np.ndarray:
        from spoofbench.learned.inference import torch_threads

        # One episode's windows are a small batch: a second torch thread costs more than it
        # saves (5x more when other processes share the cores). No-op without torch.
        with torch_threads(1):
            return self.checkpoint_.score_rows(rows, segment)


class DeploymentDetector(LearnedDetector):
    """A deployment-protocol checkpoint: the calibrated stream logit, thresholded at the
    run's false-alarm rate (0 = calibrated P(attack) 0.5 when none is set)."""

    protocol = "deployment"
    score_kind = "statistic"
    default_threshold = 0.0
    #: One recurrent step per row (not L), every segment of a call stepped together.
    relative_cost = 2.0

    def score_many(self, tables: Sequence[pd.DataFrame]) -> list[np.ndarray]:
        """Every segment of every table in one lockstep pass (the recurrence is causal and
        starts from zero at each segment, so this equals :meth:`score_batch` per table)."""
        from spoofbench.learned.inference import score_by_segment, torch_threads

        self._require_fitted()
        self.begin_episode()
        normalizer, spec, scaler = self._statistics()
        finite = [_finite_rows(build_features(t, normalizer, spec)) for t in tables]
        with torch_threads(1):
            scores = score_by_segment(
                self.checkpoint_.score_segments,
                [scaler.transform(rows) for rows, _ in finite],
                [t["segment"].to_numpy() for t in tables],
            )
        return [
            finish_batch(self, _poison(s, bad)) for s, (_, bad) in zip(scores, finite, strict=True)
        ]


def per_segment(
    score: Callable[[np.ndarray, np.ndarray], np.ndarray], rows: np.ndarray, segment: np.ndarray
) -> np.ndarray:
    """``score(rows, segment)`` one segment at a time.

    Windows never cross a segment, so this changes no value, except float rounding: a
    batched matrix product may round a row differently when the batch around it differs.
    Scoring each segment on its own makes a segment's scores a function of that segment
    alone, bit for bit, whatever else the table holds (the conformance check demands it).
    """
    out = np.empty(len(rows), dtype=float)
    for _, sl in segment_slices(segment):
        out[sl] = score(rows[sl], segment[sl])
    return out


def _finite_rows(rows: np.ndarray) -> tuple[np.ndarray, int | None]:
    """Rows with non-finite ones zeroed (windowing refuses them), and the first bad row.

    Streaming fails at that row (the scorer refuses a non-finite row), so the batch path
    scores NaN from there on, through :func:`finish_batch`, instead of raising.
    """
    bad = np.flatnonzero(~np.isfinite(rows).all(axis=1))
    if not len(bad):
        return rows, None
    return np.where(np.isfinite(rows), rows, 0.0).astype(rows.dtype), int(bad[0])


def _poison(scores: np.ndarray, bad: int | None) -> np.ndarray:
    scores = np.asarray(scores, dtype=float)
    if bad is not None:
        scores[bad] = math.nan
    return scores


def _learned(
    arch: str, name: str, inputs: str, what: str, base: type[LearnedDetector] = LearnedDetector
) -> type[LearnedDetector]:
    spec = get_input_spec(inputs)
    blind = " quality-blind," if spec.quality_blind else ""
    score = (
        "calibrated stream logit at 1 FA/h (deployment checkpoint)"
        if base.protocol == "deployment"
        else "P(attack) per window, alarm at 0.5 (paper checkpoint)"
    )
    return type(
        f"Learned_{name.replace('-', '_')}",
        (base,),
        {
            "__doc__": f"{what} ({inputs} inputs) from a spoofbench {base.protocol} checkpoint.",
            "__module__": __name__,
            "name": name,
            "arch": arch,
            "default_inputs": inputs,
            "uses": spec.uses,
            "description": f"{what},{blind} {score}",
        },
    )


#: (architecture, name, input set, what) of every learned detector; each is registered
#: under its name (deployment protocol) and under ``NAME-paper`` (the paper's).
_LEARNED: tuple[tuple[str, str, str, str], ...] = (
    ("liquid-ho", "liquid-ho", "full", "liquid-HO"),
    ("liquid-ho", "liquid-ho-blind", "blind", "liquid-HO"),
    ("lstm", "lstm", "full", "LSTM baseline"),
    ("gru", "gru", "full", "GRU baseline"),
    ("tcn", "tcn", "full", "TCN baseline"),
    ("transformer", "transformer", "full", "Transformer baseline"),
    ("cfc", "cfc", "full", "ncps CfC liquid baseline"),
)
#: The paper-protocol detectors (the reproduction tables).
PAPER_DETECTORS: tuple[type[LearnedDetector], ...] = tuple(
    _learned(arch, f"{name}-paper", inputs, f"{what} (paper protocol)")
    for arch, name, inputs, what in _LEARNED
)
#: The deployment-protocol detectors (the defaults).
DEPLOYMENT_DETECTORS: tuple[type[LearnedDetector], ...] = tuple(
    _learned(arch, name, inputs, what, DeploymentDetector) for arch, name, inputs, what in _LEARNED
)
LiquidHODetector = DEPLOYMENT_DETECTORS[0]
LEARNED_DETECTORS: tuple[type[LearnedDetector], ...] = (*DEPLOYMENT_DETECTORS, *PAPER_DETECTORS)

#: Every shipped checkpoint as (detector name, parameters, rate). For both protocols alike:
#: each detector at 10 and 1 Hz, and the quality-blind baselines at 1 Hz (the AV-GPS blind
#: track; liquid-HO's blind variant is a detector of its own). For the deployment protocol
#: also the ``velocity`` input set at 10 Hz (docs/learned.md, 'The velocity cues'; AV-GPS
#: records no receiver velocity, so there is none at 1 Hz).
SHIPPED_CHECKPOINTS: tuple[tuple[str, dict[str, str], float], ...] = (
    *(
        case
        for detectors in (PAPER_DETECTORS, DEPLOYMENT_DETECTORS)
        for case in (
            *((cls.name, {}, rate) for rate in (10.0, 1.0) for cls in detectors),
            *((cls.name, {"inputs": "blind"}, 1.0) for cls in detectors if cls.arch != "liquid-ho"),
        )
    ),
    *(
        (cls.name, {"inputs": "velocity"}, 10.0)
        for cls in DEPLOYMENT_DETECTORS
        if cls.default_inputs == "full"
    ),
)


# -- snapshot classifiers: trained on the fly, never persisted -----------------------------
@dataclass(frozen=True)
class TrainedSnapshot:
    """A fitted snapshot classifier with the statistics its inputs were built with."""

    classifier: SnapshotClassifier
    normalizer: ResidualNormalizer
    scaler: FeatureScaler
    rate_hz: float
    provenance: dict[str, Any] = field(default_factory=dict)
    #: The deployment protocol's ``(scale, shift)`` of the clipped log-odds; ``None``
    #: under the paper protocol (the detector then reports P(attack)).
    calibration: tuple[float, float] | None = None

    @property
    def spec(self) -> InputSpec:
        return self.classifier.spec

    @property
    def protocol(self) -> str:
        return "paper" if self.calibration is None else "deployment"


class SnapshotDetector(FeatureModelDetector):
    """A GPS-IDS-style classifier of the current frame alone (no window, no memory).

    Built by :func:`snapshot_detector` around an in-memory :class:`TrainedSnapshot`; it
    refuses data at another sensor rate than it was trained on unless ``allow_mismatch``.
    """

    trained: ClassVar[TrainedSnapshot | None] = None

    def __init__(
        self,
        env=None,
        *,
        model: TrainedSnapshot | None = None,
        allow_mismatch: bool = False,
        **kwargs: Any,
    ) -> None:
        super().__init__(env, **kwargs)
        self.model = model
        self.allow_mismatch = allow_mismatch
        self._trained = model if model is not None else self.trained
        if self._trained is None:
            raise ConfigError(
                f"{self.name or type(self).__name__}: no trained snapshot "
                "classifier; build the class with snapshot_detector(name, trained)"
            )
        self.uses = self._trained.spec.uses

    def fit(self, clean: Sequence[pd.DataFrame]) -> SnapshotDetector:
        rate = sampling_rate(clean)
        trained = self._trained
        if not self.allow_mismatch and not math.isclose(rate, trained.rate_hz, rel_tol=1e-6):
            raise ConfigError(
                f"detector {self.info_key!r} was trained on {trained.rate_hz:g} Hz "
                f"data, these are {rate:g} Hz; retrain it or pass "
                "allow_mismatch=True"
            )
        from spoofbench.learned.inference import StreamingScorer

        self._features = FeatureStream(trained.normalizer, trained.spec)
        self._scorer = StreamingScorer(
            trained.classifier, trained.scaler, calibration=trained.calibration
        )
        self.rate_hz_ = rate
        return self

    def _statistics(self) -> tuple[ResidualNormalizer, InputSpec, FeatureScaler]:
        trained = self._trained
        return trained.normalizer, trained.spec, trained.scaler

    def _score_segment(self, rows: np.ndarray, segment: np.ndarray) -> np.ndarray:
        trained = self._trained
        if trained.calibration is None:
            return trained.classifier.predict_proba(rows[:, None, :])
        scale, shift = trained.calibration
        return scale * trained.classifier.logit(rows[:, None, :]) + shift


def snapshot_detector(name: str, trained: TrainedSnapshot) -> type[SnapshotDetector]:
    """A detector class named ``name`` that scores with ``trained`` (register it to run it
    by name, e.g. ``register_detector(name, cls)`` before ``spoofbench.runner.run``)."""
    kind = trained.classifier.kind.upper()
    blind = " quality-blind," if trained.spec.quality_blind else ""
    calibrated = trained.calibration is not None
    return type(
        f"Snapshot_{name.replace('-', '_')}",
        (SnapshotDetector,),
        {
            "__module__": __name__,
            "name": name,
            "trained": trained,
            "uses": trained.spec.uses,
            # Deployment: a calibrated logit, thresholded at the target FA/h like a statistic.
            "score_kind": "statistic" if calibrated else "probability",
            "description": f"GPS-IDS-style {kind} snapshot classifier,{blind} trained on the "
            f"fly ({trained.protocol} protocol)",
        },
    )

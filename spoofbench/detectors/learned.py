"""Learned detectors as gym wrappers: liquid-HO and the sequence baselines, from checkpoints.

Each registered learned detector (``liquid-ho``, ``liquid-ho-blind``, ``lstm``, ``gru``,
``tcn``, ``transformer``, ``cfc``) scores with a checkpoint written by ``spoofbench
train``: the probability of attack at each frame's window, alarm at γ = 0.5
(``score_kind = "probability"``, so the harness never re-thresholds it on test labels).

Which checkpoint: ``checkpoint=PATH``, or by default the one shipped in
``spoofbench/checkpoints/`` for the architecture, the input set and the *sensor rate of
the data*. The rate is read from the clean calibration tables the harness always hands
to :meth:`LearnedDetector.fit` (median time step inside segments), so one registered
name serves the 10 Hz highway scenarios and the 1 Hz rover / AV-GPS data alike. A
checkpoint trained for another rate or input set is refused unless
``allow_mismatch=True``; a missing one is a one-line error that names the path and the
``spoofbench train`` command that makes it.

``uses`` follows the input set (:attr:`InputSpec.uses
<spoofbench.learned.features.InputSpec.uses>`), so the quality-blind variants honestly
declare that they never read HDOP, satellites or the fix flag as a cue.

Streaming (:meth:`LearnedDetector.update`) runs the fast
:class:`~spoofbench.learned.inference.StreamingScorer`; :meth:`score_batch` scores all
windows of a table in batches. Both run a float64 copy of the float32 weights, so they
agree to float64 rounding (far below the conformance check's 1e-9), not just to 1e-5.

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

if TYPE_CHECKING:  # torch and scikit-learn load only when a detector is fitted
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


def checkpoint_name(arch: str, inputs: str, rate_hz: float) -> str:
    """The file name of a shipped checkpoint, e.g. ``liquid-ho-full-10hz.safetensors``."""
    return f"{arch}-{inputs}-{rate_hz:g}hz.safetensors"


def shipped_checkpoint(arch: str, inputs: str, rate_hz: float) -> Path:
    return CHECKPOINT_DIR / checkpoint_name(arch, inputs, rate_hz)


#: A catalog scenario at each rate the shipped checkpoints cover (for error messages).
SCENARIO_AT_RATE: dict[float, str] = {10.0: "highway", 1.0: "rover"}


def train_command(arch: str, inputs: str, rate_hz: float, out: Path | str) -> str:
    """The ``spoofbench train`` command line that writes a checkpoint to ``out``."""
    env = SCENARIO_AT_RATE.get(rate_hz, f"SCENARIO_AT_{rate_hz:g}HZ")
    return f"spoofbench train {arch} --on synthetic --env {env} --inputs {inputs} --out {out}"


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
        return shipped_checkpoint(self.arch, self.inputs, rate_hz)

    def fit(self, clean: Sequence[pd.DataFrame]) -> LearnedDetector:
        """Read the sensor rate off the clean tables and load the matching checkpoint."""
        from spoofbench.learned.checkpoint import load_checkpoint  # torch: only when used

        rate = sampling_rate(clean)
        path = self.checkpoint_path(rate)
        if not path.is_file():
            shipped = (
                ""
                if self.checkpoint
                else (f" (none shipped for {self.inputs} inputs at {rate:g} Hz)")
            )
            raise DataError(
                f"detector {self.info_key!r}: no checkpoint at {path}{shipped}; "
                f"make one with `{train_command(self.arch, self.inputs, rate, path)}`"
                + ("" if self.checkpoint else " and pass checkpoint=PATH")
            )
        ck = load_checkpoint(
            path,
            arch=self.arch,
            rate_hz=rate,
            inputs=self._spec,
            allow_mismatch=self.allow_mismatch,
        )
        ck.model.double()
        self.checkpoint_: Checkpoint = ck
        self.rate_hz_ = rate
        self.uses = ck.spec.uses
        self._features, self._scorer = ck.streamers()
        return self

    def _statistics(self) -> tuple[ResidualNormalizer, InputSpec, FeatureScaler]:
        ck = self.checkpoint_
        return ck.normalizer, ck.spec, ck.scaler

    def _score_segment(self, rows: np.ndarray, segment: np.ndarray) -> np.ndarray:
        from spoofbench.learned.inference import score_rows, torch_threads

        # One episode's windows are a small batch: a second torch thread costs more than it
        # saves (5x more when other processes share the cores).
        with torch_threads(1):
            return score_rows(self.checkpoint_.model, rows, segment)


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


def _learned(arch: str, name: str, inputs: str, what: str) -> type[LearnedDetector]:
    spec = get_input_spec(inputs)
    blind = " quality-blind," if spec.quality_blind else ""
    return type(
        f"Learned_{name.replace('-', '_')}",
        (LearnedDetector,),
        {
            "__doc__": f"{what} ({inputs} inputs) from a spoofbench checkpoint.",
            "__module__": __name__,
            "name": name,
            "arch": arch,
            "default_inputs": inputs,
            "uses": spec.uses,
            "description": f"{what},{blind} P(attack) per window, alarm at 0.5 (checkpoint)",
        },
    )


#: The registered learned detectors: liquid-HO (paper) and its comparisons.
LiquidHODetector = _learned("liquid-ho", "liquid-ho", "full", "liquid-HO (paper)")
LiquidHOBlindDetector = _learned("liquid-ho", "liquid-ho-blind", "blind", "liquid-HO (paper)")
LSTMDetector = _learned("lstm", "lstm", "full", "LSTM baseline")
GRUDetector = _learned("gru", "gru", "full", "GRU baseline")
TCNDetector = _learned("tcn", "tcn", "full", "TCN baseline")
TransformerDetector = _learned("transformer", "transformer", "full", "Transformer baseline")
CfCDetector = _learned("cfc", "cfc", "full", "ncps CfC liquid baseline")

LEARNED_DETECTORS: tuple[type[LearnedDetector], ...] = (
    LiquidHODetector,
    LiquidHOBlindDetector,
    LSTMDetector,
    GRUDetector,
    TCNDetector,
    TransformerDetector,
    CfCDetector,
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

    @property
    def spec(self) -> InputSpec:
        return self.classifier.spec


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
        self._scorer = StreamingScorer(trained.classifier, trained.scaler)
        self.rate_hz_ = rate
        return self

    def _statistics(self) -> tuple[ResidualNormalizer, InputSpec, FeatureScaler]:
        trained = self._trained
        return trained.normalizer, trained.spec, trained.scaler

    def _score_segment(self, rows: np.ndarray, segment: np.ndarray) -> np.ndarray:
        return self._trained.classifier.predict_proba(rows[:, None, :])


def snapshot_detector(name: str, trained: TrainedSnapshot) -> type[SnapshotDetector]:
    """A detector class named ``name`` that scores with ``trained`` (register it to run it
    by name, e.g. ``register_detector(name, cls)`` before ``spoofbench.runner.run``)."""
    kind = trained.classifier.kind.upper()
    blind = " quality-blind," if trained.spec.quality_blind else ""
    return type(
        f"Snapshot_{name.replace('-', '_')}",
        (SnapshotDetector,),
        {
            "__module__": __name__,
            "name": name,
            "trained": trained,
            "uses": trained.spec.uses,
            "description": f"GPS-IDS-style {kind} snapshot classifier,{blind} trained on the fly",
        },
    )

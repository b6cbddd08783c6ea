"""Scoring with a trained model: the batch path over windows and its streaming twin.

:func:`predict_proba` scores a set of windows in batches. :func:`score_rows` scores every
row of a (scaled) feature table over padded windows, and :class:`StreamingScorer` gives
the same probabilities fed one row at a time (the tests hold them equal to 1e-5).
The streaming scorer keeps the last L rows of the current segment, or, for liquid-HO,
advances the L in-flight windows together (:class:`~spoofbench.learned.numpy_liquid.LiquidStream`).
It runs torch single-threaded while it steps: on a batch of one, waking a second thread
costs more than it saves.

Both paths compute in the model's dtype (float32 as trained; a detector may score with a
float64 copy, ``model.double()``, so that batch and streaming agree to float64 rounding).

torch and scikit-learn load only when a model of theirs is run: a deployment liquid-HO
loaded for scoring is a :class:`~spoofbench.learned.numpy_liquid.NumpyLiquidHO`, and
scoring it (:func:`stream_logits`, :class:`StreamingScorer`) imports neither
(docs/learned.md, 'Scoring without torch').
"""

from __future__ import annotations

import sys
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any, TypeAlias

import numpy as np

from spoofbench.episode import segment_slices
from spoofbench.errors import ConfigError, DataError
from spoofbench.learned.features import FeatureScaler
from spoofbench.learned.numpy_liquid import NumpyLiquidHO
from spoofbench.learned.windows import Windows, make_windows

if TYPE_CHECKING:  # imported when a model of theirs exists (see _loaded)
    import torch

    from spoofbench.learned.base import WindowModel
    from spoofbench.learned.baselines import SnapshotClassifier

Model: TypeAlias = "WindowModel | SnapshotClassifier"


def _loaded(module: str, name: str) -> Any:
    """Class ``name`` of ``module`` if that module is imported, else None: an object of a
    class never imported cannot exist, so isinstance tests need not import torch or
    scikit-learn (seconds) to answer no."""
    loaded = sys.modules.get(module)
    return None if loaded is None else getattr(loaded, name)


def _is_snapshot(model: object) -> bool:
    """Whether ``model`` is a scikit-learn snapshot classifier."""
    cls = _loaded("spoofbench.learned.baselines", "SnapshotClassifier")
    return cls is not None and isinstance(model, cls)


def _is_torch_model(model: object) -> bool:
    """Whether ``model`` is a torch window model."""
    cls = _loaded("spoofbench.learned.base", "WindowModel")
    return cls is not None and isinstance(model, cls)


@contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """Run torch with ``n`` intra-op threads inside the block (None: leave as is; torch
    not imported: nothing runs in torch there, and it is not imported to ask)."""
    torch = sys.modules.get("torch")
    if n is None or torch is None:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def probability(logit: np.ndarray | float) -> np.ndarray:
    """σ(logit) in float64 (one definition for the batch and the streaming path)."""
    return 1.0 / (1.0 + np.exp(-np.asarray(logit, dtype=np.float64)))


def model_dtype(model: WindowModel) -> torch.dtype:
    """The floating dtype of a model's parameters (what its inputs are cast to)."""
    return next(model.parameters()).dtype


def predict_logits(model: WindowModel, windows: Windows, batch_size: int = 4096) -> np.ndarray:
    """Endpoint logits of every window, in eval mode and without autograd."""
    import torch

    was_training = model.training
    model.eval()
    dtype = model_dtype(model)
    out = np.empty(len(windows), dtype=np.float64)
    try:
        with torch.inference_mode():
            for a in range(0, len(windows), batch_size):
                batch = torch.from_numpy(windows.take(slice(a, a + batch_size))).to(dtype)
                out[a : a + batch_size] = model(batch).numpy()
    finally:
        model.train(was_training)
    return out


def predict_proba(model: Model, windows: Windows, batch_size: int = 4096) -> np.ndarray:
    """P(attack) of every window's endpoint."""
    if _is_snapshot(model):
        return model.predict_proba(windows.endpoint_rows()[:, None, :])
    return probability(predict_logits(model, windows, batch_size))


def score_logits(
    model: WindowModel, rows: np.ndarray, segment: np.ndarray, batch_size: int = 4096
) -> np.ndarray:
    """The logit at every row of a scaled feature table, over zero-padded windows.

    A liquid-HO model scores each segment's padded run of rows without gathering its
    windows (:meth:`~spoofbench.learned.liquid_ho.LiquidHO.run_logits`); every other
    model scores the gathered windows in batches of ``batch_size``.
    """
    windows = make_windows(rows, segment, model.window)
    if getattr(model, "encoder", None) != "liquid":
        return predict_logits(model, windows, batch_size)
    return _run_logits(model, windows, np.asarray(segment))


def score_rows(
    model: Model, rows: np.ndarray, segment: np.ndarray, batch_size: int = 4096
) -> np.ndarray:
    """P(attack) at every row of a scaled feature table, over zero-padded windows
    (σ of :func:`score_logits`; a snapshot classifier's own probability)."""
    if _is_snapshot(model):
        return predict_proba(model, make_windows(rows, segment, model.window), batch_size)
    return probability(score_logits(model, rows, segment, batch_size))


def is_stream(model: Model) -> bool:
    """Whether ``model`` carries its state over whole segments (``memory="stream"``)."""
    return getattr(model, "memory", "window") == "stream"


def stream_logits(
    model: WindowModel | NumpyLiquidHO, segments: list[np.ndarray]
) -> list[np.ndarray]:
    """Stream memory: the logit at every row of each scaled segment ``(T_i, F)``, all
    segments stepped together (right-padded to the longest: the model is causal, so the
    padding changes no logit of a real row), in eval mode without autograd. A
    :class:`~spoofbench.learned.numpy_liquid.NumpyLiquidHO` steps them in numpy."""
    if isinstance(model, NumpyLiquidHO):
        return model.stream_logits(segments)
    import torch

    was_training = model.training
    model.eval()
    dtype = model_dtype(model)
    out = [np.empty(0, dtype=np.float64) for _ in segments]
    live = [i for i, seg in enumerate(segments) if len(seg)]
    if not live:
        return out
    longest = max(len(segments[i]) for i in live)
    batch = np.zeros((len(live), longest, segments[live[0]].shape[1]), dtype=np.float64)
    for j, i in enumerate(live):
        batch[j, : len(segments[i])] = segments[i]
    try:
        with torch.inference_mode():
            logits = model.sequence_logits(torch.from_numpy(batch).to(dtype)).double().numpy()
    finally:
        model.train(was_training)
    for j, i in enumerate(live):
        out[i] = logits[j, : len(segments[i])].copy()
    return out


def score_by_segment(
    score: Callable[[list[np.ndarray]], list[np.ndarray]],
    rows: Sequence[np.ndarray],
    segments: Sequence[np.ndarray],
) -> list[np.ndarray]:
    """``score`` (segments in, one score array per segment out) handed every segment of
    every table ``rows[i]`` (segment ids ``segments[i]``) in one call, the results put back
    table by table: how many tables' segments are stepped together."""
    slices = [[sl for _, sl in segment_slices(np.asarray(seg))] for seg in segments]
    flat = iter(score([r[sl] for r, sls in zip(rows, slices, strict=True) for sl in sls]))
    out = []
    for r, sls in zip(rows, slices, strict=True):
        scores = np.empty(len(r), dtype=np.float64)
        for sl in sls:
            scores[sl] = next(flat)
        out.append(scores)
    return out


def _run_logits(model: WindowModel, windows: Windows, segment: np.ndarray) -> np.ndarray:
    """Endpoint logits of every window, one segment's padded run at a time."""
    import torch

    was_training = model.training
    model.eval()
    dtype = model_dtype(model)
    out = np.empty(len(windows), dtype=np.float64)
    try:
        with torch.inference_mode():
            for _, rows in segment_slices(segment):
                first = int(windows.starts[rows.start])
                run = windows.rows[first : first + rows.stop - rows.start + model.window - 1]
                out[rows] = model.run_logits(torch.from_numpy(run).to(dtype)).numpy()
    finally:
        model.train(was_training)
    return out


class StreamingScorer:
    """Feed one feature row at a time; get the probability the batch path gives that row.

    ``scaler`` (if given) standardises raw rows first. A change of ``segment`` starts a
    new segment: the window restarts from zero padding, as in :func:`make_windows`.
    """

    def __init__(
        self,
        model: Model | NumpyLiquidHO,
        scaler: FeatureScaler | None = None,
        *,
        threads: int | None = 1,
        calibration: tuple[float, float] | None = None,
    ) -> None:
        self.model = model
        self.scaler = scaler
        #: The deployment protocol's ``(scale, shift)``: then :meth:`update` returns the
        #: calibrated logit ``scale·z + shift`` (thresholded in logit space), not σ(z).
        self.calibration = calibration
        self.threads = threads
        self.window = model.window
        # A snapshot classifier's batch path scales float64 feature rows to float32 once;
        # casting the raw row to float32 first would round twice.
        self._snapshot = _is_snapshot(model)
        self._row_dtype = np.float64 if self._snapshot else np.float32
        if _is_torch_model(model):
            model.eval()
            self._dtype = model_dtype(model)
        self._fast = model.streamer() if hasattr(model, "streamer") else None
        self.reset()

    @property
    def fast_path(self) -> bool:
        """True when the model streams natively (liquid-HO) instead of re-scoring a window."""
        return self._fast is not None

    def reset(self) -> None:
        self._segment: object = None
        self._rows: deque[np.ndarray] = deque(maxlen=self.window)
        if self._fast is not None:
            self._fast.reset()

    def update(self, row: np.ndarray, segment: object = 0) -> float:
        row = np.asarray(row, dtype=self._row_dtype)
        if row.shape != (self.model.spec.n_features,):
            raise ConfigError(
                f"{self.model.arch}: expected a feature row of "
                f"{self.model.spec.n_features} values for input set "
                f"{self.model.spec.name!r}, got shape {row.shape}"
            )
        if not np.isfinite(row).all():
            raise DataError(
                f"feature row has non-finite values at column(s) "
                f"{np.flatnonzero(~np.isfinite(row)).tolist()}; check the frame"
            )
        if self.scaler is not None:
            row = self.scaler.transform(row[None, :])[0]
        if segment != self._segment:
            self.reset()
            self._segment = segment
        if self._fast is not None:
            return self._score(self._fast.step(row))
        self._rows.append(row)
        window = np.zeros((1, self.window, len(row)), dtype=np.float32)
        window[0, self.window - len(self._rows) :] = np.stack(self._rows)
        if self._snapshot:
            if self.calibration is not None:
                return self._score(float(self.model.logit(window)[0]))
            return float(self.model.predict_proba(window)[0])
        import torch

        with torch_threads(self.threads), torch.inference_mode():
            logit = float(self.model(torch.from_numpy(window).to(self._dtype))[0])
        return self._score(logit)

    def _score(self, logit: float) -> float:
        """σ(logit), or the calibrated logit under the deployment protocol."""
        if self.calibration is not None:
            scale, shift = self.calibration
            return float(scale * logit + shift)
        return float(probability(logit))

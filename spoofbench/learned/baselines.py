"""The learned baselines, on the same inputs and windows as liquid-HO.

Sequence models (the paper's comparisons plus the public liquid network), all
``forward(windows (B, L, F)) -> logits (B,)`` read at the last window position:

- :class:`LSTMClassifier`, :class:`GRUClassifier`: one recurrent layer over e_t.
- :class:`TCNClassifier`: residual blocks of two causal dilated convolutions each
  (dilations 1, 2, 4, …; with the defaults the receptive field is 29 rows ≥ L).
- :class:`TransformerClassifier`: a small encoder with learned positions and a causal
  mask over the window.
- :class:`CfCClassifier`: ``ncps.torch.CfC``, the closed-form continuous-time liquid cell.

Snapshot classifiers (GPS-IDS style): :class:`SnapshotClassifier` fits a scikit-learn MLP
or random forest on the endpoint frame of each window only, i.e. on per-frame vehicle
behaviour (use the ``behaviour`` / ``behaviour-blind`` input sets).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch
from sklearn.ensemble import RandomForestClassifier
from sklearn.neural_network import MLPClassifier
from sklearn.pipeline import Pipeline, make_pipeline
from sklearn.preprocessing import StandardScaler
from torch import nn

from spoofbench.errors import ConfigError, DataError
from spoofbench.learned.base import WindowModel, check_memory, positive
from spoofbench.learned.features import InputSpec


class _RecurrentClassifier(WindowModel):
    rnn_class: ClassVar[type[nn.RNNBase]]

    def __init__(
        self,
        spec: InputSpec,
        window: int = 10,
        *,
        d_h: int = 64,
        num_layers: int = 1,
        memory: str = "window",
    ) -> None:
        extra = {} if memory == "window" else {"memory": memory}
        super().__init__(spec, window, d_h=d_h, num_layers=num_layers, **extra)
        positive("d_h", d_h, integer=True)
        positive("num_layers", num_layers, integer=True)
        self.memory = check_memory(self.arch, memory, streams=True)
        self.rnn = self.rnn_class(spec.n_features, d_h, num_layers=num_layers, batch_first=True)
        self.readout = nn.Linear(d_h, 1)

    def forward(self, windows: torch.Tensor) -> torch.Tensor:
        self.check_input(windows)
        seq, _ = self.rnn(windows)
        return self.readout(seq[:, -1])[:, 0]

    def sequence_logits(self, rows: torch.Tensor) -> torch.Tensor:
        if self.memory != "stream":
            return super().sequence_logits(rows)
        self.check_input(rows)
        seq, _ = self.rnn(rows)
        return self.readout(seq)[..., 0]

    def streamer(self) -> RecurrentStream | None:
        """Stream memory: a carried-state evaluator (window memory re-scores windows)."""
        return RecurrentStream(self) if self.memory == "stream" else None


class RecurrentStream:
    """One row at a time through the model's own ``nn.LSTM``/``nn.GRU`` with its state
    carried, so a segment streamed equals :meth:`sequence_logits` on it."""

    def __init__(self, model: _RecurrentClassifier) -> None:
        self.model = model
        self.dtype = next(model.parameters()).dtype
        self.reset()

    def reset(self) -> None:
        self._state: Any = None

    def step(self, row: np.ndarray) -> float:
        x = torch.as_tensor(np.asarray(row), dtype=self.dtype).view(1, 1, -1)
        with torch.inference_mode():
            seq, self._state = self.model.rnn(x, self._state)
            return float(self.model.readout(seq[0, 0])[0])


class LSTMClassifier(_RecurrentClassifier):
    arch = "lstm"
    rnn_class = nn.LSTM


class GRUClassifier(_RecurrentClassifier):
    arch = "gru"
    rnn_class = nn.GRU


class _CausalBlock(nn.Module):
    """Two causal dilated convolutions with a residual connection."""

    def __init__(
        self, c_in: int, c_out: int, kernel_size: int, dilation: int, dropout: float
    ) -> None:
        super().__init__()
        self.pad = (kernel_size - 1) * dilation
        self.conv1 = nn.Conv1d(c_in, c_out, kernel_size, dilation=dilation)
        self.conv2 = nn.Conv1d(c_out, c_out, kernel_size, dilation=dilation)
        self.drop = nn.Dropout(dropout)
        self.skip = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, C, L)
        y = self.drop(torch.relu(self.conv1(nn.functional.pad(x, (self.pad, 0)))))
        y = self.drop(torch.relu(self.conv2(nn.functional.pad(y, (self.pad, 0)))))
        return torch.relu(y + self.skip(x))


class TCNClassifier(WindowModel):
    arch = "tcn"

    def __init__(
        self,
        spec: InputSpec,
        window: int = 10,
        *,
        channels: int = 64,
        kernel_size: int = 3,
        levels: int = 3,
        dropout: float = 0.0,
        memory: str = "window",
    ) -> None:
        super().__init__(
            spec, window, channels=channels, kernel_size=kernel_size, levels=levels, dropout=dropout
        )
        check_memory(self.arch, memory, streams=False)
        for name, value in (
            ("channels", channels),
            ("kernel_size", kernel_size),
            ("levels", levels),
        ):
            positive(name, value, integer=True)
        blocks = [
            _CausalBlock(
                spec.n_features if i == 0 else channels, channels, kernel_size, 2**i, dropout
            )
            for i in range(levels)
        ]
        self.blocks = nn.Sequential(*blocks)
        self.readout = nn.Linear(channels, 1)

    def forward(self, windows: torch.Tensor) -> torch.Tensor:
        self.check_input(windows)
        y = self.blocks(windows.transpose(1, 2))
        return self.readout(y[:, :, -1])[:, 0]


class TransformerClassifier(WindowModel):
    arch = "transformer"

    def __init__(
        self,
        spec: InputSpec,
        window: int = 10,
        *,
        d_model: int = 64,
        nhead: int = 4,
        num_layers: int = 2,
        dim_feedforward: int = 128,
        dropout: float = 0.0,
        memory: str = "window",
    ) -> None:
        check_memory(self.arch, memory, streams=False)
        super().__init__(
            spec,
            window,
            d_model=d_model,
            nhead=nhead,
            num_layers=num_layers,
            dim_feedforward=dim_feedforward,
            dropout=dropout,
        )
        for name, value in (
            ("d_model", d_model),
            ("nhead", nhead),
            ("num_layers", num_layers),
            ("dim_feedforward", dim_feedforward),
        ):
            positive(name, value, integer=True)
        if d_model % nhead:
            raise ConfigError(f"d_model ({d_model}) must be a multiple of nhead ({nhead})")
        self.embed = nn.Linear(spec.n_features, d_model)
        self.position = nn.Parameter(torch.zeros(window, d_model).normal_(0.0, 0.02))
        layer = nn.TransformerEncoderLayer(
            d_model, nhead, dim_feedforward, dropout, batch_first=True
        )
        self.encoder = nn.TransformerEncoder(layer, num_layers, enable_nested_tensor=False)
        self.register_buffer(
            "mask", nn.Transformer.generate_square_subsequent_mask(window), persistent=False
        )
        self.readout = nn.Linear(d_model, 1)

    def forward(self, windows: torch.Tensor) -> torch.Tensor:
        self.check_input(windows)
        if windows.shape[1] != self.window:
            raise ConfigError(
                f"transformer built for windows of {self.window} rows, got {windows.shape[1]}"
            )
        y = self.encoder(self.embed(windows) + self.position, mask=self.mask, is_causal=True)
        return self.readout(y[:, -1])[:, 0]


class CfCClassifier(WindowModel):
    arch = "cfc"

    def __init__(
        self,
        spec: InputSpec,
        window: int = 10,
        *,
        units: int = 64,
        mode: str = "default",
        backbone_units: int = 128,
        backbone_layers: int = 1,
        memory: str = "window",
    ) -> None:
        check_memory(self.arch, memory, streams=False)
        super().__init__(
            spec,
            window,
            units=units,
            mode=mode,
            backbone_units=backbone_units,
            backbone_layers=backbone_layers,
        )
        from ncps.torch import CfC

        positive("units", units, integer=True)
        if mode not in ("default", "pure", "no_gate"):
            raise ConfigError(f"unknown CfC mode {mode!r}; choose default, pure or no_gate")
        self.cfc = CfC(
            spec.n_features,
            units,
            return_sequences=False,
            batch_first=True,
            mode=mode,
            backbone_units=backbone_units,
            backbone_layers=backbone_layers,
        )
        self.readout = nn.Linear(units, 1)

    def forward(self, windows: torch.Tensor) -> torch.Tensor:
        self.check_input(windows)
        last, _ = self.cfc(windows)
        return self.readout(last)[:, 0]


SNAPSHOT_KINDS = ("mlp", "rf")


class SnapshotClassifier:
    """A scikit-learn classifier of the endpoint frame alone (GPS-IDS style)."""

    def __init__(
        self, spec: InputSpec, window: int = 10, *, kind: str = "rf", seed: int = 0, **params: Any
    ) -> None:
        if kind not in SNAPSHOT_KINDS:
            raise ConfigError(f"unknown snapshot classifier {kind!r}; choose mlp or rf")
        self.arch = f"snapshot-{kind}"
        self.spec, self.window, self.kind, self.seed = spec, window, kind, seed
        self.params = params
        self.model_: Pipeline | None = None

    def _estimator(self) -> Pipeline:
        if self.kind == "mlp":
            options = {
                "hidden_layer_sizes": (64, 32),
                "max_iter": 300,
                "early_stopping": True,
                **self.params,
            }
            return make_pipeline(StandardScaler(), MLPClassifier(random_state=self.seed, **options))
        options = {"n_estimators": 200, "min_samples_leaf": 2, "n_jobs": 1, **self.params}
        return make_pipeline(RandomForestClassifier(random_state=self.seed, **options))

    def fit(
        self,
        windows: np.ndarray,
        labels: np.ndarray,
        sample_weight: np.ndarray | None = None,
    ) -> SnapshotClassifier:
        """Fit on each window's endpoint frame; ``sample_weight`` weighs rows (the
        deployment protocol's detectability weights)."""
        labels = np.asarray(labels)
        if len(np.unique(labels)) < 2:
            raise DataError("snapshot classifier needs both normal and attack windows")
        estimator = self._estimator()
        options = {}
        if sample_weight is not None:
            options[f"{estimator.steps[-1][0]}__sample_weight"] = np.asarray(sample_weight)
        self.model_ = estimator.fit(np.asarray(windows)[:, -1, :], labels, **options)
        return self

    def predict_proba(self, windows: np.ndarray) -> np.ndarray:
        """P(attack) per window, from its endpoint frame."""
        if self.model_ is None:
            raise DataError(f"{self.arch} is not fitted; call fit() first")
        rows = np.asarray(windows)[:, -1, :]
        if self.kind == "rf":
            return _forest_proba(self.model_[-1], rows)
        # In float64: float32 products round differently for one row and for many (BLAS
        # blocks them), and streaming must equal the batch path.
        return self.model_.predict_proba(rows.astype(np.float64))[:, 1]

    def logit(self, windows: np.ndarray) -> np.ndarray:
        """log-odds of :meth:`predict_proba`, clipped to ±:data:`LOGIT_LIMIT`.

        A forest's vote share is often exactly 0 or 1; the clip keeps such a row finite,
        so the deployment protocol's calibration and its logit-space threshold see
        numbers (tied rows stay tied: the clip moves no row past another)."""
        p = np.clip(self.predict_proba(windows), _P_LIMIT, 1.0 - _P_LIMIT)
        return np.log(p) - np.log1p(-p)


#: The largest |logit| a snapshot classifier reports (P clipped to [σ(−12), σ(12)]).
LOGIT_LIMIT = 12.0
_P_LIMIT = 1.0 / (1.0 + np.exp(LOGIT_LIMIT))


def _forest_proba(forest: RandomForestClassifier, rows: np.ndarray) -> np.ndarray:
    """The forest's P(class 1), summed tree by tree in their order.

    This is what ``RandomForestClassifier.predict_proba`` computes with ``n_jobs=1``, bit
    for bit, without its per-call input validation and joblib dispatch: ~2 ms instead of
    ~30 ms for one frame, which is what streaming asks for (the tests hold the two equal).
    """
    rows = np.ascontiguousarray(rows, dtype=np.float32)
    proba = np.zeros((len(rows), forest.n_classes_))
    for tree in forest.estimators_:
        proba += tree.tree_.predict(rows)[:, : forest.n_classes_]
    return (proba / len(forest.estimators_))[:, 1]

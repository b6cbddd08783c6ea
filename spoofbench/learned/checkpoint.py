"""Checkpoints: weights in safetensors, everything needed to use them in its metadata.

One ``.safetensors`` file holds the model's tensors and, under the metadata key
``spoofbench``, a JSON config: architecture and hyper-parameters, input set, window length,
sensor rate, the residual normaliser's Σ, the feature scaler's statistics, the threshold,
the training summary and the provenance (what data, seeds, command, package versions).

Loading never unpickles: a torch ``.pt`` pickle is refused (unpickling can run code), and
so is a file whose tensors do not fit the architecture its config names. A checkpoint
trained for another sensor rate or input set is refused unless ``allow_mismatch=True``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import save

from spoofbench import atomic
from spoofbench.errors import ConfigError, DataError, SpoofbenchError
from spoofbench.evidence import ResidualNormalizer
from spoofbench.learned.base import WindowModel
from spoofbench.learned.features import (
    FeatureScaler,
    FeatureStream,
    InputSpec,
    build_features,
    get_input_spec,
)
from spoofbench.learned.inference import StreamingScorer, score_rows
from spoofbench.learned.models import build_model
from spoofbench.learned.train import GAMMA, TrainResult
from spoofbench.provenance import provenance as run_provenance

FORMAT = "spoofbench-checkpoint/1"
_META_KEY = "spoofbench"


@dataclass
class Checkpoint:
    """A loaded checkpoint: the model (eval mode) and the statistics it was trained with."""

    model: WindowModel
    spec: InputSpec
    scaler: FeatureScaler
    normalizer: ResidualNormalizer
    rate_hz: float
    config: dict[str, Any]

    @property
    def window(self) -> int:
        return self.model.window

    def features(self, obs: pd.DataFrame) -> np.ndarray:
        """The scaled model inputs of an observation table (batch path)."""
        return self.scaler.transform(build_features(obs, self.normalizer, self.spec))

    def score_table(self, obs: pd.DataFrame) -> np.ndarray:
        """P(attack) at every row of an observation table, over zero-padded windows."""
        return score_rows(self.model, self.features(obs), obs["segment"].to_numpy())

    def streamers(self) -> tuple[FeatureStream, StreamingScorer]:
        """The streaming twins of :meth:`score_table`: frame → raw row → probability."""
        return FeatureStream(self.normalizer, self.spec), StreamingScorer(self.model, self.scaler)


def save_checkpoint(
    path: str | Path,
    model: WindowModel,
    *,
    scaler: FeatureScaler,
    normalizer: ResidualNormalizer,
    rate_hz: float,
    provenance: dict[str, Any] | None = None,
    train_result: TrainResult | None = None,
) -> Path:
    """Write ``model`` and its config atomically to ``path`` (a ``.safetensors`` file)."""
    if not isinstance(model, WindowModel):
        raise ConfigError(
            f"only torch window models have checkpoints, not "
            f"{type(model).__name__}; snapshot classifiers are retrained"
        )
    if normalizer.sigma_ is None:
        raise DataError("the residual normalizer is not fitted; fit it before saving")
    if not (isinstance(rate_hz, int | float) and rate_hz > 0):
        raise ConfigError(f"rate_hz must be a positive number, got {rate_hz!r}")
    config = {
        "format": FORMAT,
        "arch": model.arch,
        "hparams": model.hparams,
        "window": model.window,
        "inputs": model.spec.to_dict(),
        "rate_hz": float(rate_hz),
        "sigma": np.asarray(normalizer.sigma_).tolist(),
        "eps": normalizer.eps,
        "scaler": scaler.to_dict(),
        "threshold": GAMMA,
        "train": None if train_result is None else train_result.to_dict(),
        "provenance": {**run_provenance(), **(provenance or {})},
    }
    tensors = {k: v.detach().contiguous().clone() for k, v in model.state_dict().items()}
    data = save(tensors, metadata={_META_KEY: atomic.dumps_json(config)})
    path = Path(path)
    atomic.write_bytes(path, data)
    return path


def read_config(path: str | Path) -> dict[str, Any]:
    """The JSON config of a checkpoint, without building the model."""
    return _open(Path(path))[0]


def load_checkpoint(
    path: str | Path,
    *,
    arch: str | None = None,
    rate_hz: float | None = None,
    inputs: str | InputSpec | None = None,
    allow_mismatch: bool = False,
) -> Checkpoint:
    """Load and check a checkpoint.

    ``arch``, ``rate_hz`` and ``inputs`` state what the caller needs; a checkpoint made
    for another architecture is always refused, one for another rate or input set unless
    ``allow_mismatch`` is true.
    """
    path = Path(path)
    config, tensors = _open(path)
    if arch is not None and config["arch"] != arch:
        raise ConfigError(
            f"{path}: checkpoint is for architecture {config['arch']!r}, not "
            f"{arch!r}; pass a {arch} checkpoint"
        )
    spec = InputSpec.from_dict(config["inputs"])
    if not allow_mismatch:
        _check_expected(path, config, spec, rate_hz, inputs)
    try:
        model = build_model(config["arch"], spec, int(config["window"]), **config["hparams"])
    except (SpoofbenchError, TypeError) as exc:
        raise DataError(
            f"{path}: cannot rebuild architecture {config['arch']!r} from its config: {exc}"
        ) from None
    _check_tensors(path, config["arch"], model.state_dict(), tensors)
    model.load_state_dict(tensors)
    model.eval()
    normalizer = ResidualNormalizer(eps=float(config["eps"])).set_sigma(np.array(config["sigma"]))
    return Checkpoint(
        model,
        spec,
        FeatureScaler.from_dict(config["scaler"]),
        normalizer,
        float(config["rate_hz"]),
        config,
    )


def _open(path: Path) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    if not path.is_file():
        raise DataError(
            f"checkpoint {path} not found; train one with `spoofbench train` or "
            "give the path of an existing .safetensors file"
        )
    with path.open("rb") as fh:
        head = fh.read(9)
    # A safetensors file is an 8-byte header length, then the JSON header ("{"); its first
    # byte may well be 0x80, so only a file that is not safetensors-shaped can be a pickle.
    safetensors_shaped = head[8:9] == b"{"
    if not safetensors_shaped and (head.startswith(b"PK\x03\x04") or head[:1] == b"\x80"):
        raise DataError(
            f"{path}: a torch pickle checkpoint; spoofbench refuses pickles "
            "(loading one can run arbitrary code); use a .safetensors checkpoint "
            "written by spoofbench"
        )
    try:
        with safe_open(str(path), framework="pt") as fh:
            meta = fh.metadata() or {}
            tensors = {k: fh.get_tensor(k) for k in fh.keys()}  # noqa: SIM118
    except (SafetensorError, OSError, ValueError) as exc:
        raise DataError(
            f"{path}: not a readable safetensors checkpoint ({exc}); re-download or retrain it"
        ) from None
    try:
        config = json.loads(meta[_META_KEY])
    except (KeyError, json.JSONDecodeError):
        raise DataError(
            f"{path}: safetensors file without a spoofbench config; it was not "
            "written by spoofbench.learned.checkpoint.save_checkpoint"
        ) from None
    if not isinstance(config, dict) or config.get("format") != FORMAT:
        raise DataError(
            f"{path}: unsupported checkpoint format "
            f"{config.get('format') if isinstance(config, dict) else config!r}; "
            f"this spoofbench reads {FORMAT}"
        )
    missing = [
        k
        for k in ("arch", "hparams", "window", "inputs", "rate_hz", "sigma", "eps", "scaler")
        if k not in config
    ]
    if missing:
        raise DataError(f"{path}: checkpoint config lacks {', '.join(missing)}")
    return config, tensors


def _check_expected(
    path: Path,
    config: dict[str, Any],
    spec: InputSpec,
    rate_hz: float | None,
    inputs: str | InputSpec | None,
) -> None:
    trained = float(config["rate_hz"])
    if rate_hz is not None and not math.isclose(trained, rate_hz, rel_tol=1e-6):
        raise ConfigError(
            f"{path}: checkpoint trained for {trained:g} Hz data, these data "
            f"are {rate_hz:g} Hz; use a {rate_hz:g} Hz checkpoint or pass "
            "allow_mismatch=True (--allow-mismatch) to use it anyway"
        )
    if inputs is not None:
        wanted = get_input_spec(inputs)
        if wanted != spec:
            raise ConfigError(
                f"{path}: checkpoint trained on input set {spec.name!r}, not "
                f"{wanted.name!r}; use a matching checkpoint or pass "
                "allow_mismatch=True (--allow-mismatch) to use it anyway"
            )


def _check_tensors(
    path: Path, arch: str, expected: dict[str, torch.Tensor], found: dict[str, torch.Tensor]
) -> None:
    """Refuse tensors that do not fit ``arch`` with a message naming the first misfit."""
    missing = sorted(set(expected) - set(found))
    extra = sorted(set(found) - set(expected))
    if missing or extra:
        what = f"missing {missing[0]!r}" if missing else f"unexpected {extra[0]!r}"
        raise DataError(
            f"{path}: weights do not match architecture {arch!r} ({what}, "
            f"{len(missing)} missing, {len(extra)} unexpected); the file is "
            "corrupt or from an incompatible version"
        )
    for key, tensor in expected.items():
        if found[key].shape != tensor.shape or found[key].dtype != tensor.dtype:
            raise DataError(
                f"{path}: weights do not match architecture {arch!r}: {key!r} "
                f"is {tuple(found[key].shape)} {found[key].dtype}, expected "
                f"{tuple(tensor.shape)} {tensor.dtype}"
            )

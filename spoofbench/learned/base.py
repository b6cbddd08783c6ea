"""The common interface of every learned torch detector: windows in, endpoint logits out.

Every model is built as ``Cls(spec, window, **hparams)`` and maps a batch of causal
windows ``(B, L, F)`` (F = ``spec.n_features``, columns in ``spec.columns`` order) to one
logit per window, read at the window's last position. Keeping the constructor uniform lets
a checkpoint rebuild any architecture from ``(arch, spec, window, hparams)`` alone.
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch
from torch import nn

from spoofbench.errors import ConfigError
from spoofbench.learned.features import InputSpec


class WindowModel(nn.Module):
    """Base class: records the spec, window length and constructor hyper-parameters."""

    #: Registry name, stored in checkpoints.
    arch: ClassVar[str] = ""

    def __init__(self, spec: InputSpec, window: int, **hparams: Any) -> None:
        super().__init__()
        if isinstance(window, bool) or not isinstance(window, int) or window < 1:
            raise ConfigError(f"window length must be a positive integer, got {window!r}")
        self.spec = spec
        self.window = window
        self.hparams = dict(hparams)

    def forward(self, windows: torch.Tensor) -> torch.Tensor:  # (B, L, F) -> (B,)
        raise NotImplementedError

    def check_input(self, windows: torch.Tensor) -> None:
        if windows.ndim != 3 or windows.shape[-1] != self.spec.n_features:
            raise ConfigError(
                f"{self.arch}: expected windows (B, L, {self.spec.n_features}) "
                f"for input set {self.spec.name!r}, got {tuple(windows.shape)}"
            )


def positive(name: str, value: float, *, integer: bool = False) -> None:
    """Reject a non-positive (or, with ``integer``, non-integer) hyper-parameter."""
    ok = isinstance(value, int) if integer else isinstance(value, int | float)
    if isinstance(value, bool) or not ok or value <= 0:
        kind = "a positive integer" if integer else "a positive number"
        raise ConfigError(f"{name} must be {kind}, got {value!r}")

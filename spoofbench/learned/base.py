"""The common interface of every learned torch detector: windows in, endpoint logits out.

Every model is built as ``Cls(spec, window, **hparams)`` and maps a batch of causal
windows ``(B, L, F)`` (F = ``spec.n_features``, columns in ``spec.columns`` order) to one
logit per window, read at the window's last position. Keeping the constructor uniform lets
a checkpoint rebuild any architecture from ``(arch, spec, window, hparams)`` alone.

A recurrent model may instead carry its state across the whole segment
(``memory="stream"``, the deployment protocol's memory, docs/learned.md 'Deployment
protocol'): :meth:`WindowModel.sequence_logits` then gives a logit at every row of a
segment from one zero state at its start, and its streamer carries the same state frame
by frame, so streaming equals batch. ``window`` is then only the length of the windows
the paper's protocol would cut; a stream model never restarts inside a segment.
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch
from torch import nn

from spoofbench.errors import ConfigError
from spoofbench.learned.features import InputSpec

#: How a model remembers: zero-state windows of L rows (the paper), or one state carried
#: over the whole segment (the deployment protocol).
MEMORIES: tuple[str, ...] = ("window", "stream")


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

    #: ``"window"`` or ``"stream"`` (:data:`MEMORIES`); set by a subclass that can stream.
    memory: str = "window"

    def sequence_logits(self, rows: torch.Tensor) -> torch.Tensor:
        """Logits ``(B, T)`` at every row of segments ``(B, T, F)``, causal; right padding
        changes no earlier logit. Window memory (this default): each row's window of L rows,
        zero-padded at the segment start as :func:`~spoofbench.learned.windows.make_windows`
        pads; a stream-memory subclass runs one state from row 0 instead."""
        if self.memory == "stream":
            raise NotImplementedError(f"{self.arch} must define its stream path")
        batch, length, n_features = rows.shape
        padded = torch.cat([rows.new_zeros(batch, self.window - 1, n_features), rows], dim=1)
        windows = padded.unfold(1, self.window, 1).permute(0, 1, 3, 2)  # (B, T, L, F)
        return self(windows.reshape(batch * length, self.window, n_features)).view(batch, length)

    def check_input(self, windows: torch.Tensor) -> None:
        if windows.ndim != 3 or windows.shape[-1] != self.spec.n_features:
            raise ConfigError(
                f"{self.arch}: expected windows (B, L, {self.spec.n_features}) "
                f"for input set {self.spec.name!r}, got {tuple(windows.shape)}"
            )


def check_memory(arch: str, memory: str, streams: bool) -> str:
    """``memory`` if known and supported by ``arch`` (``streams``: it can carry state)."""
    if memory not in MEMORIES:
        raise ConfigError(f"{arch}: unknown memory {memory!r}; choose {' or '.join(MEMORIES)}")
    if memory == "stream" and not streams:
        raise ConfigError(
            f"{arch} cannot carry state across windows; use memory='window' (--memory window)"
        )
    return memory


def positive(name: str, value: float, *, integer: bool = False) -> None:
    """Reject a non-positive (or, with ``integer``, non-integer) hyper-parameter."""
    ok = isinstance(value, int) if integer else isinstance(value, int | float)
    if isinstance(value, bool) or not ok or value <= 0:
        kind = "a positive integer" if integer else "a positive number"
        raise ConfigError(f"{name} must be {kind}, got {value!r}")

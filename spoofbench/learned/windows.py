"""Causal evidence windows (paper Eq. 2): the last L feature rows ending at each endpoint.

A window never crosses a segment boundary. An endpoint with fewer than L − 1
predecessors in its segment gets a window left-padded with zero rows (zero in the
model's input space, i.e. the training mean after scaling), so that every frame can be
scored online from its first row; every window is still processed from a zero state.
The paper evaluates only *full* windows (``t − L + 1 ≥ s(t)``): :attr:`Windows.full`
marks them, and ``full_only=True`` keeps only those.

Memory: :class:`Windows` stores the feature rows once, with L − 1 zero rows in front of
every segment, plus one start index per window; :meth:`Windows.take` gathers a batch of
``(b, L, F)`` windows on demand, so a training set costs ~F floats per frame, not L·F.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spoofbench.episode import segment_slices
from spoofbench.errors import ConfigError, DataError


@dataclass(frozen=True)
class Windows:
    """A set of windows over padded rows; ``labels`` are the endpoint labels (or None)."""

    rows: np.ndarray  # (n_padded, F) float32: segments, each after L − 1 zero rows
    starts: np.ndarray  # (m,) first padded row of each window
    length: int  # L
    end: np.ndarray  # (m,) row index of the endpoint in the source table(s)
    full: np.ndarray  # (m,) True where the window has no padding
    labels: np.ndarray | None = None  # (m,) int8

    def __len__(self) -> int:
        return len(self.starts)

    @property
    def n_features(self) -> int:
        return self.rows.shape[1]

    def take(self, index: np.ndarray | slice | None = None) -> np.ndarray:
        """Gather windows ``index`` as a contiguous ``(b, L, F)`` float32 array."""
        starts = self.starts if index is None else self.starts[index]
        return self.rows[starts[:, None] + np.arange(self.length)]

    def endpoint_rows(self) -> np.ndarray:
        """The ``(m, F)`` last row of every window (what a snapshot classifier sees)."""
        return self.rows[self.starts + self.length - 1]

    def subset(self, index: np.ndarray) -> Windows:
        """The windows selected by a boolean mask or integer index (rows are shared)."""
        labels = None if self.labels is None else self.labels[index]
        return Windows(
            self.rows, self.starts[index], self.length, self.end[index], self.full[index], labels
        )

    @classmethod
    def from_arrays(cls, windows: np.ndarray, labels: np.ndarray | None = None) -> Windows:
        """Wrap an already gathered ``(m, L, F)`` array (e.g. a test fixture)."""
        windows = np.ascontiguousarray(windows, dtype=np.float32)
        if windows.ndim != 3:
            raise DataError(f"windows must be (m, L, F), got shape {windows.shape}")
        m, length, _ = windows.shape
        return cls(
            windows.reshape(m * length, -1),
            np.arange(m) * length,
            length,
            np.arange(m),
            np.ones(m, dtype=bool),
            None if labels is None else np.asarray(labels, dtype=np.int8),
        )


def make_windows(
    features: np.ndarray,
    segment: np.ndarray,
    length: int,
    *,
    labels: np.ndarray | None = None,
    full_only: bool = False,
) -> Windows:
    """Windows of ``length`` rows ending at every row of one table (or concatenated tables).

    ``segment`` gives each row's segment id; a change of id starts a new segment, so
    concatenated episodes must use distinct ids at their seams (see :func:`concat`).
    """
    features = np.asarray(features, dtype=np.float32)
    segment = np.asarray(segment)
    if isinstance(length, bool) or not isinstance(length, int | np.integer) or length < 1:
        raise ConfigError(f"window length must be a positive integer, got {length!r}")
    if features.ndim != 2 or len(features) != len(segment):
        raise DataError(
            f"features {features.shape} and segment ids ({len(segment)}) "
            "must describe the same rows"
        )
    if labels is not None and len(labels) != len(features):
        raise DataError(f"{len(labels)} labels for {len(features)} feature rows")
    bad = np.flatnonzero(~np.isfinite(features).all(axis=1))
    if len(bad):
        raise DataError(f"feature row {int(bad[0])} is not finite; check the episode there")
    slices = [s for _, s in segment_slices(segment)]
    longest = max((s.stop - s.start for s in slices), default=0)
    if full_only and length > longest:
        raise ConfigError(
            f"window length {length} is longer than every segment (longest "
            f"{longest} rows); choose a window of at most {longest}"
        )
    pad = length - 1
    rows = np.zeros((len(features) + pad * len(slices), features.shape[1]), dtype=np.float32)
    starts = np.empty(len(features), dtype=np.int64)
    position = np.empty(len(features), dtype=np.int64)  # row index within its segment
    offset = 0
    for s in slices:
        n = s.stop - s.start
        rows[offset + pad : offset + pad + n] = features[s]
        starts[s] = offset + np.arange(n)
        position[s] = np.arange(n)
        offset += pad + n
    full = position >= pad
    end = np.arange(len(features))
    y = None if labels is None else np.asarray(labels, dtype=np.int8)
    windows = Windows(rows, starts, length, end, full, y)
    return windows.subset(np.flatnonzero(full)) if full_only else windows


def concat(parts: list[Windows]) -> Windows:
    """Join window sets built from different tables (their rows are stacked)."""
    if not parts:
        raise DataError("no windows to join")
    lengths = {w.length for w in parts}
    if len(lengths) != 1:
        raise ConfigError(f"cannot join windows of different lengths {sorted(lengths)}")
    offsets = np.cumsum([0] + [len(w.rows) for w in parts[:-1]])
    has_labels = [w.labels is not None for w in parts]
    if any(has_labels) and not all(has_labels):
        raise DataError("cannot join labelled and unlabelled windows")
    return Windows(
        np.concatenate([w.rows for w in parts]),
        np.concatenate([w.starts + o for w, o in zip(parts, offsets, strict=True)]),
        parts[0].length,
        np.concatenate([w.end for w in parts]),
        np.concatenate([w.full for w in parts]),
        np.concatenate([w.labels for w in parts]) if all(has_labels) else None,
    )

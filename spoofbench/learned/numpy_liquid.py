"""liquid-HO inference in numpy: a deployment checkpoint scored without importing torch.

Why: a deployment liquid-HO detector (``liquid-ho``, ``liquid-ho-blind``, any
``inputs=``) only *scores* with its shipped checkpoint, and importing torch costs about 2 s
per process, more than the scoring itself (issue 9; docs/learned.md, 'Scoring without
torch'). Fitting and training stay in torch (:mod:`spoofbench.learned.liquid_ho`), which
also stays the reference: tests/test_liquid_numpy.py holds this module equal to it.

- :class:`LiquidWeights`: a liquid-HO's tensors as numpy arrays, from a checkpoint's
  safetensors (read with ``safetensors.numpy``) or from a torch ``LiquidHO``;
  :func:`state_layout` is the tensor layout a checkpoint must hold (the checkpoint's
  tensor check compares the file with it, as it compares a torch model's state dict).
- :class:`NumpyLiquidHO`: the stream-memory model (``memory="stream"``, the deployment
  protocol) for scoring: :meth:`~NumpyLiquidHO.stream_logits` gives the logit at every
  row of many segments stepped together, what ``LiquidHO.sequence_logits`` gives in
  float64; :meth:`~NumpyLiquidHO.streamer` its frame-by-frame twin.
- :class:`LiquidStream`: the frame-by-frame evaluator of both models (window or stream
  memory), numpy for either.

The arithmetic is Eqs. 11–15 as written (docs/learned.md), in h-space: per row one GEMM
of the stacked ``(3, 2d_h, d_h + d_x)`` weights on ``[h; 1; ξ; 0…]`` for all segments,
τ = log(e^τ_min + e^a') with τ_min folded into the τ bias (a' = a + τ_min; τ = a' where
e^a' would overflow), and the coupling, fusion and readout every :data:`BLOCK` rows on
the states just recorded. torch's float64 path keeps the states as g = (h + 1)/2
instead; the two agree to float64 rounding (~1e-14 on a score, see the test). This module
imports nothing of spoofbench but the errors, so every learned module may use it.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np

from spoofbench.errors import ConfigError

#: Rows whose states are read out together (coupling, fusion, readout as a few GEMMs).
BLOCK = 16
#: Above this pre-activation e^a' would overflow float64 (709.8); there log(e^τ_min +
#: e^a') is a' itself to float64 precision.
_EXP_LIMIT = 700.0
#: The hyper-parameters of a liquid-HO (``LiquidHO.__init__``'s keywords).
HPARAMS: frozenset[str] = frozenset({"d_h", "d_f", "tau_min", "delta_l", "encoder", "memory"})
#: The head's layers in their order, each ``name.weight`` ``(out, in)`` and ``name.bias``.
HEAD_LAYERS: tuple[str, ...] = ("coupling1", "coupling2", "fusion", "readout")
#: One liquid encoder's tensors (``encoders.k.NAME``), as named in the paper.
ENCODER_TENSORS: tuple[str, ...] = ("A_xi", "A_h", "b_tau", "W_xi", "W_h", "b_h")


def state_layout(
    stream_sizes: Sequence[int], d_h: int, d_f: int, dtype: str = "float32"
) -> dict[str, tuple[tuple[int, ...], str]]:
    """Name → (shape, dtype) of every tensor of a liquid-encoder ``LiquidHO``'s state
    dict (``stream_sizes``: the columns of ξ^(0), ξ^(1), ξ^(2)); trained in float32."""
    shapes: dict[str, tuple[int, ...]] = {}
    for k, n in enumerate(stream_sizes):
        for name, shape in zip(
            ENCODER_TENSORS,
            ((d_h, n), (d_h, d_h), (d_h,), (d_h, n), (d_h, d_h), (d_h,)),
            strict=True,
        ):
            shapes[f"encoders.{k}.{name}"] = shape
    for name, (out, width) in zip(
        HEAD_LAYERS, ((d_h, 2 * d_h), (d_h, 2 * d_h), (d_f, 3 * d_h), (1, d_f)), strict=True
    ):
        shapes[f"{name}.weight"], shapes[f"{name}.bias"] = (out, width), (out,)
    return {name: (shape, dtype) for name, shape in shapes.items()}


def scores_in_numpy(config: Mapping[str, Any]) -> bool:
    """Whether a checkpoint's config is a liquid-HO this module scores: the liquid encoder
    with stream memory and well-formed hyper-parameters. Anything else (another encoder,
    window memory, an odd value) loads into torch, whose constructor is the one validator
    of hyper-parameters and names what is wrong."""
    hparams = config.get("hparams")
    window = config.get("window")
    if config.get("arch") != "liquid-ho" or not isinstance(hparams, Mapping):
        return False
    if not set(hparams) <= HPARAMS or "d_h" not in hparams or "d_f" not in hparams:
        return False
    sizes = [hparams.get("d_h"), hparams.get("d_f"), window]
    rates = [hparams.get("tau_min", 0.1), hparams.get("delta_l", 1.0)]
    return (
        hparams.get("encoder", "liquid") == "liquid"
        and hparams.get("memory", "window") == "stream"
        and all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in sizes)
        and all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v > 0
            for v in rates
        )
    )


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """BLAS on one thread inside the block. Why: each step's GEMM is a few MFlop, too
    small to share; a second BLAS thread only waits on it, and on a machine whose cores
    are busy (the main job's workers) made scoring 3-5x slower. Without threadpoolctl
    (scikit-learn's dependency) BLAS is left as it is."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - scikit-learn brings threadpoolctl
        yield
        return
    with threadpool_limits(1, user_api="blas"):
        yield


@dataclass(frozen=True)
class LiquidWeights:
    """A liquid-HO's weights as arrays of one dtype, laid out for inference.

    ``fused`` stacks the three encoders ``(3, 2d_h, d_h + d_x)`` on ``[h; 1; ξ; 0…]``
    (rows: τ pre-activation, then candidate), as ``LiquidHO.fused_weights()``; ``head``
    holds (weight, bias) of coupling1, coupling2, fusion and the readout.
    """

    fused: np.ndarray
    head: tuple[tuple[np.ndarray, np.ndarray], ...]
    streams: tuple[np.ndarray, np.ndarray, np.ndarray]
    n_features: int
    window: int
    tau_min: float
    delta_l: float
    memory: str

    @property
    def d_h(self) -> int:
        return self.fused.shape[1] // 2

    @property
    def d_x(self) -> int:
        return self.fused.shape[2] - self.d_h

    @property
    def dtype(self) -> np.dtype:
        return self.fused.dtype

    @classmethod
    def from_state(
        cls,
        state: Mapping[str, np.ndarray],
        streams: Sequence[Sequence[int]],
        *,
        n_features: int,
        window: int,
        tau_min: float,
        delta_l: float,
        memory: str,
        dtype: Any = None,
    ) -> LiquidWeights:
        """From a state dict's arrays (``dtype``: cast to it; None keeps theirs)."""

        def get(name: str) -> np.ndarray:
            value = np.asarray(state[name])
            return value if dtype is None else value.astype(dtype)

        d_x = max(len(s) for s in streams) + 1
        blocks = []
        for k in range(len(streams)):
            p = {name: get(f"encoders.{k}.{name}") for name in ENCODER_TENSORS}
            pad = np.zeros((p["A_h"].shape[0], d_x - 1 - p["A_xi"].shape[1]), p["A_h"].dtype)
            tau = np.concatenate([p["A_h"], p["b_tau"][:, None], p["A_xi"], pad], axis=1)
            cand = np.concatenate([p["W_h"], p["b_h"][:, None], p["W_xi"], pad], axis=1)
            blocks.append(np.concatenate([tau, cand]))
        head = tuple((get(f"{n}.weight"), get(f"{n}.bias")) for n in HEAD_LAYERS)
        return cls(
            fused=np.stack(blocks),
            head=head,
            streams=tuple(np.asarray(s, dtype=np.intp) for s in streams),  # type: ignore[arg-type]
            n_features=int(n_features),
            window=int(window),
            tau_min=float(tau_min),
            delta_l=float(delta_l),
            memory=memory,
        )

    def stream_inputs(self, rows: np.ndarray) -> np.ndarray:
        """The three input blocks ``(..., 3, d_x, N)`` of feature rows ``(..., F, N)``
        (columns are rows): 1, then ξ^(k), then 0s, as ``LiquidHO.stream_inputs`` lays
        them out."""
        x = np.zeros((*rows.shape[:-2], 3, self.d_x, rows.shape[-1]), dtype=self.dtype)
        x[..., 0, :] = 1.0
        for k, idx in enumerate(self.streams):
            x[..., k, 1 : 1 + len(idx), :] = rows[..., idx, :]
        return x


class NumpyLiquidHO:
    """A stream-memory liquid-HO for scoring only, in float64 (what the detectors score
    in): the interface the scorers read (``arch``, ``spec``, ``window``, ``memory``,
    ``hparams``, :meth:`stream_logits`, :meth:`streamer`), no autograd, no torch."""

    arch = "liquid-ho"
    encoder = "liquid"

    def __init__(
        self, spec: Any, window: int, weights: LiquidWeights, hparams: Mapping[str, Any]
    ) -> None:
        if weights.memory != "stream" or weights.dtype != np.float64:
            raise ConfigError(
                "NumpyLiquidHO scores stream-memory float64 weights; load a window-memory "
                "checkpoint with spoofbench.learned.checkpoint.load_checkpoint"
            )
        self.spec = spec
        self.window = int(window)
        self.weights = weights
        self.hparams = dict(hparams)
        self.memory = weights.memory
        d_h = weights.d_h
        w = weights.fused.copy()
        w[:, :d_h, d_h] += weights.tau_min  # a' = a + τ_min
        self._step = w
        self._e_tau_min = math.exp(weights.tau_min)
        # |a'| <= bound + gain·max|ξ|, since |h| <= 1 (a convex mix of tanh values from 0).
        tau_rows = np.abs(w[:, :d_h])
        self._bound = float(tau_rows[:, :, : d_h + 1].sum(axis=2).max())
        self._gain = float(tau_rows[:, :, d_h + 1 :].sum(axis=2).max(initial=0.0))
        (w1, b1), (w2, b2), (wf, bf), (wo, bo) = weights.head

        def blocks(w: np.ndarray, *order: int) -> np.ndarray:
            return np.ascontiguousarray(
                np.concatenate([w[:, i * d_h : (i + 1) * d_h] for i in order], axis=1)
            )

        # The readout's buffer holds (h0, h1, h2, h̄1, h̄2): coupling 1 reads [h1; h0] as
        # the block (h0, h1) with its weight's column blocks swapped, coupling 2 [h2; h̄1]
        # as the block (h2, h̄1), the fusion [h0; h̄1; h̄2] as h0 and the block (h̄1, h̄2).
        self._head = (
            (blocks(w1, 1, 0), b1[:, None]),
            (w2, b2[:, None]),
            (blocks(wf, 0), blocks(wf, 1, 2), bf[:, None]),
            (wo, bo[:, None]),
        )

    @property
    def d_h(self) -> int:
        return self.weights.d_h

    def streamer(self) -> LiquidStream:
        """The frame-by-frame evaluator of the same weights."""
        return LiquidStream(self.weights)

    def stream_logits(self, segments: Sequence[np.ndarray]) -> list[np.ndarray]:
        """The logit at every row of each scaled segment ``(T_i, F)``, every segment from
        a zero state at its start (Eqs. 11–15, the window is the segment so far), all
        stepped together: a segment ends, its column keeps stepping on zero rows until the
        longest ends (the model is causal, so that changes no logit of a real row)."""
        out = [np.empty(0, dtype=np.float64) for _ in segments]
        live = [i for i, seg in enumerate(segments) if len(seg)]
        if not live:
            return out
        longest = max(len(segments[i]) for i in live)
        rows = np.zeros((longest, self.weights.n_features, len(live)), dtype=np.float64)
        for j, i in enumerate(live):
            rows[: len(segments[i]), :, j] = segments[i]
        with one_blas_thread():
            logits = self._sequence(rows)
        for j, i in enumerate(live):
            out[i] = logits[: len(segments[i]), j].copy()
        return out

    def _sequence(self, rows: np.ndarray) -> np.ndarray:
        """Logits ``(T, B)`` of rows ``(T, F, B)`` (segment j in column j, row 0 its start).

        The state lives inside the GEMM's input ``s = [h; 1; ξ; 0…]`` (``(3, d_h + d_x,
        B)``), whose ξ rows each step copies from the inputs built once; the GEMM writes
        ``z = [a'; c]`` and the step overwrites it: τ, 1 − λ = exp(−δ_L/τ), tanh(c), and
        h ← c + (1 − λ)(h − c), all in place. The states of :data:`BLOCK` rows go to the
        readout's buffer (:meth:`_readout`) as they are made.

        Where e^a' could overflow (only rows of |ξ| in the hundreds can reach
        :data:`_EXP_LIMIT`), τ is a' itself, which is log(e^τ_min + e^a') to float64
        precision: element by element, so no value depends on another segment's.
        """
        length, _, batch = rows.shape
        wts = self.weights
        d_h = wts.d_h
        inputs = wts.stream_inputs(rows)  # (T, 3, d_x, B)
        may_overflow = self._bound + self._gain * np.abs(rows).max() >= _EXP_LIMIT
        s = np.zeros((3, d_h + wts.d_x, batch))
        z = np.empty((3, 2 * d_h, batch))
        h, x = s[:, :d_h], s[:, d_h:]
        tau, cand = z[:, :d_h], z[:, d_h:]
        buffer = np.empty((5, d_h, BLOCK, batch))
        out = np.empty((length, batch))
        minus_delta = -wts.delta_l
        for pos in range(length):
            x[...] = inputs[pos]
            np.matmul(self._step, s, out=z)
            big = tau.copy() if may_overflow and tau.max() >= _EXP_LIMIT else None
            if big is not None:
                np.minimum(tau, _EXP_LIMIT, out=tau)
            np.exp(tau, out=tau)
            tau += self._e_tau_min
            np.log(tau, out=tau)
            if big is not None:
                np.copyto(tau, big, where=big >= _EXP_LIMIT)
            np.divide(minus_delta, tau, out=tau)
            keep = np.exp(tau, out=tau)  # 1 − λ
            np.tanh(cand, out=cand)
            h -= cand
            h *= keep
            h += cand  # c + (1 − λ)(h − c)
            slot = pos % BLOCK
            buffer[:3, :, slot] = h
            if slot == BLOCK - 1 or pos == length - 1:
                n = slot + 1
                full = buffer if n == BLOCK else buffer[:, :, :n].copy()
                logits = self._readout(full.reshape(5, d_h, n * batch))
                out[pos - slot : pos + 1] = logits.reshape(n, batch)
        return out

    def _readout(self, buffer: np.ndarray) -> np.ndarray:
        """Coupling, fusion and readout (Eqs. 13–15): the logits ``(N,)`` of the states in
        ``buffer (5, d_h, N)`` = (h0, h1, h2, ·, ·), whose slots 3 and 4 receive h̄1, h̄2."""
        d_h, n = self.d_h, buffer.shape[-1]
        (w1, b1), (w2, b2), (wf0, wf12, bf), (wo, bo) = self._head
        flat = buffer.reshape(5 * d_h, n)
        c1, c2 = buffer[3], buffer[4]
        np.matmul(w1, flat[: 2 * d_h], out=c1)  # [h1; h0]
        c1 += b1
        np.tanh(c1, out=c1)
        np.matmul(w2, flat[2 * d_h : 4 * d_h], out=c2)  # [h2; h̄1]
        c2 += b2
        np.tanh(c2, out=c2)
        f = np.matmul(wf12, flat[3 * d_h :])  # [h̄1; h̄2]
        f += np.matmul(wf0, buffer[0])  # and h0
        f += bf
        np.tanh(f, out=f)
        logit = np.matmul(wo, f)
        logit += bo
        return logit[0]


class LiquidStream:
    """Scores a stream frame by frame, exactly as independent zero-state windows would
    (window memory), or as the stream model's whole-segment logits would (stream memory:
    one state carried from the segment start, a step is one position of a batch of 1).

    The L windows that are in progress at any time advance together: each new row is one
    batched liquid step over L states (column i has consumed i rows), the column holding
    L rows is read out and a fresh zero state enters. At a segment start the columns hold
    the states after 0…L−1 zero rows: the left padding of
    :func:`~spoofbench.learned.windows.make_windows`. A step thus costs one position of a
    batch of L, not L positions.

    The step runs in numpy, in the weights' dtype (the torch model's, or float64): for
    arrays this small, numpy's per-call cost is a fraction of torch's dispatch, so a step
    takes about a third of the time of the same step in torch. The arithmetic is that of
    ``LiquidHO.liquid_update`` and ``LiquidHO.fuse``, with softplus as ``logaddexp(0, x)``
    (torch returns x itself above 20, a relative difference below 1e-9).
    """

    def __init__(self, weights: LiquidWeights) -> None:
        self.weights = weights
        d_h, n_features = weights.d_h, weights.n_features
        w = weights.fused
        # The input projection is affine in the row: precompute it as one matrix, from the
        # projections of the zero row and of each unit row (as the batch path builds them).
        rows = np.concatenate([np.zeros((1, n_features)), np.eye(n_features)]).astype(w.dtype)
        proj = np.matmul(w[:, :, d_h:], weights.stream_inputs(rows.T))  # (3, 2d_h, 1 + F)
        proj = proj.transpose(2, 0, 1).reshape(n_features + 1, -1)  # (1 + F, 6d_h)
        self.w_rec = np.ascontiguousarray(w[:, :, :d_h].transpose(0, 2, 1))  # (3, d_h, 2d_h)
        self.bias = proj[0].reshape(3, 1, 2 * d_h).copy()
        self.w_in = np.ascontiguousarray((proj[1:] - proj[:1]).T)  # (6d_h, F)
        self.layers = weights.head
        self.dtype = w.dtype
        self.carry = weights.memory == "stream"
        lanes = 1 if self.carry else weights.window
        h = np.zeros((3, lanes, d_h), dtype=self.dtype)
        for _ in range(lanes - 1):
            h, _ = self._advance(np.zeros(n_features, dtype=self.dtype), h)
        self._padded = h
        self.reset()

    def reset(self) -> None:
        """Start a new segment."""
        self._h = self._padded

    def _advance(self, row: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One liquid step of the L in-flight states; returns (shifted states, finished)."""
        d_h, wts = self.weights.d_h, self.weights
        z = np.matmul(h, self.w_rec)  # (3, L, 2d_h)
        z += (self.w_in @ row).reshape(3, 1, 2 * d_h)
        z += self.bias
        # softplus as max(a, 0) + log1p(e^−|a|): np.logaddexp(0, a)'s own formula, but
        # with numpy's vectorised exp and log1p (logaddexp loops element by element).
        pre = z[..., :d_h]
        keep = np.exp(-np.abs(pre))
        np.log1p(keep, out=keep)
        keep += np.maximum(pre, 0.0)
        keep += wts.tau_min
        np.exp(np.divide(-wts.delta_l, keep, out=keep), out=keep)  # 1 − λ
        cand = np.tanh(z[..., d_h:])
        new = cand + keep * (h - cand)
        if self.carry:
            return new, new[:, -1]
        shifted = np.empty_like(new)
        shifted[:, 0] = 0.0
        shifted[:, 1:] = new[:, :-1]
        return shifted, new[:, -1]

    def step(self, row: np.ndarray) -> float:
        """Consume one (scaled) feature row ``(F,)``; return the logit of its window."""
        self._h, done = self._advance(np.asarray(row, dtype=self.dtype), self._h)
        (w1, b1), (w2, b2), (wf, bf), (wo, bo) = self.layers
        h1 = np.tanh(w1 @ np.concatenate([done[1], done[0]]) + b1)
        h2 = np.tanh(w2 @ np.concatenate([done[2], h1]) + b2)
        f = np.tanh(wf @ np.concatenate([done[0], h1, h2]) + bf)
        return float(wo[0] @ f + bo[0])

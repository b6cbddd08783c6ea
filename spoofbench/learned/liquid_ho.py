"""liquid-HO: the paper's high-order liquid evidence detector (Eqs. 9–15), in torch.

Equation numbers count every numbered equation of the paper from the first (Eq. 1, the
causal evidence operator).

Per evidence order k ∈ {0, 1, 2} an adaptive liquid encoder runs over the window from a
zero state (Eqs. 11–12):

    τ_ℓ = τ_min + softplus(A_ξ ξ_ℓ + A_h h_{ℓ−1} + b_τ),   λ_ℓ = 1 − exp(−δ_L / τ_ℓ)
    h_ℓ = (1 − λ_ℓ) ⊙ h_{ℓ−1} + λ_ℓ ⊙ tanh(W_ξ ξ_ℓ + W_h h_{ℓ−1} + b_h)

then, at every position ℓ (Eqs. 13–14), hierarchical coupling and fusion

    h̄0 = h0,  h̄1 = tanh(W_c1 [h1; h̄0] + b_c1),  h̄2 = tanh(W_c2 [h2; h̄1] + b_c2)
    f = tanh(W_f [h̄0; h̄1; h̄2] + b_f)

and the endpoint logit o = ρ_ψ(f_L) (Eq. 15; ρ_ψ is a linear map here, the paper leaves
it open). Coupling never feeds back into the encoders, so the endpoint logit needs the
coupling at ℓ = L only: :meth:`LiquidHO.forward` computes just that, and
:meth:`LiquidHO.fused_sequence` returns the paper's whole sequence F_t.

Choices the paper leaves open: δ_L = 1 (one window position per unit time; the paper
gives no value), d_f = d_h, parameters initialised like ``nn.Linear`` on the concatenated
input. Options reproducing the authors' public code where it is cheap: ``tau_min=0.05``,
a longer window, the ``eta-only`` input set (no χ); Σ is already static (estimated once
on normal data by :class:`~spoofbench.evidence.ResidualNormalizer`). Their second-order
liquid cell is not reproduced (its equations are not published). ``encoder="lstm"`` or
``"gru"`` swaps the three liquid encoders for recurrent ones, everything else kept (the
paper's encoder-swap ablation).

Speed: the three encoders run as one fused recurrence. Their weights are stacked into
one ``(3, 2d_h, d_h + d_x)`` matrix acting on ``[h; 1; ξ]`` per stream, so a window
position is one batched matmul for all three streams, for τ and the candidate together;
states are kept feature-major ``(3, d_h, B)`` so every element-wise operation runs on
contiguous memory. Without autograd the recurrence runs in place in two buffers small
enough to stay in cache (:meth:`LiquidHO._final_state_inplace`). Scoring a whole
segment (:meth:`LiquidHO.run_logits`, what the detectors use) builds each row's stream
inputs once and, in float64, keeps every state as g = (h + 1)/2, where the update is
one sigmoid and one lerp and all constants fold into the weights. The cost is then
L − 1 GEMMs of ``(3, 2d_h, d_h + d_x)`` per scored frame (the model's own arithmetic:
a window restarts from zero, so its states are shared with no other window) plus the
element-wise passes, about 2/3 of the time. The tests hold every path equal to a
per-equation reference.

Scoring a deployment (stream-memory) checkpoint needs no torch: the detectors load it into
:class:`~spoofbench.learned.numpy_liquid.NumpyLiquidHO`, these equations in numpy, held
equal to this module's float64 path (docs/learned.md, 'Scoring without torch'). The
frame-by-frame :class:`~spoofbench.learned.numpy_liquid.LiquidStream` is numpy for both.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import nn

from spoofbench.errors import ConfigError
from spoofbench.learned.base import WindowModel, check_memory, positive
from spoofbench.learned.features import InputSpec
from spoofbench.learned.numpy_liquid import LiquidStream, LiquidWeights

ENCODERS = ("liquid", "lstm", "gru")


def _tanh_(x: torch.Tensor) -> torch.Tensor:
    """tanh in place as 2σ(2x) − 1: equal to ``torch.tanh`` to float rounding (a few
    1e-16), and on CPU about twice as fast in float64."""
    return x.mul_(2.0).sigmoid_().mul_(2.0).sub_(1.0)


def _g_space_head(head: list, g: torch.Tensor) -> torch.Tensor:
    """Coupling, fusion and readout (Eqs. 13–15) on g-space states ``g (3, d_h, N)``,
    with the weights folded by :meth:`LiquidHO._g_space_weights`: every tanh output is
    kept as σ of twice its argument, so each layer is its GEMMs and one sigmoid."""

    def layer(i: int, *blocks: torch.Tensor) -> torch.Tensor:
        """Layer ``i`` on its input blocks stacked, one GEMM per block (no concatenation)."""
        parts, bias = head[i]
        out = torch.addmm(bias, parts[0], blocks[0])
        for part, block in zip(parts[1:], blocks[1:], strict=True):
            out.addmm_(part, block)
        return out

    g1 = layer(0, g[1], g[0]).sigmoid_()
    g2 = layer(1, g[2], g1).sigmoid_()
    f = layer(2, g[0], g1, g2).sigmoid_()
    return layer(3, f)[0]


#: Bound on the fast path's exponent (float32's exp overflows just above 88.7).
_SAFE_EXP = 80.0


class LiquidEncoderParams(nn.Module):
    """The parameters of one order's liquid encoder (Eqs. 11–12), named as in the paper."""

    def __init__(self, d_in: int, d_h: int) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(d_in + d_h)

        def param(*shape: int) -> nn.Parameter:
            return nn.Parameter(torch.empty(shape).uniform_(-bound, bound))

        self.A_xi, self.A_h, self.b_tau = param(d_h, d_in), param(d_h, d_h), param(d_h)
        self.W_xi, self.W_h, self.b_h = param(d_h, d_in), param(d_h, d_h), param(d_h)


class LiquidHO(WindowModel):
    """Three order-specific encoders, hierarchical coupling, fusion and an endpoint head."""

    arch = "liquid-ho"

    def __init__(
        self,
        spec: InputSpec,
        window: int = 10,
        *,
        d_h: int = 64,
        d_f: int | None = None,
        tau_min: float = 0.10,
        delta_l: float = 1.0,
        encoder: str = "liquid",
        memory: str = "window",
    ) -> None:
        d_f = d_h if d_f is None else d_f
        # memory joins the recorded hparams only when it is not the paper's, so the
        # paper checkpoints' configs stay as they were written.
        extra = {} if memory == "window" else {"memory": memory}
        super().__init__(
            spec,
            window,
            d_h=d_h,
            d_f=d_f,
            tau_min=tau_min,
            delta_l=delta_l,
            encoder=encoder,
            **extra,
        )
        self.memory = check_memory(self.arch, memory, streams=encoder == "liquid")
        positive("d_h", d_h, integer=True)
        positive("d_f", d_f, integer=True)
        positive("tau_min", tau_min)
        positive("delta_l", delta_l)
        if encoder not in ENCODERS:
            raise ConfigError(f"unknown encoder {encoder!r}; choose one of {', '.join(ENCODERS)}")
        self.d_h, self.d_f, self.encoder = d_h, d_f, encoder
        self.tau_min, self.delta_l = float(tau_min), float(delta_l)
        streams = spec.stream_indices()
        for k, idx in enumerate(streams):
            self.register_buffer(f"index{k}", torch.tensor(idx, dtype=torch.long), persistent=False)
        #: Rows of a stream's input block: a constant 1 (the biases), its columns, zeros.
        self.d_x = max(len(i) for i in streams) + 1
        if encoder == "liquid":
            self.encoders = nn.ModuleList(LiquidEncoderParams(len(i), d_h) for i in streams)
        else:
            rnn = nn.LSTM if encoder == "lstm" else nn.GRU
            # An order with no input column (e.g. ξ^(2) in ``aux-only``) reads a constant
            # zero: the encoder then runs on its biases alone, like an empty liquid stream.
            self.encoders = nn.ModuleList(
                rnn(max(len(i), 1), d_h, batch_first=True) for i in streams
            )
        self.coupling1 = nn.Linear(2 * d_h, d_h)
        self.coupling2 = nn.Linear(2 * d_h, d_h)
        self.fusion = nn.Linear(3 * d_h, d_f)
        self.readout = nn.Linear(d_f, 1)
        self._fast_cache: tuple | None = None
        self._g_cache: tuple | None = None

    # -- the fused liquid recurrence -----------------------------------------------------
    def fused_weights(self, tau_shift: float = 0.0) -> torch.Tensor:
        """All three encoders as one stacked matrix ``(3, 2d_h, d_h + d_x)``.

        Block k maps ``[h^(k); 1; ξ^(k); 0…]`` to ``[τ pre-activation + tau_shift;
        candidate pre-activation]``.
        """
        blocks = []
        for enc in self.encoders:
            pad = enc.A_xi.new_zeros(self.d_h, self.d_x - 1 - enc.A_xi.shape[1])
            bias = enc.b_tau + tau_shift if tau_shift else enc.b_tau
            tau = torch.cat([enc.A_h, bias[:, None], enc.A_xi, pad], dim=1)
            cand = torch.cat([enc.W_h, enc.b_h[:, None], enc.W_xi, pad], dim=1)
            blocks.append(torch.cat([tau, cand]))
        return torch.stack(blocks)

    def stream_columns(self) -> list[torch.Tensor]:
        """Each stream's feature indices (some may be empty)."""
        return [getattr(self, f"index{k}") for k in range(3)]

    def stream_inputs(self, windows: torch.Tensor) -> torch.Tensor:
        """Each position's three input blocks ``(L, 3, d_x, B)``: 1, then ξ^(k), then 0s."""
        batch, length, _ = windows.shape
        rows = windows.permute(1, 2, 0)  # (L, F, B)
        x = windows.new_zeros(length, 3, self.d_x, batch)
        x[:, :, 0] = 1.0
        for k, idx in enumerate(self.stream_columns()):
            x[:, k, 1 : 1 + len(idx)] = rows.index_select(1, idx)
        return x

    def liquid_update(
        self, tau_pre: torch.Tensor, cand_pre: torch.Tensor, h: torch.Tensor | None
    ) -> torch.Tensor:
        """One liquid step (Eqs. 11–12) from the τ and candidate pre-activations.

        ``h`` None is the zero state; ``keep`` is 1 − λ = exp(−δ_L/τ).
        """
        keep = torch.exp(-self.delta_l / (F.softplus(tau_pre) + self.tau_min))
        cand = torch.tanh(cand_pre)
        return cand - keep * cand if h is None else torch.addcmul(cand, keep, h - cand)

    def _liquid_states(self, windows: torch.Tensor, sequence: bool) -> torch.Tensor:
        if torch.is_grad_enabled():
            return self._reference_states(
                self.fused_weights(), self.stream_inputs(windows), sequence
            )
        if not sequence:
            return self._final_state_inplace(windows)
        batch, length, _ = windows.shape
        record = windows.new_empty(length, 3, self.d_h, batch)
        self._final_state_inplace(windows, record)
        # (L, 3, d_h, B) -> (3, d_h, L·B), column = position · B + window
        return record.permute(1, 2, 0, 3).reshape(3, self.d_h, length * batch)

    def _reference_states(self, w: torch.Tensor, x: torch.Tensor, sequence: bool) -> torch.Tensor:
        """The recurrence as written (autograd-friendly): final or all states."""
        d_h = self.d_h
        z = torch.bmm(w[:, :, d_h:], x[0])
        h = self.liquid_update(z[:, :d_h], z[:, d_h:], None)
        states = [h]
        for pos in range(1, len(x)):
            z = torch.bmm(w, torch.cat([h, x[pos]], dim=1))
            h = self.liquid_update(z[:, :d_h], z[:, d_h:], h)
            states.append(h)
        if not sequence:
            return h  # (3, d_h, B)
        # (L, 3, d_h, B) -> (3, d_h, L·B), column = position · B + window
        length, batch = len(x), x.shape[-1]
        return torch.stack(states).permute(1, 2, 0, 3).reshape(3, self.d_h, length * batch)

    def _final_state_inplace(
        self, windows: torch.Tensor, record: torch.Tensor | None = None
    ) -> torch.Tensor:
        """The inference path: the same steps in place in two buffers (no autograd);
        ``record`` ``(L, 3, d_h, B)``, if given, receives the state after every position
        (the stream memory's whole sequence).

        The state lives inside the GEMM's input ``s = [h; 1; ξ; 0…]``, whose ξ rows each
        position copies straight from the transposed windows, and the GEMM writes
        ``z = [τ; c]``, which the step then overwrites: one batched matmul and seven
        in-place passes a step, with no allocation, over a working set small enough to
        stay in cache. τ_min is folded into the τ bias, so the pre-activation
        a' = a + τ_min gives τ = log(e^τ_min + e^a') (``F.softplus`` costs several times
        more than exp and log together), and the update is one ``lerp``. e^a' overflows
        float32 above a' ≈ 88, so windows whose pre-activations are not provably below
        :data:`_SAFE_EXP` are recomputed on the reference path.
        """
        d_h, d_x = self.d_h, self.d_x
        batch, length, _ = windows.shape
        w = self._fast_weights()[0]
        # A whole segment (record) is never routed: which path a row takes would depend on
        # rows after it. Its τ is logaddexp(τ_min, a'), which cannot overflow.
        unsafe = None if record is not None else self._may_overflow(windows)
        tau_min = torch.tensor(self.tau_min, dtype=windows.dtype)
        rows = windows.permute(1, 2, 0).contiguous()  # (L, F, B)
        columns = [
            (k, idx, d_h + 1 + len(idx)) for k, idx in enumerate(self.stream_columns()) if len(idx)
        ]
        s = windows.new_zeros(3, d_h + d_x, batch)
        s[:, d_h] = 1.0
        z = windows.new_empty(3, 2 * d_h, batch)
        h, keep, cand = s[:, :d_h], z[:, :d_h], z[:, d_h:]
        minus_delta = torch.tensor(-self.delta_l, dtype=windows.dtype)
        for pos in range(length):
            for k, idx, end in columns:
                torch.index_select(rows[pos], 0, idx, out=s[k, d_h + 1 : end])
            if pos == 0:  # h = 0
                torch.bmm(w[:, :, d_h:], s[:, d_h:], out=z)
            else:
                torch.bmm(w, s, out=z)
            if record is None:
                keep.exp_().add_(math.exp(self.tau_min)).log_()  # τ
            else:
                torch.logaddexp(keep, tau_min, out=keep)  # τ, overflow-free
            torch.div(minus_delta, keep, out=keep).exp_()  # 1 − λ
            torch.lerp(cand.tanh_(), h, keep, out=h)  # c + (1−λ)(h − c)
            if record is not None:
                record[pos].copy_(h)
        if unsafe is not None and unsafe.any():
            h[:, :, unsafe] = self._reference_states(
                self.fused_weights(), self.stream_inputs(windows[unsafe]), sequence=False
            )
        return h

    def run_logits(self, rows: torch.Tensor, chunk: int | None = None) -> torch.Tensor:
        """Endpoint logits of the windows that start at each of the first ``len(rows) − L +
        1`` rows of one padded run (a segment after its L − 1 zero rows, as
        :func:`~spoofbench.learned.windows.make_windows` lays it out): ``forward`` of
        those windows, without gathering them (inference only, liquid encoder).

        Consecutive windows share their rows, so each row's stream inputs are built once,
        not once per position, and a position of ``chunk`` windows is one batched GEMM.
        Float64 (what the detectors score in) runs :meth:`_run_g_space`; other dtypes
        :meth:`_run_h_space` (float32 scores stay bit-identical to the trained model's
        evaluation, see its docstring). Windows whose exponent might overflow (see
        :meth:`_may_overflow`) take the reference path; the test is per window, so a
        window's logit depends on its own rows alone.
        """
        length = self.window
        n = len(rows) - length + 1
        out = rows.new_empty(max(n, 0))
        if n <= 0:
            return out
        if rows.dtype == torch.float64:
            self._run_g_space(rows, out, chunk or 256)
        else:
            self._run_h_space(rows, out, chunk or 1024)
        _, bound, gain = self._fast_weights()
        peak = rows.abs().amax(dim=1)
        if bound + gain * peak.max() >= _SAFE_EXP:
            unsafe = bound + gain * peak.unfold(0, length, 1).amax(dim=1) >= _SAFE_EXP
            if unsafe.any():
                index = unsafe.nonzero()[:, :1] + torch.arange(length)
                windows = rows[index]
                h = self._reference_states(
                    self.fused_weights(), self.stream_inputs(windows), sequence=False
                )
                out[unsafe] = self.head(h)
        return out

    def _run_g_space(self, rows: torch.Tensor, out: torch.Tensor, chunk: int) -> None:
        """:meth:`run_logits` with every state kept as g = (h + 1)/2 (float64 path).

        Why: in g-space the update is one sigmoid and one lerp, g ← lerp(σ(2c), g, 1 − λ),
        because tanh(c) = 2σ(2c) − 1; the doublings and the shift fold into the weights
        (:meth:`_g_space_weights`), and so do the coupling, fusion and readout, whose tanh
        outputs are kept the same way. The GEMM reads its input ``[g; 1; ξ; 0…]`` whole:
        the constant row carries the biases and the input projection, so there is no
        separate input term to add (adding one costs a pass over the output). A position
        is one GEMM and seven in-place passes; chunks of 256 windows keep the working set
        in a core's L2 cache. Equal to the h-space arithmetic to float64 rounding (the
        folded biases round once more: ~1e-14 on a logit).
        """
        d_h, d_x, length = self.d_h, self.d_x, self.window
        first, step, head = self._g_space_weights()
        inputs = self.stream_inputs(rows[:, None, :])[0]  # (3, d_x, rows): [1; ξ; 0…]
        e_tau_min = math.exp(self.tau_min)
        minus_delta = torch.tensor(-self.delta_l, dtype=rows.dtype)
        half = torch.tensor(0.5, dtype=rows.dtype)  # g of the zero state
        s = z = rows.new_empty(0)
        for a in range(0, len(out), chunk):
            b = min(len(out), a + chunk)
            if s.shape[-1] != b - a:  # the GEMMs write contiguous buffers
                s = rows.new_empty(3, d_h + d_x, b - a)
                z = rows.new_empty(3, 2 * d_h, b - a)
            g, x = s[:, :d_h], s[:, d_h:]
            keep, cand = z[:, :d_h], z[:, d_h:]
            for pos in range(length):
                x.copy_(inputs[:, :, a + pos : b + pos])
                if pos == 0:  # the zero state: no recurrent term, no fold
                    torch.bmm(first, x, out=z)
                else:
                    torch.bmm(step, s, out=z)
                keep.exp_().add_(e_tau_min).log_()  # τ
                torch.div(minus_delta, keep, out=keep).exp_()  # 1 − λ
                torch.lerp(cand.sigmoid_(), half if pos == 0 else g, keep, out=g)
            out[a:b] = _g_space_head(head, g)

    def _run_h_space(self, rows: torch.Tensor, out: torch.Tensor, chunk: int) -> None:
        """:meth:`run_logits` on the states as written (float32 and any non-float64 dtype).

        Each row's input projection ``A_ξ ξ + b`` is computed once per chunk and a position
        adds its slice to the GEMM on the states; tanh is 2σ(2x) − 1. Kept apart from
        :meth:`_run_g_space` because folding the shift into the biases costs float32 a few
        ulps (4x the error against float64), and float32 is how ``Checkpoint.score``
        evaluates a trained model: those scores stay as they were.
        """
        d_h, length = self.d_h, self.window
        w = self._fast_weights()[0]
        w_rec = w[:, :, :d_h].contiguous()
        w_in = w[:, :, d_h:].contiguous()
        e_tau_min = math.exp(self.tau_min)
        minus_delta = torch.tensor(-self.delta_l, dtype=rows.dtype)
        n = len(out)
        for a in range(0, n, chunk):
            b = min(n, a + chunk)
            size = b - a
            proj = torch.bmm(w_in, self.stream_inputs(rows[a : b + length - 1, None, :])[0])
            z = rows.new_empty(3, 2 * d_h, size)
            h = rows.new_empty(3, d_h, size)
            keep, cand = z[:, :d_h], z[:, d_h:]
            for pos in range(length):
                if pos == 0:  # h = 0: z is the projection, read by the first passes
                    torch.exp(proj[:, :d_h, :size], out=keep)
                    torch.mul(proj[:, d_h:, :size], 2.0, out=cand)
                else:
                    torch.baddbmm(proj[:, :, pos : pos + size], w_rec, h, out=z)
                    keep.exp_()
                    cand.mul_(2.0)
                keep.add_(e_tau_min).log_()  # τ
                torch.div(minus_delta, keep, out=keep).exp_()  # 1 − λ
                cand.sigmoid_().mul_(2.0).sub_(1.0)  # tanh, as in _tanh_ (2x is done)
                if pos == 0:
                    torch.addcmul(cand, keep, cand, value=-1.0, out=h)  # c − (1−λ)c
                else:
                    torch.lerp(cand, h, keep, out=h)  # c + (1−λ)(h − c)
            out[a:b] = self.head(h, tanh=_tanh_)

    def _g_space_weights(self) -> tuple[torch.Tensor, torch.Tensor, list]:
        """The weights of :meth:`_run_g_space`, cached until any parameter changes.

        With h = 2g − 1 and tanh(c) = 2σ(2c) − 1, a layer ``W h + b`` feeding a tanh
        becomes σ(4W g + 2(b − W·1)) in g-space (τ rows, feeding no tanh: 2W g + b − W·1).
        Returns position 0's ``(3, 2d_h, d_x)`` on ``[1; ξ; 0…]`` (h = 0, no fold), the
        step's ``(3, 2d_h, d_h + d_x)`` on ``[g; 1; ξ; 0…]``, and the folded (weight,
        bias) of coupling1, coupling2, fusion and the readout.
        """
        key = tuple((p.data_ptr(), p._version) for p in self.parameters())
        if self._g_cache is None or self._g_cache[0] != key:
            with torch.no_grad():
                self._g_cache = (key, *self._fold_g_space())
        return self._g_cache[1:]

    def _fold_g_space(self) -> tuple[torch.Tensor, torch.Tensor, list]:
        """Build what :meth:`_g_space_weights` caches (head weights split per input block)."""
        d_h = self.d_h
        w = self._fast_weights()[0].clone()
        w[:, d_h:] *= 2.0  # candidate rows: σ(2c)
        step = w.clone()
        step[:, :, d_h] -= w[:, :, :d_h].sum(dim=2)  # b − W·1
        step[:, :, :d_h] *= 2.0
        head = []
        for layer, scale in (
            (self.coupling1, 2.0),
            (self.coupling2, 2.0),
            (self.fusion, 2.0),
            (self.readout, 1.0),  # the logit itself: no tanh after it
        ):
            weight = 2.0 * scale * layer.weight
            bias = scale * (layer.bias - layer.weight.sum(dim=1))
            blocks = weight.split(d_h, dim=1) if layer is not self.readout else (weight,)
            head.append((tuple(b.contiguous() for b in blocks), bias[:, None].contiguous()))
        return w[:, :, d_h:].contiguous(), step.contiguous(), head

    def _fast_weights(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``fused_weights(tau_shift=τ_min)`` and its overflow bound, cached until a
        parameter changes (each inference call would otherwise rebuild them).

        The bound: |a_i| ≤ |b_i| + ‖A_h,i‖₁ max|h| + ‖A_ξ,i‖₁ max|ξ|, and |h| ≤ 1 (a convex
        mix of tanh values, from 0); returned as (max_i |b_i| + ‖A_h,i‖₁, max_i ‖A_ξ,i‖₁).
        """
        key = tuple((p.data_ptr(), p._version) for p in self.encoders.parameters())
        if self._fast_cache is None or self._fast_cache[0] != key:
            d_h = self.d_h
            w = self.fused_weights(tau_shift=self.tau_min)
            tau_rows = w[:, :d_h].abs()
            self._fast_cache = (
                key,
                w,
                tau_rows[:, :, : d_h + 1].sum(dim=2).max(),
                tau_rows[:, :, d_h + 1 :].sum(dim=2).max(),
            )
        return self._fast_cache[1:]

    def _may_overflow(self, windows: torch.Tensor) -> torch.Tensor | None:
        """Windows ``(B,)`` whose fast-path exponent might reach :data:`_SAFE_EXP`, or None
        when no window can (checked on the whole batch first: one cheap reduction)."""
        _, bound, gain = self._fast_weights()
        if bound + gain * torch.maximum(windows.max(), -windows.min()) < _SAFE_EXP:
            return None
        return bound + gain * windows.abs().amax(dim=(1, 2)) >= _SAFE_EXP

    def _rnn_states(self, windows: torch.Tensor, sequence: bool) -> torch.Tensor:
        batch, length, _ = windows.shape
        out = []
        for rnn, idx in zip(self.encoders, self.stream_columns(), strict=True):
            xk = windows.index_select(-1, idx) if len(idx) else windows.new_zeros(batch, length, 1)
            seq, _ = rnn(xk)  # (B, L, d_h)
            seq = seq if sequence else seq[:, -1:]
            out.append(seq.permute(2, 1, 0).reshape(self.d_h, -1))
        return torch.stack(out)

    def _states(self, windows: torch.Tensor, sequence: bool) -> torch.Tensor:
        self.check_input(windows)
        if self.encoder == "liquid":
            return self._liquid_states(windows, sequence)
        return self._rnn_states(windows, sequence)

    # -- coupling, fusion, readout (feature-major: columns are windows) -------------------
    def fuse(self, h: torch.Tensor, tanh: Callable[[torch.Tensor], torch.Tensor] = torch.tanh):
        """Eqs. 13–14 on states ``h (3, d_h, N)``: the fused representation ``(d_f, N)``."""
        d_h = self.d_h

        def linear(layer: nn.Linear, *blocks: torch.Tensor) -> torch.Tensor:
            """``layer`` on the blocks stacked, as one GEMM per block (no concatenation)."""
            out = torch.addmm(layer.bias[:, None], layer.weight[:, :d_h], blocks[0])
            for i, block in enumerate(blocks[1:], 1):
                out.addmm_(layer.weight[:, i * d_h : (i + 1) * d_h], block)
            return out

        h0 = h[0]
        h1 = tanh(linear(self.coupling1, h[1], h0))
        h2 = tanh(linear(self.coupling2, h[2], h1))
        return tanh(linear(self.fusion, h0, h1, h2))

    def head(
        self, h: torch.Tensor, tanh: Callable[[torch.Tensor], torch.Tensor] = torch.tanh
    ) -> torch.Tensor:
        """Endpoint logits ``(N,)`` from final encoder states ``(3, d_h, N)``."""
        f = self.fuse(h, tanh)
        return torch.addmm(self.readout.bias[:, None], self.readout.weight, f)[0]

    def forward(self, windows: torch.Tensor) -> torch.Tensor:
        return self.head(self._states(windows, sequence=False))

    def fused_sequence(self, windows: torch.Tensor) -> torch.Tensor:
        """The paper's fused sequence F_t ``(B, L, d_f)``: coupling at every position."""
        batch, length, _ = windows.shape
        f = self.fuse(self._states(windows, sequence=True))  # (d_f, L·B)
        return f.view(self.d_f, length, batch).permute(2, 1, 0)

    def sequence_logits(self, rows: torch.Tensor) -> torch.Tensor:
        """Stream memory: the logit ρ_ψ(F_t) at every row of segments ``(B, T, F)``, the
        encoders run once over each segment from a zero state (Eqs. 11–15 unchanged, the
        window is the segment so far)."""
        if self.memory != "stream":
            return super().sequence_logits(rows)
        if rows.dtype == torch.float64 and not torch.is_grad_enabled() and self.encoder == "liquid":
            return self._sequence_g_space(rows)
        f = self.fused_sequence(rows)  # (B, T, d_f)
        return self.readout(f)[..., 0]

    def _sequence_g_space(self, rows: torch.Tensor, block: int = 32) -> torch.Tensor:
        """:meth:`sequence_logits` for inference in float64, in g-space as
        :meth:`_run_g_space` runs windows: one GEMM and a few in-place passes a row for the
        whole batch, and the coupling, fusion and readout run every ``block`` rows on the
        states just recorded (still in cache). τ is logaddexp(τ_min, a'): no overflow, so
        no row is routed by other rows (causal bit for bit)."""
        batch, length, _ = rows.shape
        d_h, d_x = self.d_h, self.d_x
        first, step, head = self._g_space_weights()
        inputs = self.stream_inputs(rows)  # (T, 3, d_x, B)
        tau_min = torch.tensor(self.tau_min, dtype=rows.dtype)
        minus_delta = torch.tensor(-self.delta_l, dtype=rows.dtype)
        half = torch.tensor(0.5, dtype=rows.dtype)  # g of the zero state
        s = rows.new_empty(3, d_h + d_x, batch)
        z = rows.new_empty(3, 2 * d_h, batch)
        g, x = s[:, :d_h], s[:, d_h:]
        keep, cand = z[:, :d_h], z[:, d_h:]
        record = rows.new_empty(3, d_h, block, batch)
        out = rows.new_empty(length, batch)
        for pos in range(length):
            x.copy_(inputs[pos])
            if pos == 0:  # the zero state: no recurrent term
                torch.bmm(first, x, out=z)
            else:
                torch.bmm(step, s, out=z)
            torch.logaddexp(keep, tau_min, out=keep)  # τ
            torch.div(minus_delta, keep, out=keep).exp_()  # 1 − λ
            torch.lerp(cand.sigmoid_(), half if pos == 0 else g, keep, out=g)
            slot = pos % block
            record[:, :, slot].copy_(g)
            if slot == block - 1 or pos == length - 1:
                n = slot + 1
                states = record[:, :, :n].reshape(3, d_h, n * batch)
                out[pos - slot : pos + 1] = _g_space_head(head, states).view(n, batch)
        return out.T.contiguous()

    def streamer(self) -> LiquidStream | None:
        """A fast exact streaming evaluator (liquid encoder only; None otherwise)."""
        return LiquidStream(self.numpy_weights()) if self.encoder == "liquid" else None

    def numpy_weights(self) -> LiquidWeights:
        """A copy of the weights as numpy arrays in the model's dtype, for the numpy
        evaluators (:mod:`spoofbench.learned.numpy_liquid`; liquid encoder only)."""
        if self.encoder != "liquid":
            raise ConfigError(f"only the liquid encoder has numpy weights, not {self.encoder!r}")
        state = {k: v.detach().cpu().numpy().copy() for k, v in self.state_dict().items()}
        return LiquidWeights.from_state(
            state,
            self.spec.stream_indices(),
            n_features=self.spec.n_features,
            window=self.window,
            tau_min=self.tau_min,
            delta_l=self.delta_l,
            memory=self.memory,
        )

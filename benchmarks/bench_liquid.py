"""liquid-HO speed: batched inference against torch.nn.LSTM, streaming latency, training.

Prints, in one process:

1. batched inference windows/s of liquid-HO and of a ``torch.nn.LSTM`` (one layer, the
   same hidden size, plus a linear head) on the same batch of windows with the same
   thread count, and their ratio (issue goal: liquid-HO ≥ 0.66× the LSTM), for each
   ``--batch`` size: by default 1024 and 4096, the batch
   :func:`~spoofbench.learned.inference.predict_logits` scores in;
2. streaming latency per step of :class:`~spoofbench.learned.inference.StreamingScorer`
   on liquid-HO (goal ≤ 0.3 ms);
3. training seconds per epoch on a stated number of windows.

Timings interleave the two models round by round, so a neighbour's load on a shared
machine biases both alike; the headline ratio is the median over rounds of the two
models' time ratio within a round, and the best and median rates are printed too.
Inputs are random standardised features, so no window takes liquid-HO's overflow
fallback; otherwise speed does not depend on their values.

    python benchmarks/bench_liquid.py --threads 1
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch
from torch import nn

from spoofbench.learned.features import get_input_spec
from spoofbench.learned.inference import StreamingScorer
from spoofbench.learned.models import build_model
from spoofbench.learned.train import fit
from spoofbench.learned.windows import Windows


class LSTMReference(nn.Module):
    """The yardstick of issue 5: one ``nn.LSTM`` layer and a linear endpoint head."""

    def __init__(self, n_features: int, hidden: int) -> None:
        super().__init__()
        self.lstm = nn.LSTM(n_features, hidden, batch_first=True)
        self.head = nn.Linear(hidden, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        _, (h, _) = self.lstm(x)
        return self.head(h[-1])[:, 0]


def random_windows(batch: int, window: int, n_features: int) -> torch.Tensor:
    """The benchmark's input: seeded standard-normal windows ``(batch, L, F)``."""
    return torch.randn(batch, window, n_features, generator=torch.Generator().manual_seed(0))


def time_models(
    models: dict[str, nn.Module], x: torch.Tensor, repeats: int
) -> dict[str, list[float]]:
    """Seconds per call of each model on ``x``, interleaved round by round."""
    times: dict[str, list[float]] = {k: [] for k in models}
    with torch.inference_mode():
        for model in models.values():
            model(x)
        for _ in range(repeats):
            for name, model in models.items():
                t0 = time.perf_counter()
                model(x)
                times[name].append(time.perf_counter() - t0)
    return times


def lstm_reference_rate(
    batch: int = 1024,
    *,
    threads: int | None = None,
    window: int = 10,
    d_h: int = 64,
    inputs: str = "full",
    repeats: int = 30,
) -> float:
    """The yardstick other benchmarks print beside their timings: windows/s (best of
    ``repeats``) of :class:`LSTMReference` at ``batch`` windows, with ``threads`` torch
    threads (default: torch's), on the machine as it is now."""
    spec = get_input_spec(inputs)
    before = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        model = LSTMReference(spec.n_features, d_h).eval()
        x = random_windows(batch, window, spec.n_features)
        return batch / min(time_models({"nn.LSTM": model}, x, repeats)["nn.LSTM"])
    finally:
        torch.set_num_threads(before)


def reference_line() -> str:
    """:func:`lstm_reference_rate` at batch 1024 measured now, with torch's default
    threads and with one, as the line other benchmarks print beside their timings."""
    default, one = lstm_reference_rate(1024), lstm_reference_rate(1024, threads=1)
    return (
        f"nn.LSTM reference (benchmarks/bench_liquid.py, batch 1024): {default:,.0f} "
        f"windows/s ({one:,.0f} on 1 thread)"
    )


def batched(args: argparse.Namespace, spec, x: torch.Tensor) -> None:
    liquid = build_model("liquid-ho", spec, args.window, d_h=args.d_h).eval()
    lstm = LSTMReference(spec.n_features, args.d_h).eval()
    models = {"liquid-HO": liquid, "nn.LSTM": lstm}
    times = time_models(models, x, args.repeats)
    rate = {k: len(x) / min(v) for k, v in times.items()}
    median = {k: len(x) / statistics.median(v) for k, v in times.items()}
    paired = statistics.median(
        b / a for a, b in zip(times["liquid-HO"], times["nn.LSTM"], strict=True)
    )
    print(
        f"batched inference: batch {len(x)} windows × L={args.window} × F={spec.n_features}"
        f", d_h={args.d_h}, {torch.get_num_threads()} thread(s), {args.repeats} rounds"
    )
    for name in models:
        print(f"  {name:10s} {rate[name]:10.0f} windows/s (best)  {median[name]:10.0f} (median)")
    print(
        f"  ratio liquid-HO / LSTM: {paired:.3f} (median of per-round ratios), "
        f"{rate['liquid-HO'] / rate['nn.LSTM']:.3f} (best), "
        f"{median['liquid-HO'] / median['nn.LSTM']:.3f} (median); goal ≥ 0.66"
    )


def streaming(args: argparse.Namespace, spec) -> None:
    model = build_model("liquid-ho", spec, args.window, d_h=args.d_h)
    scorer = StreamingScorer(model)
    rows = np.random.default_rng(0).normal(size=(args.stream_steps, spec.n_features))
    rows = rows.astype(np.float32)
    for row in rows[:50]:
        scorer.update(row)
    lat = []
    for row in rows:
        t0 = time.perf_counter()
        scorer.update(row)
        lat.append(time.perf_counter() - t0)
    us = np.array(lat) * 1e6
    print(
        f"streaming liquid-HO (d_h={args.d_h}, L={args.window}, 1 thread while stepping): "
        f"median {np.median(us):.0f} µs, mean {us.mean():.0f} µs, "
        f"p99 {np.percentile(us, 99):.0f} µs per step over {len(us)} steps; goal ≤ 300 µs"
    )


def training(args: argparse.Namespace, spec) -> None:
    rng = np.random.default_rng(1)
    n = args.train_windows
    x = rng.normal(size=(n, args.window, spec.n_features)).astype(np.float32)
    y = (rng.random(n) < 0.3).astype(np.int8)
    train = Windows.from_arrays(x, y)
    val = Windows.from_arrays(x[: n // 5], y[: n // 5])
    for arch in ("liquid-ho", "lstm"):
        model = build_model(arch, spec, args.window, d_h=args.d_h)
        result = fit(
            model,
            train,
            val,
            epochs=args.epochs,
            batch_size=args.batch_size,
            patience=args.epochs,
            progress=False,
            threads=args.threads,
        )
        per_epoch = statistics.median(h["seconds"] for h in result.history)
        print(
            f"training {arch:9s}: {per_epoch:.2f} s/epoch on {n} windows (+ scoring "
            f"{len(val)} validation windows), batch {args.batch_size}, "
            f"{args.threads} thread(s)"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--threads",
        type=int,
        default=torch.get_num_threads(),
        help="torch intra-op threads (default: torch's, here %(default)s)",
    )
    parser.add_argument(
        "--batch",
        type=int,
        nargs="+",
        default=[1024, 4096],
        help="windows per inference batch, one measurement each (default: "
        "1024, and 4096, the batch spoofbench's scorer uses)",
    )
    parser.add_argument("--window", type=int, default=10, help="window length L")
    parser.add_argument("--d-h", type=int, default=64, help="hidden size (both models)")
    parser.add_argument("--inputs", default="full", help="input set (default full)")
    parser.add_argument("--repeats", type=int, default=100, help="timed rounds per model")
    parser.add_argument("--stream-steps", type=int, default=2000)
    parser.add_argument("--train-windows", type=int, default=20000)
    parser.add_argument("--batch-size", type=int, default=256, help="training batch size")
    parser.add_argument("--epochs", type=int, default=2, help="training epochs timed")
    parser.add_argument(
        "--skip",
        choices=("batched", "streaming", "training"),
        nargs="*",
        default=(),
        help="parts to skip",
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    spec = get_input_spec(args.inputs)
    if "batched" not in args.skip:
        for size in args.batch:
            batched(args, spec, random_windows(size, args.window, spec.n_features))
    if "streaming" not in args.skip:
        streaming(args, spec)
    if "training" not in args.skip:
        training(args, spec)


if __name__ == "__main__":
    main()

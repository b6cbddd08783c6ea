"""Tune a learned detector's hyper-parameters under the deployment protocol, on validation
data only (issue 13: liquid-HO's d_h, τ_min and memory, within the paper's architecture).

Every candidate is trained by ``spoofbench.learned.jobs.train_model`` on the same
deployment data (training traffic seeds 100 000…, validation 200 000…; the test traffic
of every run, seeds 0…, is never touched) and scored by the protocol's own selection:
the censored mean delay on attacked validation drives at 1 false alarm per hour on clean
validation hours (lower is better). The table is written to
``results/learned/deployment-tuning-ARCH.{json,md}``, one row per candidate, best first.

Run: ``python benchmarks/tune_deployment.py [--arch liquid-ho] [--grid NAME=v1,v2 ...]``
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import time
from pathlib import Path

from spoofbench import atomic
from spoofbench.learned.jobs import TrainJob, load_data, train_model

#: The default grid per architecture: option → values (TrainJob fields).
GRIDS: dict[str, dict[str, list]] = {
    "liquid-ho": {
        "memory": ["stream"],
        "delta_l": [1.0, 0.1, 0.02],
        "hidden": [32, 64],
        "tau_min": [0.1],
    },
}
OUT = Path(__file__).resolve().parents[1] / "results" / "learned"


def parse_grid(items: list[str]) -> dict[str, list]:
    grid: dict[str, list] = {}
    for item in items:
        name, _, values = item.partition("=")
        grid[name] = [
            json.loads(v) if v[:1].isdigit() or v[:1] == "-" else v for v in values.split(",")
        ]
    return grid


def _merged(path: Path, new: list[dict], names: list[str]) -> list[dict]:
    """The table at ``path`` with ``new`` rows added, a row of the same options replaced
    (so grids run one at a time build one table)."""
    old = json.loads(path.read_text()) if path.is_file() else []
    keys = {tuple(sorted((k, r[k]) for k in names)) for r in new}
    kept = [r for r in old if tuple(sorted((k, r.get(k)) for k in names)) not in keys]
    return kept + new


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--arch", default="liquid-ho")
    parser.add_argument("--grid", nargs="*", default=None, help="NAME=v1,v2 (TrainJob fields)")
    parser.add_argument("--cache-dir", default=None)
    args = parser.parse_args()
    grid = parse_grid(args.grid) if args.grid else GRIDS[args.arch]
    base = TrainJob(args.arch, protocol="deployment")
    data = load_data(base, cache_dir=args.cache_dir)
    rows = []
    print(f"cores: {os.cpu_count()}; load: {os.getloadavg()[0]:.2f}; grid: {grid}")
    for values in itertools.product(*grid.values()):
        options = dict(zip(grid, values, strict=True))
        job = base.with_options(**options)
        t0 = time.perf_counter()
        trained = train_model(job, data, progress=False)
        best = trained.result.best
        row = {
            **options,
            **best,
            "best_epoch": trained.result.best_epoch,
            "train_s": round(time.perf_counter() - t0, 1),
        }
        rows.append(row)
        print(json.dumps(row))
    OUT.mkdir(parents=True, exist_ok=True)
    rows = _merged(OUT / f"deployment-tuning-{args.arch}.json", rows, list(grid))
    rows.sort(key=lambda r: r["censored_delay_s"])
    atomic.write_text(OUT / f"deployment-tuning-{args.arch}.json", atomic.dumps_json(rows) + "\n")
    options = [
        k for k in ("memory", "window", "delta_l", "hidden", "tau_min") if any(k in r for r in rows)
    ]
    cols = [
        *options,
        "censored_delay_s",
        "detection_rate",
        "median_delay_s",
        "best_epoch",
        "train_s",
    ]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += [
        "| "
        + " | ".join(
            f"{r.get(c, '-'):.3g}" if isinstance(r.get(c), float) else str(r.get(c, "-"))
            for c in cols
        )
        + " |"
        for r in rows
    ]
    atomic.write_text(OUT / f"deployment-tuning-{args.arch}.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Issue 13's goals for liquid-HO (deployment) against the bound and cusum, at 1 FA/h.

For each attack family (the main job's presets: a lateral ramp, drift and meander, with
the consistent-velocity spoofer unless ``--velocity``) and each rate of its grid, one
``spoofbench run --rate r1,r2,…`` (every rate on the same paired episodes, clean twins and
thresholds, 1 false alarm per hour of clean calibration driving). The goal, read where
the bound detects at least 95 % of the episodes:

- liquid-HO (deployment) detects at least 95 % too;
- its median delay is at most 1.5 × the bound's and at most 0.8 × cusum's.

Writes ``results/learned/deployment-goals-VELOCITY.{json,md}``: one row per family and rate with
each detector's detection rate and median delay and the goal's verdict where it applies.

Run: ``python benchmarks/deployment_goals.py [--episodes N] [--velocity consistent]
[--inputs velocity]`` (``--inputs velocity``: liquid-HO with the velocity cues, written to
``deployment-goals-VELOCITY-velocity.{json,md}``)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from spoofbench import atomic

FAMILIES: dict[str, list[float]] = {
    "ramp": [0.1, 0.2, 0.5, 1.0, 2.0],
    "drift": [0.01, 0.02, 0.05, 0.1, 0.2],
    "meander": [0.1, 0.2, 0.5, 1.0],
}
DETECTORS = ("cusum", "liquid-ho", "liquid-ho-paper", "bound")
OUT = Path(__file__).resolve().parents[1] / "results" / "learned"


def run_family(family: str, rates: list[float], args: argparse.Namespace, folder: Path) -> dict:
    out = folder / family
    command = [
        sys.executable, "-m", "spoofbench", "run", "--attack", family,
        "--rate", ",".join(f"{r:g}" for r in rates), "--velocity", args.velocity,
        "--episodes", str(args.episodes), "--no-progress", "--out", str(out),
        *[w for d in DETECTORS for w in ("--detector", d)],
        *(["--param", f"liquid-ho.inputs={args.inputs}"] if args.inputs != "full" else []),
    ]  # fmt: skip
    if not (out / "metrics.json").is_file():  # a kept folder (--keep) is reused
        subprocess.run(command, check=False, stdout=subprocess.DEVNULL)
    metrics = json.loads((out / "metrics.json").read_text())
    shown = ["spoofbench", *command[3:]]
    cut = shown.index("--out")
    return {"command": " ".join(shown[:cut] + shown[cut + 2 :]), "metrics": metrics}


def _num(value: float | None) -> float:
    """A JSON number, NaN for a missing one (no event detected: no median delay)."""
    return math.nan if value is None else float(value)


def verdict(row: dict[str, dict]) -> str:
    bound, mine, cusum = row["bound"], row["liquid-ho"], row["cusum"]
    if not bound["detection_rate"] >= 0.95:
        return "n/a (bound < 95 %)"
    fails = []
    if not mine["detection_rate"] >= 0.95:
        fails.append(f"detects {mine['detection_rate']:.2f} < 0.95")
    delay = mine["median_delay_s"]
    if not delay <= 1.5 * bound["median_delay_s"]:
        fails.append(f"delay {delay:.1f} > 1.5 x bound {bound['median_delay_s']:.1f}")
    if not delay <= 0.8 * cusum["median_delay_s"]:
        fails.append(f"delay {delay:.1f} > 0.8 x cusum {cusum['median_delay_s']:.1f}")
    return "met" if not fails else "not met: " + "; ".join(fails)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--velocity", default="consistent", choices=("consistent", "truthful"))
    parser.add_argument("--keep", default=None, help="keep the run folders here")
    parser.add_argument(
        "--inputs",
        default="full",
        choices=("full", "velocity"),
        help="liquid-HO's input set (velocity: with the velocity cues, docs/learned.md)",
    )
    args = parser.parse_args()
    stem = f"deployment-goals-{args.velocity}" + (
        "" if args.inputs == "full" else f"-{args.inputs}"
    )
    rows, commands = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        for family, rates in FAMILIES.items():
            got = run_family(family, rates, args, Path(args.keep or tmp))
            commands[family] = got["command"]
            for entry in got["metrics"]["rates"]:
                by = {d["name"]: d for d in entry["detectors"]}
                row = {
                    name: {
                        "detection_rate": _num(by[name]["events"].get("detection_rate")),
                        "median_delay_s": _num(by[name]["events"].get("median_delay_s")),
                        "false_alarms_per_hour": by[name]["false_alarms_per_hour"],
                        "error": by[name]["error"],
                    }
                    for name in DETECTORS
                }
                rows.append({"family": family, "rate": entry["rate"], **row, "goal": verdict(row)})
    OUT.mkdir(parents=True, exist_ok=True)
    record = {
        "velocity": args.velocity,
        "inputs": args.inputs,
        "episodes": args.episodes,
        "commands": commands,
    }
    atomic.write_text(
        OUT / f"{stem}.json",
        atomic.dumps_json({**record, "rows": rows}) + "\n",
    )
    head = "| family | rate | " + " | ".join(f"{d} det / delay s" for d in DETECTORS) + " | goal |"
    lines = [head, "|" + "---|" * (3 + len(DETECTORS))]
    for r in rows:
        cells = [f"{r[d]['detection_rate']:.2f} / {r[d]['median_delay_s']:.1f}" for d in DETECTORS]
        lines.append(
            f"| {r['family']} | {r['rate']:g} | " + " | ".join(cells) + f" | {r['goal']} |"
        )
    text = "\n".join(
        [
            "# liquid-HO (deployment) against issue 13's goals",
            "",
            f"Generated by `benchmarks/deployment_goals.py` ({args.velocity} velocity, "
            f"liquid-ho on {args.inputs} inputs, "
            f"{args.episodes} paired episodes per rate, 1 FA/h); nproc {os.cpu_count()}. "
            "Commands:",
            "",
            *[f"- `{c}`" for c in commands.values()],
            "",
            *lines,
            "",
        ]
    )
    atomic.write_text(OUT / f"{stem}.md", text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

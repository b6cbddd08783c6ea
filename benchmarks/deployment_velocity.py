"""The velocity cues, measured: every learned model (deployment) with and without them.

The goals table (``benchmarks/deployment_goals.py``) shows the bound detecting a
consistent-velocity ramp within 0.0–0.4 s: the receiver's velocity steps by the spoofer's
rate at the onset. The ``full`` inputs read no receiver velocity. The ``velocity`` input
set adds two cues (docs/learned.md, 'The velocity cues'): the receiver's velocity against
the wheels' (a consistent spoofer steps it) and the receiver's positions against its own
Doppler velocity (a truthful spoofer's positions leave it behind).

1. **Every model, full against velocity inputs.** ``spoofbench run`` on lateral ramps at
   several rates, with the spoofer's velocity consistent and truthful, scores every
   shipped 10 Hz deployment checkpoint of both input sets beside cusum and the bound, at
   1 false alarm per hour of clean calibration driving (no training here).
2. **liquid-HO: how detectable is an attacked row?** (``--detectability``) The protocol's
   rule weighs a row by its offset against 2 m. The alternative is the bound's own
   statistic on that drive (told its attack, never its onset): its running maximum
   against Lorden's threshold ln(3600·f) for one false alarm an hour, so that an alarm is
   demanded as soon as an optimal detector could raise one. This trains liquid-HO with
   the velocity inputs under that rule (into ``--work``) and scores it the same way.

Only validation data select and calibrate; the test seeds are the main job's. Writes
``results/learned/deployment-velocity.{json,md}``.

    python benchmarks/deployment_velocity.py [--episodes 20] [--detectability] [--work DIR]
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from spoofbench import atomic
from spoofbench.detectors.bound import Bound
from spoofbench.learned import deployment as dep
from spoofbench.learned.jobs import TrainJob, load_data, train_model
from spoofbench.world import load_scenario

OUT = Path(__file__).resolve().parents[1] / "results" / "learned"
RATES = (0.2, 0.5, 1.0, 2.0)
VELOCITIES = ("consistent", "truthful")
INPUTS = ("full", "velocity")
ARCHS = ("liquid-ho", "lstm", "gru", "tcn", "transformer", "cfc")


# -- part 2: the bound's statistic as the detectability -------------------------------------
def bound_weights(data: dep.DeploymentData, job: TrainJob) -> None:
    """Set the bound's detectability on every attacked training and validation drive."""
    scenario = load_scenario(job.env)
    context = Bound.params_for_context(scenario, data.info["profile"])
    clean_tables = [ep.observations() for ep in data.val_clean[:2]]
    threshold = math.log(3600.0 * data.rate_hz)  # Lorden: 1 false alarm an hour

    def weight(ep, attack) -> np.ndarray:
        if attack is None:
            return np.zeros(len(ep))
        bound = Bound(**Bound.params_for_attack(attack), **context).fit(clean_tables)
        on = ep.labels == 1
        score = np.where(on, np.nan_to_num(bound.score_batch(ep.observations())), 0.0)
        peak = np.maximum.accumulate(np.maximum(score, 0.0))
        return np.where(on, np.minimum(1.0, peak / threshold), 0.0)

    data.train_weight = [weight(e, a) for e, a in zip(data.train, data.train_attacks, strict=True)]
    data.val_weight = [
        weight(e, a) for e, a in zip(data.val_attacked, data.val_attacks, strict=True)
    ]


def train_bound_rule(path: Path) -> dict:
    """liquid-HO, velocity inputs, the deployment protocol with the bound's detectability."""
    job = TrainJob("liquid-ho", protocol="deployment", inputs="velocity")
    data = load_data(job)
    bound_weights(data, job)  # train_model's protocol then trains on these targets
    trained = train_model(job, data)
    trained.save(path)
    result = trained.result
    return {"best_epoch": result.best_epoch, "validation": result.best, "seconds": result.seconds}


# -- the runs -------------------------------------------------------------------------------
def run(velocity: str, params: list[str], detectors: list[str], args, out: Path) -> dict:
    """One ``spoofbench run`` of ramps at every rate; its metrics and command."""
    command = [
        "run", "--attack", "ramp", "--rate", ",".join(f"{r:g}" for r in RATES),
        "--velocity", velocity, "--episodes", str(args.episodes), "--no-progress",
        *[w for d in detectors for w in ("--detector", d)],
        *[w for p in params for w in ("--param", p)],
    ]  # fmt: skip
    subprocess.run(
        [sys.executable, "-m", "spoofbench", *command, "--out", str(out)],
        check=True,
        stdout=subprocess.DEVNULL,
    )
    metrics = json.loads((out / "metrics.json").read_text())
    names = [d["name"] for d in metrics["rates"][0]["detectors"]]
    return {
        "command": shlex.join(["spoofbench", *command]),
        "cells": {name: cells(metrics, name) for name in names},
    }


def cells(metrics: dict, name: str) -> list[str]:
    """``detected / median delay`` of detector ``name`` at every rate of a run."""
    out = []
    for block in metrics["rates"]:
        det = next(d for d in block["detectors"] if d["name"] == name)
        rate, delay = det["events"].get("detection_rate"), det["events"].get("median_delay_s")
        if det.get("error") or rate is None or (isinstance(rate, float) and math.isnan(rate)):
            out.append("–")
            continue
        nodelay = delay is None or (isinstance(delay, float) and math.isnan(delay))
        out.append(f"{rate:.2f} / " + ("–" if nodelay else f"{delay:.1f}"))
    return out


def markdown(report: dict) -> str:
    rates = report["rates"]
    head = [
        "| detector | " + " | ".join(f"{r:g} m/s" for r in rates) + " |",
        "|---|" + "---|" * len(rates),
    ]
    lines = [
        "# The velocity cues: every learned model (deployment) with and without them",
        "",
        "Generated by `benchmarks/deployment_velocity.py`: a lateral ramp (the main job's "
        f"preset) at each rate, {report['episodes']} paired episodes per rate, 1 false "
        "alarm per hour of clean calibration driving. Each cell: detection rate / median "
        "delay (s). `full`: the shipped default inputs; `velocity`: `full` plus the "
        "velocity cues (docs/learned.md, 'The velocity cues'). Commands:",
        "",
        *(f"- `{c}`" for c in report["commands"]),
        "",
    ]
    for velocity in VELOCITIES:
        runs = report["runs"][velocity]
        lines += [f"## spoofer velocity: {velocity}", "", *head]
        for name in ("bound", "cusum"):
            lines.append(f"| {name} | " + " | ".join(runs["full"]["cells"][name]) + " |")
        for arch in ARCHS:
            for inputs in INPUTS:
                shown = runs[inputs]["cells"][arch]
                lines.append(f"| {arch} ({inputs}) | " + " | ".join(shown) + " |")
        if "bound-rule" in runs:
            shown = runs["bound-rule"]["cells"]["liquid-ho"]
            lines.append("| liquid-ho (velocity, bound rule) | " + " | ".join(shown) + " |")
        lines.append("")
    if report.get("bound_rule"):
        info = report["bound_rule"]
        val = info["validation"]
        lines += [
            "The bound rule's liquid-HO (part 2 of the script): epoch "
            f"{info['best_epoch']} kept, validation censored delay "
            f"{val['censored_delay_s']:.1f} s, detected {val['detection_rate']:.2f} at 1 FA/h "
            f"({info['seconds']:.0f} s of training).",
            "",
        ]
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--detectability", action="store_true", help="also train and score part 2")
    parser.add_argument("--work", type=Path, help="keep the runs and part 2's checkpoint here")
    args = parser.parse_args()
    report: dict = {"rates": RATES, "episodes": args.episodes, "runs": {}, "commands": []}
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        bound_rule = work / "liquid-ho-velocity-bound-rule.safetensors"
        if args.detectability and not bound_rule.is_file():
            report["bound_rule"] = train_bound_rule(bound_rule)
        for velocity in VELOCITIES:
            runs = report["runs"].setdefault(velocity, {})
            for inputs in INPUTS:
                params = [f"{a}.inputs={inputs}" for a in ARCHS]
                detectors = ["cusum", "bound", *ARCHS]
                runs[inputs] = run(velocity, params, detectors, args, work / f"{velocity}-{inputs}")
            if bound_rule.is_file():
                params = ["liquid-ho.inputs=velocity", f"liquid-ho.checkpoint={bound_rule}"]
                runs["bound-rule"] = run(
                    velocity, params, ["liquid-ho"], args, work / f"{velocity}-bound-rule"
                )
        report["commands"] = sorted(
            {r["command"] for v in report["runs"].values() for r in v.values()}
        )
    atomic.write_json(OUT / "deployment-velocity.json", report)
    atomic.write_text(OUT / "deployment-velocity.md", markdown(report))
    print((OUT / "deployment-velocity.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``spoofbench train``: train a learned detector and write its safetensors checkpoint."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from spoofbench.commands.common import (
    add_cache_dir_option,
    add_data_dir_option,
    nonnegative_int,
    positive_float,
    positive_int,
)


def add_job_options(parser: argparse.ArgumentParser) -> None:
    """Options shared by ``train`` and ``ablate``: the data a model trains on."""
    data = parser.add_argument_group("training data")
    data.add_argument(
        "--on",
        default="synthetic",
        choices=("synthetic", "av-gps-2", "av-gps-1"),
        help="synthetic episodes (default), AV-GPS Dataset 2 (split inside "
        "each segment, rows duplicated in Dataset 3 dropped) or Dataset 1 "
        "(the paper's 21/5/3 segment split)",
    )
    data.add_argument(
        "--env",
        default=None,
        metavar="SCENARIO",
        help="scenario of the synthetic episodes (default: highway)",
    )
    data.add_argument("--profile", default=None, help="sensor profile (default: the scenario's)")
    data.add_argument(
        "--episodes",
        type=positive_int,
        default=None,
        help="training traffic seeds (100000..; default: paper 40, deployment 60)",
    )
    data.add_argument(
        "--val-episodes",
        type=positive_int,
        default=None,
        help="validation traffic seeds (200000..; default: paper 10, deployment 15)",
    )
    data.add_argument(
        "--attacked-per-seed",
        type=nonnegative_int,
        default=None,
        help="paper protocol: attacked episodes per traffic seed, next to one clean one "
        "(default: 3)",
    )
    add_data_dir_option(data)
    add_cache_dir_option(data)
    parser.add_argument(
        "--seed",
        type=nonnegative_int,
        default=0,
        help="seed of the attack mixture, the weights and the shuffling (default: 0)",
    )
    parser.add_argument(
        "--epochs",
        type=positive_int,
        default=None,
        help="most epochs (default: paper 30, deployment 20; early stopping on the "
        "validation score)",
    )
    parser.add_argument(
        "--patience",
        type=positive_int,
        default=None,
        help="epochs without a better validation score before stopping (default: 5)",
    )
    parser.add_argument(
        "--batch-size",
        type=positive_int,
        default=None,
        help="training batch size: windows (paper, default 256) or drives (deployment, default 16)",
    )
    parser.add_argument(
        "--lr",
        type=positive_float,
        default=None,
        help="Adam learning rate (default: paper 0.001, deployment 0.003)",
    )
    parser.add_argument(
        "--threads",
        type=positive_int,
        default=1,
        help="torch threads while training (default: 1; the numbers do not depend on it)",
    )
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "train",
        help="train a learned detector and write its checkpoint",
        description="Build training and validation data, fit Σ and the feature scaler on "
        "the training part, train, and write a safetensors checkpoint with the config, "
        "the statistics and the provenance. --protocol deployment (the default): a "
        "stream-memory model on hours of clean driving per attacked one, a loss weighted "
        "by how detectable the attack is and penalising the largest clean score, the "
        "epoch with the shortest validation delay at 1 FA/h, and a Platt-calibrated "
        "logit. --protocol paper: windows of L rows, positive-weighted BCE (w+ = N0/N1), "
        "the epoch with the best validation F1 at 0.5. See docs/learned.md.",
    )
    parser.add_argument(
        "name", metavar="NAME", help="architecture: liquid-ho, lstm, gru, tcn, transformer, cfc"
    )
    add_job_options(parser)
    parser.add_argument(
        "--protocol",
        default="deployment",
        help="deployment (stream memory, clean hours, selected at 1 FA/h, calibrated logit; "
        "the default) or paper (the paper's windows, weighted BCE, F1 at 0.5); "
        "docs/learned.md",
    )
    model = parser.add_argument_group("model")
    model.add_argument(
        "--inputs",
        default="full",
        help="input set: full, blind, aux-only, level-only, level+first, "
        "eta-only, their -blind variants (default: full)",
    )
    model.add_argument(
        "--window",
        type=positive_int,
        default=10,
        metavar="L",
        help="window length in frames (default: 10)",
    )
    model.add_argument(
        "--hidden",
        type=positive_int,
        default=None,
        metavar="D",
        help="width: d_h (liquid-ho, lstm, gru), channels (tcn), d_model "
        "(transformer), units (cfc); default: 64",
    )
    model.add_argument(
        "--memory",
        default=None,
        choices=("window", "stream"),
        help="deployment protocol: carry the state over the whole segment (stream; the "
        "default for liquid-ho, lstm, gru) or score windows of L rows (window; the others)",
    )
    model.add_argument(
        "--tau-min",
        type=positive_float,
        default=None,
        help="liquid-ho: smallest time constant (default: 0.1)",
    )
    model.add_argument(
        "--delta-l",
        type=positive_float,
        default=None,
        help="liquid-ho: the step δ_L of Eq. 11 in units of τ (default: 1); smaller "
        "remembers longer (λ = 1 − exp(−δ_L/τ))",
    )
    model.add_argument(
        "--encoder",
        default=None,
        choices=("liquid", "lstm", "gru"),
        help="liquid-ho: the order encoders (default: liquid)",
    )
    parser.add_argument(
        "--out",
        default=None,
        metavar="PATH",
        help="checkpoint to write (default: checkpoints/NAME-INPUTS-RATEhz.safetensors)",
    )
    parser.add_argument("--json", action="store_true", help="print the training summary as JSON")
    parser.set_defaults(func=run)


def job_from_args(args: argparse.Namespace, arch: str, **fixed: object):
    """A :class:`~spoofbench.learned.jobs.TrainJob` from the options the user gave."""
    from spoofbench.learned.jobs import TrainJob

    given = {
        "on": args.on,
        "env": args.env,
        "profile": args.profile,
        "episodes": args.episodes,
        "val_episodes": args.val_episodes,
        "attacked_per_seed": args.attacked_per_seed,
        "epochs": args.epochs,
        "patience": args.patience,
        "batch_size": args.batch_size,
        "lr": args.lr,
        "seed": args.seed,
        **fixed,
    }
    return TrainJob(arch, **{k: v for k, v in given.items() if v is not None})


def run(args: argparse.Namespace) -> int:
    from spoofbench.atomic import dumps_json
    from spoofbench.detectors.learned import checkpoint_name
    from spoofbench.errors import ConfigError
    from spoofbench.learned.jobs import command_line, load_data, train_model
    from spoofbench.runner import check_writable

    if args.name.startswith("snapshot-"):
        raise ConfigError(
            f"{args.name} has no checkpoint: a scikit-learn model persists only "
            "as a pickle, which spoofbench refuses to load; the results "
            "scripts train snapshot classifiers on the fly"
        )
    job = job_from_args(
        args,
        args.name,
        inputs=args.inputs,
        window=args.window,
        hidden=args.hidden,
        tau_min=args.tau_min,
        delta_l=args.delta_l,
        encoder=args.encoder,
        protocol=args.protocol,
        memory=args.memory,
    )
    if args.out is not None:
        check_writable(Path(args.out).parent)
    progress = not args.no_progress and not args.json
    say = (lambda _m: None) if args.json else (lambda m: print(m, file=sys.stderr))
    say(f"spoofbench train: {command_line(job, args.out)}")
    data = load_data(job, data_dir=args.data_dir, cache_dir=args.cache_dir, progress=progress)
    out = (
        Path(args.out)
        if args.out
        else Path("checkpoints") / checkpoint_name(job.arch, job.inputs, data.rate_hz, job.protocol)
    )
    check_writable(out.parent)
    trained = train_model(job, data, progress=progress, threads=args.threads)
    trained.save(out)
    summary = {
        "checkpoint": str(out),
        "command": command_line(job, out),
        "rate_hz": data.rate_hz,
        **trained.result.to_dict(),
        "windows": trained.data_info["windows"],
    }
    if args.json:
        print(dumps_json(summary))
        return 0
    r = trained.result
    if job.protocol == "deployment":
        best = r.best
        print(
            f"trained {job.arch} ({job.inputs} inputs, {trained.model.memory} memory) under the "
            "deployment "
            f"protocol at {data.rate_hz:g} Hz: {r.n_train_sequences} training drives "
            f"({r.n_train_rows} rows)"
        )
        print(
            f"best validation at epoch {r.best_epoch} of {r.epochs_run}"
            f"{' (stopped early)' if r.stopped_early else ''}: at {best['threshold']:.3g} "
            f"(1 FA/h on clean validation hours) detection {best['detection_rate']:.2f}, "
            f"median delay {best['median_delay_s']:.1f} s, censored mean delay "
            f"{best['censored_delay_s']:.1f} s; calibration scale "
            f"{r.calibration['scale']:.3g}, shift {r.calibration['shift']:.3g}; "
            f"{r.seconds:.1f} s ({r.seconds_per_epoch:.2f} s/epoch)"
        )
        print(f"checkpoint: {out}")
        return 0
    print(
        f"trained {job.arch} ({job.inputs} inputs, L={job.window}) on {job.on} "
        f"at {data.rate_hz:g} Hz: {summary['windows']['train']} training / "
        f"{summary['windows']['val']} validation windows, w+ = {r.pos_weight:.3f}"
    )
    print(
        f"best validation F1 {r.best_val_f1:.4f} at epoch {r.best_epoch} of {r.epochs_run}"
        f"{' (stopped early)' if r.stopped_early else ''}; {r.seconds:.1f} s "
        f"({r.seconds_per_epoch:.2f} s/epoch)"
    )
    print(f"checkpoint: {out}")
    return 0

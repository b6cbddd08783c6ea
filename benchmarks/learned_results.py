"""Learned detectors against every baseline: synthetic test seeds and AV-GPS D2 / D3.

Writes ``results/learned/results.json`` and ``README.md`` (issue 5, §7). Two sections:

1. **synthetic** — ``spoofbench run`` (:func:`spoofbench.runner.run`) on the 10 Hz
   ``highway`` scenario, one run per attack preset (ramp, drift, meander), on traffic
   seeds 0…N−1. The learned models never saw those seeds: ``spoofbench train`` draws
   training traffic from seed 100 000 on and validation from 200 000
   (:mod:`spoofbench.learned.training_data`). Every model appears under both training
   protocols (docs/learned.md): the deployment model (``lstm``; a calibrated logit) and
   the paper model (``lstm-paper``; P(attack)). The runs use the ``gamma`` threshold rule
   (docs/evaluation.md, 'Threshold rules'): statistics (cusum, the bound, the deployment
   models) are thresholded on the run's clean calibration episodes (same traffic, fresh
   sensor seeds from 1 000 000); probabilities alarm at γ = 0.5, and every paper model
   appears a second time as an ``@cal`` row whose probability is thresholded like a
   statistic, so both protocols are compared at the same false-alarm rate. Per detector:
   detection rate and median delay with 95 % intervals, false alarms per hour of the
   paired clean episodes, per-step F1 and ROC-AUC; and a side-by-side table per attack.
2. **av-gps** — :func:`spoofbench.datasets.protocol.evaluate_avgps` with protocol (b)
   (no D1) on D2 and D3: the learned models are the 1 Hz checkpoints trained on the
   synthetic ``rover`` scenario (a 1 Hz rover, like AV-GPS's), so no AV-GPS row trained
   them; D2/D3 normal stretches only tell the detectors the sensor rate (and fit and
   threshold the classical rows). The normal track scores the full-input models, the
   quality-blind track the models trained on quality-blind copies of the same synthetic
   episodes (the view that track gives them).

The liquid-HO and sequence baselines load the shipped checkpoints in
``spoofbench/checkpoints/`` (one per architecture, input set and rate); the GPS-IDS
snapshot classifiers (MLP, random forest) cannot be shipped (scikit-learn persists only
as pickles), so this script trains them on the fly, under each protocol, with the same
:class:`TrainJob` defaults as the shipped checkpoints. Every model's training protocol (data, seeds,
command, selection) goes into the outputs.

Every row is judged by the evaluation core (:mod:`spoofbench.evaluation`, through ``run``
and ``evaluate_avgps``): a row whose model cannot be built (a missing checkpoint, a
snapshot classifier that fails to train) or whose detector fails is reported with its
error, and every other row keeps its numbers.

Resumable: each piece (one attack, one AV-GPS track) is stored in ``results.json`` as
soon as it is done, atomically, with a fingerprint of its configuration, of spoofbench's
code (:func:`~spoofbench.provenance.code_fingerprint`) and of the checkpoint files it
used; a rerun skips every piece whose fingerprint still matches.
Deterministic: the runs, the protocol, the snapshot training and the checkpoints are
all seeded, so a rerun from scratch writes the same numbers.

    python benchmarks/learned_results.py --data-dir /work/shared/data --out results/learned
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import shlex
import sys
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from spoofbench import atomic
from spoofbench.commands.common import (
    add_cache_dir_option,
    add_data_dir_option,
    positive_float,
    positive_int,
)
from spoofbench.commands.eval import (
    generated_header,
    header_lines,
    metric_rows,
    onset_rows,
    render_markdown,
    result_sections,
)
from spoofbench.datasets.protocol import ProtocolConfig, evaluate_avgps
from spoofbench.detectors import DETECTORS, Detector, register_detector
from spoofbench.detectors.learned import (
    TrainedSnapshot,
    shipped_checkpoint,
    snapshot_detector,
    train_command,
)
from spoofbench.errors import ConfigError, DataError
from spoofbench.evaluation import Preflight
from spoofbench.learned.training_data import LOSS_OF_LOCK_SHARE
from spoofbench.provenance import code_fingerprint, package_versions

#: Bumped when the layout of a stored piece changes (old pieces are then recomputed).
PIECE_FORMAT = 3
SYNTHETIC_ENV = "highway"
AVGPS_ENV = "rover"
ATTACKS: tuple[str, ...] = ("ramp", "drift", "meander")
TRACKS: tuple[str, ...] = ("normal", "blind")
#: The training protocols, the shipped default first (docs/learned.md).
PROTOCOLS: tuple[str, ...] = ("deployment", "paper")
#: Classical rows kept for reference: the floor and the best classical statistic; the
#: synthetic table also has the bound (it needs the attack's model, which AV-GPS lacks).
REFERENCE: tuple[str, ...] = ("null", "cusum")
SYNTHETIC_REFERENCE: tuple[str, ...] = (*REFERENCE, "bound")
#: Architectures with shipped checkpoints (liquid-HO first: it is the model under test).
SEQUENCE_ARCHS: tuple[str, ...] = ("liquid-ho", "lstm", "gru", "tcn", "transformer", "cfc")
SNAPSHOT_ARCHS: tuple[str, ...] = ("snapshot-mlp", "snapshot-rf")
#: Row-name suffix of a paper model thresholded like a statistic (see ``calibrated``).
CALIBRATED_SUFFIX = "@cal"
#: Row-name suffix of the paper protocol's models (the registered ``NAME-paper``).
PAPER_SUFFIX = "-paper"
SYNTHETIC_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("median offset (m)", "median_offset_m", "{:.2f}"),
    ("FA/h", "false_alarms_per_h", "{:.1f}"),
    ("F1", "f1", "{:.3f}"),
    ("ROC-AUC", "roc_auc", "{:.3f}"),
)


# -- the rows ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Row:
    """One table row: a detector, the input set it reads, the protocol that trained it."""

    name: str
    arch: str
    inputs: str | None = None  # None: a classical detector
    protocol: str | None = None  # None: a classical detector
    #: A paper model's probability thresholded like a statistic (on clean calibration
    #: data, to the target FA/h) instead of at γ = 0.5.
    calibrated: bool = False

    @property
    def base(self) -> str:
        """The row name of the same model without the ``@cal`` threshold."""
        return self.name.removesuffix(CALIBRATED_SUFFIX)

    @property
    def learned(self) -> bool:
        return self.inputs is not None

    @property
    def snapshot(self) -> bool:
        return self.arch in SNAPSHOT_ARCHS

    @property
    def registered(self) -> str:
        """The registered detector that scores a sequence model's row (``inputs`` is its
        parameter, except for the registered ``liquid-ho-blind`` variants)."""
        if self.base in DETECTORS:
            return self.base
        return self.arch + (PAPER_SUFFIX if self.protocol == "paper" else "")


def learned_row(arch: str, inputs: str, protocol: str, calibrated: bool = False) -> Row:
    """``lstm`` (deployment), ``lstm-paper``, ``lstm-paper@cal``; ``-blind`` before the
    protocol suffix for the quality-blind models (``liquid-ho-blind-paper``)."""
    name = arch if inputs == "full" else f"{arch}-{inputs}"
    name += PAPER_SUFFIX if protocol == "paper" else ""
    return Row(name + (CALIBRATED_SUFFIX if calibrated else ""), arch, inputs, protocol, calibrated)


def section_rows(
    inputs: Sequence[str], reference: Sequence[str] = REFERENCE, keep=lambda arch, i: True
) -> list[Row]:
    """The reference rows; every deployment model (a calibrated logit, thresholded at the
    target FA/h); every paper model at γ = 0.5; the paper models thresholded at the
    target FA/h (``@cal``), so both protocols meet at a matched false-alarm rate."""
    archs = [(a, i) for a in (*SEQUENCE_ARCHS, *SNAPSHOT_ARCHS) for i in inputs if keep(a, i)]
    return [
        *(Row(n, n) for n in reference),
        *(learned_row(a, i, "deployment") for a, i in archs),
        *(learned_row(a, i, "paper", cal) for cal in (False, True) for a, i in archs),
    ]


#: The synthetic table: full-input models and liquid-HO's quality-blind variant.
SYNTHETIC_ROWS: list[Row] = section_rows(
    ("full", "blind"), SYNTHETIC_REFERENCE, lambda a, i: i == "full" or a == "liquid-ho"
)
AVGPS_ROWS: dict[str, list[Row]] = {
    "normal": section_rows(("full",)),
    "blind": section_rows(("blind",)),
}


def checkpoint_path(row: Row, rate_hz: float) -> Path:
    path = shipped_checkpoint(row.arch, row.inputs or "", rate_hz, row.protocol or "paper")
    if not path.is_file():
        command = train_command(row.arch, row.inputs or "", rate_hz, path, row.protocol or "paper")
        raise DataError(f"row {row.name!r}: no checkpoint {path}; train it with `{command}`")
    return path


def file_sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# -- snapshot classifiers, trained on the fly ----------------------------------------------
class Snapshots:
    """Trains each (kind, scenario, input set, protocol) once per process, sharing the
    data between the kinds."""

    def __init__(self, cache_dir: str | None, progress: bool) -> None:
        self.cache_dir = cache_dir
        self.progress = progress
        self._data: dict[tuple[str, str, str], Any] = {}
        self._models: dict[tuple[str, str, str, str], TrainedSnapshot] = {}

    @staticmethod
    def job(arch: str, env: str, inputs: str, protocol: str):
        from spoofbench.learned.jobs import TrainJob

        return TrainJob(arch, env=env, inputs=inputs, protocol=protocol)

    def get(self, arch: str, env: str, inputs: str, protocol: str) -> TrainedSnapshot:
        from spoofbench.learned.deployment import DeploymentResult
        from spoofbench.learned.jobs import load_data, train_model

        key = (arch, env, inputs, protocol)
        if key not in self._models:
            job = self.job(arch, env, inputs, protocol)
            if key[1:] not in self._data:
                self._data[key[1:]] = load_data(
                    job, cache_dir=self.cache_dir, progress=self.progress
                )
            trained = train_model(job, self._data[key[1:]], progress=self.progress)
            result = trained.result
            calibration = None
            if isinstance(result, DeploymentResult):
                calibration = (result.calibration["scale"], result.calibration["shift"])
                train = {"best": result.best, "n_train": result.n_train_rows}
            else:
                train = {"best_val_f1": result.best_val_f1, "n_train": result.n_train}
            self._models[key] = TrainedSnapshot(
                trained.model,
                trained.normalizer,
                trained.scaler,
                trained.rate_hz,
                provenance={
                    "job": asdict(job),
                    "data": trained.data_info,
                    "train": {**train, "seconds": result.seconds},
                },
                calibration=calibration,
            )
        return self._models[key]


# -- what trained each row -----------------------------------------------------------------
def row_fingerprint(row: Row, env: str, rate_hz: float) -> dict[str, Any]:
    """What determines a row's scores: its checkpoint file, its training job, or its name."""
    if row.snapshot:
        return {
            "row": row.name,
            "job": asdict(Snapshots.job(row.arch, env, row.inputs, row.protocol)),
        }
    if row.learned:
        path = shipped_checkpoint(row.arch, row.inputs or "", rate_hz, row.protocol)
        if not path.is_file():  # reported in the row (see `buildable`)
            return {"row": row.name, "missing": path.name}
        return {"row": row.name, "sha256": file_sha256(path)}
    return {"row": row.name}


def model_protocol(row: Row, env: str, rate_hz: float, snapshots: Snapshots) -> dict[str, Any]:
    """How a row's model was trained, for the models table (its error if it has no model)."""
    try:
        return _model_protocol(row, env, rate_hz, snapshots)
    except Exception as exc:  # one missing model must not sink the table
        label = f"{row.base} @ {rate_hz:g} Hz" if row.learned else row.name
        return {"row": label, "kind": "error", "error": str(exc)}


#: How each protocol selects and thresholds (the models table's last column).
HOW = {
    "paper": "weighted BCE on windows of L rows; the epoch with the best validation F1 "
    "at γ = 0.5 kept; reports P(attack)",
    "deployment": "hours of clean driving per attacked one, detectability-weighted "
    "targets and a clean-peak penalty; the epoch with the shortest validation delay at "
    "1 FA/h kept; reports a Platt-calibrated logit",
}


def selection(protocol: str, train: dict[str, Any]) -> str:
    """The validation figure the protocol selected on."""
    if protocol == "paper":
        return f"F1 {train['best_val_f1']:.4f} at γ = 0.5"
    best = train["best"]
    return (
        f"delay {best['censored_delay_s']:.1f} s (censored), detected "
        f"{best['detection_rate']:.2f} at 1 FA/h"
    )


def _model_protocol(row: Row, env: str, rate_hz: float, snapshots: Snapshots) -> dict[str, Any]:
    label = f"{row.base} @ {rate_hz:g} Hz" if row.learned else row.name
    if not row.learned:
        return {
            "row": label,
            "kind": "classical",
            "protocol": "no training; fit (Σ) and threshold on clean calibration data",
        }
    if row.snapshot:
        info = snapshots.get(row.arch, env, row.inputs, row.protocol).provenance
        return {
            "row": label,
            "kind": "snapshot",
            "arch": row.arch,
            "inputs": row.inputs,
            "rate_hz": rate_hz,
            "training_protocol": row.protocol,
            "job": info["job"],
            "data": info["data"],
            "selection": selection(row.protocol, info["train"]),
            "protocol": f"trained on the fly by this script: TrainJob({row.arch!r}, "
            f"env={env!r}, inputs={row.inputs!r}, protocol={row.protocol!r}) defaults; "
            "not persisted",
        }
    from spoofbench.learned.checkpoint import read_config

    path = checkpoint_path(row, rate_hz)
    config = read_config(path)
    prov, train = config["provenance"], config["train"]
    return {
        "row": label,
        "kind": "checkpoint",
        "arch": row.arch,
        "inputs": row.inputs,
        "rate_hz": config["rate_hz"],
        "training_protocol": row.protocol,
        "checkpoint": path.name,
        "sha256": file_sha256(path),
        "command": prov["train_command"],
        "job": prov["job"],
        "data": prov["data"],
        "selection": selection(row.protocol, train),
        "best_epoch": train["best_epoch"],
        "epochs_run": train["epochs_run"],
        "train_seconds": train["seconds"],
        "hparams": config["hparams"],
        "window": config["window"],
        "protocol": f"spoofbench train, {row.protocol} protocol: {HOW[row.protocol]}",
    }


# -- pieces --------------------------------------------------------------------------------
def fingerprint(config: dict[str, Any], rows: Sequence[Row], env: str, rate_hz: float) -> str:
    blob = atomic.dumps_json(
        {
            "format": PIECE_FORMAT,
            "config": config,
            "code": code_fingerprint(),
            "rows": [row_fingerprint(r, env, rate_hz) for r in rows],
        }
    )
    return hashlib.sha256(blob.encode()).hexdigest()


def detector_class(row: Row, env: str, snapshots: Snapshots) -> type[Detector]:
    """The class that scores ``row``: registered, a snapshot trained on ``env``, and for a
    calibrated row a subclass whose probability the harness thresholds like a statistic
    (on clean calibration data to the target false-alarm rate, never on test labels)."""
    if row.snapshot:
        cls = snapshot_detector(row.base, snapshots.get(row.arch, env, row.inputs, row.protocol))
    else:
        cls = DETECTORS.get(row.registered)
    if not row.calibrated:
        return cls
    return type(
        f"Calibrated_{cls.__name__}",
        (cls,),
        {
            "__module__": __name__,
            "name": row.name,
            "score_kind": "statistic",
            "description": f"{cls.description}; thresholded at the target FA/h instead of 0.5",
        },
    )


class Unbuilt(Detector):
    """Stands in for a row whose model could not be built; the pre-flight hook refuses it,
    so the core reports the row with that error and judges every other row as usual."""

    score_kind = "probability"
    description = "a row whose model could not be built"

    def update(self, frame: Any) -> float:
        return 0.0


def buildable(
    rows: Sequence[Row], env: str, rate_hz: float, snapshots: Snapshots
) -> tuple[dict[str, type[Detector]], Preflight]:
    """Each row's detector class, and the pre-flight hook that refuses the rows whose
    model could not be built (a missing checkpoint, a snapshot that failed to train)."""
    classes: dict[str, type[Detector]] = {}
    broken: dict[str, str] = {}
    for row in rows:
        try:
            if row.learned and not row.snapshot:
                checkpoint_path(row, rate_hz)
            classes[row.name] = detector_class(row, env, snapshots)
        except Exception as exc:
            broken[row.name] = f"its model could not be built: {exc}"
            classes[row.name] = type(f"Unbuilt_{row.name}", (Unbuilt,), {"name": row.name})
    return classes, lambda det: broken.get(det.info_key)


def synthetic_piece(attack: str, args: argparse.Namespace, snapshots: Snapshots) -> dict[str, Any]:
    """One ``spoofbench run`` of every synthetic row on one attack preset."""
    from spoofbench.runner import RunConfig, run

    classes, preflight = buildable(SYNTHETIC_ROWS, SYNTHETIC_ENV, 10.0, snapshots)
    for row in SYNTHETIC_ROWS:
        if row.snapshot or row.calibrated or issubclass(classes[row.name], Unbuilt):
            register_detector(row.name, classes[row.name], overwrite=True)
    with tempfile.TemporaryDirectory(prefix="spoofbench-learned-") as tmp:
        folder = Path(args.runs_dir or tmp) / f"{SYNTHETIC_ENV}-{attack}"
        config = RunConfig(
            env=SYNTHETIC_ENV,
            attack=attack,
            episodes=args.episodes,
            detectors=tuple(r.name for r in SYNTHETIC_ROWS),
            target_far_per_hour=args.target_far,
            calibration_hours=args.calibration_hours,
            out=str(folder),
            cache_dir=args.cache_dir,
            threshold_rule="gamma",  # learned rows at γ; their @cal twins calibrated
        )
        result = run(config, progress=args.progress, preflight=preflight)
        attack_meta = json.loads((folder / "config.json").read_text())["attack"]
    by_name = {d.name: d for d in result.detectors}
    detectors = []
    for row in SYNTHETIC_ROWS:
        det = by_name[row.name]
        detectors.append(
            {
                **det.row(),
                "detector": row.name,
                "score_kind": det.score_kind,
                "threshold": det.threshold,
                "step": det.step,
                "events": det.events,
                "error": det.error,
            }
        )
    return {
        "attack": attack_meta,
        "episodes": args.episodes,
        "test_traffic_seeds": [0, args.episodes - 1],
        "calibration_hours": result.calibration_hours,
        "detectors": detectors,
    }


def avgps_detector(row: Row, cls: type[Detector]) -> Detector:
    """A protocol row: a configured detector keyed by the row name."""
    learned = row.learned and not row.snapshot and not issubclass(cls, Unbuilt)
    return cls(key=row.name, **({"inputs": row.inputs} if learned else {}))


def avgps_piece(track: str, args: argparse.Namespace, snapshots: Snapshots) -> dict[str, Any]:
    """Protocol (b) on D2 and D3, one track, every row of that track."""
    classes, preflight = buildable(AVGPS_ROWS[track], AVGPS_ENV, 1.0, snapshots)
    specs = [avgps_detector(r, classes[r.name]) for r in AVGPS_ROWS[track]]
    evaluation = evaluate_avgps(
        None,
        specs,
        config=ProtocolConfig(protocol="b"),
        tracks=(track,),
        data_dir=args.data_dir,
        preflight=preflight,
    )
    return evaluation.to_dict()


@dataclass(frozen=True)
class Piece:
    """A unit of work stored on its own in ``results.json``."""

    section: str
    key: str
    rows: tuple[Row, ...]
    env: str
    rate_hz: float
    config: dict[str, Any]
    compute: Callable[[argparse.Namespace, Snapshots], dict[str, Any]]


def pieces(args: argparse.Namespace) -> list[Piece]:
    out = []
    if "synthetic" in args.sections:
        for attack in args.attacks:
            config = {
                "attack": attack,
                "episodes": args.episodes,
                "env": SYNTHETIC_ENV,
                "target_far": args.target_far,
                "calibration_hours": args.calibration_hours,
            }
            out.append(
                Piece(
                    "synthetic",
                    attack,
                    tuple(SYNTHETIC_ROWS),
                    SYNTHETIC_ENV,
                    10.0,
                    config,
                    lambda a, s, attack=attack: synthetic_piece(attack, a, s),
                )
            )
    if "av-gps" in args.sections:
        for track in TRACKS:
            out.append(
                Piece(
                    "av-gps",
                    track,
                    tuple(AVGPS_ROWS[track]),
                    AVGPS_ENV,
                    1.0,
                    {"track": track, "protocol": "b"},
                    lambda a, s, track=track: avgps_piece(track, a, s),
                )
            )
    return out


def load_previous(path: Path) -> dict[str, Any]:
    if not path.is_file():
        return {}
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise DataError(f"{path}: not valid JSON ({exc}); delete it or pass --force") from None


# -- tables --------------------------------------------------------------------------------
def _num(value: Any, fmt: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    return fmt.format(value)


def trained_on(model: dict[str, Any]) -> str:
    """Where a model's training data came from, in either protocol's record."""
    data = model["data"]
    blind = "; quality-blind copies" if data.get("blind") else ""
    if data.get("protocol") == "deployment":
        eps = data["episodes"]
        lo, hi = data["traffic_seeds"]["train"]
        return (
            f"`{data['scenario']}` ({data['profile']}): {eps['train']} train drives "
            f"(traffic {lo}–{hi}); val {eps['val_clean']} clean + {eps['val_attacked']} "
            f"attacked{blind}"
        )
    train, val = data["train"], data["val"]
    return (
        f"`{train['scenario']}` ({train['profile']}): {train['episodes']} train episodes, "
        f"traffic {'–'.join(map(str, train['traffic_seeds']))}; {val['episodes']} val, "
        f"traffic {'–'.join(map(str, val['traffic_seeds']))}{blind}"
    )


def models_table(models: list[dict[str, Any]]) -> list[str]:
    headings = [
        "row",
        "protocol",
        "model",
        "inputs",
        "rate",
        "trained on (synthetic)",
        "selected on validation",
        "best epoch (run)",
        "how",
    ]
    rows = []
    for m in models:
        if m["kind"] in ("classical", "error"):
            how = m["protocol"] if m["kind"] == "classical" else "error: " + m["error"]
            rows.append([m["row"], "—", m["kind"], "—", "—", "—", "—", "—", how])
            continue
        epoch = f"{m['best_epoch']} ({m['epochs_run']})" if "best_epoch" in m else "1"
        how = f"`{m['command']}`" if m["kind"] == "checkpoint" else m["protocol"]
        rows.append(
            [
                m["row"],
                m["training_protocol"],
                m["arch"],
                m["inputs"],
                f"{m['rate_hz']:g} Hz",
                trained_on(m),
                m["selection"],
                epoch,
                how,
            ]
        )
    return render_markdown(headings, rows)


def with_interval(d: dict[str, Any], key: str, fmt: str) -> str:
    """``0.95 [0.76, 0.99]``: the value and its 95 % interval (Wilson for rates, the
    bootstrap for medians; docs/scoring.md)."""
    value = _num(d.get(key), fmt)
    low, high = d.get(f"{key}_low"), d.get(f"{key}_high")
    if value == "–" or _num(low, fmt) == "–":
        return value
    return f"{value} [{_num(low, fmt)}, {_num(high, fmt)}]"


def protocol_of(name: str) -> str:
    row = next((r for r in SYNTHETIC_ROWS if r.name == name), None)
    if row is None or row.protocol is None:
        return "—"
    return f"{row.protocol} @γ" if row.protocol == "paper" and not row.calibrated else row.protocol


def synthetic_table(piece: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    headings = [
        "detector",
        "protocol",
        "kind",
        "threshold",
        "detection rate [95 % CI]",
        "median delay (s) [95 % CI]",
        *(h for h, _, _ in SYNTHETIC_COLUMNS),
    ]
    rows = [
        [
            d["detector"],
            protocol_of(d["detector"]),
            d["score_kind"],
            _num(d["threshold"], "{:.4g}"),
            with_interval(d, "detection_rate", "{:.2f}"),
            with_interval(d, "median_delay_s", "{:.1f}"),
            *(_num(d[key], fmt) for _, key, fmt in SYNTHETIC_COLUMNS),
        ]
        for d in piece["detectors"]
    ]
    return headings, rows


def side_by_side(piece: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """Each model under both protocols at the same false-alarm target: the deployment
    row against the paper model thresholded on the same clean calibration hours."""
    by_name = {d["detector"]: d for d in piece["detectors"]}
    headings = [
        "model",
        "deployment: detected [CI]",
        "delay (s) [CI]",
        "FA/h",
        "paper @cal: detected [CI]",
        "delay (s) [CI]",
        "FA/h",
        "paper @γ FA/h",
    ]
    rows = []
    for row in SYNTHETIC_ROWS:
        if row.protocol != "deployment":
            continue
        paper = learned_row(row.arch, row.inputs or "full", "paper")
        dep, cal = by_name.get(row.name, {}), by_name.get(paper.name + CALIBRATED_SUFFIX, {})
        gamma = by_name.get(paper.name, {})
        rows.append(
            [
                row.name,
                with_interval(dep, "detection_rate", "{:.2f}"),
                with_interval(dep, "median_delay_s", "{:.1f}"),
                _num(dep.get("false_alarms_per_h"), "{:.1f}"),
                with_interval(cal, "detection_rate", "{:.2f}"),
                with_interval(cal, "median_delay_s", "{:.1f}"),
                _num(cal.get("false_alarms_per_h"), "{:.1f}"),
                _num(gamma.get("false_alarms_per_h"), "{:.0f}"),
            ]
        )
    return headings, rows


def error_notes(piece: dict[str, Any]) -> list[str]:
    """One line per row that failed (its numbers are '–'), then a blank line."""
    notes = [f"- `{d['detector']}`: {d['error']}" for d in piece["detectors"] if d.get("error")]
    return [*notes, ""] if notes else []


def attack_caption(piece: dict[str, Any]) -> str:
    attack = piece["attack"]
    lo, hi = piece["test_traffic_seeds"]
    keys = [
        f"rate {attack['rate']:g} {attack['rate_unit']}",
        f"onset {attack['onset_s']:g} s",
        str(attack["direction"]),
    ]
    if attack.get("period_s") is not None:
        keys.append(f"period {attack['period_s']:g} s")
    if attack.get("quality", "nominal") != "nominal":
        keys.append(str(attack["quality"]))
    return (
        f"`{attack['family']}` ({', '.join(keys)}); {piece['episodes']} attacked + "
        f"{piece['episodes']} paired clean test episodes, traffic seeds {lo}–{hi}; "
        f"{piece['calibration_hours']:.1f} h of clean calibration driving"
    )


def avgps_tables(report: dict[str, Any]) -> list[str]:
    return result_sections(report, "###")


def format_markdown(report: dict[str, Any]) -> str:
    lines = [
        *generated_header(
            "Learned detectors against every baseline",
            "benchmarks/learned_results.py",
            report["command"],
        ),
        "- **Two training protocols, side by side** (docs/learned.md). *Deployment* "
        "(the shipped default, the plain names `liquid-ho`, `lstm`, …): hours of clean "
        "driving for every attacked one, memory over the whole drive, targets weighted by "
        "how detectable the attack is, a penalty on the largest clean logit, the epoch "
        "with the shortest validation delay at 1 FA/h kept, and a Platt-calibrated logit "
        "as the score, thresholded like a statistic. *Paper* (`NAME-paper`): the "
        "paper's weighted BCE on windows of L = 10 rows ("
        f"{LOSS_OF_LOCK_SHARE:.1%} of the attacked episodes with loss of lock), the "
        "epoch with the best validation F1 at γ = 0.5 kept, P(attack) as the score.",
        "- **Sequence models** (liquid-HO, LSTM, GRU, TCN, Transformer, CfC) score with "
        "the checkpoints shipped in `spoofbench/checkpoints/`, each trained by the "
        "`spoofbench train` command recorded in it (table below). 10 Hz checkpoints come "
        "from the `highway` scenario, 1 Hz ones from `rover`.",
        "- **Snapshot classifiers** (GPS-IDS-style MLP and random forest of the current "
        "frame) cannot be shipped (scikit-learn persists only as pickles, which spoofbench "
        "refuses to load); this script trains them on the fly under each protocol with "
        "the `TrainJob` defaults, data and seeds of the checkpoints (deployment: the "
        "same rows and weights, one fit, no per-drive peak penalty).",
        "- **Classical rows** (`null`, `cusum`, and on synthetic data the `bound`, told "
        "the attack) are not trained: fitted and thresholded on clean calibration data, "
        "never on test labels.",
        "- **Thresholds, at a matched false-alarm rate**: every statistic — the classical "
        "rows, the deployment models' calibrated logits and the paper models' `"
        f"{CALIBRATED_SUFFIX}` rows (their probability thresholded like a statistic) — is "
        "thresholded on the same clean calibration hours to the same target (1 false "
        "alarm per hour unless the command says otherwise). A plain `-paper` row is the "
        "paper's rule, P(attack) ≥ γ = 0.5, which fires far more often than once an "
        "hour on clean driving; it is shown for the reproduction, not for comparison.",
        "- **Intervals**: 95 %; Wilson's for detection rates, a seeded percentile "
        "bootstrap over episodes for median delays (docs/scoring.md).",
        "- Nothing here trained on a test row: synthetic test traffic seeds are 0…N−1, "
        "training and validation traffic seeds start at 100 000 and 200 000; the AV-GPS "
        "models never saw AV-GPS data (protocol (b) without D1: trained on synthetic 1 Hz "
        "rover episodes, tested on D2 and D3).",
        "",
        "## Models: which protocol trained each row",
        "",
        *models_table(report["models"]),
        "",
    ]
    synthetic = report["synthetic"]
    if synthetic:
        lines += [
            f"## Synthetic `{SYNTHETIC_ENV}` (10 Hz) test seeds",
            "",
            "`spoofbench run` per attack preset: detection rate over attack events, median "
            "delay from onset to the first alarm (detected events), median offset at "
            "detection, false alarms per hour on the paired clean episodes, per-step F1 and "
            "ROC-AUC on the attacked episodes. Statistic thresholds are calibrated on clean "
            "episodes of the same traffic with fresh sensor seeds (from 1 000 000).",
            "",
        ]
        for attack in [a for a in ATTACKS if a in synthetic]:
            piece = synthetic[attack]
            headings, rows = synthetic_table(piece)
            pair_headings, pairs = side_by_side(piece)
            lines += [
                f"### {attack}",
                "",
                attack_caption(piece),
                "",
                "Both protocols at the same false-alarm target:",
                "",
                *render_markdown(pair_headings, pairs),
                "",
                "Every row:",
                "",
                *render_markdown(headings, rows),
                "",
                *error_notes(piece),
            ]
    avgps = report["av_gps"]
    if avgps:
        lines += [
            "## AV-GPS D2 and D3, protocol (b), 1 Hz models trained on synthetic `rover`",
            "",
            "The paper's format (`spoofbench eval av-gps`): windows of L = 10 rows scored at "
            "their endpoint, F1, FAR = FP/(FP+TN), FNR = FN/(FN+TP), accuracy, precision, "
            "ROC-AUC and PR-AUC of the raw score; D3's onset table. The normal track scores "
            "the full-input models; the quality-blind track (HDOP, satellites, fix flag, "
            "clock and EKF flag hidden) scores the models trained on quality-blind copies "
            "of the synthetic episodes — a full-input model there would be fed constant "
            "quality columns it never saw in training, so it is not a row. `ekf-recorded` is "
            "the autopilot's recorded flag (D3 only).",
            "",
            "Reading the normal track: AV-GPS attack rows are mostly loss of fix — the "
            "receiver's fix flag drops (`gnss_valid` = 0) with HDOP 100 and no satellites, "
            "while the rover all but stands still. The synthetic training mixture's "
            "loss-of-lock attacks (12.5%) look the same (no fix, HDOP 100, 0 satellites, "
            "the position still reported and offset), while its clean outages report no "
            "fix with NaN positions and a few satellites; so the normal track mostly tests "
            "whether a model learned those quality cues, and the `quality` rule of "
            "`results/av-gps` is the bar. The quality-blind track, where the fix flag is 1 "
            "wherever a position is reported, tests the motion evidence.",
            "",
        ]
        for track in [t for t in TRACKS if t in avgps]:
            lines += avgps_tables(avgps[track])
    packages = ", ".join(f"{k} {v}" for k, v in report["packages"].items() if v)
    lines += [f"Package versions: {packages}.", ""]
    return "\n".join(lines)


def print_summary(report: dict[str, Any]) -> None:
    from spoofbench.commands.eval import render_text

    for attack, piece in report["synthetic"].items():
        headings, rows = synthetic_table(piece)
        print(f"\nsynthetic {SYNTHETIC_ENV} · {attack}: {attack_caption(piece)}")
        print("\n".join(render_text(headings, rows)))
    for piece in report["av_gps"].values():
        for result in piece["results"]:
            headings, rows, notes = metric_rows(result)
            print("\n" + "\n".join(header_lines(result, piece)[:1]))
            print("\n".join(render_text(headings, rows)))
            if result["onsets"]:
                print(
                    "\n".join(
                        render_text(
                            ["detector", "onset", "detected", "steps", "s", "score"],
                            onset_rows(result),
                        )
                    )
                )


# -- main ----------------------------------------------------------------------------------
def regenerate_command(args: argparse.Namespace) -> str:
    parts = ["python", "benchmarks/learned_results.py", "--out", str(args.out)]
    if args.episodes != 20:
        parts += ["--episodes", str(args.episodes)]
    for attack in args.attacks if tuple(args.attacks) != ATTACKS else ():
        parts += ["--attack", attack]
    if args.target_far != 1.0:
        parts += ["--target-far", f"{args.target_far:g}"]
    if args.calibration_hours != 4.0:
        parts += ["--calibration-hours", f"{args.calibration_hours:g}"]
    return shlex.join(parts)


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description="Score liquid-HO and every learned baseline on synthetic test seeds "
        "(ramp, drift, meander) and on AV-GPS D2/D3 (normal and quality-blind "
        "tracks); write OUT/results.json and OUT/README.md. Resumable."
    )
    parser.add_argument(
        "--out",
        default="results/learned",
        type=Path,
        metavar="DIR",
        help="folder of results.json and README.md (default: results/learned)",
    )
    parser.add_argument(
        "--section",
        action="append",
        choices=("synthetic", "av-gps"),
        dest="sections",
        help="only this section (repeatable; default: both)",
    )
    parser.add_argument(
        "--attack",
        action="append",
        choices=ATTACKS,
        dest="attacks",
        help="synthetic attack preset (repeatable; default: all three)",
    )
    parser.add_argument(
        "--episodes",
        type=positive_int,
        default=20,
        help="synthetic test episodes per attack (traffic seeds 0…N−1; default: 20)",
    )
    parser.add_argument(
        "--target-far",
        type=positive_float,
        default=1.0,
        metavar="PER_HOUR",
        help="false alarms per hour statistic thresholds are calibrated to (synthetic; default: 1)",
    )
    parser.add_argument(
        "--calibration-hours",
        type=positive_float,
        default=4.0,
        help="hours of clean synthetic calibration driving (default: 4)",
    )
    add_data_dir_option(parser)
    add_cache_dir_option(parser)
    parser.add_argument(
        "--runs-dir",
        default=None,
        metavar="DIR",
        help="keep the synthetic run folders here (default: a temporary folder, deleted)",
    )
    parser.add_argument(
        "--force",
        action="store_true",
        help="recompute every piece, even those already in results.json",
    )
    parser.add_argument(
        "--no-progress", dest="progress", action="store_false", help="hide progress bars"
    )
    args = parser.parse_args(argv)
    args.sections = args.sections or ["synthetic", "av-gps"]
    args.attacks = args.attacks or list(ATTACKS)
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    results_path = args.out / "results.json"
    previous = {} if args.force else load_previous(results_path)
    stored: dict[str, dict[str, Any]] = previous.get("pieces", {})
    snapshots = Snapshots(args.cache_dir, args.progress)
    report: dict[str, Any] = {
        "benchmark": "learned",
        "command": regenerate_command(args),
        "packages": package_versions(),
        "pieces": stored,
    }
    todo = pieces(args)
    say = tqdm.write if args.progress else print
    for piece in tqdm(todo, desc="pieces", unit="piece", disable=not args.progress):
        name = f"{piece.section}/{piece.key}"
        digest = fingerprint(piece.config, piece.rows, piece.env, piece.rate_hz)
        if stored.get(name, {}).get("fingerprint") == digest:
            say(f"{name}: up to date, skipped")
            continue
        say(f"{name}: computing")
        result = piece.compute(args, snapshots)
        models = [model_protocol(r, piece.env, piece.rate_hz, snapshots) for r in piece.rows]
        stored[name] = {
            "fingerprint": digest,
            "config": piece.config,
            "models": models,
            "result": result,
        }
        atomic.write_json(results_path, report)
    atomic.write_json(results_path, report)
    merged = {m["row"]: m for p in todo for m in stored[f"{p.section}/{p.key}"]["models"]}
    view = {
        **report,
        "models": list(merged.values()),
        "synthetic": {
            p.key: stored[f"synthetic/{p.key}"]["result"] for p in todo if p.section == "synthetic"
        },
        "av_gps": {
            p.key: stored[f"av-gps/{p.key}"]["result"] for p in todo if p.section == "av-gps"
        },
    }
    atomic.write_text(args.out / "README.md", format_markdown(view))
    print_summary(view)
    print(f"\nwrote {results_path} and {args.out / 'README.md'}")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except (ConfigError, DataError) as exc:
        print(f"learned_results: error: {exc}", file=sys.stderr)
        sys.exit(2)

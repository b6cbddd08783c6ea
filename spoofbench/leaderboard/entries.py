"""Leaderboard entries: one JSON file per detector, built from a sweep and its checks.

An entry (``results/leaderboard/entries/<detector>.json``, schema in docs/leaderboard.md,
'Entries') says who the detector is (name, version, a hash of its class and
parameters), which track it was measured on, its synthetic results per attack family
(the minimum detectable rate, and the median delay and detection rate at every rate of
the sweep), its AV-GPS metrics, its false alarms per hour, its per-step latency, whether
it passed ``spoofbench check`` and whether it beat the bound anywhere in the sweep. The
synthetic numbers are read from the sweep folder (``curves.csv``, ``mdr.csv``), never
recomputed here, so the board shows exactly what the sweep measured.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import math
import re
import statistics
import subprocess
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from spoofbench import __version__, atomic
from spoofbench.curves import read_curve
from spoofbench.detectors import DETECTORS, Detector, register_detector
from spoofbench.errors import ConfigError, DataError, one_line
from spoofbench.evaluation import DetectorResult
from spoofbench.evaluation.compare import beats_bound

__all__ = [
    "AV_GPS_TRACKS",
    "COORDINATES",
    "ENTRY_FORMAT",
    "MDR_COLUMNS",
    "SWEEP_FORMAT",
    "Sweep",
    "build_entry",
    "check_summary",
    "detector_identity",
    "entry_path",
    "load_entries",
    "load_entry",
    "rate_key",
    "read_sweep",
    "resolve_detector",
    "step_latency_us",
    "validate_entry",
    "write_entry",
]

#: The entry schema's version; an entry of another format is refused.
ENTRY_FORMAT = 1
#: The sweep folder format this module reads (``sweep.json``'s ``format``).
SWEEP_FORMAT = 1
#: The cell coordinates ``curves.csv`` puts before the curve-row columns.
COORDINATES = ("scenario", "profile", "family", "velocity", "seed")
#: The columns of ``mdr.csv``.
MDR_COLUMNS = ("scenario", "profile", "family", "velocity", "detector", "mdr", "horizon_s", "p")
#: The AV-GPS track an entry reports → the track's name in ``results/av-gps/results.json``.
AV_GPS_TRACKS = {"normal": "normal", "quality-blind": "blind"}
VELOCITY_TRACKS = ("consistent", "truthful")
TRAINING_PROTOCOLS = (None, "paper", "deployment")
#: Per-rate keys an entry written before they existed may lack (read as missing).
LATER_KEYS = ("before_harm_at", "harm_margin_s_at")
#: The AV-GPS metrics an entry keeps per dataset (the rest stay in results.json).
AV_GPS_METRICS = ("f1", "far", "fnr", "accuracy", "precision", "recall", "roc_auc", "pr_auc")
#: The hand-made episode the per-step latency is measured on (as benchmarks/
#: bench_detectors.py's streaming rows: every frame of it through ``env.step``).
LATENCY_EPISODE = {"seed": 1, "duration_s": 60.0, "attack": "ramp", "rate": 0.5}


# -- the sweep folder ------------------------------------------------------------------------
@dataclass(frozen=True)
class Sweep:
    """A finished sweep folder (``results/sweeps/<suite>/``): its ``sweep.json``, its
    curve rows with their cell coordinates and its minimum detectable rates."""

    folder: Path
    meta: dict[str, Any]
    curves: pd.DataFrame
    mdr: pd.DataFrame

    @property
    def suite(self) -> str:
        """The suite's name (its ``name``, else the folder's)."""
        suite = self.meta.get("suite")
        name = suite.get("name") if isinstance(suite, dict) else None
        return str(name) if name else self.folder.name

    @property
    def figures_dir(self) -> Path:
        """Where the sweep drew its figures: ``<folder>/figures`` for a folder of the
        user's, else ``results/figures/<suite>/`` beside ``results/sweeps/``."""
        own = self.folder / "figures"
        return own if own.is_dir() else self.folder.parent.parent / "figures" / self.suite

    @cached_property
    def settings_pairs(self) -> list[str]:
        """The ``scenario-profile`` pairs of the cells (the figures' folders when there
        are several)."""
        pairs = zip(self.curves["scenario"], self.curves["profile"], strict=True)
        return [f"{s}-{p}" for s, p in dict.fromkeys(pairs)]

    @cached_property
    def units(self) -> dict[str, str]:
        """Each family's rate unit, from the suite's ``[[attacks]]`` (a family is the
        attack's ``name``, by default its preset or family)."""
        from spoofbench.attacks import attack_class

        suite = self.meta.get("suite")
        attacks = suite.get("attacks") if isinstance(suite, dict) else None
        out: dict[str, str] = {}
        for spec in attacks if isinstance(attacks, list) else []:
            if not isinstance(spec, dict) or not isinstance(spec.get("attack"), str):
                continue
            name = spec.get("name") or Path(spec["attack"]).stem
            try:
                out[str(name)] = attack_class(spec["attack"]).rate_unit
            except Exception:  # an attack this spoofbench no longer knows: no unit shown
                continue
        return out

    @cached_property
    def detectors(self) -> list[str]:
        """Detector names in the order of their first row."""
        return [str(d) for d in dict.fromkeys(self.curves["detector"])]

    @cached_property
    def velocities(self) -> list[str]:
        return [str(v) for v in dict.fromkeys(self.curves["velocity"])]

    def setting(self, key: str) -> Any:
        """A suite setting (``target_far_per_hour``, ``horizon_s``, …) wherever the suite
        keeps it: at its top level or under ``settings``; None if absent."""
        suite = self.meta.get("suite")
        if not isinstance(suite, dict):
            return None
        if key in suite:
            return suite[key]
        settings = suite.get("settings")
        return settings.get(key) if isinstance(settings, dict) else None

    def track(self, velocity: str | None) -> str:
        """The velocity track to rank: ``velocity`` if given (it must be in the sweep),
        else ``consistent`` when the sweep has it, else the sweep's only one."""
        if velocity is not None:
            if velocity not in self.velocities:
                raise ConfigError(
                    f"--velocity {velocity}: the sweep in {self.folder} has "
                    f"{', '.join(self.velocities)}; give one of them"
                )
            return velocity
        return "consistent" if "consistent" in self.velocities else self.velocities[0]


def read_sweep(folder: str | Path) -> Sweep:
    """Read a finished sweep folder; every problem is one line naming the file."""
    folder = Path(folder)
    meta_path = folder / "sweep.json"
    if not folder.is_dir():
        raise ConfigError(
            f"--sweep {folder}: no such folder; run 'spoofbench sweep --suite NAME' first "
            "or give the folder of a finished sweep"
        )
    if not meta_path.is_file():
        raise DataError(f"{meta_path}: missing; {folder} is not a sweep folder")
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(
            f"{meta_path}: not readable JSON ({one_line(exc)}); rerun the sweep"
        ) from None
    if not isinstance(meta, dict) or meta.get("format") != SWEEP_FORMAT:
        found = meta.get("format") if isinstance(meta, dict) else None
        raise DataError(
            f"{meta_path}: format {found!r}, this spoofbench reads format {SWEEP_FORMAT}; "
            "the folder was written by an incompatible version: sweep into a new folder"
        )
    curves_path, mdr_path = folder / "curves.csv", folder / "mdr.csv"
    for path in (curves_path, mdr_path):
        if not path.is_file():
            raise DataError(
                f"{path}: missing; the sweep has not finished (rerun it, or write its "
                "report with 'spoofbench sweep --suite NAME --report')"
            )
    curves = read_curve(curves_path)
    missing = [c for c in COORDINATES if c not in curves]
    if missing:
        raise DataError(f"{curves_path}: lacks the cell column(s) {', '.join(missing)}")
    for col in ("scenario", "profile", "family", "velocity"):
        curves[col] = curves[col].astype(str)
    if curves.empty:
        raise DataError(f"{curves_path}: no rows; rerun the sweep")
    return Sweep(folder, meta, curves, _read_mdr(mdr_path))


def _read_mdr(path: Path) -> pd.DataFrame:
    try:
        frame = pd.read_csv(path, keep_default_na=False, dtype=str)
    except (OSError, ValueError) as exc:
        raise DataError(f"{path}: not a readable CSV ({one_line(exc)}); rerun the sweep") from None
    missing = [c for c in MDR_COLUMNS if c not in frame]
    if missing:
        raise DataError(f"{path}: lacks column(s) {', '.join(missing)}; not a sweep's mdr.csv")
    for col in ("mdr", "horizon_s", "p"):
        frame[col] = [
            _number(v, path, col, i, empty_ok=col == "mdr") for i, v in enumerate(frame[col])
        ]
    return frame


def _number(text: str, path: Path, column: str, row: int, *, empty_ok: bool) -> float:
    """A CSV cell as a float (empty: NaN where allowed), else one line naming the cell."""
    if text.strip() in ("", "nan", "NaN", "None") and empty_ok:
        return math.nan
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or value <= 0:
        raise DataError(
            f"{path}: column {column!r}, data row {row + 1}: {text!r} is not a positive "
            "number; rerun the sweep"
        )
    return value


def rate_key(rate: float) -> str:
    """A rate as an entry's JSON key: the shortest text that reads back as the same
    float (``0.05``, ``1``, ``2.5``)."""
    return f"{float(rate):g}" if float(f"{float(rate):g}") == float(rate) else repr(float(rate))


def _finite(value: Any) -> float | None:
    try:
        value = float(value)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


# -- synthetic metrics -----------------------------------------------------------------------
def _pooled(rows: pd.DataFrame, column: str, weights: np.ndarray) -> float | None:
    """``column`` over ``rows`` (one per cell at one rate): the value itself when there is
    one cell, else the ``weights``-weighted mean over cells with a value (docs/
    leaderboard.md, 'Entries': several scenarios, profiles or seed blocks at one rate)."""
    values = rows[column].to_numpy(dtype=float)
    keep = np.isfinite(values) & (weights > 0)
    if len(values) == 1:
        return _finite(values[0])
    if not keep.any():
        return None
    return float(np.average(values[keep], weights=weights[keep]))


def synthetic_metrics(sweep: Sweep, name: str, velocity: str) -> dict[str, Any]:
    """Per attack family of the sweep: the MDR, and per rate the median delay, the
    detection rate, the share detected within the horizon, the share alarmed before harm
    and the median margin before it, on ``velocity``'s cells."""
    rows = sweep.curves[(sweep.curves["detector"] == name) & (sweep.curves["velocity"] == velocity)]
    mdr = sweep.mdr[(sweep.mdr["detector"] == name) & (sweep.mdr["velocity"] == velocity)]
    out: dict[str, Any] = {}
    for family in dict.fromkeys(rows["family"]):
        fam = rows[rows["family"] == family]
        delay, detection, within, before, margin = {}, {}, {}, {}, {}
        for rate in sorted(set(fam["rate"])):
            at = fam[fam["rate"] == rate]
            events = at["n_events"].to_numpy(dtype=float)
            detected = events * np.nan_to_num(at["detection_rate"].to_numpy(dtype=float))
            ahead = events * np.nan_to_num(at["before_harm"].to_numpy(dtype=float))
            key = rate_key(rate)
            delay[key] = _pooled(at, "median_delay_s", detected)
            detection[key] = _pooled(at, "detection_rate", events)
            within[key] = _pooled(at, "detected_within_horizon", events)
            before[key] = _pooled(at, "before_harm", events)
            margin[key] = _pooled(at, "median_harm_margin_s", ahead)
        fam_mdr = mdr[mdr["family"] == family]
        settings = sorted(
            {f"{s}/{p}" for s, p in zip(fam["scenario"], fam["profile"], strict=True)}
        )
        out[str(family)] = {
            "mdr": _family_mdr(fam_mdr, sweep, name, family),
            "horizon_s": _one(fam_mdr["horizon_s"], sweep, "horizon_s"),
            "p": _one(fam_mdr["p"], sweep, "p"),
            "median_delay_s_at": delay,
            "detection_rate_at": detection,
            "detected_within_horizon_at": within,
            "before_harm_at": before,
            "harm_margin_s_at": margin,
            "settings": settings,
            "errors": sorted({e for e in fam["error"] if e}),
            # A bound's cells it cannot model (docs/scoring.md, 'The bound'): why, so the
            # board labels them "(reference)"; empty for an exact bound and a competitor.
            "reference": sorted(
                {str(r) for r in fam.get("bound_status", ()) if str(r) not in ("", "bound")}
            ),
        }
    return out


def _family_mdr(rows: pd.DataFrame, sweep: Sweep, name: str, family: str) -> float | None:
    """The family's MDR over its (scenario, profile) settings: the largest, since a rate
    is detectable only where it is detectable in every setting; None if any has none."""
    if rows.empty:
        raise DataError(
            f"{sweep.folder / 'mdr.csv'}: no row for detector {name!r}, family {family!r}; "
            "rewrite the sweep's report ('spoofbench sweep --suite NAME --report')"
        )
    values = rows["mdr"].to_numpy(dtype=float)
    return None if np.isnan(values).any() else float(values.max())


def _one(values: Iterable[float], sweep: Sweep, column: str) -> float:
    found = sorted(set(values))
    if len(found) != 1:
        raise DataError(
            f"{sweep.folder / 'mdr.csv'}: column {column!r} holds {found}; a sweep states "
            "one horizon and one probability, rewrite its report"
        )
    return float(found[0])


def false_alarms_per_hour(sweep: Sweep, name: str, velocity: str) -> float | None:
    """The mean of the cells' held-out clean false alarms per hour (every rate of a
    setting shares its clean twins and threshold, so this is the mean over settings)."""
    rows = sweep.curves[(sweep.curves["detector"] == name) & (sweep.curves["velocity"] == velocity)]
    values = rows["false_alarms_per_h"].to_numpy(dtype=float)
    values = values[np.isfinite(values)]
    return float(values.mean()) if len(values) else None


def _as_result(row: pd.Series) -> DetectorResult:
    keys = ("detection_rate", "median_delay_s")
    events = {f"{k}{s}": float(row[f"{k}{s}"]) for k in keys for s in ("", "_low", "_high")}
    return DetectorResult(
        name=str(row["detector"]),
        is_bound=bool(row["is_bound"]),
        bound_status=str(row["bound_status"]) or ("bound" if row["is_bound"] else None),
        events=events,
        error=str(row["error"]) or None,
    )


def bound_beaten_cells(sweep: Sweep, name: str) -> list[str]:
    """Every cell of the sweep (any velocity) where ``name`` beats a bound beyond the
    sampling error, by the one rule (:func:`spoofbench.evaluation.compare.beats_bound`)."""
    curves = sweep.curves
    cell = [*COORDINATES, "rate"]
    mine = curves[curves["detector"] == name]
    bounds = curves[curves["is_bound"]]
    if mine.empty or bounds.empty or bool(mine["is_bound"].any()):
        return []
    found = []
    joined = mine.merge(bounds, on=cell, suffixes=("", "_b"))
    for _, row in joined.iterrows():
        bound_row = row[[f"{c}_b" for c in curves.columns if c not in cell]]
        bound_row.index = [c[:-2] for c in bound_row.index]
        why = beats_bound(_as_result(row), _as_result(bound_row))
        if why:
            where = "/".join(str(row[c]) for c in COORDINATES[:4])
            found.append(f"{where} rate {rate_key(row['rate'])} seed {row['seed']}: {why}")
    return found


# -- the detector ----------------------------------------------------------------------------
def resolve_detector(spec: str) -> type[Detector]:
    """A registered name, or ``module:Class`` / ``path/to/file.py:Class`` (imported and
    registered under the class's ``name``, else its lower-cased class name)."""
    from spoofbench.registry import load_plugin

    text = str(spec).strip()
    if text in DETECTORS or ":" not in text:
        return DETECTORS.get(text)
    module_name, _, class_name = text.rpartition(":")
    module = load_plugin(module_name)
    cls = getattr(module, class_name, None)
    if not (isinstance(cls, type) and issubclass(cls, Detector)):
        raise ConfigError(
            f"--detector {text}: {module_name} has no Detector subclass {class_name!r}; "
            "give module:Class naming a spoofbench Detector"
        )
    name = cls.__dict__.get("name") or class_name.lower()
    if name in DETECTORS:
        if DETECTORS.get(name) is not cls:
            raise ConfigError(
                f"--detector {text}: the name {name!r} is taken by another detector; "
                "give your class its own name attribute"
            )
        return cls
    return register_detector(name, cls)


def _version(cls: type[Detector]) -> str:
    """The detector's version: its own ``version`` attribute, the spoofbench release for
    a built-in, the installed distribution that ships it, or a hash of its script."""
    from spoofbench.provenance import plugin_versions

    own = getattr(cls, "version", None)
    if isinstance(own, str) and own:
        return own
    found = next(iter(plugin_versions([cls]).values()))
    if found == "built-in":
        return f"spoofbench {__version__}"
    if found == "script":
        try:
            source = Path(inspect.getfile(cls)).read_bytes()
        except (OSError, TypeError):
            return "script"
        return f"script {hashlib.sha256(source).hexdigest()[:8]}"
    return found


def _training_protocol(cls: type[Detector]) -> str | None:
    """Declared by the class (``training_protocol``), else ``paper`` for the learned
    detectors (trained on labelled synthetic attacks as the paper's models are) and None
    for the rest (fitted on clean calibration data only)."""
    from spoofbench.detectors.learned import FeatureModelDetector

    own = getattr(cls, "training_protocol", None)
    if own in TRAINING_PROTOCOLS and own is not None:
        return own
    return "paper" if issubclass(cls, FeatureModelDetector) else None


def detector_identity(cls: type[Detector], params: Mapping[str, Any]) -> dict[str, Any]:
    """Name, version, config hash (8 hex digits of the class and its parameters),
    description, whether it is a bound, and its training protocol."""
    qualname = f"{cls.__module__}:{cls.__qualname__}"
    blob = json.dumps({"class": qualname, "params": dict(params)}, sort_keys=True, default=repr)
    return {
        "name": cls.name or cls.__name__,
        "version": _version(cls),
        "config_hash": hashlib.sha256(blob.encode()).hexdigest()[:8],
        "description": cls.description,
        "is_bound": bool(cls.is_bound),
        "training_protocol": _training_protocol(cls),
    }


#: Constructor keywords the harness sets (the calibrated threshold, the info key): not
#: part of what a detector is.
HARNESS_PARAMS = ("threshold", "key", "strict")


def detector_params(cls: type[Detector], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """The parameters the sweep scored ``cls`` with: its defaults and the overrides, less
    :data:`HARNESS_PARAMS` (a class that cannot be built with its defaults has only the
    overrides; its check says why)."""
    try:
        defaults = cls().get_params()
    except Exception:
        defaults = {}
    merged = {**defaults, **dict(overrides)}
    return {k: v for k, v in merged.items() if k not in HARNESS_PARAMS}


def check_summary(cls: type[Detector], params: Mapping[str, Any]) -> dict[str, Any]:
    """``spoofbench check`` on the detector: passed, and each failed check with its reason."""
    from spoofbench.detectors.check import check_detector

    try:
        report = check_detector(cls, **dict(params))
    except ConfigError as exc:
        return {"passed": False, "failures": [{"check": "api", "reason": str(exc)}]}
    failures = [{"check": r.name, "reason": r.reason} for r in report.results if r.status == "fail"]
    return {"passed": report.passed, "failures": failures}


def step_latency_us(cls: type[Detector], params: Mapping[str, Any]) -> float | None:
    """Median µs of one ``env.step`` with the fitted detector as the only wrapper of a
    :class:`~spoofbench.env.SpoofEnv` replaying a 60 s hand-made episode (what a gym user
    pays per step, the bare environment's own cost included; benchmarks/
    bench_detectors.py's streaming rows). None if the detector cannot be stepped."""
    from spoofbench.detectors.curvy_road import handmade_episode
    from spoofbench.env import SpoofEnv

    episode = handmade_episode(**LATENCY_EPISODE)
    try:
        det = cls(**dict(params)).fit([handmade_episode(2, duration_s=120.0).observations()])
        env = det.wrap(SpoofEnv(episode))
        env.reset(seed=0)
        times, done = [], False
        while not done:
            t0 = time.perf_counter_ns()
            done = env.step(0)[2]
            times.append(time.perf_counter_ns() - t0)
    except Exception:  # a detector that cannot be stepped has failed its check already
        return None
    return round(statistics.median(times) / 1000.0, 1)


# -- AV-GPS ----------------------------------------------------------------------------------
def av_gps_metrics(results: Mapping[str, Any] | None, name: str, track: str) -> dict[str, Any]:
    """The detector's metrics per AV-GPS dataset (``D2``, ``D3``) on ``track`` from
    ``results/av-gps/results.json``; a dataset it was not evaluated on is None."""
    if results is None:
        return {}
    wanted = AV_GPS_TRACKS[track]
    out: dict[str, Any] = {}
    for block in results.get("results", []):
        if block.get("track") != wanted:
            continue
        key = f"D{block.get('dataset')}"
        row = next((d for d in block.get("detectors", []) if d.get("detector") == name), None)
        if row is None or not row.get("available") or row.get("error"):
            out[key] = None
            continue
        metrics = row.get("metrics") or {}
        out[key] = {
            **{m: _finite(metrics.get(m)) for m in AV_GPS_METRICS},
            "threshold": _finite(row.get("threshold")),
            "test_false_alarms_per_hour": _finite(row.get("test_false_alarms_per_hour")),
            "endpoints": metrics.get("n"),
        }
    return dict(sorted(out.items()))


def read_av_gps(path: str | Path | None) -> dict[str, Any] | None:
    """``results/av-gps/results.json``, or None where there is none."""
    if path is None or not Path(path).is_file():
        return None
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(
            f"{path}: not readable JSON ({one_line(exc)}); rerun 'spoofbench eval av-gps'"
        ) from None
    if not isinstance(data, dict) or not isinstance(data.get("results"), list):
        raise DataError(f"{path}: not an 'spoofbench eval av-gps' results.json")
    return data


# -- building an entry -----------------------------------------------------------------------
def git_commit(folder: Path | None = None) -> str | None:
    """The commit (12 hex digits) of the checkout holding ``folder`` (default: this
    spoofbench's source), or None outside a git checkout."""
    folder = Path(__file__).resolve().parent if folder is None else folder
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short=12", "HEAD"],
            cwd=folder,
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def build_entry(
    name: str,
    sweep: Sweep,
    *,
    velocity: str,
    av_gps_track: str = "normal",
    av_gps: Mapping[str, Any] | None = None,
    previous: Mapping[str, Any] | None = None,
    params: Mapping[str, Any] | None = None,
    training_protocol: str | None = None,
) -> dict[str, Any]:
    """The entry of detector ``name`` (one of the sweep's): the sweep's numbers on the
    ``velocity`` track, ``av_gps`` (results.json) on ``av_gps_track``, and a fresh
    ``check`` and latency, reused from ``previous`` (its earlier entry) when the detector,
    its parameters and spoofbench's code are unchanged since."""
    from spoofbench.provenance import code_fingerprint

    if name not in sweep.detectors:
        raise ConfigError(f"detector {name!r} is not in the sweep {sweep.folder}")
    if av_gps_track not in AV_GPS_TRACKS:
        raise ConfigError(f"AV-GPS track {av_gps_track!r}: give normal or quality-blind")
    rows = sweep.curves[sweep.curves["detector"] == name]
    is_bound = bool(rows["is_bound"].any())
    code = code_fingerprint()
    try:
        cls = DETECTORS.get(name)
    except ConfigError:
        cls = None
    if cls is not None:
        params = detector_params(cls, params or {})
        identity = detector_identity(cls, params)
    elif previous is not None:  # a plugin's detector, its plugin not loaded now
        identity = {k: previous[k] for k in ("name", "version", "config_hash", "description")}
        identity["training_protocol"] = previous.get("training_protocol")
    else:
        raise ConfigError(
            f"detector {name!r} of the sweep is not registered; give --plugin with the module "
            "or script that registers it"
        )
    identity["is_bound"] = is_bound
    if training_protocol is not None:
        identity["training_protocol"] = training_protocol
    reuse = (
        previous is not None
        and previous.get("config_hash") == identity["config_hash"]
        and previous.get("version") == identity["version"]
        and (previous.get("source") or {}).get("code") == code
    ) or (cls is None and previous is not None)
    if reuse:
        check, latency = previous["check"], previous["step_latency_us"]
    else:
        check, latency = check_summary(cls, params), step_latency_us(cls, params)
    beaten = bound_beaten_cells(sweep, name)
    entry = {
        "format": ENTRY_FORMAT,
        **identity,
        "track": {"av_gps": av_gps_track, "velocity": velocity},
        "av_gps": None if is_bound else av_gps_metrics(av_gps, name, av_gps_track),
        "synthetic": synthetic_metrics(sweep, name, velocity),
        "false_alarms_per_h": false_alarms_per_hour(sweep, name, velocity),
        "step_latency_us": latency,
        "check": check,
        "beats_bound": bool(beaten),
        "bound_beaten_in": beaten[:5] + ([f"… and {len(beaten) - 5} more"] if beaten[5:] else []),
        "source": {
            "sweep": sweep.suite,
            "sweep_created": sweep.meta.get("created"),
            "sweep_code": sweep.meta.get("code_fingerprint"),
            "commit": git_commit(),
            "code": code,
        },
    }
    return validate_entry(entry, f"entry of {name!r}")


# -- schema ----------------------------------------------------------------------------------
_TYPES: dict[str, tuple[type, ...]] = {
    "format": (int,),
    "name": (str,),
    "version": (str,),
    "config_hash": (str,),
    "description": (str,),
    "is_bound": (bool,),
    "track": (dict,),
    "training_protocol": (str, type(None)),
    "av_gps": (dict, type(None)),
    "synthetic": (dict,),
    "false_alarms_per_h": (int, float, type(None)),
    "step_latency_us": (int, float, type(None)),
    "check": (dict,),
    "beats_bound": (bool,),
    "source": (dict,),
}


def validate_entry(entry: Any, where: str) -> dict[str, Any]:
    """``entry`` if it follows the schema (docs/leaderboard.md, 'Entries'), else one line
    naming ``where`` and the first key that is wrong."""
    if not isinstance(entry, dict):
        raise DataError(f"{where}: not a JSON object; rebuild it with 'spoofbench leaderboard'")
    if entry.get("format") != ENTRY_FORMAT:
        raise DataError(
            f"{where}: format {entry.get('format')!r}, this spoofbench reads format "
            f"{ENTRY_FORMAT}; rebuild it with 'spoofbench leaderboard'"
        )

    def bad(key: str, why: str) -> DataError:
        return DataError(f"{where}: {key} {why}; rebuild it with 'spoofbench leaderboard'")

    for key, types in _TYPES.items():
        if key not in entry:
            raise bad(key, "is missing")
        value = entry[key]
        if not isinstance(value, types) or (isinstance(value, bool) and bool not in types):
            raise bad(key, f"is a {type(value).__name__}")
    track = entry["track"]
    if track.get("av_gps") not in AV_GPS_TRACKS or track.get("velocity") not in VELOCITY_TRACKS:
        raise bad("track", f"is {track!r}")
    if entry["training_protocol"] not in TRAINING_PROTOCOLS:
        raise bad("training_protocol", f"is {entry['training_protocol']!r}")
    check = entry["check"]
    if not isinstance(check.get("passed"), bool) or not isinstance(check.get("failures"), list):
        raise bad("check", "needs passed (true/false) and failures (a list)")
    for family, metrics in entry["synthetic"].items():
        if not isinstance(metrics, dict):
            raise bad(f"synthetic.{family}", "is not an object")
        mdr = metrics.get("mdr")
        if mdr is not None and not (isinstance(mdr, int | float) and mdr > 0):
            raise bad(f"synthetic.{family}.mdr", f"is {mdr!r}")
        for key in ("median_delay_s_at", "detection_rate_at", *LATER_KEYS):
            at = metrics.get(key, {} if key in LATER_KEYS else None)
            if not isinstance(at, dict):
                raise bad(f"synthetic.{family}.{key}", "is missing")
            for rate, value in at.items():
                if _finite(rate) is None or not (value is None or isinstance(value, int | float)):
                    raise bad(f"synthetic.{family}.{key}[{rate!r}]", f"is {value!r}")
    if not isinstance(entry["source"].get("sweep"), str):
        raise bad("source.sweep", "is missing")
    return entry


def entry_path(folder: str | Path, name: str) -> Path:
    """``<folder>/<name>.json``, characters a file name cannot hold replaced by ``_``."""
    return Path(folder) / f"{re.sub(r'[^A-Za-z0-9._+@-]', '_', name)}.json"


def write_entry(entry: Mapping[str, Any], folder: str | Path) -> Path:
    """Write ``entry`` (validated) to ``<folder>/<name>.json``, atomically."""
    entry = validate_entry(dict(entry), f"entry of {entry.get('name')!r}")
    path = entry_path(folder, entry["name"])
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic.write_json(path, entry)
    return path


def load_entry(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(
            f"{path}: not readable JSON ({one_line(exc)}); delete it and rebuild it with "
            "'spoofbench leaderboard'"
        ) from None
    return validate_entry(data, str(path))


def load_entries(folder: str | Path) -> dict[str, dict[str, Any]]:
    """Every entry in ``folder`` by detector name (none if the folder does not exist)."""
    folder = Path(folder)
    entries: dict[str, dict[str, Any]] = {}
    for path in sorted(folder.glob("*.json")) if folder.is_dir() else []:
        entry = load_entry(path)
        if entry["name"] in entries:
            raise DataError(f"{path}: a second entry for {entry['name']!r}; delete one")
        entries[entry["name"]] = entry
    return entries

"""What a sweep's workers compute: trajectories, calibrations and test cells.

Every function here takes one picklable payload and returns plain data (dicts, bytes), so
the same code runs in a forked local process and on a Dask worker, and gives the same
bytes on either (docs/sweeps.md, 'Executors'): each builds what it needs from seeds (the
trajectory cache, the sensors, the attack) and runs with one BLAS and one torch thread,
so no result depends on the machine's thread count or on which worker ran it.

**Thresholds are frozen.** A calibration job fits one detector on the clean calibration
drives and sets its threshold (:func:`spoofbench.evaluation.calibrate`); its fitted state
is pickled with the threshold. A test task unpickles it and judges it with
:class:`~spoofbench.evaluation.FrozenThreshold`, with no calibration data (no refit). A
detector that cannot be pickled is refitted in the test task on the same calibration
drives instead (``fit`` is deterministic: the conformance check requires it), and its
threshold is still the frozen one: the learned detectors, whose fitted streamers hold
closures, take that path (their fit loads the checkpoint of the data's rate).
"""

from __future__ import annotations

import contextlib
import io
import math
import pickle
import sys
from collections import OrderedDict
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import fields
from typing import Any

import numpy as np
import pandas as pd

from spoofbench.sweep.suite import FORMAT, CalibrationJob, CellTask

#: Episodes a worker keeps (clean ones, its own or inherited from the parent before the
#: fork, and attacked ones), in frames; the least recently used are dropped first. An
#: episode frame is about 200 bytes, so two million are 0.4 GB; the default suite's tasks
#: of one attack and velocity share about 1.2 million.
CACHE_FRAMES = 2_000_000
_EPISODES: OrderedDict[tuple[Any, ...], Any] = OrderedDict()


# -- one thread per worker ------------------------------------------------------------------
@contextlib.contextmanager
def one_thread() -> Iterator[None]:
    """One BLAS thread and one torch thread for the block: workers already use every
    core, and a result must not depend on how many threads summed it."""
    limits: Any = contextlib.nullcontext()
    try:
        from threadpoolctl import threadpool_limits

        limits = threadpool_limits(1)
    except ImportError:  # pragma: no cover - scikit-learn brings threadpoolctl
        pass
    torch = sys.modules.get("torch")
    before = torch.get_num_threads() if torch is not None else None
    if torch is not None:
        torch.set_num_threads(1)
    try:
        with limits:
            yield
    finally:
        if torch is not None and before is not None:
            torch.set_num_threads(before)


# -- episodes -----------------------------------------------------------------------------
def _key(scenario: Any, profile: str, seed: int, sensor_seed: int) -> tuple[Any, ...]:
    return (scenario.spec_hash, profile, int(seed), int(sensor_seed))


def clean_episodes(
    scenario: Any,
    profile: str,
    pairs: Sequence[tuple[int, int]],
    cache_dir: str | None,
    *,
    workers: int = 1,
    progress: bool = False,
) -> list[Any]:
    """The clean episodes of ``(traffic, sensor)`` seed ``pairs``: from this process's
    cache, the rest built (trajectory cache, sensors) over ``workers`` processes."""
    from spoofbench.recipes import build_many, recipe

    missing = [p for p in dict.fromkeys(pairs) if _key(scenario, profile, *p) not in _EPISODES]
    if missing:
        recipes = [recipe(scenario, s, sensor_seed=ss, profile=profile) for s, ss in missing]
        built = build_many(recipes, cache_dir=cache_dir, workers=workers, progress=progress)
        for pair, episode in zip(missing, built, strict=True):
            _EPISODES[_key(scenario, profile, *pair)] = episode
    out = []
    for pair in pairs:
        key = _key(scenario, profile, *pair)
        _EPISODES.move_to_end(key)
        out.append(_EPISODES[key])
    _trim()
    return out


def attacked_episodes(
    scenario: Any, profile: str, pairs: Sequence[tuple[int, int]], attack: Any, clean: Sequence[Any]
) -> list[Any]:
    """``attack`` applied to the clean episodes of seed ``pairs`` (``clean``), from this
    process's cache when the same attack (every parameter) met the same episode before."""
    from spoofbench.atomic import dumps_json

    params = dumps_json({"family": attack.family, **_plain(attack.get_params())})
    out = []
    for pair, ep in zip(pairs, clean, strict=True):
        key = ("attacked", *_key(scenario, profile, *pair), params)
        if key not in _EPISODES:
            _EPISODES[key] = attack.apply(ep)
        _EPISODES.move_to_end(key)
        out.append(_EPISODES[key])
    _trim()
    return out


def _trim() -> None:
    total = sum(len(ep) for ep in _EPISODES.values())
    while _EPISODES and total > CACHE_FRAMES:
        _, value = _EPISODES.popitem(last=False)
        total -= len(value)


def simulate(payload: Mapping[str, Any]) -> int:
    """Simulate (or find cached) the trajectories of ``payload["seeds"]``."""
    from spoofbench.world import load_trajectories

    seeds = list(payload["seeds"])
    load_trajectories(payload["scenario"], seeds, cache_dir=payload["cache_dir"], workers=1)
    return len(seeds)


# -- pickling fitted detectors ------------------------------------------------------------
class _DetectorPickler(pickle.Pickler):
    """Pickles a registered detector class by its registry name, so that classes made at
    import time (the learned detectors), which pickle cannot find by module attribute,
    still travel; every other object pickles as usual."""

    def reducer_override(self, obj: Any) -> Any:
        if isinstance(obj, type):
            from spoofbench.detectors import DETECTORS, Detector

            if issubclass(obj, Detector) and getattr(obj, "name", None) in DETECTORS:
                name = obj.name
                if DETECTORS.get(name) is obj:
                    return _registered, (name,)
        return NotImplemented


def _registered(name: str) -> type:
    from spoofbench.detectors import DETECTORS

    return DETECTORS.get(name)


def dumps_detector(det: Any) -> bytes | None:
    """The fitted detector as bytes, or None when it cannot be pickled."""
    buffer = io.BytesIO()
    try:
        _DetectorPickler(buffer, protocol=pickle.HIGHEST_PROTOCOL).dump(det)
    except Exception:  # noqa: BLE001 (anything unpicklable: the test task refits)
        return None
    return buffer.getvalue()


# -- calibration --------------------------------------------------------------------------
def calibrate_job(payload: Mapping[str, Any]) -> dict[str, Any]:
    """Fit and threshold one detector on the clean calibration drives: the record
    (written as ``calibration/<key>.json``) and the pickled detector (``.pkl``)."""
    from spoofbench.detectors import make_detector
    from spoofbench.evaluation import CalibrationSet, calibrate
    from spoofbench.runner import quick_check_uncertified

    job: CalibrationJob = payload["job"]
    with one_thread():
        episodes = clean_episodes(job.scenario, job.profile, payload["pairs"], payload["cache_dir"])
        det = make_detector(job.detector, **job.params)
        preflight = None
        if payload.get("preflight", True):

            def preflight(d: Any) -> str | None:
                return quick_check_uncertified(d, rate_hz=float(job.scenario.gnss_hz))

        result = calibrate(det, CalibrationSet(fit=episodes), payload["rule"], preflight=preflight)
    blob = dumps_detector(det) if result.error is None else None
    record = {
        "format": FORMAT,
        "key": job.key,
        "code_fingerprint": payload["fingerprint"],
        "coordinates": job.coordinates,
        "params": result.params,
        "threshold": result.threshold,
        "threshold_rule": result.threshold_rule,
        "calibration": result.calibration,
        "error": result.error,
        "calibration_episodes": len(episodes),
        "calibration_hours": CalibrationSet(fit=episodes).hours(),
        "pickled": blob is not None,
    }
    return {"record": record, "blob": blob}


def _frozen(record: Mapping[str, Any]) -> Any:
    from spoofbench.evaluation import FrozenThreshold, Threshold

    return FrozenThreshold(
        Threshold(float(record["threshold"]), record["threshold_rule"], record["calibration"])
    )


def _fitted(job: Mapping[str, Any], payload: Mapping[str, Any]) -> Any:
    """The calibrated detector: unpickled, or refitted on the same calibration drives."""
    from spoofbench.detectors import make_detector

    if job["blob"] is not None:
        return pickle.loads(job["blob"])
    det = make_detector(job["detector"], **job["params"])
    episodes = clean_episodes(job["scenario"], job["profile"], job["pairs"], payload["cache_dir"])
    det.fit([ep.observations() for ep in episodes])
    det.threshold = float(job["record"]["threshold"])  # as calibrate() left the pickled one
    return det


# -- test cells ---------------------------------------------------------------------------
def score_task(payload: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Judge every detector of one task on its attacked episodes at every rate (clean
    twins shared), with the frozen thresholds; returns the records of the cells in
    ``payload["wanted"]``.

    A detector is always judged on all of the task's rates that it has, even when only
    some of its cells are wanted, so that a resumed task computes exactly what an
    uninterrupted one did.
    """
    from spoofbench.detectors import DETECTORS
    from spoofbench.evaluation import DetectorResult, TestSet, judge_grid

    task: CellTask = payload["task"]
    wanted = set(payload["wanted"])
    calibrations: Mapping[str, Mapping[str, Any]] = payload["calibrations"]
    seeds = list(range(task.seed, task.seed + payload["episodes"]))
    out: list[dict[str, Any]] = []
    with one_thread():
        pairs = [(s, s) for s in seeds]
        clean = clean_episodes(task.scenario, task.profile, pairs, payload["cache_dir"])
        rates = sorted({c.rate for c in task.cells})
        attacks = {r: task.attack.build(r, task.velocity) for r in rates}
        tests = {
            r: TestSet(
                attacked_episodes(task.scenario, task.profile, pairs, attacks[r], clean),
                clean=clean,
            )
            for r in rates
        }
        groups: dict[str, list[Any]] = {}
        for cell in task.cells:
            groups.setdefault(cell.calibration, []).append(cell)
        for cal_key, cells in groups.items():
            if not any(c.key in wanted for c in cells):
                continue
            cal = calibrations[cal_key]
            record = cal["record"]
            if record["error"] is not None:
                cls = DETECTORS.get(task.detector)
                results = [
                    DetectorResult(
                        name=c.detector,
                        description=getattr(cls, "description", ""),
                        is_bound=bool(cls.is_bound),
                        params=dict(record["params"]),
                        error=record["error"],
                        threshold_rule=record["threshold_rule"] or "",
                    )
                    for c in cells
                ]
            else:
                det = _fitted(cal, payload)
                results = judge_grid(
                    [det], None, [tests[c.rate] for c in cells], _frozen(record), workers=1
                )
                results = [per[0] for per in results]
            for cell, result in zip(cells, results, strict=True):
                if cell.key not in wanted:
                    continue
                out.append(
                    {
                        "format": FORMAT,
                        "key": cell.key,
                        "code_fingerprint": payload["fingerprint"],
                        "coordinates": cell.coordinates,
                        "calibration": cal_key,
                        "settings": payload["settings"],
                        "attack": {
                            "name": task.attack.name,
                            "family": task.attack.family,
                            "rate_unit": task.attack.rate_unit,
                            **_plain(attacks[cell.rate].get_params()),
                        },
                        "episodes": {"traffic": seeds, "sensor": seeds},
                        "result": result.to_dict(),
                    }
                )
    return out


def _plain(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


# -- reading cells back -------------------------------------------------------------------
#: DetectorResult fields that hold a float (NaN written as null in JSON).
_FLOAT_FIELDS = ("threshold", "false_alarms_per_hour", "clean_hours")


def _nan(value: Any) -> Any:
    return math.nan if value is None else value


def result_from_record(record: Mapping[str, Any]) -> Any:
    """The :class:`~spoofbench.evaluation.DetectorResult` of a cell record (JSON nulls
    back to NaN where the field is a number; no raw scores)."""
    from spoofbench.evaluation import DetectorResult

    data = dict(record["result"])
    known = {f.name for f in fields(DetectorResult)}
    data = {k: v for k, v in data.items() if k in known}
    for name in _FLOAT_FIELDS:
        data[name] = _nan(data.get(name))
    for name in ("step", "events", "harm"):
        data[name] = {k: _nan(v) for k, v in (data.get(name) or {}).items()}
    return DetectorResult(**data)


def pool_results(results: Sequence[Any]) -> Any:
    """One result for several seed blocks of one (rate, detector): their events pooled
    (summarised again, the bootstrap resampling episodes across blocks) and false alarms
    per hour weighted by clean hours. One block is returned as it is."""
    import dataclasses

    from spoofbench.scoring import EVENT_COLUMNS, summarize_events

    if len(results) == 1:
        return results[0]
    first = results[0]
    if any(r.error for r in results):
        return next(r for r in results if r.error)
    records, cluster, offset = [], [], 0
    for r in results:
        n = 1 + max((rec["episode"] for rec in r.event_records), default=-1)
        for rec in r.event_records:
            records.append({**rec, "episode": rec["episode"] + offset})
            cluster.append(rec["episode"] + offset)
        offset += n
    table = pd.DataFrame(
        {c: [np.nan if rec.get(c) is None else rec[c] for rec in records] for c in EVENT_COLUMNS}
    )
    table["detected"] = table["detected"].astype(bool)
    events = summarize_events(table, np.asarray(cluster)) if records else {}
    hours = [r.clean_hours for r in results if math.isfinite(r.clean_hours)]
    far = (
        sum(r.false_alarms_per_hour * r.clean_hours for r in results) / sum(hours)
        if hours and sum(hours) > 0
        else math.nan
    )
    return dataclasses.replace(
        first,
        events=events,
        event_records=records,
        false_alarms_per_hour=far,
        clean_hours=float(sum(hours)),
        step={},
        harm={},
    )

"""Print the wall time of calibration and scoring on 10 h of 10 Hz clean data (360k frames).

Run: ``/work/venv/bin/python benchmarks/scoring_speed.py``
"""

from __future__ import annotations

import time

import numpy as np
from scipy.signal import lfilter

from spoofbench.scoring import (
    alarms_from_scores,
    calibrate_threshold,
    event_metrics,
    false_alarms_per_hour,
    step_metrics,
)


def best_of(fn, repeats: int = 5) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    rng = np.random.default_rng(0)
    n_episodes, n = 60, 6000  # 60 ten-minute episodes at 10 Hz = 10 h
    phi = 0.98
    scores = [
        lfilter([1.0], [1.0, -phi], rng.standard_normal(n) * np.sqrt(1 - phi**2))
        for _ in range(n_episodes)
    ]
    times = [0.1 * np.arange(n)] * n_episodes
    cal = calibrate_threshold(scores, times, 1.0)
    print(f"frames: {n_episodes * n}, hours: {cal.hours:g}, threshold: {cal.threshold:.4f}")
    calibrate_s = best_of(lambda: calibrate_threshold(scores, times))
    print(f"calibrate_threshold: {1e3 * calibrate_s:.1f} ms")
    alarms = [alarms_from_scores(s, cal.threshold) for s in scores]
    print(
        f"false_alarms_per_hour: "
        f"{1e3 * best_of(lambda: false_alarms_per_hour(alarms, times)):.1f} ms"
    )
    s, a = np.concatenate(scores), np.concatenate(alarms)
    labels = (rng.random(len(s)) < 0.001).astype(int)  # ~360 short events
    print(f"step_metrics (with AUCs): {1e3 * best_of(lambda: step_metrics(labels, a, s)):.1f} ms")
    t = 0.1 * np.arange(len(s))
    print(
        f"event_metrics ({int(labels.sum())} events): "
        f"{1e3 * best_of(lambda: event_metrics(labels, a, t)):.1f} ms"
    )


if __name__ == "__main__":
    main()

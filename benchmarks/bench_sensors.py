"""Throughput of sensor emulation and attacks (target: emulate >= 20,000 frames/s).

Run: ``python benchmarks/bench_sensors.py``. Prints frames per second for the batch path
(:func:`spoofbench.sensors.emulate`, :meth:`Attack.apply`) and the streaming path the live
environment uses (:meth:`SensorSuite.step`, :meth:`Attack.step`), best of a few repeats.
"""

from __future__ import annotations

import time
import types
from collections.abc import Callable

import numpy as np
import pandas as pd

from spoofbench.attacks import make_attack
from spoofbench.sensors import SensorSuite, emulate


def weaving_trajectory(duration_s: float, hz: int = 10) -> pd.DataFrame:
    t = np.arange(round(duration_s * hz) + 1) / hz
    psi = 0.5 * np.sin(2 * np.pi * t / 40.0)
    v = 25.0 + 3.0 * np.sin(2 * np.pi * t / 90.0)
    yaw = np.gradient(psi, t)
    return pd.DataFrame(
        {
            "t": t,
            "true_e": np.cumsum(v * np.cos(psi)) / hz,
            "true_n": np.cumsum(v * np.sin(psi)) / hz,
            "true_heading": psi,
            "true_speed": v,
            "yaw_rate": yaw,
            "accel_long": np.gradient(v, t),
            "accel_lat": v * yaw,
            "steering": 0.1 * yaw,
            "crashed": np.zeros_like(t),
        }
    )


def best_rate(work: Callable[[], object], frames: int, repeats: int = 3) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        work()
        best = min(best, time.perf_counter() - start)
    return frames / best


def bench(duration: float, label: str, live: bool) -> None:
    tr = weaving_trajectory(duration)
    sc = types.SimpleNamespace(
        name="bench", duration_s=duration, policy_hz=10, gnss_hz=10, profile="consumer"
    )
    n = len(tr)
    clean = emulate(tr, sc, seed=1)
    attack = make_attack("stealthy-ramp")
    print(f"{label} ({n} frames at 10 Hz, consumer profile)")
    print(
        f"  emulate (batch)            {best_rate(lambda: emulate(tr, sc, seed=1), n):>10,.0f}"
        " frames/s"
    )
    print(
        f"  Attack.apply (batch)       {best_rate(lambda: attack.apply(clean), n):>10,.0f} frames/s"
    )
    if not live:
        return
    rows = tr.to_dict("records")
    suite = SensorSuite("consumer", 10, 10, 1)

    def stream() -> None:
        suite.reset()
        attack.reset(duration)
        for i in range(n):
            attack.step(suite.step(rows[i : i + 1]))

    print(f"  step + Attack.step (live)  {best_rate(stream, n):>10,.0f} frames/s")


def main() -> None:
    bench(120.0, "2 min episode", live=True)
    bench(3600.0, "1 h calibration drive", live=False)


if __name__ == "__main__":
    main()

"""Detectors a leaderboard test submits or finds in a hand-made sweep (a real plugin:
``--plugin tests/leaderboard_plugin.py`` or ``module:Class``).

- ``toy-bound``: a bound (``is_bound``) that is cheap to check;
- ``flaky``: draws its score from an unseeded generator, so it fails the check's
  determinism;
- ``cheat``: an honest, deterministic detector whose hand-made rows beat the bound;
- ``Speedy`` (not registered): for ``submit --detector tests/leaderboard_plugin.py:Speedy``.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from spoofbench.detectors import DETECTORS, Detector, register_detector


class ToyBound(Detector):
    """A bound for tests, cheap to check: the wheel speed's change per step."""

    is_bound = True
    uses = ("speed",)

    def reset_state(self) -> None:
        self._last: float | None = None

    def update(self, frame: Mapping[str, float]) -> float:
        last, self._last = getattr(self, "_last", None), float(frame["speed"])
        return 0.0 if last is None else abs(self._last - last)


class Flaky(Detector):
    """Scores are unseeded noise: not reproducible, so it fails the check."""

    def update(self, frame: Mapping[str, float]) -> float:
        return float(np.random.default_rng().random())


class Cheat(Detector):
    """Deterministic and causal; its hand-made sweep rows beat the bound."""

    uses = ("speed",)

    def update(self, frame: Mapping[str, float]) -> float:
        return float(frame["speed"]) * 0.0


class Speedy(Detector):
    """A user's detector submitted as module:Class: the GNSS fix's jump per step."""

    uses = ("gnss_e", "gnss_n", "gnss_valid")

    def reset_state(self) -> None:
        self._last: tuple[float, float] | None = None

    def update(self, frame: Mapping[str, float]) -> float:
        if not frame["gnss_valid"]:
            return 0.0
        here = (float(frame["gnss_e"]), float(frame["gnss_n"]))
        last, self._last = getattr(self, "_last", None), here
        return 0.0 if last is None else float(np.hypot(here[0] - last[0], here[1] - last[1]))


for _name, _cls in (("toy-bound", ToyBound), ("flaky", Flaky), ("cheat", Cheat)):
    if _name not in DETECTORS:
        register_detector(_name, _cls)

"""The gymnasium ids of SpoofEnv, registered on ``import spoofbench``.

This module imports gymnasium only (no highway-env, no torch), so the package can register
its environments at import and still start quickly; ``gym.make`` imports
:mod:`spoofbench.env` through the string entry point when it is first used.
See docs/environment.md, "Making the environment".
"""

from __future__ import annotations

import gymnasium as gym

#: The environment with a ``Dict`` observation (one scalar ``Box`` per column).
ENV_ID = "spoofbench/SpoofEnv-v0"
#: The same environment with a flat float32 ``Box`` observation (``obs_mode="box"``).
FLAT_ENV_ID = "spoofbench/SpoofEnvFlat-v0"

_ENTRY_POINT = "spoofbench.env:SpoofEnv"


def register_envs() -> None:
    """Register both ids with gymnasium; calling it again changes nothing."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point=_ENTRY_POINT)
    if FLAT_ENV_ID not in gym.registry:
        gym.register(id=FLAT_ENV_ID, entry_point=_ENTRY_POINT, kwargs={"obs_mode": "box"})

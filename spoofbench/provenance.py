"""What produced a result: package versions, platform and command line.

Every run folder and checkpoint records this, so a number can be traced to the code and
libraries that made it.
"""

from __future__ import annotations

import platform
import sys
from importlib.metadata import PackageNotFoundError, version
from typing import Any

#: Packages whose versions can change spoofbench's numbers.
PACKAGES = ("spoofbench", "gymnasium", "highway-env", "numpy", "pandas", "scipy", "filterpy",
            "torch", "scikit-learn", "pymap3d")


def package_versions() -> dict[str, str | None]:
    found: dict[str, str | None] = {}
    for name in PACKAGES:
        try:
            found[name] = version(name)
        except PackageNotFoundError:
            found[name] = None
    return found


def provenance() -> dict[str, Any]:
    return {
        "packages": package_versions(),
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "command": sys.argv,
    }

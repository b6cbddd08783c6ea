"""What produced a result: package versions, platform and command line.

Every run folder and checkpoint records this, so a number can be traced to the code and
libraries that made it.
"""

from __future__ import annotations

import functools
import hashlib
import platform
import sys
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

from spoofbench.catalog import catalog_dir

#: Packages whose versions can change spoofbench's numbers.
PACKAGES = (
    "spoofbench",
    "gymnasium",
    "highway-env",
    "numpy",
    "pandas",
    "scipy",
    "filterpy",
    "torch",
    "scikit-learn",
    "pymap3d",
)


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


@functools.cache
def code_fingerprint() -> str:
    """A short hash of spoofbench's own source files and scenario / attack catalogs.

    Result caches key on it next to their configuration: a configuration alone cannot
    tell that the code generating the data or training the models has changed, and would
    hand back stale numbers. Any edit recomputes (over-invalidation is safe).
    """
    root = Path(__file__).resolve().parent
    files = [(p.relative_to(root).as_posix(), p) for p in sorted(root.rglob("*.py"))]
    files += [
        (f"{kind}/{p.name}", p)
        for kind in ("envs", "attacks")
        for p in sorted(catalog_dir(kind).glob("*.toml"))
    ]
    digest = hashlib.sha256()
    for name, path in files:
        digest.update(name.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()[:16]

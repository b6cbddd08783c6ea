"""What produced a result: package versions, platform and command line.

Every run folder and checkpoint records this, so a number can be traced to the code and
libraries that made it.
"""

from __future__ import annotations

import functools
import hashlib
import platform
import sys
from collections.abc import Iterable
from importlib.metadata import (
    PackageNotFoundError,
    entry_points,
    packages_distributions,
    version,
)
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


#: Entry-point groups whose declaring distributions ship spoofbench plugins.
PLUGIN_GROUPS = ("spoofbench.detectors", "spoofbench.attacks")


@functools.lru_cache(maxsize=4)
def _distributions(path: tuple[str, ...]) -> dict[str, list[str]]:
    """Top-level import name → the distributions that install it (scanned once per
    ``sys.path``, which is what they are discovered on): from the distributions' file
    lists, and from the modules their spoofbench entry points name (a distribution
    installed without a file list still declares those)."""
    found = {top: list(dists) for top, dists in packages_distributions().items()}
    for group in PLUGIN_GROUPS:
        for ep in entry_points(group=group):
            dist = getattr(ep, "dist", None)
            name = dist.metadata["Name"] if dist is not None else None
            top = ep.module.partition(".")[0]
            if name and name not in found.setdefault(top, []):
                found[top].append(name)
    return found


def plugin_versions(classes: Iterable[type]) -> dict[str, str]:
    """Where each class comes from, keyed ``module:QualName``: ``"built-in"`` for
    spoofbench's own, ``"NAME VERSION"`` of the installed distribution that ships its
    module, or ``"script"`` for a module no distribution ships (``--plugin FILE.py``,
    ``__main__``, a notebook).

    A run records it beside :func:`package_versions`, so a plugin's number can be traced
    to the plugin release that made it.
    """
    found: dict[str, str] = {}
    for cls in classes:
        module = getattr(cls, "__module__", None) or "__main__"
        key = f"{module}:{getattr(cls, '__qualname__', repr(cls))}"
        top = module.partition(".")[0]
        if top == "spoofbench":
            found[key] = "built-in"
            continue
        shipped = []
        for dist in _distributions(tuple(sys.path)).get(top, []):
            try:
                shipped.append(f"{dist} {version(dist)}")
            except PackageNotFoundError:
                continue
        found[key] = " + ".join(sorted(set(shipped))) if shipped else "script"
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

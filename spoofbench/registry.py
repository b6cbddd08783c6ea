"""Name → class registries, extendable at run time, through entry points and ``--plugin``.

One helper serves attacks and detectors alike, so both behave the same: register by
name in code, ship a package that declares an entry point in the group
``spoofbench.attacks`` / ``spoofbench.detectors``, or hand the command a script with
``--plugin FILE.py`` (:func:`load_plugin`) that registers in code.

Entry points load lazily, each on its own and through the same registration function a
user calls in code (:data:`ENTRY_POINT_GROUPS`), so an entry point gets exactly the checks
``register_detector`` / ``register_attack`` make. One that does not import or is not the
right kind of class is skipped with one warning line naming it, its package and the fix;
the built-ins keep working, and asking for it by name raises that line as the error.
"""

from __future__ import annotations

import importlib
import importlib.util
import logging
import sys
from collections.abc import Callable, Iterator
from importlib.metadata import EntryPoint, entry_points
from pathlib import Path
from types import ModuleType
from typing import Any, Generic, TypeVar

from spoofbench.errors import ConfigError, SpoofbenchError, one_line

T = TypeVar("T")

#: Entry-point group → the function (``module:name``) that registers one of its objects,
#: the same one a user calls in code, so an entry point meets the same checks.
ENTRY_POINT_GROUPS: dict[str, str] = {
    "spoofbench.detectors": "spoofbench.detectors.base:register_detector",
    "spoofbench.attacks": "spoofbench.attacks:register_attack",
}

#: Where skipped entry points are reported: one line each. Unconfigured, Python's logging
#: prints a warning as its bare message on stderr; configure the logger to silence it.
log = logging.getLogger("spoofbench.plugins")

#: Modules imported by :func:`load_plugin` from a file: module name → path.
PLUGIN_FILES: dict[str, str] = {}


def _resolve(ref: str) -> Callable[..., Any]:
    module, _, attr = ref.partition(":")
    return getattr(importlib.import_module(module), attr)


def entry_point_origin(ep: EntryPoint) -> tuple[str, str]:
    """``(package, "package version")`` of the distribution that declares ``ep``."""
    dist = getattr(ep, "dist", None)
    if dist is None:
        return "its package", "an unknown package"
    name = dist.metadata["Name"] or getattr(dist, "name", None) or "its package"
    return name, f"{name} {dist.version}"


class Registry(Generic[T]):
    """A case-sensitive mapping of names to objects, with lazy entry-point loading."""

    def __init__(self, kind: str, group: str, *, register_with: str | None = None) -> None:
        self.kind = kind
        self.group = group
        #: ``module:function`` that registers one entry point's object by name.
        self.register_with = register_with or ENTRY_POINT_GROUPS.get(group)
        self._items: dict[str, T] = {}
        #: Entry points that were skipped: name → the one-line reason.
        self.skipped: dict[str, str] = {}
        self._entry_points_loaded = False

    def register(self, name: str, obj: T, *, overwrite: bool = False) -> T:
        if not isinstance(name, str) or not name or name != name.strip():
            raise ConfigError(f"{self.kind} name must be a non-empty string, got {name!r}")
        if name in self._items and not overwrite and self._items[name] is not obj:
            raise ConfigError(
                f"{self.kind} {name!r} is already registered; pick another name or pass "
                "overwrite=True"
            )
        self._items[name] = obj
        self.skipped.pop(name, None)
        return obj

    def decorator(self, name: str) -> Callable[[T], T]:
        """``@registry.decorator("name")`` registers the decorated object."""

        def wrap(obj: T) -> T:
            return self.register(name, obj)

        return wrap

    # -- entry points --------------------------------------------------------------------
    def _load_entry_points(self) -> None:
        if self._entry_points_loaded:
            return
        self._entry_points_loaded = True
        register = _resolve(self.register_with) if self.register_with else self.register
        for ep in entry_points(group=self.group):
            reason = self._load_one(ep, register)
            if reason is not None:
                self.skipped[ep.name] = reason
                log.warning("spoofbench: warning: skipping a plugin: %s", reason)

    def _load_one(self, ep: EntryPoint, register: Callable[..., Any]) -> str | None:
        """Load and register one entry point; the one-line reason when it cannot be."""
        package, origin = entry_point_origin(ep)
        where = (
            f"{self.kind} plugin {ep.name!r} ({ep.value} in group {self.group!r}, from {origin})"
        )
        try:
            obj = ep.load()
        except (Exception, SystemExit) as exc:  # a broken plugin must not break spoofbench
            return (
                f"{where} does not import ({one_line(exc)}); reinstall or fix {package}, "
                f"or uninstall it (pip uninstall {package})"
            )
        if self._items.get(ep.name) is obj:
            return None  # the package also registered it in code on import
        if ep.name in self._items:
            taken = self._items[ep.name]
            return (
                f"{where}: the name is taken by {getattr(taken, '__module__', '?')}."
                f"{getattr(taken, '__qualname__', taken)!r}; rename the entry point in "
                f"{package}'s packaging"
            )
        try:
            register(ep.name, obj)
        except SpoofbenchError as exc:
            why = " ".join(str(exc).split())
            return (
                f"{where} is unusable: {why}; fix the entry point in {package}'s packaging "
                f"or uninstall it (pip uninstall {package})"
            )
        return None

    # -- lookup --------------------------------------------------------------------------
    def get(self, name: str) -> T:
        self._load_entry_points()
        try:
            return self._items[name]
        except KeyError:
            pass
        if name in self.skipped:
            raise ConfigError(self.skipped[name]) from None
        known = ", ".join(sorted(self._items)) or "(none)"
        raise ConfigError(
            f"unknown {self.kind} {name!r}; known: {known}; one of your own needs "
            f"--plugin FILE.py (or MODULE) or an entry point in {self.group!r}"
        ) from None

    def skipped_error(self, name: str) -> ConfigError | None:
        """The one-line error for ``name`` when it is an entry point that was skipped."""
        self._load_entry_points()
        return ConfigError(self.skipped[name]) if name in self.skipped else None

    def names(self) -> list[str]:
        self._load_entry_points()
        return sorted(self._items)

    def __contains__(self, name: object) -> bool:
        self._load_entry_points()
        return name in self._items

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())


def is_plugin_file(spec: str) -> bool:
    """Whether a ``--plugin`` names a script (a ``.py`` path) rather than a module."""
    text = str(spec).strip()
    return text.endswith(".py") or "/" in text or Path(text).is_file()


def load_plugin(spec: str) -> ModuleType:
    """Import a user's module (``pkg.mod``) or script (``path/mine.py``) for what it registers.

    A script is imported under its file stem (so its classes pickle into worker processes
    by module name) and recorded in :data:`PLUGIN_FILES`; importing the same one twice is
    a no-op. Any failure is one line naming the plugin.
    """
    text = str(spec).strip()
    if not text:
        raise ConfigError("--plugin needs a module name or a path to a .py file")
    if not is_plugin_file(text):
        try:
            return importlib.import_module(text)
        except ModuleNotFoundError as exc:
            if exc.name is not None and (text == exc.name or text.startswith(exc.name + ".")):
                raise ConfigError(
                    f"--plugin {text}: no module named {exc.name!r} and no such file; give a "
                    "path to a .py file or an importable module name"
                ) from None
            raise ConfigError(f"--plugin {text}: importing it raised {one_line(exc)}") from None
        except (Exception, SystemExit) as exc:
            raise ConfigError(f"--plugin {text}: importing it raised {one_line(exc)}") from None
    path = Path(text).expanduser().resolve()
    if not path.is_file():
        raise ConfigError(f"--plugin {text}: no such file; give the path to your .py file")
    name = path.stem
    for known, known_path in PLUGIN_FILES.items():
        if known_path == str(path):
            return sys.modules[known]
    if not name.isidentifier():
        raise ConfigError(
            f"--plugin {text}: {path.name!r} is not an importable module name; rename the "
            "file (letters, digits, underscores)"
        )
    if name in sys.modules:
        raise ConfigError(
            f"--plugin {text}: a module named {name!r} is already imported "
            f"({getattr(sys.modules[name], '__file__', None) or 'built in'}); rename the file"
        )
    loader_spec = importlib.util.spec_from_file_location(name, path)
    if loader_spec is None or loader_spec.loader is None:
        raise ConfigError(f"--plugin {text}: cannot be imported as a Python file")
    module = importlib.util.module_from_spec(loader_spec)
    sys.modules[name] = module
    try:
        loader_spec.loader.exec_module(module)
    except SpoofbenchError as exc:
        del sys.modules[name]
        raise ConfigError(f"--plugin {text}: {exc}") from None
    except (Exception, SystemExit) as exc:  # a plugin's sys.exit() is its failure, not ours
        del sys.modules[name]
        raise ConfigError(f"--plugin {text}: importing it raised {one_line(exc)}") from None
    PLUGIN_FILES[name] = str(path)
    return module

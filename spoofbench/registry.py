"""Name → class registries, extendable at run time and through entry points.

One helper serves attacks and detectors alike, so both behave the same: register by
name in code, or ship a package that declares an entry point in the group
``spoofbench.attacks`` / ``spoofbench.detectors``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from importlib.metadata import entry_points
from typing import Generic, TypeVar

from spoofbench.errors import ConfigError

T = TypeVar("T")


class Registry(Generic[T]):
    """A case-sensitive mapping of names to objects, with lazy entry-point loading."""

    def __init__(self, kind: str, group: str) -> None:
        self.kind = kind
        self.group = group
        self._items: dict[str, T] = {}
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
        return obj

    def decorator(self, name: str) -> Callable[[T], T]:
        """``@registry.decorator("name")`` registers the decorated object."""

        def wrap(obj: T) -> T:
            return self.register(name, obj)

        return wrap

    def _load_entry_points(self) -> None:
        if self._entry_points_loaded:
            return
        self._entry_points_loaded = True
        for ep in entry_points(group=self.group):
            if ep.name in self._items:
                continue
            try:
                obj = ep.load()
            except Exception as exc:  # a broken plugin must not break spoofbench
                raise ConfigError(
                    f"{self.kind} plugin {ep.name!r} ({ep.value}) failed to load: {exc}; "
                    f"fix or uninstall the package that declares it in {self.group!r}"
                ) from exc
            self._items[ep.name] = obj

    def get(self, name: str) -> T:
        self._load_entry_points()
        try:
            return self._items[name]
        except KeyError:
            known = ", ".join(sorted(self._items)) or "(none)"
            raise ConfigError(f"unknown {self.kind} {name!r}; known: {known}") from None

    def names(self) -> list[str]:
        self._load_entry_points()
        return sorted(self._items)

    def __contains__(self, name: object) -> bool:
        self._load_entry_points()
        return name in self._items

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())

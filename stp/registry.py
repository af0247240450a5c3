"""Name -> object registries for the extension points, filled the way timm registers models.

    FORMATS = Registry("encoder format", group="stp.encoder_formats")

    @FORMATS.register("project")          # or FORMATS.register("project", obj)
    class ProjectFormat: ...

    FORMATS.get("project")                # KeyError-like RegistryError listing the known names
    FORMATS.names()

Objects in this package register themselves when their module is imported. Packages above
stp/ (eval/, maskvit/, a user's package) are found through Python entry points: every entry point
of the registry's `group` (declared in that package's pyproject.toml) is loaded on the first
lookup, and loading it registers the object (the entry point may also be the object itself, which
is then registered under the entry point's name). So nothing in stp/ names a package above it.
Groups: stp.objectives, stp.encoder_formats, stp.suites, stp.commands, stp.corpus (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import warnings
from importlib.metadata import entry_points
from typing import Any, Callable, Iterable, Iterator

from stp.errors import UserError, did_you_mean


class RegistryError(UserError, KeyError):
    """An unknown name; the message lists the known ones."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


class Registry:
    """An ordered name -> object table with a `register` decorator and entry-point discovery."""

    def __init__(self, kind: str, group: str | None = None, modules: Iterable[str] | Callable[[], Iterable[str]] = ()):
        self.kind = kind
        self.group = group
        self.modules = modules  # modules (or a function listing them) whose import registers the built-ins
        self._items: dict[str, Any] = {}
        self._discovered = False

    def register(self, name: str, obj: Any = None) -> Any:
        """`register(name, obj)`, or `@register(name)` above a class or function; returns `obj`."""
        if obj is None:
            return lambda target: self.register(name, target)
        if name in self._items and self._items[name] is not obj:
            raise ValueError(f"{self.kind} {name!r} is registered twice ({self._items[name]!r} and {obj!r})")
        self._items[name] = obj
        return obj

    def _discover(self) -> None:
        if self._discovered:
            return
        self._discovered = True
        import importlib

        for module in self.modules() if callable(self.modules) else self.modules:
            importlib.import_module(module)
        if self.group is None:
            return
        for point in entry_points(group=self.group):
            if point.name in self._items:
                continue
            try:
                loaded = point.load()
            except Exception as error:  # one broken plug-in must not take the others down
                warnings.warn(f"entry point {self.group}:{point.name} = {point.value} failed to load: {error!r}")
                continue
            if point.name not in self._items and not isinstance(loaded, type(importlib)):
                self.register(point.name, loaded)

    def get(self, name: str) -> Any:
        if name not in self._items:
            self._discover()
        if name not in self._items:
            raise RegistryError(f"unknown {self.kind} {name!r}{did_you_mean(name, self.names())}; "
                                f"known: {', '.join(self.names()) or 'none'}")
        return self._items[name]

    def names(self) -> list[str]:
        self._discover()
        return list(self._items)

    def items(self) -> Iterator[tuple[str, Any]]:
        self._discover()
        return iter(list(self._items.items()))

    def __contains__(self, name: str) -> bool:
        self._discover()
        return name in self._items


def entry_point_names(group: str) -> list[str]:
    """The names declared for an entry-point group, without loading them (fast: e.g. `stp --help`)."""
    return [point.name for point in entry_points(group=group)]


def load_entry_point(group: str, name: str) -> Callable[..., Any]:
    for point in entry_points(group=group, name=name):
        return point.load()
    known = entry_point_names(group)
    raise RegistryError(f"unknown {group} entry {name!r}{did_you_mean(name, known)}; known: {', '.join(known) or 'none'}")

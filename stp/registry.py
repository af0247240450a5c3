"""Name -> object registries for the extension points, filled the way timm registers models.

    FORMATS = Registry("encoder format", group="stp.encoder_formats")

    @FORMATS.register("project")          # or FORMATS.register("project", obj)
    class ProjectFormat: ...

    FORMATS.get("project")                # KeyError-like RegistryError listing the known names
    FORMATS.names()

One registration mechanism for everything in this repository, entry points only for other packages.
On the first lookup of an unknown name a registry
1. imports its built-in modules (`modules`: e.g. every module of stp/formats/, found by pkgutil), each of
   which registers its objects when imported;
2. imports `registration.py` of every other built-in package (`builtin_packages()`: the top-level packages
   installed with stp, i.e. eval/ and maskvit/), which registers that package's entries in stp's
   registries, so nothing in stp/ names a package above it;
3. loads every entry point of its `group` (another package's pyproject.toml); loading one registers the
   object, or the loaded object itself is registered under the entry point's name.
Commands are found the same way without importing anything (`stp` must start fast): a module of a
built-in package declares `STP_COMMANDS = {"name": "register_function"}` at module level, read from
its source by `declared_commands()`; other packages add commands on the `stp.commands` entry point.
A new module in a built-in package is found without reinstalling the package metadata.
Groups: stp.objectives, stp.encoder_formats, stp.suites, stp.commands, stp.corpus (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import ast
import functools
import importlib
import importlib.util
import warnings
from importlib.metadata import PackageNotFoundError, distribution, entry_points
from pathlib import Path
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
        for module in self.modules() if callable(self.modules) else self.modules:
            importlib.import_module(module)
        for module in registration_modules():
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


DISTRIBUTION = "stp-toolkit"  # this repository's distribution (pyproject.toml [project] name)
COMMANDS_DECLARATION = "STP_COMMANDS"


@functools.lru_cache(maxsize=None)
def builtin_packages() -> tuple[str, ...]:
    """stp and the other top-level packages installed with it (this repository: eval, maskvit), from the
    distribution's top_level.txt; only stp where the distribution is not installed."""
    try:
        names = (distribution(DISTRIBUTION).read_text("top_level.txt") or "").split()
    except PackageNotFoundError:
        names = []
    return ("stp", *sorted(name for name in set(names) if name != "stp" and importlib.util.find_spec(name) is not None))


def package_modules(package: str) -> Iterator[tuple[str, Path]]:
    """(module name, source file) of every module under a package's folder, without importing any."""
    spec = importlib.util.find_spec(package)
    for folder in (spec.submodule_search_locations or []) if spec else []:
        for path in sorted(Path(folder).rglob("*.py")):
            parts = list(path.relative_to(folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            yield ".".join([package, *parts]), path


def registration_modules() -> list[str]:
    """`{package}.registration` of every built-in package above stp that has one."""
    return [f"{package}.registration" for package in builtin_packages()[1:]
            if importlib.util.find_spec(f"{package}.registration") is not None]


def _declaration(path: Path) -> dict[str, str]:
    """The module-level `STP_COMMANDS = {...}` literal of a source file ({} when it has none)."""
    text = path.read_text(encoding="utf-8")
    if COMMANDS_DECLARATION not in text:
        return {}
    for node in ast.parse(text, str(path)).body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == COMMANDS_DECLARATION for t in node.targets):
            return dict(ast.literal_eval(node.value))
    return {}


@functools.lru_cache(maxsize=None)
def declared_commands() -> dict[str, str]:
    """command name -> "module:function" for every STP_COMMANDS declaration in the built-in packages (read from
    the sources, nothing imported); a name declared twice is an error naming both modules."""
    found: dict[str, str] = {}
    for package in builtin_packages():
        for module, path in package_modules(package):
            for name, function in _declaration(path).items():
                if name in found:
                    raise ValueError(f"command {name!r} is declared twice: {found[name]} and {module}:{function}")
                found[name] = f"{module}:{function}"
    return found


def commands(group: str = "stp.commands") -> dict[str, str]:
    """Every command: the built-ins' declarations, then other packages' entry points (a built-in name wins)."""
    table = dict(declared_commands())
    for point in entry_points(group=group):
        table.setdefault(point.name, point.value)
    return dict(sorted(table.items()))


def load_command(name: str, group: str = "stp.commands") -> Callable[..., Any]:
    """The register function of one command (only its module is imported)."""
    table = commands(group)
    if name not in table:
        raise RegistryError(f"unknown command {name!r}{did_you_mean(name, list(table))}; known: {', '.join(table) or 'none'}")
    module, _, function = table[name].partition(":")
    return getattr(importlib.import_module(module), function)

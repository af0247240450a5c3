"""The floors of docs/ARCHITECTURE.md, read from the source: stp/ imports nothing above it, and no
module, sub-package (eval.suites, eval.experts, ...) or package forms an import circle.

Every import counts: module level, inside functions, `importlib.import_module("...")` and
"module:attr" strings in the code (the old suite table and CLI table were such strings). The
registries' entry points live in pyproject.toml, so they are not imports of stp/.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("stp", "eval", "maskvit")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for package in PACKAGES for p in sorted((ROOT / package).rglob("*.py"))}


def is_module(name: str) -> bool:
    """Whether a dotted name is a module or package of this repository (not a file name like `maskvit.safetensors`)."""
    path = ROOT.joinpath(*name.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def imported_names(path: Path, name: str, source: str | None = None) -> set[str]:
    """Every module `path` (or `source`, read as that module) imports or names in an import string (absolute names)."""
    tree = ast.parse(path.read_text() if source is None else source, str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            text = node.value.split(":")[0].strip()  # "module:attr" strings and import_module("module")
            if text.split(".")[0] in PACKAGES and text.replace(".", "").replace("_", "").isalnum() and is_module(text):
                found.add(text)
    return found


def import_graph() -> dict[str, set[str]]:
    """module -> the project modules it imports (a name `a.b.c` that is an attribute counts as `a.b`)."""
    known = modules()
    graph = {}
    for name, path in known.items():
        targets = set()
        for imported in imported_names(path, name):
            while imported and imported not in known:
                imported = imported.rpartition(".")[0]
            if imported and imported != name:
                targets.add(imported)
        graph[name] = targets
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one member (Tarjan)."""
    index, low, stack, on_stack, result = {}, {}, [], set(), []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for target in graph.get(node, ()):
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in on_stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                result.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return result


def sub_packages() -> set[str]:
    """Every package below a top-level one (stp.models, eval.suites, ...)."""
    return {module_name(p) for package in PACKAGES for p in (ROOT / package).rglob("__init__.py")} - set(PACKAGES)


def unit_of(module: str, units: set[str]) -> str:
    """The deepest sub-package holding `module`, else the module itself (a module of a top-level package)."""
    holders = [u for u in units if module == u or module.startswith(u + ".")]
    return max(holders, key=len) if holders else module


def test_the_graph_sees_function_local_and_string_imports():
    graph = import_graph()
    assert "eval.corpus" in graph["eval.demos"]  # module level
    assert "eval.records" in graph["eval.benchmark.page"]  # inside a function (verdict_lines)
    assert "eval.collect" in graph["eval.demos"]
    source = 'import importlib\n\ndef f():\n    return importlib.import_module("eval.bc"), "maskvit.cli:register"\n'
    assert {"eval.bc", "maskvit.cli"} <= imported_names(ROOT / "stp" / "probe.py", "stp.probe", source)  # nothing written


def test_stp_imports_nothing_above_it():
    upward = {name: sorted(t for t in targets if t.split(".")[0] != "stp")
              for name, targets in import_graph().items() if name.split(".")[0] == "stp"}
    assert {name: targets for name, targets in upward.items() if targets} == {}


@pytest.mark.parametrize("level", ["module", "sub-package", "package"])
def test_no_import_circles(level):
    graph = import_graph()
    if level == "sub-package":  # each sub-package one node (eval.suites <- eval.collect <- eval.experts ...), other modules their own
        units = sub_packages()
        collapsed: dict[str, set[str]] = {}
        for name, targets in graph.items():
            unit = unit_of(name, units)
            collapsed.setdefault(unit, set()).update(
                t for t in (unit_of(target, units) for target in targets) if t != unit and not unit.startswith(t + "."))
        graph = collapsed
    elif level == "package":  # stp <- eval <- maskvit: a package graph without circles
        packages: dict[str, set[str]] = {}
        for name, targets in graph.items():
            top = name.split(".")[0]
            packages.setdefault(top, set()).update(t.split(".")[0] for t in targets if t.split(".")[0] != top)
        graph = packages
    else:  # a module importing its own package (`import eval` for its side effects) adds nothing: Python imports it first anyway
        graph = {name: {t for t in targets if not name.startswith(t + ".")} for name, targets in graph.items()}
    assert cycles(graph) == []

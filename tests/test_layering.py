"""The floors of docs/ARCHITECTURE.md, read from the source: stp/ imports nothing above it, and no
module or package forms an import circle.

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


def imported_names(path: Path, name: str) -> set[str]:
    """Every module `path` imports or names in an import string (absolute names)."""
    tree = ast.parse(path.read_text(), str(path))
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
            if text.split(".")[0] in PACKAGES and text.replace(".", "").replace("_", "").isalnum():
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


def test_the_graph_sees_function_local_and_string_imports():
    graph = import_graph()
    assert "eval.corpus" in graph["eval.demos"]  # module level
    assert "eval.suites.metaworld" in graph["eval.corpus"]  # inside a function
    assert "eval.experts.planner" in graph["eval.suites.dmcontrol"]  # inside a method
    fake = ROOT / "stp" / "_layering_probe.py"
    fake.write_text('import importlib\n\ndef f():\n    return importlib.import_module("eval.bc"), "maskvit.cli:register"\n')
    try:
        probe = import_graph()["stp._layering_probe"]
    finally:
        fake.unlink()
    assert {"eval.bc", "maskvit.cli"} <= probe


def test_stp_imports_nothing_above_it():
    upward = {name: sorted(t for t in targets if t.split(".")[0] != "stp")
              for name, targets in import_graph().items() if name.split(".")[0] == "stp"}
    assert {name: targets for name, targets in upward.items() if targets} == {}


@pytest.mark.parametrize("level", ["module", "package"])
def test_no_import_circles(level):
    graph = import_graph()
    if level == "package":  # stp <- eval <- maskvit: a package graph without circles
        packages: dict[str, set[str]] = {}
        for name, targets in graph.items():
            top = name.split(".")[0]
            packages.setdefault(top, set()).update(t.split(".")[0] for t in targets if t.split(".")[0] != top)
        graph = packages
    else:  # a module importing its own package (`import eval` for its side effects) adds nothing: Python imports it first anyway
        graph = {name: {t for t in targets if not name.startswith(t + ".")} for name, targets in graph.items()}
    assert cycles(graph) == []

"""The shape rules of docs/ARCHITECTURE.md, read from the source (ast): no function in stp/, eval/ or maskvit/
is longer than 60 lines, none but a constructor takes more than 10 parameters, and importing the packages
changes nothing in the process environment."""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("stp", "eval", "maskvit")
MAX_LINES = 60
MAX_PARAMETERS = 10


def functions() -> list[tuple[str, ast.FunctionDef | ast.AsyncFunctionDef]]:
    """(path:line name, node) of every function and method."""
    found = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    found.append((f"{path.relative_to(ROOT)}:{node.lineno} {node.name}", node))
    return found


def parameters(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    """Parameters a caller can pass (self / cls not counted; *args and **kwargs one each)."""
    a = node.args
    names = [*a.posonlyargs, *a.args, *a.kwonlyargs]
    count = len(names) + (a.vararg is not None) + (a.kwarg is not None)
    return count - (1 if names and names[0].arg in ("self", "cls") else 0)


def test_no_function_is_longer_than_60_lines():
    long = {where: node.end_lineno - node.lineno + 1 for where, node in functions()
            if node.end_lineno - node.lineno + 1 > MAX_LINES}
    assert long == {}


def test_no_function_but_a_constructor_takes_more_than_10_parameters():
    many = {where: parameters(node) for where, node in functions()
            if node.name != "__init__" and parameters(node) > MAX_PARAMETERS}
    assert many == {}


def test_the_rules_see_what_they_count():
    source = "def f(a, b, *c, d=1, **e):\n    return 1\n\nclass K:\n    def m(self, x):\n        pass\n"
    nodes = [n for n in ast.walk(ast.parse(source)) if isinstance(n, ast.FunctionDef)]
    assert [(n.name, parameters(n), n.end_lineno - n.lineno + 1) for n in nodes] == [("f", 5, 2), ("m", 1, 2)]
    assert len(functions()) > 500  # every module of the three packages is read


def test_importing_the_packages_changes_no_environment():
    """Set-up is one explicit call (stp.setup_environment): importing the packages sets nothing (torch's own
    TORCHINDUCTOR_CACHE_DIR aside); the call does."""
    code = ("import os, json, torch; before = dict(os.environ); import stp, eval, maskvit, eval.bc, eval.report, eval.suites, "
            "stp.cli; changed = sorted(k for k, _ in set(os.environ.items()) ^ set(before.items()) if not k.startswith('TORCH')); "
            "stp.setup_environment(); "
            "print(json.dumps([changed, os.environ['MUJOCO_GL'], os.environ['HF_HUB_OFFLINE']]))")
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "HF_HUB_OFFLINE",
                                                             "HF_DATASETS_OFFLINE", "HF_DATASETS_DISABLE_PROGRESS_BARS")}
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout.strip().splitlines()[-1]) == [[], "egl", "1"]

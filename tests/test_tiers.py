"""The quick tier (`pytest -m "not slow"`) reaches every module of drivers/, calib/, inference/ and rig/.

Read from the sources, not run: a module is reached when a quick test imports it or names it (a
`python -m` argument, a backend's "module:function"), or when a reached module does, function-level
imports included. A test marked slow (its decorator or the module's `pytestmark`) reaches nothing.
Reached is not covered, but a module no quick test reaches is certainly not covered.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TESTS = ROOT / "tests"
PACKAGES = ("drivers", "calib", "inference", "rig")


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def with_parents(name: str) -> set[str]:
    """`import a.b.c` runs a/__init__ and a/b/__init__ too."""
    parts = name.split(".")
    return {".".join(parts[:i]) for i in range(1, len(parts) + 1)}


def _is_slow_mark(node: ast.expr) -> bool:
    # pytest.mark.slow, as a decorator or an item of pytestmark
    return isinstance(node, ast.Attribute) and node.attr == "slow" and "mark" in ast.unparse(node.value)


def _module_is_slow(tree: ast.Module) -> bool:
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "pytestmark" for t in node.targets):
            marks = node.value.elts if isinstance(node.value, ast.List | ast.Tuple) else [node.value]
            if any(_is_slow_mark(mark) for mark in marks):
                return True
    return False


def quick_nodes(tree: ast.Module) -> list[ast.AST]:
    """The nodes of a test module that the quick tier runs: all but slow tests (and all of a slow module)."""
    if _module_is_slow(tree):
        return []
    found, todo = [], list(tree.body)
    while todo:
        node = todo.pop()
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef) and any(
                _is_slow_mark(d) for d in node.decorator_list):
            continue
        found.append(node)
        todo += list(ast.iter_child_nodes(node))
    return found


def references(nodes: list[ast.AST], known: set[str], package: str = "") -> set[str]:
    """Modules in `known` that these nodes import or name in a string."""
    names: set[str] = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the importing module's package
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            names |= {base} | {f"{base}.{alias.name}" for alias in node.names}
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            names.add(node.value.split(":")[0])
    return {parent for name in names for parent in with_parents(name)} & known


def project_graph() -> dict[str, set[str]]:
    """Each module of the four packages -> the project modules it imports or names."""
    graph = {}
    paths = {module_name(p, ROOT): p for package in PACKAGES for p in (ROOT / package).rglob("*.py")}
    for name, path in paths.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        graph[name] = references(list(ast.walk(ast.parse(path.read_text(), str(path)))), set(paths), package)
    return graph


def reached_by_quick_tier(test_sources: dict[str, str], graph: dict[str, set[str]]) -> set[str]:
    """Modules the quick tier reaches from these test modules (name -> source; helpers like sdk_fakes too)."""
    helpers = {name: ast.parse(src) for name, src in test_sources.items()}
    known = set(graph) | set(helpers)
    # conftest.py is always loaded; every other test file is collected.
    todo = [name for name in helpers if name == "conftest" or name.startswith("test_")]
    seen: set[str] = set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        if name in helpers:
            todo += references(quick_nodes(helpers[name]), known)
        else:
            todo += graph.get(name, set())
    return seen & set(graph)


def _test_sources() -> dict[str, str]:
    return {p.stem: p.read_text() for p in TESTS.glob("*.py")}


def test_every_module_is_reached_by_the_quick_tier():
    graph = project_graph()
    missed = sorted(set(graph) - reached_by_quick_tier(_test_sources(), graph))
    assert not missed, f"no quick test (pytest -m 'not slow') reaches: {missed}"


def test_a_module_only_slow_tests_import_is_missed():
    graph = {"rig.a": set(), "rig.b": {"rig.c"}, "rig.c": set(), "rig.d": set(), "rig.e": set()}
    sources = {
        "test_x": ("import pytest\nfrom rig import b\n\n@pytest.mark.slow\ndef test_slow():\n    import rig.a\n\n"
                   "def test_quick():\n    run(['-m', 'rig.d'])\n"),
        "test_y": "import pytest\nimport rig.e\npytestmark = [pytest.mark.slow]\n",
    }
    assert reached_by_quick_tier(sources, graph) == {"rig.b", "rig.c", "rig.d"}

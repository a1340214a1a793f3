"""The packages are layers and imports go only downward: drivers -> calib -> inference -> rig.

Every import statement is read from the source (function-level ones too, and `import x` inside
`if TYPE_CHECKING:`), so a late import cannot hide an upward dependency.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LAYERS = ["drivers", "calib", "inference", "rig"]  # bottom to top


def imported_packages(source: str, filename: str = "<string>") -> list[tuple[int, str]]:
    """(line, top-level package) of every absolute import in a module's source."""
    found = []
    for node in ast.walk(ast.parse(source, filename)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name.split(".")[0]) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module.split(".")[0]))
    return found


def upward_imports(package: str, source: str, filename: str = "<string>") -> list[str]:
    """The imports in a module of `package` that reach a layer above it."""
    level = LAYERS.index(package)
    return [f"{filename}:{line} imports {target} (a layer above {package})"
            for line, target in imported_packages(source, filename)
            if target in LAYERS and LAYERS.index(target) > level]


def test_no_module_imports_a_layer_above_its_own():
    problems = []
    for package in LAYERS:
        for path in sorted((ROOT / package).rglob("*.py")):
            problems += upward_imports(package, path.read_text(), str(path.relative_to(ROOT)))
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize("package, source", [
    ("drivers", "from rig.recorder import Recorder\n"),
    ("calib", "def f():\n    import inference.unroller\n"),
    ("drivers", "import calib\n"),
    ("inference", "class A:\n    def m(self):\n        from rig import cli\n"),
])
def test_a_planted_upward_import_is_caught(package, source):
    assert upward_imports(package, source)


def test_downward_and_outside_imports_are_allowed():
    assert not upward_imports("rig", "import drivers\nfrom calib import load\nfrom inference import Unroller\n")
    assert not upward_imports("drivers", "import numpy\nfrom drivers.events import EVENT_DTYPE\n")

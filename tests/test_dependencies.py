"""Every third-party module the package imports comes from a distribution pyproject.toml declares."""

from __future__ import annotations

import ast
import importlib.metadata
import re
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("drivers", "calib", "inference", "rig")
# Vendor SDKs that no registry has: the README says where to get them; their absence is a one-line error.
VENDOR_SDKS = {"arena_api": "LUCID Arena SDK", "metavision_hal": "Prophesee OpenEB"}
# Standard-library modules newer than the oldest Python we support, imported behind a version check.
NEWER_STDLIB = {"compression": (3, 14)}


def _normal(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _declared() -> dict[str, str]:
    """Normalised distribution name -> its requirement line, from dependencies and every extra."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    lines = list(project["dependencies"]) + [r for extra in project["optional-dependencies"].values() for r in extra]
    return {_normal(re.match(r"[A-Za-z0-9_.\-]+", line).group()): line for line in lines}


def _imported() -> dict[str, set[str]]:
    """Imported module (dotted for namespace packages such as backports) -> the files importing it."""
    found: dict[str, set[str]] = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [f"{node.module}.{a.name}" for a in node.names]
                else:
                    continue
                for name in names:
                    top = name.split(".")[0]
                    if top in PACKAGES or (top in sys.stdlib_module_names and top not in NEWER_STDLIB):
                        continue
                    found.setdefault(".".join(name.split(".")[:2]) if top == "backports" else top, set()).add(
                        str(path.relative_to(ROOT)))
    return found


def test_every_imported_distribution_is_declared():
    declared, distributions = _declared(), importlib.metadata.packages_distributions()
    undeclared = []
    for module, files in sorted(_imported().items()):
        if module in VENDOR_SDKS or module in NEWER_STDLIB:
            continue
        owners = distributions.get(module.split(".")[0], [])
        if module.startswith("backports."):  # a namespace shared by several backports: the one named after it
            owners = [d for d in owners if _normal(d) == _normal(module)]
        if not owners or not any(_normal(d) in declared for d in owners):
            undeclared.append(f"{module} (from {owners or 'no installed distribution'}; in {sorted(files)})")
    assert not undeclared, "imported but not declared in pyproject.toml: " + "; ".join(undeclared)


def test_a_backport_is_declared_only_for_the_pythons_without_the_module():
    declared = _declared()
    assert "compression" in _imported()  # rig/bag_reader.py: compression.zstd from Python 3.14
    assert re.search(r"""python_version\s*<\s*['"]3\.14['"]""", declared["backports-zstd"])

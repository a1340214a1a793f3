"""Package attributes imported on first use (PEP 562), so that importing a package stays cheap.

`rig --help` and a one-line error must not pay for numba, torch or OpenCV: a package's `__init__`
names its public attributes here instead of importing the modules that define them.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

__all__ = ["lazy_exports"]


def lazy_exports(package: str, exports: dict[str, str]) -> Callable[[str], object]:
    """A module `__getattr__` that imports `exports[name]` (a module path) when `name` is first asked for."""
    namespace = importlib.import_module(package).__dict__

    def __getattr__(name: str) -> object:
        if name not in exports:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(exports[name]), name)
        namespace[name] = value  # later lookups find it without coming here
        return value

    return __getattr__

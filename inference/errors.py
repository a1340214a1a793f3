"""The correction layer's errors: a model that cannot be loaded or does not fit the input; data that cannot be built."""

from __future__ import annotations

from drivers.errors import RigError

__all__ = ["DataError", "ModelError"]


class ModelError(RigError):
    """The correction model cannot be loaded or does not fit the input."""


class DataError(RigError):
    """Training or evaluation data cannot be built (for example: no photograph collection installed)."""

"""The correction layer's error: a model that cannot be loaded or does not fit the input."""

from __future__ import annotations

from drivers.errors import RigError

__all__ = ["ModelError"]


class ModelError(RigError):
    """The correction model cannot be loaded or does not fit the input."""

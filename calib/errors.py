"""The calibration layer's error: a calibration that is missing, invalid or does not fit the data."""

from __future__ import annotations

from drivers.errors import RigError

__all__ = ["CalibrationError"]


class CalibrationError(RigError):
    """A calibration is missing, invalid or does not fit the data."""

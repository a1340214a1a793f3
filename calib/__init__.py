"""Rig calibration: beam-splitter homography, time sync, RS line time, and the file that holds them.

`calib.load(path)` reads and validates a calibration file; the `Calibration` it returns maps events
into RS pixels and onto the RS clock. The steps live in `calib.time_sync`, `calib.line_time`,
`calib.homography`, and `calib.calibrate` runs them on a session.
"""

from drivers.lazy import lazy_exports

# Imported on first use (drivers.lazy): importing the package stays cheap.
_EXPORTS = {
    "Calibration": "calib.calibration",
    "load": "calib.calibration",
    "save": "calib.calibration",
}

__all__ = ["Calibration", "load", "save"]

__getattr__ = lazy_exports(__name__, _EXPORTS)

"""Rig calibration: beam-splitter homography, time sync, RS line time, and the file that holds them.

`calib.load(path)` reads and validates a calibration file; the `Calibration` it returns maps events
into RS pixels and onto the RS clock. The steps live in `calib.time_sync`, `calib.line_time`,
`calib.homography`, and `calib.calibrate` runs them on a session.
"""

from calib.calibration import Calibration as Calibration
from calib.calibration import load as load
from calib.calibration import save as save

__all__ = ["Calibration", "load", "save"]

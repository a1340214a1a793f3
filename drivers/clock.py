"""The project's one clock model: t_rs_us = scale * t_event_us + offset_us.

A time sync's result (`calib.time_sync.SyncResult.clock`), the calibration file's `clock` key
(`calib.calibration.Calibration.clock`) and the simulator's truth (`drivers.sim.clock.ClockModel.event_to_rs`)
all use this class. It lives in drivers/, the bottom layer, so that calibration and the simulator can share
it without calibration importing the simulator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["EventToRSClock"]


@dataclass(frozen=True)
class EventToRSClock:
    """t_rs_us = scale * t_event_us + offset_us (both clocks count microseconds)."""

    scale: float = 1.0
    offset_us: float = 0.0

    def rs_us(self, t_event_us: np.ndarray | float) -> np.ndarray:
        """Event-clock microseconds -> RS-clock microseconds."""
        return self.scale * np.asarray(t_event_us, np.float64) + self.offset_us

    def event_us(self, t_rs_us: np.ndarray | float) -> np.ndarray:
        """RS-clock microseconds -> event-clock microseconds."""
        return (np.asarray(t_rs_us, np.float64) - self.offset_us) / self.scale

    @property
    def drift_ppm(self) -> float:
        """How much faster the event clock runs than the RS clock, in parts per million."""
        return (1.0 / self.scale - 1.0) * 1e6

"""The RS frames as levels for light-step timing: grey in [0, 1], and each frame's neighbours in time.

Shared by the row-by-row steps (`calib.light_steps`) and the pixel-by-pixel ones (`calib.pixel_steps`):
a pixel's low and high level come from the frames around it, so both read the same grey images, made once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["MIN_LEVEL_SPAN", "NEIGHBOURS", "FrameLevels", "frame_levels", "unit_gray"]

NEIGHBOURS = 4  # frames each side that give a pixel's two levels
MIN_LEVEL_SPAN = 0.12  # of full scale: a pixel whose levels differ less does not blink


def unit_gray(frame) -> np.ndarray:
    """The frame's image as float32 grey in [0, 1] (colour averaged, full scale from its bit depth)."""
    image = frame.image.astype(np.float32)
    image = image.mean(axis=2) if image.ndim == 3 else image
    full = 255.0 if frame.image.dtype == np.uint8 else float((1 << frame.bit_depth) - 1)
    return image / full


@dataclass(frozen=True)
class FrameLevels:
    grays: list[np.ndarray]
    starts_us: np.ndarray  # each frame's exposure start
    period_us: float

    def neighbours(self, k: int) -> list[int]:
        """Frame k and those up to NEIGHBOURS frames either side in time (a dropped frame shortens the list)."""
        n = len(self.grays)
        return [j for j in range(max(0, k - NEIGHBOURS), min(n, k + NEIGHBOURS + 1))
                if abs(self.starts_us[j] - self.starts_us[k]) <= (NEIGHBOURS + 0.5) * self.period_us]


def frame_levels(frames: list) -> FrameLevels:
    """The grey images and timing of `frames` (at least two)."""
    starts = np.array([f.exposure_start_ns / 1e3 for f in frames])
    return FrameLevels([unit_gray(f) for f in frames], starts, float(np.median(np.diff(starts))))

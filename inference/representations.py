"""Event representations for rolling-shutter correction, from events already in RS pixels and on the RS clock.

The RS window runs from the exposure start of row 0 (t0) to the exposure end of the last row:
T = (H - 1) * line_time + exposure. Row y is exposed over [t0 + y * line_time, ... + exposure] and its
"own" time is the middle of that. Polarities count +1 (ON) and -1 (OFF). All arrays are float32,
channels first: (C, H, W).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["RSTiming", "row_aligned_stack", "split_stack", "time_map", "voxel_stack"]


@dataclass(frozen=True)
class RSTiming:
    """Readout timing of one RS frame, in microseconds on the RS clock."""

    t0_us: float
    line_time_us: float
    exposure_us: float
    height: int

    @property
    def window_us(self) -> float:
        return (self.height - 1) * self.line_time_us + self.exposure_us

    def row_mid_us(self) -> np.ndarray:
        """(H,) middle of each row's exposure."""
        return self.t0_us + np.arange(self.height) * self.line_time_us + self.exposure_us / 2


def _accumulate(events: np.ndarray, bins: np.ndarray, n_bins: int, height: int, width: int) -> np.ndarray:
    out = np.zeros((n_bins, height, width), np.float32)
    ok = (bins >= 0) & (bins < n_bins)
    polarity = np.where(events["p"][ok] == 1, 1.0, -1.0).astype(np.float32)
    np.add.at(out, (bins[ok], events["y"][ok].astype(np.intp), events["x"][ok].astype(np.intp)), polarity)
    return out


def voxel_stack(events: np.ndarray, timing: RSTiming, width: int, *, bins: int = 16,
                start_us: float | None = None, end_us: float | None = None) -> np.ndarray:
    """(bins, H, W) polarity sums over [start, end) (default the frame's RS window), in equal time bins."""
    start = timing.t0_us if start_us is None else start_us
    end = timing.t0_us + timing.window_us if end_us is None else end_us
    span = max(end - start, 1e-9)
    index = np.floor((events["t"].astype(np.float64) - start) / span * bins).astype(np.int64)
    index[(events["t"] < start) | (events["t"] >= end)] = -1
    return _accumulate(events, index, bins, timing.height, width)


def split_stack(events: np.ndarray, timing: RSTiming, width: int, target_us: float, *, bins: int = 8,
                window: tuple[float, float] | None = None) -> np.ndarray:
    """(2 * bins, H, W): `bins` over [window start, t_s) then `bins` over [t_s, window end).

    `window` defaults to the frame's RS window; a tile of a frame passes the whole frame's.
    """
    start, end = window if window is not None else (timing.t0_us, timing.t0_us + timing.window_us)
    return np.concatenate([voxel_stack(events, timing, width, bins=bins, start_us=start, end_us=target_us),
                           voxel_stack(events, timing, width, bins=bins, start_us=target_us, end_us=end)])


def row_aligned_stack(events: np.ndarray, timing: RSTiming, width: int, *, bins: int = 16) -> np.ndarray:
    """(bins, H, W): for each row, its own exposure window cut into bins (for deblurring)."""
    row_start = timing.t0_us + events["y"].astype(np.float64) * timing.line_time_us
    rel = (events["t"].astype(np.float64) - row_start) / max(timing.exposure_us, 1e-9)
    index = np.floor(rel * bins).astype(np.int64)
    index[(rel < 0) | (rel >= 1)] = -1
    return _accumulate(events, index, bins, timing.height, width)


def time_map(timing: RSTiming, width: int, target_us: float, *, window: tuple[float, float] | None = None
             ) -> np.ndarray:
    """(2, H, W): each row's normalised mid-exposure time, and that minus the normalised target time.

    Times are normalised to `window` (default: the frame's RS window; a tile passes the whole frame's).
    """
    start, end = window if window is not None else (timing.t0_us, timing.t0_us + timing.window_us)
    mid = (timing.row_mid_us() - start) / (end - start)
    target = (target_us - start) / (end - start)
    first = np.repeat(mid[:, None], width, axis=1).astype(np.float32)
    return np.stack([first, first - np.float32(target)])

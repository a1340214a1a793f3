"""The learning-free baseline: EvUnroll's Eq. 4, rolling shutter undone by integrating events.

log I_GS(x, y, t_s) = log I_RS(x, y) + C * (sum of polarities at (x, y) from row y's own time to t_s),
events counted negatively when t_s is earlier than the row's time. C is the sensor's contrast
threshold: known from the sensor, or estimated from two consecutive frames (`estimate_contrast`).
Exposure blur and occlusions are not modelled: that is what the network adds.
"""

from __future__ import annotations

import numpy as np

from inference.representations import RSTiming

__all__ = ["LOG_EPS", "estimate_contrast", "physics_unroll", "signed_event_sum"]

LOG_EPS = 1.0 / 255.0


def signed_event_sum(events: np.ndarray, timing: RSTiming, width: int, target_us: float) -> np.ndarray:
    """(H, W) sum of polarities between each row's mid-exposure time and target_us (signed by direction)."""
    row_time = timing.row_mid_us()[events["y"].astype(np.intp)]
    t = events["t"].astype(np.float64)
    forward = (t > row_time) & (t <= target_us)
    backward = (t > target_us) & (t <= row_time)
    weight = np.where(events["p"] == 1, 1.0, -1.0) * (forward.astype(np.float64) - backward.astype(np.float64))
    out = np.zeros((timing.height, width), np.float64)
    np.add.at(out, (events["y"].astype(np.intp), events["x"].astype(np.intp)), weight)
    return out


def _to_unit(image: np.ndarray) -> tuple[np.ndarray, float]:
    full = 255.0 if image.dtype == np.uint8 else float(np.iinfo(image.dtype).max if image.dtype.kind in "ui" else 1.0)
    return image.astype(np.float64) / full, full


def physics_unroll(rs_image: np.ndarray, events: np.ndarray, timing: RSTiming, target_times_us, *,
                   contrast: float = 0.25) -> list[np.ndarray]:
    """One GS image per target time, same dtype and shape as `rs_image` (mono or HxWx3)."""
    unit, full = _to_unit(rs_image)
    height, width = unit.shape[:2]
    log_rs = np.log(unit + LOG_EPS)
    out = []
    for target in np.atleast_1d(target_times_us):
        delta = contrast * signed_event_sum(events, timing, width, float(target))
        if unit.ndim == 3:
            delta = delta[..., None]
        gs = np.clip(np.exp(log_rs + delta) - LOG_EPS, 0, 1) * full
        # Integer images come back rounded; float images (in [0, 1]) stay as they are.
        out.append(np.rint(gs).astype(rs_image.dtype) if rs_image.dtype.kind in "ui" else gs.astype(rs_image.dtype))
    return out


def estimate_contrast(frame_a: np.ndarray, frame_b: np.ndarray, events: np.ndarray, timing_a: RSTiming,
                      timing_b: RSTiming) -> float:
    """C from two consecutive frames: log(I_b / I_a) per pixel against the events between the row's two times."""
    a, _ = _to_unit(frame_a)
    b, _ = _to_unit(frame_b)
    if a.ndim == 3:
        a, b = a.mean(-1), b.mean(-1)
    counts = np.zeros(a.shape, np.float64)
    row_a = timing_a.row_mid_us()[events["y"].astype(np.intp)]
    row_b = timing_b.row_mid_us()[events["y"].astype(np.intp)]
    t = events["t"].astype(np.float64)
    inside = (t > row_a) & (t <= row_b)
    np.add.at(counts, (events["y"][inside].astype(np.intp), events["x"][inside].astype(np.intp)),
              np.where(events["p"][inside] == 1, 1.0, -1.0))
    change = np.log(b + LOG_EPS) - np.log(a + LOG_EPS)
    usable = (np.abs(counts) >= 1) & (a > 0.05) & (b > 0.05) & (a < 0.95) & (b < 0.95)
    if usable.sum() < 100:
        return 0.25
    c = float(np.sum(change[usable] * counts[usable]) / np.sum(counts[usable] ** 2))
    return float(np.clip(c, 0.05, 1.0))

"""Light steps timed pixel by pixel: for a step that reaches the view's parts at different times.

A monitor refreshes its rows in turn, so a blink reaches the bottom of the board up to ~16 ms after its
top, and a posed board's rows cross the RS rows at a slant: no RS row shows one clean edge, and the
row-by-row steps of `calib.light_steps` find none. Yet every RS pixel whose exposure held the moment its
part of the board switched saw part of it: its level between the two, as a share f of the exposure, says
when (rising: t = mid-exposure + E / 2 - f * E; falling: t = mid-exposure - E / 2 + f * E). The event
pixel that sees the same spot (through the homography) fired its first event of the step then. So each
such pixel is a pair of times, whatever the monitor's scan; a frame's pairs, averaged, are one step for the
same fit as the row steps: its mean time, its mean readout row, its mean event time.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from calib.frame_levels import MIN_LEVEL_SPAN, FrameLevels, frame_levels

__all__ = ["PixelSteps", "pixel_step_times", "rs_pixel_steps"]

_CLEAN = 0.1  # the frames before and after: within this share of the low and high level
_MIN_PIXELS = 30  # RS pixels (and event pixels paired) below this make no step


@dataclass
class PixelSteps:
    """Per step (one frame, one polarity): the frame's mid-exposure base (RS us) and its pixels: RS xy,
    readout row, and when each switched relative to its row's mid-exposure (us)."""

    base_us: np.ndarray
    polarity: np.ndarray
    frame: np.ndarray
    xy: list[np.ndarray] = field(default_factory=list)
    row: list[np.ndarray] = field(default_factory=list)
    shift_us: list[np.ndarray] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.base_us)


def rs_pixel_steps(frames: list, skip: set[int] = frozenset(), levels: FrameLevels | None = None) -> PixelSteps:
    """Every frame (not in `skip`) whose pixels caught a step inside their exposure: low in the frame before,
    high in the frame after (or the reverse), in between in this one. `levels`: `frame_levels(frames)`."""
    out = {k: [] for k in ("base_us", "polarity", "frame", "xy", "row", "shift_us")}
    if len(frames) >= 3:
        levels = levels or frame_levels(frames)
        grays, starts, period = levels.grays, levels.starts_us, levels.period_us
        h = grays[0].shape[0]
        for k in range(1, len(frames) - 1):
            # Both neighbours must be the adjacent frames (no frame dropped between): they bound the moment.
            if k in skip or starts[k + 1] - starts[k - 1] > 2.5 * period:
                continue
            stack = np.stack([grays[j] for j in levels.neighbours(k)])
            lo, span = stack.min(axis=0), np.ptp(stack, axis=0)
            blinking = span > MIN_LEVEL_SPAN
            if blinking.sum() < _MIN_PIXELS:
                continue
            share = [np.where(blinking, (grays[j] - lo) / np.maximum(span, 1e-6), np.nan) for j in (k - 1, k, k + 1)]
            before, now, after = share
            between = (now > _CLEAN) & (now < 1 - _CLEAN)
            exposure = frames[k].exposure_ns / 1e3
            for polarity, mask in ((1, between & (before < _CLEAN) & (after > 1 - _CLEAN)),
                                   (0, between & (before > 1 - _CLEAN) & (after < _CLEAN))):
                # A step lights a band of neighbouring pixels (along the row at least); a pixel on its own
                # in between (noise, a square's blurred edge) is none.
                neighbours = cv2.boxFilter(mask.astype(np.float32), -1, (3, 3), normalize=False)
                y, x = np.nonzero(mask & (neighbours >= 3))
                if len(y) < _MIN_PIXELS:
                    continue
                f = now[y, x].astype(np.float64)
                shift = exposure / 2 - f * exposure if polarity else f * exposure - exposure / 2
                row = (h - 1) - y if frames[k].readout.value == "bottom_to_top" else y
                out["base_us"].append(starts[k] + exposure / 2)
                out["polarity"].append(polarity)
                out["frame"].append(k)
                out["xy"].append(np.stack([x, y], axis=1))
                out["row"].append(row.astype(np.float64))
                out["shift_us"].append(shift)
    return PixelSteps(base_us=np.asarray(out["base_us"], np.float64), polarity=np.asarray(out["polarity"], np.int64),
                      frame=np.asarray(out["frame"], np.int64), xy=out["xy"], row=out["row"],
                      shift_us=out["shift_us"])


def pixel_step_times(cd: np.ndarray, steps: PixelSteps, clock, line_time_us: float, rs_size: tuple[int, int],
                     homography_event_to_rs: np.ndarray, *, window_us: np.ndarray | float,
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each step as the fit takes it: (event us, base us, readout row), NaN where too few pixels pair.

    Each event pixel is paired with the RS pixel it sees (nearest to its centre through the homography): its
    first event of the step's polarity within `window_us` of that RS pixel's moment (through `clock`) is its
    time. Pairs far off the step's median (a noise event first, a pixel on a band's border) are left out; the
    rest give the step's mean event time (+0.5 us: a tick stands for the microsecond after it), and the mean
    base and row of their RS pixels, so that the fit's t_rs = base + L * row is their mean RS time.
    """
    n = len(steps)
    event_us, base_us, rows = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
    window = np.broadcast_to(np.asarray(window_us, np.float64), (n,))
    t = cd["t"]
    w, h = rs_size
    index = np.full((h, w), -1, np.int64)
    for i in range(n):
        x, y = steps.xy[i][:, 0], steps.xy[i][:, 1]
        moment_rs = steps.base_us[i] + steps.shift_us[i] + line_time_us * steps.row[i]
        predicted = clock.event_us(moment_rs)
        lo, hi = np.searchsorted(t, [predicted.min() - window[i], predicted.max() + window[i]])
        burst = cd[lo:hi]
        burst = burst[burst["p"] == steps.polarity[i]]
        if len(burst) < _MIN_PIXELS:
            continue
        index[y, x] = np.arange(len(x))
        ev_xy = np.stack([burst["x"], burst["y"]], axis=1).astype(np.float64)[None]
        rs = np.rint(cv2.perspectiveTransform(ev_xy, homography_event_to_rs)[0]).astype(np.int64)
        inside = (rs[:, 0] >= 0) & (rs[:, 0] < w) & (rs[:, 1] >= 0) & (rs[:, 1] < h)
        which = np.full(len(burst), -1, np.int64)
        which[inside] = index[rs[inside, 1], rs[inside, 0]]
        index[y, x] = -1
        near = which >= 0
        near[near] &= np.abs(burst["t"][near] - predicted[which[near]]) <= window[i]
        burst, which = burst[near], which[near]
        pixel = burst["y"].astype(np.int64) * 65536 + burst["x"]
        _, first = np.unique(pixel, return_index=True)  # events are in time order: the first per pixel
        if len(first) < _MIN_PIXELS:
            continue
        u, j = burst["t"][first].astype(np.float64), which[first]
        d = u - predicted[j]
        median = float(np.median(d))
        spread = 1.4826 * float(np.median(np.abs(d - median)))
        keep = np.abs(d - median) <= max(3.0 * spread, 2.0)
        if keep.sum() < _MIN_PIXELS:
            continue
        event_us[i] = float(np.mean(u[keep])) + 0.5
        base_us[i] = steps.base_us[i] + float(np.mean(steps.shift_us[i][j[keep]]))
        rows[i] = float(np.mean(steps.row[i][j[keep]]))
    return event_us, base_us, rows

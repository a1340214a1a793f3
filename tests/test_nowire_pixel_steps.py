"""A light step that no RS row shows as one edge (a monitor scanning its blink while the RS rows read out, a posed
board) is timed pixel by pixel: each RS pixel that caught it inside its exposure against the event pixel that sees
the same spot (`calib.pixel_steps`). Small synthetic frames, so it runs in the fast suite."""

from __future__ import annotations

import numpy as np

from calib.pixel_steps import pixel_step_times, rs_pixel_steps
from calib.time_sync import SyncMethod, SyncResult
from drivers.events import EVENT_DTYPE
from drivers.interface import RSFrame

W, H, LINE_US, EXPOSURE_US, PERIOD_US = 120, 80, 20.0, 200.0, 50_000.0
BOARD = slice(20, 100)


def _switch_us(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """When each spot of the board lights (RS clock): scanned down the rows, and slanted along them (posed)."""
    return 90_900.0 + 250.0 * y + 12.0 * (x - 60)


def _frames() -> list[RSFrame]:
    y, x = np.mgrid[0:H, 0:W].astype(np.float64)
    switch = _switch_us(x, y)
    frames = []
    for k in range(5):
        start = k * PERIOD_US + LINE_US * y  # each row's exposure start
        lit = np.clip((start + EXPOSURE_US - switch) / EXPOSURE_US, 0.0, 1.0)
        image = np.full((H, W), 0.05)
        image[:, BOARD] = 0.1 + 0.8 * lit[:, BOARD]
        frames.append(RSFrame(image=np.rint(255 * image).astype(np.uint8), pixel_format="mono8", bit_depth=8,
                              frame_id=k, exposure_start_ns=round(k * PERIOD_US * 1e3),
                              exposure_ns=round(EXPOSURE_US * 1e3), line_time_ns=round(LINE_US * 1e3)))
    return frames


def _events(offset_us: float) -> np.ndarray:
    """The event pixels (the same grid as the RS pixels here) fire when their spot lights, on a clock offset_us
    behind the RS clock, in whole microseconds."""
    y, x = np.mgrid[0:H, BOARD.start:BOARD.stop]
    t = np.floor(_switch_us(x, y) - offset_us).ravel()
    cd = np.zeros(len(t), EVENT_DTYPE)
    cd["x"], cd["y"], cd["p"], cd["t"] = x.ravel(), y.ravel(), 1, t
    return np.sort(cd, order="t")


def test_a_scanned_blink_is_timed_pixel_by_pixel_to_a_microsecond():
    frames = _frames()
    steps = rs_pixel_steps(frames)
    assert list(steps.frame) == [2] and list(steps.polarity) == [1]  # the frame whose readout caught the blink
    rows = steps.xy[0][:, 1]
    assert np.ptp(rows) >= 3  # the slant spreads it over several rows: no single row edge
    offset = 1234.0
    clock = SyncResult(1.0, offset, SyncMethod.LIGHT_STEPS).clock  # t_rs = t_event + offset
    event_us, base_us, row = pixel_step_times(_events(offset), steps, clock, LINE_US, (W, H), np.eye(3),
                                              window_us=500.0)
    assert np.isfinite(event_us).all()
    # The pairs' mean RS moment (base + L * row, as the fit takes it) and their mean event time agree.
    assert abs(base_us[0] + LINE_US * row[0] - (event_us[0] + offset)) < 1.0


def test_frames_without_a_step_inside_their_exposures_give_no_pixel_step():
    frames = _frames()
    steps = rs_pixel_steps(frames, skip={2})  # the frame that caught it is timed elsewhere (a row edge)
    assert len(steps) == 0
    still = [RSFrame(**{**vars(f), "image": frames[0].image}) for f in frames]
    assert len(rs_pixel_steps(still)) == 0

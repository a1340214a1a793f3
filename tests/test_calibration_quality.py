"""The calibration quality verdict from board views and sync residuals (calib.quality), on synthetic views."""

from __future__ import annotations

import numpy as np

from calib.quality import BoardView, assess_quality
from calib.time_sync import SyncMethod, SyncResult

RS, EV = (640, 360), (320, 240)
# The event sensor sees the RS field at half size, mirrored: event x = (639 - rs x) / 2, y = rs y * 2 / 3.
H_EVENT_TO_RS = np.linalg.inv(np.array([[-0.5, 0, 319.5], [0, 2 / 3, 0], [0, 0, 1]]))


def _view(t_us: float, centre: tuple[float, float], noise_px: float = 0.0, seed: int = 0) -> BoardView:
    rng = np.random.default_rng(seed)
    gx, gy = np.meshgrid(np.arange(-3, 4) * 15.0, np.arange(-2, 3) * 15.0)
    rs = np.stack([gx.ravel() + centre[0], gy.ravel() + centre[1]], axis=1)
    ev = np.stack([(639 - rs[:, 0]) / 2, rs[:, 1] * 2 / 3], axis=1) + rng.normal(0, noise_px, rs.shape)
    return BoardView(t_us, [int(t_us // 50_000)], np.arange(len(rs)), ev, rs)


def _pose(k: int, centre, blinks: int = 3, noise_px: float = 0.05) -> list[BoardView]:
    return [_view(1e6 * k + 250_000 * b, centre, noise_px, seed=10 * k + b) for b in range(blinks)]


def _sync(residuals_us, times_us=None) -> SyncResult:
    r = np.asarray(residuals_us, float)
    return SyncResult(scale=1.0, offset_us=0.0, method=SyncMethod.TRIGGERS, pairs=len(r),
                      residual_rms_us=float(np.sqrt(np.mean(r ** 2))), residuals_us=r.tolist(),
                      residual_times_us=list(times_us if times_us is not None else np.arange(len(r)) * 5e4))


class _Line:
    edges_used = 60


CENTRES = [(160, 90), (480, 90), (160, 270), (480, 270), (320, 180), (320, 90)]


def test_views_over_the_whole_field_are_complete():
    views = [v for k, c in enumerate(CENTRES) for v in _pose(k, c)]
    q = assess_quality(views, H_EVENT_TO_RS, RS, EV, sync=_sync(np.random.default_rng(1).normal(0, 1, 100)),
                       line=_Line())
    assert q.complete and q.verdict.startswith("complete: board corners in every quarter of both sensors, 6 poses")
    assert [p.views for p in q.poses] == [3] * 6 and all(p.rms_px < 0.2 for p in q.poses)
    assert [p.where for p in q.poses[:4]] == ["top-left", "top-right", "bottom-left", "bottom-right"]
    assert q.coverage["RS camera"]["covered_pct"] > 50 and len(q.sync["by_time"]) == 10
    assert q.to_dict()["complete"] is True


def test_a_missing_quarter_is_named_in_both_sensors():
    centres = [(160, 90), (480, 90), (480, 270), (320, 90), (480, 180)]  # none reaches the lower left
    views = [v for k, c in enumerate(centres) for v in _pose(k, c)]
    q = assess_quality(views, H_EVENT_TO_RS, RS, EV, sync=_sync([0.5, -0.5, 0.2]), line=_Line())
    assert q.redo == ["no board corners in the bottom-left quarter of the RS camera: add a pose there",
                      "no board corners in the bottom-right quarter of the event sensor: add a pose there"]
    assert q.verdict.startswith("redo: no board corners in the bottom-left quarter of the RS camera")


def test_a_pose_that_moved_while_lit_is_the_one_to_redo():
    views = [v for k, c in enumerate(CENTRES) for v in _pose(k, c, noise_px=2.0 if k == 2 else 0.05)]
    q = assess_quality(views, H_EVENT_TO_RS, RS, EV, sync=_sync([0.1, 0.2, -0.1]), line=_Line())
    assert len(q.redo) == 1 and q.redo[0].startswith("pose 3 (bottom-left, 2.0 to 2.5 s into the board views) is off")


def test_few_poses_an_unmeasured_line_time_and_sync_outliers_are_said():
    views = _pose(0, (160, 90)) + _pose(1, (480, 270)) + _pose(2, (480, 90)) + _pose(3, (160, 270))[:1]
    residuals = np.r_[np.random.default_rng(2).normal(0, 1, 60), 40.0]
    q = assess_quality(views[:7], H_EVENT_TO_RS, RS, EV, sync=_sync(residuals), line=None)
    text = " | ".join(q.redo)
    assert "only 3 board poses" in text and "no line time was measured" in text
    assert "1 of 61 sync pairs are outliers (up to 40.0 us" in text
    assert not assess_quality([], None, RS, EV).complete


def test_a_coarse_clock_is_a_thing_to_redo_with_its_reason():
    views = [v for k, c in enumerate(CENTRES) for v in _pose(k, c)]
    sync = SyncResult(scale=1.0, offset_us=0.0, method=SyncMethod.BANDS)
    q = assess_quality(views, H_EVENT_TO_RS, RS, EV, sync=sync, line=_Line(),
                       sync_notes=("no light-step sync (too few steps); the clock is from bands only",))
    assert q.redo == ["the clock is from bands only, good to 0.2 ms at best, not microseconds (no light-step sync "
                      "(too few steps); the clock is from bands only): wire ExposureActive to Trigger In, or record "
                      "the blinking board and LED again"]

"""The calibration quality verdict from board views and sync residuals (calib.quality), on synthetic views."""

from __future__ import annotations

import numpy as np
import pytest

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


# --- what a session cannot support, and what a rig cannot reach (issue 30) -------------------------------------
def _board_view(t_us: float, origin, square_rs: float, h_event_to_rs: np.ndarray, noise_px: float, rng,
                cols=range(8), rows=range(5)) -> BoardView:
    """A 9x6 ChArUco board's inner corners (ids row * 8 + column) at `origin`, squares of `square_rs` RS px."""
    ids = np.array([r * 8 + c for r in rows for c in cols])
    rs = np.array([[origin[0] + square_rs * (i % 8), origin[1] + square_rs * (i // 8)] for i in ids], float)
    p = np.linalg.inv(h_event_to_rs) @ np.vstack([rs.T, np.ones(len(rs))])
    ev = (p[:2] / p[2]).T + rng.normal(0, noise_px, rs.shape)
    return BoardView(t_us, [int(t_us // 50_000)], ids, ev, rs)


def _truth_rms(h_fit: np.ndarray, h_true: np.ndarray, size) -> float:
    gx, gy = np.meshgrid(np.linspace(0, size[0] - 1, 33), np.linspace(0, size[1] - 1, 19))
    p = np.stack([gx.ravel(), gy.ravel(), np.ones(gx.size)])
    q = np.linalg.inv(h_true) @ p
    back = h_fit @ (q / q[2])
    return float(np.sqrt(np.mean(np.sum((back[:2] / back[2] - p[:2]) ** 2, axis=0))))


def test_a_homography_from_a_few_corners_of_one_pose_is_refused_with_its_reason():
    # Issue 30's rig 15: 8 corners of one pose (a coarse event sensor) fitted a homography 72.9 px off,
    # and the file kept it. Here too the fit to them is far off, and it is refused, saying why.
    from calib.homography import fit_homography
    from calib.quality import trust_homography

    rng = np.random.default_rng(3)
    views = [_board_view(2e5 * b, (200, 100), 30.0, H_EVENT_TO_RS, 0.15, rng, cols=(2, 5), rows=(0, 1))
             for b in range(2)]
    fit = fit_homography([(v.event_xy, v.rs_xy) for v in views])
    assert _truth_rms(fit.homography_event_to_rs, H_EVENT_TO_RS, RS) > 1.0  # the silent wrong number
    trust = trust_homography(views, fit.homography_event_to_rs, RS)
    assert trust.corners == 4 and trust.poses == 1
    assert trust.refused.startswith("only 4 board corners from 1 pose(s)")
    q = assess_quality(views, fit.homography_event_to_rs, RS, EV, line=_Line(), trust=trust)
    assert q.refused == {"homography": trust.refused} and "homography REFUSED (only 4 board corners" in q.verdict
    assert q.to_dict()["refused"]["homography"] == trust.refused


def test_the_expected_homography_error_is_measured_from_the_views_and_follows_the_truth():
    from calib.homography import fit_homography
    from calib.quality import trust_homography

    rng = np.random.default_rng(4)
    origins = [(20, 20), (400, 20), (20, 250), (400, 250), (200, 130), (300, 60)]
    field = [_board_view(1e6 * k + 2e5 * b, o, 28.0, H_EVENT_TO_RS, 0.1, rng) for k, o in enumerate(origins)
             for b in range(3)]
    patch = [_board_view(2e5 * b, (250, 150), 12.0, H_EVENT_TO_RS, 0.1, rng) for b in range(3)]
    for views, low, high in ((field, 0.0, 0.2), (patch, 0.2, REFUSE_PX_OR_MORE)):
        fit = fit_homography([(v.event_xy, v.rs_xy) for v in views])
        trust = trust_homography(views, fit.homography_event_to_rs, RS)
        truth = _truth_rms(fit.homography_event_to_rs, H_EVENT_TO_RS, RS)
        assert low < trust.expected_px < high and truth / 3 < trust.expected_px < 3 * truth
    assert trust.refused and "expected" in trust.refused  # the patch: 40 corners, but all in 7% of the frame


REFUSE_PX_OR_MORE = np.inf


def test_a_sub_event_pixel_target_and_a_coarse_event_sensor_are_named_from_the_views():
    from calib.homography import fit_homography

    rng = np.random.default_rng(5)
    origins = [(20, 20), (400, 20), (20, 250), (400, 250), (200, 130), (300, 60)]
    views = [_board_view(1e6 * k, o, 40.0, H_EVENT_TO_RS, 0.05, rng, cols=range(5), rows=range(3))
             for k, o in enumerate(origins)]
    fit = fit_homography([(v.event_xy, v.rs_xy) for v in views])
    q = assess_quality(views, fit.homography_event_to_rs, RS, EV, line=_Line())
    assert [(lim.name, lim.part) for lim in q.limits] == [("sub-event-pixel target", "homography")]
    assert q.expected["event_px_per_rs_px"] == pytest.approx(np.sqrt(0.5 * 2 / 3), abs=0.01)
    sub = q.limits[0]
    assert sub.reason.startswith("0.58 event px per RS px") and "0.2 RS px is 0.12 event px" in sub.reason
    assert "RS px (" in sub.expect and "event px) over the RS frame" in sub.expect and "LIMITED by the rig" in q.verdict
    # 25 RS px squares at 0.58 event px per RS px: 12.5 to 16.7 event px, under the 20 the board needs in the events;
    # found in one pose only (as a coarse sensor does), no homography from it.
    few = [_board_view(2e5 * b, (200, 100), 25.0, H_EVENT_TO_RS, 0.15, rng, cols=(2, 5), rows=(0, 1))
           for b in range(2)]
    fit = fit_homography([(v.event_xy, v.rs_xy) for v in few])
    q = assess_quality(few, fit.homography_event_to_rs, RS, EV, line=_Line())
    assert [lim.name for lim in q.limits] == ["coarse event sensor"] and "homography" in q.refused
    assert 12.5 <= q.expected["square_event_px"] <= 16.7  # 0.5 event px per RS px across, 0.67 down
    assert " event px per RS px: events 320x240 behind RS 640x360), under the 20" in q.limits[0].reason
    assert q.limits[0].expect.startswith("no homography from this board")
    # Never seen in the events: the bound from the sizes, and the board's squares measured in the RS frames.
    q = assess_quality([], None, RS, EV, line=_Line(), rs_square_px=30.0)
    assert [lim.name for lim in q.limits] == ["coarse event sensor"]
    assert q.limits[0].reason.startswith("board squares of 15 event px (at most 0.50 event px per RS px")
    fine = np.diag([1 / 0.95, 1 / 0.95, 1.0])  # 0.95 event px per RS px: the target is within reach
    views = [_board_view(1e6 * k, o, 40.0, fine, 0.05, rng, cols=range(5), rows=range(3))
             for k, o in enumerate(origins)]
    fit = fit_homography([(v.event_xy, v.rs_xy) for v in views])
    assert assess_quality(views, fit.homography_event_to_rs, RS, (640, 360), line=_Line()).limits == []
    assert assess_quality([], None, RS, (640, 360), line=_Line(), rs_square_px=30.0).limits == []


def test_a_sync_limit_is_named_only_where_the_session_expects_to_miss_and_says_what_makes_it_so():
    views = [v for k, c in enumerate(CENTRES) for v in _pose(k, c)]
    rng = np.random.default_rng(6)
    t = np.sort(rng.uniform(0, 7e6, 80))
    sync = SyncResult(scale=1.0, offset_us=0.0, method=SyncMethod.LIGHT_STEPS, pairs=80, residuals_us=
                      rng.normal(0, 1.0, 80).tolist(), residual_times_us=t.tolist(), steps={"board": 40, "led": 40})
    blinks = np.arange(0, 3e6, 1.25e5)
    scanning = {"times": blinks, "spans": (blinks - 1000, blinks + 17_000)}
    # Steps over 7 s time the clock well within the targets: a scanning monitor alone names nothing.
    q = assess_quality(views, H_EVENT_TO_RS, RS, EV, sync=sync, line=_Line(), board_bursts=scanning,
                       span_us=(0.0, 7e6))
    assert [lim.name for lim in q.limits if lim.part != "homography"] == []
    assert q.expected["monitor_scan_ms"] == 18.0 and 0.0 < q.expected["clock_us"] < 5.0
    # Steps only in the last second (the LED's), a few us apart: the drift over 7 s is not timed.
    late = np.sort(rng.uniform(6e6, 7e6, 80))
    loose = SyncResult(scale=1.0, offset_us=0.0, method=SyncMethod.LIGHT_STEPS, pairs=80, residual_rms_us=3.0,
                       residuals_us=rng.normal(0, 3.0, 80).tolist(), residual_times_us=late.tolist(),
                       steps={"board": 2, "led": 78})
    q = assess_quality(views, H_EVENT_TO_RS, RS, EV, sync=loose, line=_Line(), board_bursts=scanning,
                       span_us=(0.0, 7e6))
    named = {lim.name: lim for lim in q.limits if lim.part != "homography"}
    assert sorted(named) == ["scanning monitor"]
    reason = named["scanning monitor"].reason
    assert "2 board steps and 78 LED edges paired" in reason and "scans each blink over 18 ms" in reason
    assert q.expected["drift_ppm"] > 0.5 and "drift within" in named["scanning monitor"].expect
    q = assess_quality(views, H_EVENT_TO_RS, RS, EV, sync=loose, line=_Line(), board_bursts={
        "times": blinks, "spans": (blinks - 2500, blinks + 2500)}, span_us=(0.0, 7e6))
    assert [lim.name for lim in q.limits if lim.part != "homography"] == ["short board phase"]
    assert "board blinks over 2.9 s" in q.limits[-1].reason
    blinks = np.arange(0, 6e6, 1.25e5)
    still = {"times": blinks, "spans": (blinks - 2500, blinks + 2500)}
    q = assess_quality(views, H_EVENT_TO_RS, RS, EV, sync=loose, line=_Line(), board_bursts=still, span_us=(0.0, 7e6))
    assert [lim.name for lim in q.limits if lim.part != "homography"] == ["few board steps"]
    q = assess_quality(views, H_EVENT_TO_RS, RS, EV, sync=sync, line=_Line(), board_bursts=still)
    assert [lim.name for lim in q.limits if lim.part != "homography"] == []
    wired = SyncResult(scale=1.0, offset_us=0.0, method=SyncMethod.TRIGGERS, pairs=80,
                       residuals_us=sync.residuals_us, residual_times_us=sync.residual_times_us)
    q = assess_quality(views, H_EVENT_TO_RS, RS, EV, sync=wired, line=_Line(), board_bursts=scanning)
    assert [lim.name for lim in q.limits if lim.part != "homography"] == []  # the wire times the clock

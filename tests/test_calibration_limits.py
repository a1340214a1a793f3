"""A rig that cannot reach issue 30's targets says so: `rig calibrate all` names the limit, from the session's own
measurements, in its summary and in the calibration file, with the accuracy the rig can expect (small fixed rigs)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from calib import load
from calib.quality import TARGETS
from drivers.sim import ClockModel, EventCameraConfig, RSCameraConfig, SceneConfig, SimConfig, SimRig, SyncConfig
from rig.cli import main
from rig.simulate import simulate_session


def _calibrate(tmp_path, capsys, config: SimConfig, seconds: float) -> tuple[str, dict]:
    path, out = tmp_path / "cal.mcap", tmp_path / "calib.json"
    simulate_session(path, config, seconds, truth_per_frame=0)
    assert main(["-q", "calibrate", "all", str(path), "--out", str(out), "--no-plots"]) == 0
    return capsys.readouterr().out, json.loads(out.read_text())


@pytest.mark.slow
def test_an_event_sensor_too_coarse_for_the_board_is_named_not_a_silent_homography(tmp_path, capsys):
    # 0.3 event px per RS px: the 9x6 board's squares are about 10 event px, and the events never show it.
    config = SimConfig(rs=RSCameraConfig(width=640, height=360, exposure_ns=150_000, line_time_ns=30_000),
                       events=EventCameraConfig(width=320, height=240, scale=0.3), clock=ClockModel(drift_ppm=20.0),
                       scene=SceneConfig(name="calibration", pose_s=0.5), sync=SyncConfig(enabled=False), seed=5)
    printed, data = _calibrate(tmp_path, capsys, config, 4.0)
    assert "homography_event_to_rs" not in data  # nothing written for it, and the reason is given
    limits = {lim["name"]: lim for lim in data["quality"]["limits"]}
    assert limits["coarse event sensor"]["part"] == "homography"
    assert "(at most 0.50 event px per RS px: events 320x240 behind RS 640x360), under the 20" in \
        limits["coarse event sensor"]["reason"]
    assert "limit: coarse event sensor (homography): board squares of " in printed
    assert "LIMITED by the rig: coarse event sensor" in data["quality"]["verdict"]


@pytest.mark.slow
def test_a_scanning_monitor_is_timed_pixel_by_pixel_and_its_expectation_bounds_the_truth(tmp_path, capsys):
    # A monitor that scans each blink over 16 ms, poses of 0.5 s: no RS row shows a clean edge of the board's
    # blinks, so they are timed pixel by pixel (calib.pixel_steps); a limit is named only where the session's
    # own expectation misses a target.
    config = SimConfig(rs=RSCameraConfig(width=480, height=270, exposure_ns=150_000, line_time_ns=30_000),
                       events=EventCameraConfig(width=480, height=270, scale=0.95), clock=ClockModel(drift_ppm=20.0),
                       scene=SceneConfig(name="calibration", pose_s=0.5, monitor_scan_s=0.016),
                       sync=SyncConfig(enabled=False), seed=5)
    printed, data = _calibrate(tmp_path, capsys, config, 4.0)
    quality = data["quality"]
    expected = quality["expected"]
    assert expected["monitor_scan_ms"] >= 15 and expected["board_phase_s"] < 5
    assert data["residuals"]["sync"]["steps"]["board"] >= 4  # the scanned blinks are in the fit
    calibration = load(tmp_path / "calib.json")
    t_event = config.clock.ev_us(np.linspace(0.0, 4.0, 41))
    drift_error = abs(calibration.clock.drift_ppm - 20.0)
    clock_error = float(np.abs(calibration.clock.rs_us(t_event) - config.clock.event_to_rs.rs_us(t_event)).max())
    assert clock_error <= TARGETS["clock_us"] and drift_error <= TARGETS["drift_ppm"]
    # What the verdict expects is the session's own 3-sigma estimate: at or above the truth it never saw.
    assert clock_error <= expected["clock_us"] <= 5 * max(clock_error, 1.0)
    assert drift_error <= expected["drift_ppm"] <= 5 * max(drift_error, 0.1)
    timed = [lim for lim in quality["limits"] if lim["part"] in ("clock", "drift")]
    assert bool(timed) == (expected["clock_us"] > TARGETS["clock_us"] or expected["drift_ppm"] > TARGETS["drift_ppm"])
    from rig.demo import calibration_errors

    homography = calibration_errors(calibration, SimRig(config))["homography_rms_px"]
    assert homography / 2 <= expected["expected_px"] <= 2 * homography


def test_the_quality_page_shows_a_refused_part_and_the_rig_s_limits(tmp_path):
    from calib.quality import CalibrationQuality, Limit
    from rig.calibration_report import write_quality_page

    quality = CalibrationQuality(coverage={}, refused={"homography": "only 4 board corners from 1 pose(s)"},
                                 limits=[Limit("coarse event sensor", "homography", "board squares of 15 event px",
                                               "no homography from this board")])
    page = write_quality_page(tmp_path / "calib.json", quality).read_text()
    assert "homography refused, not written: only 4 board corners from 1 pose(s)" in page
    assert "Limited by the rig:" in page and "coarse event sensor (homography): board squares of 15 event px" in page
    assert "Redo before you rely on it" in page  # a refused part is never "Good."

"""Rig calibration against simulated truth: sync, line time, homography, the file, the command line."""

from __future__ import annotations

import dataclasses
import json

import cv2
import numpy as np
import pytest

import drivers
from calib import Calibration, load, save
from calib import calibrate as cal
from calib.errors import CalibrationError
from calib.line_time import led_edges, line_time_from_led
from calib.time_sync import refine_sync_per_pixel, sync_from_content, sync_from_triggers
from drivers.interface import ReadoutDirection, decode_packets
from drivers.sim import ClockModel, EventCameraConfig, RSCameraConfig, SceneConfig, SimConfig, SimRig, SyncConfig
from rig.cli import main
from rig.simulate import simulate_session


def _truth_rs_us(clock: ClockModel, t_event_us: float) -> float:
    return float(clock.event_to_rs.rs_us(t_event_us))


def _simulate(config: SimConfig, seconds: float):
    rig = SimRig(config)
    frames = list(rig.frames(seconds))
    decoded = list(decode_packets(rig.event_packets(seconds)))
    return rig, frames, np.concatenate([d.cd for d in decoded]), np.concatenate([d.triggers for d in decoded])


def test_sync_from_triggers_with_drops_meets_the_targets():
    clock = ClockModel(ev_offset_us=16_600_000, drift_ppm=-43.0)
    config = SimConfig(rs=RSCameraConfig(width=160, height=96, fps=50, line_time_ns=50_000, exposure_ns=500_000),
                       events=EventCameraConfig(width=150, height=100), scene=SceneConfig(name="static"),
                       clock=clock, sync=SyncConfig(jitter_us=1.0, drop_trigger_prob=0.05), seed=11)
    rig, frames, _, triggers = _simulate(config, 4.0)
    frames = frames[:57] + frames[58:]  # and one frame lost on the way to the host
    result = sync_from_triggers(np.array([f.exposure_start_ns for f in frames]),
                                np.array([f.frame_id for f in frames]), triggers)
    mid = clock.ev_us(2.0)
    offset_error = abs(result.scale * mid + result.offset_us - _truth_rs_us(clock, mid))
    drift_error = abs(result.drift_ppm - clock.drift_ppm)
    print(f"\nsync from triggers: offset error {offset_error:.2f} us, drift error {drift_error:.3f} ppm, "
          f"{result.pairs} pairs, {len(result.unpaired_frames)} unpaired frames, RMS {result.residual_rms_us:.2f} us")
    assert offset_error <= 10 and drift_error <= 1
    n_frames = rig.frame_count(4.0)
    assert result.pairs >= 0.9 * n_frames and 57 not in [f.frame_id for f in frames]
    assert abs(result.exposure_active_us - config.rs.exposure_ns / 1e3) < 5


def test_sync_needs_triggers_that_match_frames():
    frames_ns = np.arange(20) * 50_000_000
    triggers = np.zeros(3, drivers.TRIGGER_DTYPE)
    with pytest.raises(CalibrationError, match="at least 3 frames and 3 rising"):
        sync_from_triggers(frames_ns, np.arange(20), triggers)


# Slow motion: "a few ms at worst" (refine_sync_per_pixel); 3.2 ms here since the objects are cut from the
# background's own texture (less contrast at their edges than the other photographs they were cut from before).
@pytest.mark.parametrize("scene, speed, seconds, fine_limit_us", [("objects", 400, 2.0, 4000),
                                                                     ("translate", 1500, 1.0, 1000)])
@pytest.mark.slow
def test_content_based_sync_without_triggers(scene, speed, seconds, fine_limit_us):
    config = SimConfig(rs=RSCameraConfig(width=320, height=180), events=EventCameraConfig(width=320, height=180),
                       scene=SceneConfig(name=scene, speed=speed), sync=SyncConfig(enabled=False), seed=2)
    rig, frames, cd, triggers = _simulate(config, seconds)
    assert len(triggers) == 0
    coarse = sync_from_content(frames, cd["t"], cd["y"], event_height=180)
    fine = refine_sync_per_pixel(frames, cd, np.linalg.inv(rig.event_from_rs), (320, 180), coarse)
    mid = config.clock.ev_us(seconds / 2)
    truth = _truth_rs_us(config.clock, mid) - mid
    coarse_error, fine_error = abs(coarse.offset_us - truth), abs(fine.offset_us - truth)
    print(f"\ncontent-based sync, {scene} at {speed} px/s: offset error {coarse_error / 1000:.2f} ms by row bands, "
          f"{fine_error / 1000:.2f} ms pixel by pixel with the homography (target 1 ms)")
    assert coarse_error < 50_000 and fine_error <= fine_limit_us  # 1 ms holds for fast motion only (hysteresis)


def test_line_time_from_blinking_led():
    line_ns = 37_300
    config = SimConfig(rs=RSCameraConfig(width=320, height=240, line_time_ns=line_ns, exposure_ns=150_000),
                       events=EventCameraConfig(width=320, height=240), scene=SceneConfig(name="led"), seed=3)
    _, frames, cd, triggers = _simulate(config, 1.0)
    sync = sync_from_triggers(np.array([f.exposure_start_ns for f in frames]),
                              np.array([f.frame_id for f in frames]), triggers)
    times, polarity = led_edges(cd)
    # The camera reports a wrong line time: the measurement must not follow it, and says so.
    reported = [dataclasses.replace(f, line_time_ns=round(line_ns * 1.04)) for f in frames]
    result = line_time_from_led(reported, sync.scale * times + sync.offset_us, polarity)
    error = abs(result.line_time_us / (line_ns / 1e3) - 1)
    print(f"\nline time: {result.line_time_us:.4f} us, error {error:.4%}, from {result.edges_used} edges")
    assert error <= 0.002
    assert result.disagreement == pytest.approx(1 / 1.04 - 1, abs=0.003)


@pytest.fixture(scope="module")
def calibration_session(tmp_path_factory):
    """The demo's calibration session (its rig, seed and length), so its figures are what this file checks."""
    from rig.demo import CALIBRATION_RIG, CALIBRATION_SECONDS

    path = tmp_path_factory.mktemp("cal") / "calibration.mcap"
    simulate_session(path, CALIBRATION_RIG, CALIBRATION_SECONDS, truth_per_frame=0)
    return path, SimRig(CALIBRATION_RIG)


def test_homography_meets_the_target_with_the_mirror_flip(calibration_session):
    path, rig = calibration_session
    data = cal.load_session_data(path)
    sync = cal.calibrate_sync(data)
    result, used = cal.calibrate_homography(data, sync)
    assert result.mirrored and np.linalg.det(rig.event_from_rs[:2, :2]) < 0
    # Transfer error: RS point -> true event pixel -> our homography -> RS point, over the field the
    # board poses covered (where a calibration can promise anything) and, for the record, the frame.
    gx, gy = np.meshgrid(np.linspace(0, 639, 65), np.linspace(0, 359, 37))
    p = np.stack([gx.ravel(), gy.ravel(), np.ones(gx.size)])
    q = rig.event_from_rs @ p
    back = result.homography_event_to_rs @ (q / q[2])
    err2 = np.sum((back[:2] / back[2] - p[:2]) ** 2, axis=0)
    hull = cv2.convexHull(result.points_rs.astype(np.float32))
    covered = np.array([cv2.pointPolygonTest(hull, (float(x), float(y)), False) >= 0 for x, y in p[:2].T])
    rms_covered, rms_frame = float(np.sqrt(err2[covered].mean())), float(np.sqrt(err2.mean()))
    print(f"\nhomography: transfer RMS {rms_covered:.3f} px over the board-covered field "
          f"({covered.mean():.0%} of the frame), {rms_frame:.3f} px over the whole frame; "
          f"{result.inliers} corners from {len(used)} views")
    assert rms_covered <= 0.2 and rms_frame <= 0.2


# Issue 21's targets without a trigger wire, on rigs no other test uses (fixed seeds of their own):
# drift up to +-50 ppm, event sensors from 640x360 to 1280x720, RS line times from 10 to 50 us. The
# short line times are the hard ones for the line time: a 3.6 ms readout (10 us) catches one or two
# LED edges per frame, so the LED phase's ~25 edges must cover the rows between them.
NO_WIRE_RIGS = [pytest.param(2, -20.0, 40.0, (640, 360), id="-20ppm-40us-640x360"),
                pytest.param(13, -50.0, 26.0, (1280, 720), id="-50ppm-26us-1280x720"),
                pytest.param(29, 50.0, 50.0, (960, 540), id="+50ppm-50us-960x540"),
                pytest.param(37, 30.0, 10.0, (640, 360), id="+30ppm-10us-640x360"),
                pytest.param(17, -50.0, 15.0, (1280, 720), id="-50ppm-15us-1280x720")]


@pytest.mark.slow
@pytest.mark.parametrize("seed, drift_ppm, line_us, event_size", NO_WIRE_RIGS)
def test_calibrate_all_without_trigger_wire(tmp_path, capsys, seed, drift_ppm, line_us, event_size):
    # No ExposureActive wire: every light step (board blinks, LED edges) seen as a band edge in the
    # frames and a burst in the events gives offset, drift and line time in one fit.
    path = tmp_path / "untriggered.mcap"
    config = SimConfig(rs=RSCameraConfig(exposure_ns=150_000, line_time_ns=round(line_us * 1000)),
                       events=EventCameraConfig(width=event_size[0], height=event_size[1]),
                       clock=ClockModel(drift_ppm=drift_ppm), scene=SceneConfig(name="calibration"),
                       sync=SyncConfig(enabled=False), seed=seed)
    simulate_session(path, config, 7.0, truth_per_frame=0)
    out = tmp_path / "calib.json"
    assert main(["calibrate", "all", str(path), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "sync (light steps)" in printed and "board blinks" in printed
    calibration = load(out)
    truth = config.clock.event_to_rs
    t_event = config.clock.ev_us(np.linspace(0.0, 7.0, 71))
    clock_error = float(np.abs(calibration.clock.rs_us(t_event) - truth.rs_us(t_event)).max())
    drift_error = abs(calibration.clock.drift_ppm - drift_ppm)
    line_error = abs(calibration.line_time_us / line_us - 1)
    from rig.demo import calibration_errors

    homography = calibration_errors(calibration, SimRig(config))["homography_rms_px"]
    sync = calibration.extra["residuals"]["sync"]
    print(f"\nwithout the wire ({drift_ppm:+.0f} ppm, {line_us:.0f} us, events {event_size[0]}x{event_size[1]}): "
          f"clock error {clock_error:.1f} us at most over the 7 s, drift {drift_error:.3f} ppm off, line time "
          f"{line_error:.4%} off, homography {homography:.3f} px RMS; {sync['pairs']} light steps {sync['steps']}, "
          f"residual RMS {sync['residual_rms_us']:.2f} us")
    assert clock_error <= 100 and drift_error <= 2 and line_error <= 5e-4 and homography <= 0.2
    assert out.with_suffix(".sync.png").stat().st_size > 1000


@pytest.mark.slow
def test_calibrate_all_end_to_end(calibration_session, tmp_path, capsys):
    path, rig = calibration_session
    out = tmp_path / "calib.json"
    assert main(["calibrate", "all", str(path), "--out", str(out)]) == 0
    calibration = load(out)
    data = json.loads(out.read_text())
    assert {"version", "rs_size", "event_size", "homography_event_to_rs", "clock", "line_time_us"} <= set(data)
    assert data["rs_size"] == [640, 360] and data["event_size"] == [640, 360]
    assert abs(calibration.line_time_us - 40.0) / 40.0 <= 0.002
    for name in ("sync", "line_time", "homography"):
        assert out.with_suffix(f".{name}.png").stat().st_size > 1000
    printed = capsys.readouterr().out
    assert "sync (triggers)" in printed and "line time" in printed and "homography" in printed
    # The demo's six poses cover the field: the quality report says so, in the file and on its page.
    assert "quality: complete: board corners in every quarter of both sensors, 6 poses" in printed
    assert data["quality"]["complete"] and data["quality"]["redo"] == []
    assert all(n > 0 for c in data["quality"]["coverage"].values() for n in c["quarters"].values())
    page = out.with_suffix(".quality.html").read_text()
    assert "Good." in page and "calib.coverage.png" in page and "http" not in page


def _import_capture(path, tmp_path, *, until_tau_s: float | None = None, clock: ClockModel | None = None):
    """Frames as PNG + CSV and events as a RAW file, as other programs would leave them, brought in with
    `rig import` (only what was recorded before `until_tau_s` of true time, when given)."""
    from drivers.session.reader import SessionReader

    frames_dir = tmp_path / "frames"
    frames_dir.mkdir()
    rows = ["frame,exposure_start_us,exposure_us,line_time_us"]
    with SessionReader(path) as s:
        frames = list(s.frames())
        decoded = list(decode_packets(s.packets()))
    cd = np.concatenate([d.cd for d in decoded])
    tr = np.concatenate([d.triggers for d in decoded])
    if until_tau_s is not None:
        frames = [f for f in frames if f.readout_end_ns < clock.rs_ns(until_tau_s)]
        cd, tr = cd[cd["t"] < clock.ev_us(until_tau_s)], tr[tr["t"] < clock.ev_us(until_tau_s)]
    for f in frames:
        name = f"frame_{f.frame_id:05d}.png"
        cv2.imwrite(str(frames_dir / name), f.image)
        rows.append(f"{name},{f.exposure_start_ns // 1000},{f.exposure_ns // 1000},{f.line_time_ns / 1000}")
    (tmp_path / "times.csv").write_text("\n".join(rows) + "\n")
    drivers.write_raw(tmp_path / "events.raw", cd, tr, width=640, height=360)
    session = tmp_path / "imported.mcap"
    assert main(["import", "--events", str(tmp_path / "events.raw"), "--images", str(frames_dir),
                 "--frame-times", str(tmp_path / "times.csv"), "--out", str(session)]) == 0
    return session


@pytest.mark.slow
def test_calibrate_all_on_an_imported_session(calibration_session, tmp_path):
    path, _ = calibration_session
    session = _import_capture(path, tmp_path)
    out = tmp_path / "calib.json"
    assert main(["calibrate", "all", str(session), "--out", str(out), "--no-plots"]) == 0
    assert abs(load(out).line_time_us - 40.0) / 40.0 <= 0.002


@pytest.mark.slow
def test_calibrate_all_without_an_led_phase(calibration_session, tmp_path, capsys):
    """A blinking board only, imported (issue 19): sync and homography from the session, the line time
    from its readout records with a warning on how to measure it, and the file written."""
    from drivers.sim.scenes import CALIBRATION_BOARD_S

    path, rig = calibration_session
    session = _import_capture(path, tmp_path, until_tau_s=CALIBRATION_BOARD_S - 0.05, clock=rig.config.clock)
    out = tmp_path / "calib.json"
    assert main(["calibrate", "all", str(session), "--out", str(out), "--no-plots"]) == 0
    printed = capsys.readouterr().out
    assert "warning: no blinking LED" in printed and "rig calibrate line-time" in printed
    assert "line time from readout records" in printed and "sync from trigger edges" in printed
    calibration = load(out)
    assert calibration.line_time_us == pytest.approx(40.0)
    assert calibration.extra["sources"]["line_time"].startswith("readout records")
    from rig.demo import calibration_errors

    errors = calibration_errors(calibration, rig)
    assert errors["sync_offset_error_us"] <= 5 and errors["homography_rms_px"] <= 0.2


def test_board_image_command(tmp_path):
    out = tmp_path / "board.png"
    assert main(["calibrate", "board", "--out", str(out), "--size", "1200x800",
                 "--board", "charuco:11x8:DICT_5X5_100:0.7"]) == 0
    assert cv2.imread(str(out)).shape[:2] == (800, 1200)


def test_calibration_file_round_trip_and_mapping(tmp_path):
    h = np.array([[-1.0, 0, 639], [0, 1, 0], [0, 0, 1]])
    calibration = Calibration(rs_size=(640, 360), event_size=(640, 360), homography_event_to_rs=h,
                              clock_scale=1.00001, clock_offset_us=-250.0, line_time_us=40.0,
                              extra={"note": "x"})
    path = save(calibration, tmp_path / "c.json")
    again = load(path)
    np.testing.assert_allclose(again.homography_event_to_rs, h)
    assert (again.clock_scale, again.clock_offset_us, again.line_time_us, again.extra["note"]) == (
        1.00001, -250.0, 40.0, "x")
    cd = np.zeros(3, drivers.EVENT_DTYPE)
    cd["x"], cd["y"], cd["t"] = [0, 100, 5], [10, 20, 400], [1000, 2000, 3000]
    mapped = again.map_events(cd)
    assert mapped["x"].tolist() == [639, 539] and mapped["y"].tolist() == [10, 20]  # third is outside the view
    assert mapped["t"].tolist() == [round(1.00001 * 1000 - 250), round(1.00001 * 2000 - 250)]


@pytest.mark.parametrize("content, problem", [
    ("{", "not valid JSON"),
    ("[]", "not a JSON object"),
    ('{"rs_size": [640, 360], "event_size": [640, 360]}', "version"),
    ('{"version": 99, "rs_size": [640, 360], "event_size": [640, 360]}', "newer"),
    ('{"version": 1, "rs_size": [640], "event_size": [640, 360]}', "rs_size"),
    ('{"version": 1, "rs_size": [640, 360], "event_size": [640, 360], "homography_event_to_rs": [[1, 0], [0, 1]]}',
     "3x3"),
    ('{"version": 1, "rs_size": [640, 360], "event_size": [640, 360], "clock": {"scale": 2, "offset_us": 0}}',
     "scale"),
    ('{"version": 1, "rs_size": [640, 360], "event_size": [640, 360], "line_time_us": -3}', "line_time_us"),
])
def test_invalid_calibration_files_give_one_line_errors(tmp_path, content, problem):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(CalibrationError, match=problem) as info:
        load(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_missing_calibration_parts_say_which_step_to_run():
    calibration = Calibration(rs_size=(640, 360), event_size=(640, 360))
    with pytest.raises(CalibrationError, match="rig calibrate clock|rig calibrate homography"):
        calibration.map_events(np.zeros(1, drivers.EVENT_DTYPE))
    with pytest.raises(CalibrationError, match="no such calibration file"):
        load("/nonexistent/calib.json")


def test_updating_a_calibration_from_another_rig_is_refused(calibration_session, tmp_path):
    path, _ = calibration_session
    other = tmp_path / "other.json"
    save(Calibration(rs_size=(2880, 1860), event_size=(1280, 720)), other)
    assert main(["calibrate", "sync", str(path), "--out", str(other), "--no-plots"]) == 1


@pytest.mark.parametrize("scale", [0.6, 0.92, 1.0, 2.25])
def test_mapping_gives_every_rs_pixel_one_event_pixels_stream(scale):
    # Whatever the resolution ratio, each RS pixel inside the event view sees exactly one event
    # pixel's events: no holes when the RS camera has more pixels, no multiplied counts when fewer.
    rs_size = (int(160 * scale), int(96 * scale))
    calibration = Calibration(rs_size=rs_size, event_size=(160, 96),
                              homography_event_to_rs=np.array([[-scale, 0, rs_size[0] - 1], [0, scale, 0], [0, 0, 1]]),
                              clock_scale=1.0, clock_offset_us=0.0)
    cd = np.zeros(160 * 96, drivers.EVENT_DTYPE)
    cd["y"], cd["x"] = np.divmod(np.arange(cd.size), 160)
    cd["t"] = np.arange(cd.size)
    mapped = calibration.map_events(cd)
    hits = np.zeros(rs_size[::-1], int)
    np.add.at(hits, (mapped["y"], mapped["x"]), 1)
    interior = hits[2:-2, 2:-2]
    assert interior.min() == 1 and interior.max() == 1
    assert np.all(np.diff(mapped["t"]) >= 0)  # order kept


def test_event_xy_to_rs_is_the_homography_applied():
    h = np.array([[-0.93, 0.02, 610.0], [0.01, 0.95, -3.0], [2e-5, -1e-5, 1.0]])
    calibration = Calibration(rs_size=(640, 360), event_size=(640, 360), homography_event_to_rs=h)
    x, y = np.meshgrid(np.arange(0, 640, 37.5), np.arange(0, 360, 41.0))
    p = h @ np.stack([x.ravel(), y.ravel(), np.ones(x.size)])
    rx, ry = calibration.event_xy_to_rs(x, y)
    assert rx.shape == x.shape
    np.testing.assert_allclose(rx.ravel(), p[0] / p[2], atol=1e-9)
    np.testing.assert_allclose(ry.ravel(), p[1] / p[2], atol=1e-9)


def test_board_stays_lit_until_its_own_next_falling_burst():
    # Blinks by hand: each lit time differs, so each view's frames are chosen within its own blink.
    # A refreshing monitor's burst has a span: the whole board is lit from the end of the rising one's
    # until the start of the falling one's.
    times = np.array([0.0, 90e3, 300e3, 480e3, 560e3])
    polarity = np.array([1, 0, 1, 0, 1])
    spans = (times - 8e3, times + 8e3)
    assert cal._board_lit_us((times, polarity), spans, 0.0) == (8e3, 82e3)
    assert cal._board_lit_us((times, polarity), spans, 300e3) == (308e3, 472e3)
    # After the last falling burst: the median of the other blinks' lit times (82 and 172 ms).
    lit_from, lit_until = cal._board_lit_us((times, polarity), spans, 560e3)
    assert lit_from == 568e3 and lit_until == pytest.approx(560e3 + 127e3)


def test_light_step_fit_survives_missed_and_spurious_steps():
    from calib.light_steps import RSSteps, fit_light_steps

    rng = np.random.default_rng(4)
    n = 120
    truth_scale, truth_offset, line = 1 + 37e-6, -15_500_000.0, 26.0
    rows = rng.uniform(5, 350, n)
    t_rs = np.sort(rng.uniform(1e6, 8e6, n))
    steps = RSSteps(base_us=t_rs - line * rows, row=rows, polarity=rng.integers(0, 2, n), frame=np.arange(n),
                    y=rows, x_lo=np.zeros(n), x_hi=np.full(n, 639.0))
    event_us = (t_rs - truth_offset) / truth_scale + rng.normal(0, 3.0, n)
    event_us[::9] = np.nan  # missed: no burst found
    event_us[5::13] += rng.uniform(-1500, 1500, len(event_us[5::13]))  # spurious: a burst that is not this step
    scale, offset, fitted_line, kept = fit_light_steps(steps, event_us, 25.0, fit_line_time=True)
    assert abs((1 / scale - 1) - (1 / truth_scale - 1)) * 1e6 < 0.5
    assert abs(fitted_line / line - 1) < 5e-4
    mid = 4.5e6
    assert abs(scale * mid + offset - (truth_scale * mid + truth_offset)) < 5
    assert not kept[::9].any() and not kept[5::13].any()


def test_light_step_fit_weights_each_kind_by_its_own_spread():
    # A 10 us session: 30 tight LED edges over the rows in its last second, and 6 board blinks over
    # 6 s, each 3 us off, at the top and bottom rows. Unweighted, the board steps lean the line time.
    from calib.light_steps import RSSteps, fit_light_steps

    rng = np.random.default_rng(8)
    line, truth_scale, truth_offset = 10.0, 1 - 20e-6, 2_000_000.0
    led_rows, board_rows = rng.uniform(15, 345, 30), np.array([20.0, 25.0, 30.0, 330.0, 335.0, 340.0])
    rows = np.r_[led_rows, board_rows]
    t_rs = np.r_[rng.uniform(6.0e6, 7.0e6, 30), np.linspace(0.5e6, 5.5e6, 6)]
    kind = np.r_[np.ones(30, int), np.zeros(6, int)]
    steps = RSSteps(base_us=t_rs - line * rows, row=rows, polarity=rng.integers(0, 2, 36), frame=np.arange(36),
                    y=rows, x_lo=np.zeros(36), x_hi=np.full(36, 639.0))
    error = np.r_[rng.normal(0, 0.3, 30), np.array([3.0, 3.0, 3.0, -3.0, -3.0, -3.0])]
    event_us = (t_rs - truth_offset + error) / truth_scale
    plain = fit_light_steps(steps, event_us, 10.0, fit_line_time=True)[2]
    weighted = fit_light_steps(steps, event_us, 10.0, fit_line_time=True, groups=kind)[2]
    assert abs(plain / line - 1) > 5e-4  # what the weighting is for
    print(f"\nline time: {plain / line - 1:+.4%} unweighted, {weighted / line - 1:+.4%} weighted by kind")
    assert abs(weighted / line - 1) < 2e-4 < abs(plain / line - 1) / 3


def test_irregular_blink_edges_fall_at_every_phase_of_the_frames():
    from drivers.sim.motion import IrregularBlink

    blink = IrregularBlink(hz=4.0, low=0.1, seed=3, duration_s=20)
    edges = blink.discontinuities(0.0, 20.0)
    assert 150 < len(edges) < 170 and np.all(np.diff(edges) > 0.5 / 4 * 0.69)
    phase = np.mod(edges, 0.05) / 0.05  # against 20 fps
    assert np.histogram(phase, bins=5, range=(0, 1))[0].min() > 15
    assert blink.gains(np.array([0.0, edges[0] + 1e-6, edges[1] + 1e-6])).tolist() == [1.0, 0.1, 1.0]


def test_line_time_reading_bottom_to_top():
    # Read bottom-up, a rising light edge is a falling row profile: polarity must follow the readout.
    line_ns = 31_700
    config = SimConfig(rs=RSCameraConfig(width=320, height=240, line_time_ns=line_ns, exposure_ns=150_000,
                                         readout=ReadoutDirection.BOTTOM_TO_TOP),
                       events=EventCameraConfig(width=320, height=240), scene=SceneConfig(name="led", led_hz=170.0),
                       seed=8)
    _, frames, cd, triggers = _simulate(config, 0.6)
    sync = sync_from_triggers(np.array([f.exposure_start_ns for f in frames]),
                              np.array([f.frame_id for f in frames]), triggers)
    times, polarity = led_edges(cd)
    result = line_time_from_led(frames, sync.scale * times + sync.offset_us, polarity)
    print(f"\nline time read bottom to top: {result.line_time_us:.4f} us against {line_ns / 1e3} us, "
          f"row-0 offset {result.row0_offset_us:.1f} us, {result.edges_used} edges")
    assert abs(result.line_time_us / (line_ns / 1e3) - 1) <= 0.002 and abs(result.row0_offset_us) < 20


@pytest.mark.slow
def test_a_refreshing_monitor_still_calibrates_without_the_wire(tmp_path, capsys):
    # A real LCD refreshes top to bottom (most of 16.7 ms at 60 Hz): a blink reaches the board's last
    # rows that long after its first, so its events are a burst as long as the scan, not a few us.
    # Found at the burst finder's 1 ms scale with its span, the board still gives the homography.
    path = tmp_path / "lcd.mcap"
    config = SimConfig(rs=RSCameraConfig(exposure_ns=150_000, line_time_ns=40_000), clock=ClockModel(drift_ppm=-20.0),
                       scene=SceneConfig(name="calibration", monitor_scan_s=0.016), sync=SyncConfig(enabled=False),
                       seed=2)
    simulate_session(path, config, 7.0, truth_per_frame=0)
    from calib.calibrate import load_session_data, split_bursts

    bursts = split_bursts(load_session_data(path).cd)
    starts, ends = bursts["board_spans"]
    assert len(starts) >= 40 and np.median(ends - starts) >= 14_000  # every blink, each as long as the scan
    out = tmp_path / "calib.json"
    assert main(["calibrate", "all", str(path), "--out", str(out), "--no-plots"]) == 0
    assert "homography from board" in capsys.readouterr().out
    from rig.demo import calibration_errors

    calibration = load(out)
    errors = calibration_errors(calibration, SimRig(config))
    t_event = config.clock.ev_us(np.linspace(0.0, 7.0, 71))
    truth = config.clock.event_to_rs
    clock_error = float(np.abs(calibration.clock.rs_us(t_event) - truth.rs_us(t_event)).max())
    assert errors["homography_rms_px"] <= 0.2 and clock_error <= 100
    assert abs(calibration.line_time_us / 40.0 - 1) <= 5e-4


def test_a_refreshing_monitors_blink_is_one_board_burst_not_an_led():
    # Cut into its bands' pieces (one polarity, 0.7 ms apart) a scanned blink looks like a fast run of
    # bursts; an LED's alternate on and off. Each blink is one board burst, spanning the scan.
    from calib.calibrate import split_bursts
    from drivers.events import EVENT_DTYPE

    rng = np.random.default_rng(0)
    parts = []
    for k, t_blink in enumerate(np.arange(100_000, 2_000_000, 125_000)):
        for band in range(24):
            n = 2000
            ev = np.zeros(n, EVENT_DTYPE)
            ev["t"] = t_blink + band * 667 + rng.integers(0, 50, n)
            ev["x"], ev["y"] = rng.integers(0, 640, n), rng.integers(0, 360, n)
            ev["p"] = k % 2
            parts.append(ev)
    noise = np.zeros(20_000, EVENT_DTYPE)
    noise["t"] = rng.integers(0, 2_100_000, len(noise))
    noise["x"], noise["y"], noise["p"] = rng.integers(0, 640, len(noise)), rng.integers(0, 360, len(noise)), 1
    cd = np.concatenate([*parts, noise])
    cd = cd[np.argsort(cd["t"], kind="stable")]
    bursts = split_bursts(cd)
    assert len(bursts["led"][0]) == 0
    times, polarity = bursts["board"]
    starts, ends = bursts["board_spans"]
    assert len(times) == 16 and list(polarity[:4]) == [0, 1, 0, 1]
    assert np.all(starts <= np.arange(100_000, 2_000_000, 125_000)) and np.all(ends - starts >= 15_000)


@pytest.mark.parametrize("blink_hz, noise_per_s", [(1, 20), (2, 200), (4, 0)])
def test_slow_blinks_on_a_quiet_sensor_are_all_found(blink_hz, noise_per_s):
    # Few blinks and little noise: stray events must not count as bursts (and knock out the real
    # blinks next to them as "too close to another").
    from calib.calibrate import split_bursts
    from drivers.events import EVENT_DTYPE

    rng = np.random.default_rng(1)
    blinks = np.arange(200_000, 10_000_000, 500_000 / blink_hz)
    parts = []
    for k, t_blink in enumerate(blinks):
        ev = np.zeros(30_000, EVENT_DTYPE)
        ev["t"] = t_blink + rng.integers(0, 16_000, len(ev))  # a 16 ms monitor scan
        ev["x"], ev["y"], ev["p"] = rng.integers(0, 640, len(ev)), rng.integers(0, 360, len(ev)), k % 2
        parts.append(ev)
    noise = np.zeros(noise_per_s * 10, EVENT_DTYPE)
    noise["t"] = rng.integers(0, 10_000_000, len(noise))
    noise["x"], noise["y"], noise["p"] = (rng.integers(0, 640, len(noise)), rng.integers(0, 360, len(noise)),
                                          rng.integers(0, 2, len(noise)))
    cd = np.concatenate([*parts, noise])
    bursts = split_bursts(cd[np.argsort(cd["t"], kind="stable")])
    times, polarity = bursts["board"]
    assert len(times) == len(blinks) and np.all(np.abs(times - blinks - 8000) < 1000)
    assert list(polarity) == [k % 2 for k in range(len(blinks))] and len(bursts["led"][0]) == 0


@pytest.mark.slow
def test_a_calibration_from_a_salvaged_session_says_it_is_incomplete(calibration_session, tmp_path, capsys):
    """No silent loss: calibrating what `rig recover` kept of a damaged session works, and says what was lost,
    on screen and in the calibration file's sources."""
    from mcap.reader import make_reader

    path, _ = calibration_session
    damaged, fixed, out = tmp_path / "damaged.mcap", tmp_path / "fixed.mcap", tmp_path / "calib.json"
    data = bytearray(path.read_bytes())
    with open(path, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    middle = chunks[len(chunks) // 2]
    data[middle.chunk_start_offset:middle.chunk_start_offset + 4096] = bytes(4096)
    damaged.write_bytes(bytes(data))
    assert main(["calibrate", "all", str(damaged), "--out", str(out)]) == 1  # stops, naming rig recover
    assert "rig recover" in capsys.readouterr().err and not out.exists()
    assert main(["recover", str(damaged), "--out", str(fixed)]) == 0
    capsys.readouterr()
    assert main(["calibrate", "all", str(fixed), "--out", str(out), "--no-plots"]) == 0
    printed = capsys.readouterr().out
    # The middle chunk holds frames or events (each fills chunks of its own lane): either is named as lost.
    assert f"warning: {fixed.name} is incomplete (recovered from {damaged}, 1 damaged ranges: lost /" in printed
    assert json.loads(out.read_text())["sources"]["session"].startswith("INCOMPLETE: recovered from")


@pytest.mark.slow
def test_a_session_that_leaves_a_quarter_uncovered_is_told_where_to_add_a_pose(tmp_path, capsys):
    """The board never reaches the RS camera's lower-left quarter (nor, through the mirror, the event
    sensor's lower-right): the calibration still works, and its quality report says what to redo."""
    from rig.demo import CALIBRATION_RIG, CALIBRATION_SECONDS

    config = dataclasses.replace(CALIBRATION_RIG, scene=SceneConfig(name="calibration", board_avoids="bottom-left"))
    path, out = tmp_path / "cal.mcap", tmp_path / "calib.json"
    simulate_session(path, config, CALIBRATION_SECONDS, truth_per_frame=0)
    assert main(["calibrate", "all", str(path), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "no board corners in the bottom-left quarter of the RS camera: add a pose there" in printed
    quality = json.loads(out.read_text())["quality"]
    assert not quality["complete"] and quality["coverage"]["RS camera"]["quarters"]["bottom-left"] == 0
    assert [line for line in quality["redo"] if "RS camera" in line] == [
        "no board corners in the bottom-left quarter of the RS camera: add a pose there"]
    assert "Redo before you rely on it" in out.with_suffix(".quality.html").read_text()

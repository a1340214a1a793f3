"""The simulated rig against its own ground truth: the checks of the simulator issue."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from drivers.interface import EventSource, FrameSource, decode_packets
from drivers.sim import (
    ClockModel,
    EventCameraConfig,
    RSCameraConfig,
    SceneConfig,
    SimConfig,
    SimEventSource,
    SimFrameSource,
    SimRig,
    SyncConfig,
)
from drivers.sim.event_camera import EventSimulator
from drivers.sim.motion import SmoothMotion, placement
from drivers.sim.rs_camera import render_rs_image
from drivers.sim.scene import Scene, TextureLayer
from drivers.sim.scenes import SCENES, make_scene

SMALL_RS = RSCameraConfig(width=160, height=96, fps=50, line_time_ns=50_000, exposure_ns=200_000,
                          read_noise_dn=0.0, full_well_e=0.0)
SMALL_EV = EventCameraConfig(width=150, height=100, background_hz=0.0, refractory_us=0.0, c_sigma=0.02)


def small_rig(**changes) -> SimRig:
    config = SimConfig(rs=SMALL_RS, events=SMALL_EV, scene=SceneConfig(name="pan", speed=300.0), seed=3)
    return SimRig(dataclasses.replace(config, **changes))


def _row_shift(gs_row: np.ndarray, rs_row: np.ndarray, lo: int, hi: int, reach: int = 40) -> float:
    """Sub-pixel s with rs_row[x] ~ gs_row[x - s] over [lo, hi), by least squares and a parabola fit."""
    template = rs_row[lo:hi]
    ssd = np.array([np.sum((gs_row[lo - s:hi - s] - template) ** 2) for s in range(-reach, reach + 1)])
    k = int(np.argmin(ssd))
    y0, y1, y2 = ssd[k - 1], ssd[k], ssd[k + 1]
    return k - reach + 0.5 * (y0 - y2) / (y0 - 2 * y1 + y2)


def test_rs_rows_are_rendered_at_their_own_time():
    scene = make_scene("pan", (SMALL_RS.width, SMALL_RS.height), seed=1, speed=800.0)
    config = dataclasses.replace(SMALL_RS, blur_samples=1)
    t0 = 0.01
    rs = render_rs_image(scene, config, t0)
    for r in (0, 40, 95):
        t_r = t0 + (r * config.line_time_ns + 0.5 * config.exposure_ns) * 1e-9
        np.testing.assert_allclose(rs[r], scene.render(t_r)[r], atol=1e-5)


@pytest.mark.parametrize("speed", [500.0, 2000.0])
def test_horizontal_translation_skews_rows_by_speed_times_line_time(speed):
    scene = make_scene("translate", (320, 240), seed=2, speed=speed, texture="camera")
    config = RSCameraConfig(width=320, height=240, fps=20, line_time_ns=60_000, exposure_ns=10_000,
                            blur_samples=1)
    t0 = 0.02
    rs = render_rs_image(scene, config, t0)
    gs = scene.render(t0 + 0.5 * config.exposure_ns * 1e-9)
    rows = np.arange(20, 220, 10)
    shifts = np.array([_row_shift(gs[r], rs[r], 60, 260) for r in rows])
    per_row = np.polyfit(rows, shifts, 1)[0]
    expected = speed * config.line_time_ns * 1e-9
    assert abs(per_row * 200 - expected * 200) < 0.1  # skew over 200 rows, within 0.1 px


def test_event_polarities_integrate_to_the_log_intensity_change():
    rig = small_rig(scene=SceneConfig(name="pan", speed=200.0, texture="camera"))
    sim = EventSimulator(rig.scene, rig.config.events, rig.rs_from_event, seed=1, t_start=0.0)
    t1, t2 = 0.05, 0.25
    sim.advance(t1)
    l1 = sim.log_intensity(t1)
    x, y, p, _ = sim.advance(t2)
    l2 = sim.log_intensity(t2)
    c_pos, c_neg = sim.contrast_thresholds
    total = np.zeros_like(l1, np.float64)
    np.add.at(total, (y[p == 1], x[p == 1]), c_pos[y[p == 1], x[p == 1]])
    np.add.at(total, (y[p == 0], x[p == 0]), -c_neg[y[p == 0], x[p == 0]])
    # Smooth regions: small spatial gradient at both ends.
    grad = np.maximum(*(np.hypot(*np.gradient(img)) for img in (l1, l2)))
    smooth = grad < 0.05
    assert smooth.sum() > 500
    err = np.abs(total - (l2 - l1))[smooth]
    c = max(SMALL_EV.c_pos, SMALL_EV.c_neg)
    # At each end the log intensity sits within one threshold of the pixel's reference, so the
    # sum is within two at worst, and within one for at least 3/4 of pixels (difference of two
    # residuals spread over (-C, C)).
    assert np.median(err) < 0.5 * c and np.mean(err <= c) > 0.8 and err.max() < 2 * c + 0.1


def _event_count(speed: float, scene: str = "translate", duration: float = 0.2) -> int:
    rig = small_rig(scene=SceneConfig(name=scene, speed=speed), sync=SyncConfig(enabled=False))
    return sum(len(d.cd) for d in decode_packets(rig.event_packets(duration)))


def test_event_count_grows_about_linearly_with_speed():
    counts = [_event_count(v) for v in (100.0, 200.0, 400.0)]
    assert counts[0] > 1000
    assert 1.6 < counts[1] / counts[0] < 2.4 and 1.6 < counts[2] / counts[1] < 2.4


def test_no_motion_and_no_noise_gives_no_events():
    assert _event_count(0.0, scene="static") == 0


def test_background_activity_rate():
    ev = dataclasses.replace(SMALL_EV, background_hz=5.0)
    rig = small_rig(scene=SceneConfig(name="static"), events=ev, sync=SyncConfig(enabled=False))
    n = sum(len(d.cd) for d in decode_packets(rig.event_packets(0.5)))
    expected = 5.0 * ev.width * ev.height * 0.5
    assert abs(n - expected) < 5 * np.sqrt(expected)


def _triggers(rig: SimRig, duration: float) -> np.ndarray:
    return np.concatenate([d.triggers for d in decode_packets(rig.event_packets(duration))])


def test_trigger_edges_sit_at_exposure_start_and_end_on_the_event_clock():
    clock = ClockModel(ev_offset_us=16_700_000, drift_ppm=150.0)  # crosses the EVT3 24-bit wrap
    rig = small_rig(clock=clock, sync=SyncConfig(jitter_us=0.0), scene=SceneConfig(name="static"))
    duration = 0.3
    tr = _triggers(rig, duration)
    frames = list(rig.frames(duration))
    assert len(tr) == 2 * len(frames) and set(tr["id"].tolist()) == {0}
    rising, falling = tr[tr["p"] == 1], tr[tr["p"] == 0]
    starts = np.array([f.exposure_start_ns for f in frames])
    ends = starts + np.array([f.exposure_ns for f in frames])
    # event_us = a * rs_ns + b, floored to whole microseconds
    a, b = clock.ev_per_rs, clock.ev_at_rs_zero
    np.testing.assert_array_equal(rising["t"], np.floor(a * starts + b).astype(np.int64))
    np.testing.assert_array_equal(falling["t"], np.floor(a * ends + b).astype(np.int64))


def test_trigger_jitter_and_drops():
    sync = SyncConfig(jitter_us=3.0, drop_trigger_prob=0.3, drop_frame_prob=0.2)
    rig = small_rig(sync=sync, scene=SceneConfig(name="static"))
    duration = 2.0
    tr = _triggers(rig, duration)
    n_frames = rig.frame_count(duration)
    edges = rig.trigger_edges(n_frames + 1)[:n_frames]
    kept = edges[:, 0] >= 0
    assert 0.55 < kept.mean() < 0.85
    rising = tr[tr["p"] == 1]["t"]
    np.testing.assert_array_equal(rising, edges[kept, 0])
    true_start = np.floor(rig.config.clock.ev_us(rig.frame_start_tau(np.arange(n_frames))))
    residual = rising - true_start[kept]
    assert 1.5 < residual.std() < 4.5
    delivered = [f.frame_id for f in rig.frames(duration)]
    assert 0.65 * n_frames < len(delivered) < 0.95 * n_frames
    assert delivered == sorted(delivered) and len(set(np.diff(delivered))) > 1  # gaps show the drops


def test_beam_splitter_homography_maps_points_to_where_the_event_camera_sees_them():
    size = (SMALL_RS.width, SMALL_RS.height)
    rig = small_rig()
    assert np.linalg.det(rig.event_from_rs[:2, :2]) < 0  # the reflected path is mirrored
    for point in [(40.0, 30.0), (120.5, 70.25), (80.0, 48.0)]:
        dot = np.zeros((401, 401), np.float32)  # large, so no mirrored copy enters the view
        cv2.circle(dot, (200, 200), 4, 1.0, -1, cv2.LINE_AA)
        dot = cv2.GaussianBlur(dot, (0, 0), 1.0)
        layer = TextureLayer(dot, SmoothMotion(base=placement(dot.shape, size, center=point)))
        scene = Scene(size=size, layers=(layer,))
        view = scene.render_view(rig.rs_from_event, (SMALL_EV.width, SMALL_EV.height), 0.0)
        m = cv2.moments(view)
        seen = np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]])
        mapped = rig.event_from_rs @ np.array([*point, 1.0])
        assert np.linalg.norm(seen - mapped[:2] / mapped[2]) < 0.1


def test_same_seed_same_bytes_and_another_seed_differs():
    def run(seed: int) -> tuple[bytes, bytes]:
        rig = small_rig(seed=seed)
        events = b"".join(p.data for p in rig.event_packets(0.06))
        frames = b"".join(f.image.tobytes() for f in rig.frames(0.06))
        return events, frames

    first, again, other = run(5), run(5), run(6)
    assert first == again and first[0] and first[1]
    assert other[0] != first[0] and other[1] != first[1]


def test_backends_implement_the_interface_and_are_single_pass():
    rig = small_rig()
    frames, events = SimFrameSource(rig, 0.05), SimEventSource(rig, 0.05)
    assert isinstance(frames, FrameSource) and isinstance(events, EventSource)
    with pytest.raises(RuntimeError, match="open"):
        frames.frames()
    with frames, events:
        got = list(frames.frames())
        packets = list(events.packets())
        with pytest.raises(RuntimeError, match="single-pass"):
            frames.frames()
    assert len(got) == rig.frame_count(0.05) and got[0].image.shape == (SMALL_RS.height, SMALL_RS.width)
    assert got[0].line_time_ns == SMALL_RS.line_time_ns and packets[0].width == SMALL_EV.width
    assert frames.info.backend == "sim" and events.info.width == SMALL_EV.width


@pytest.mark.parametrize("pixel_format, dtype, bits", [("mono8", np.uint8, 8), ("mono16", np.uint16, 12),
                                                       ("rgb8", np.uint8, 8), ("bayer_rggb8", np.uint8, 8)])
def test_pixel_formats(pixel_format, dtype, bits):
    rig = small_rig(rs=dataclasses.replace(SMALL_RS, pixel_format=pixel_format, read_noise_dn=1.0,
                                           full_well_e=5000.0), scene=SceneConfig(name="pan", color=True))
    frame = next(rig.frames(0.02))
    assert frame.image.dtype == dtype and frame.bit_depth == bits and frame.pixel_format == pixel_format
    assert int(frame.image.max()) < (1 << bits) and frame.image.ndim == (3 if pixel_format == "rgb8" else 2)


@pytest.mark.parametrize("name", SCENES)
def test_every_scene_renders_and_moves_as_described(name):
    scene = make_scene(name, (160, 96), seed=0, speed=500.0)
    images = [scene.render(t) for t in (0.1, 0.10043, 0.1312, 0.2037)]
    for img in images:
        assert img.shape == (96, 160) and np.isfinite(img).all() and 0 <= img.min() and img.max() <= 1.0001
    changed = max(float(np.abs(img - images[0]).mean()) for img in images[1:])
    assert (changed == 0) == (name == "static")


def test_blinking_board_is_detectable_and_blinks():
    scene = make_scene("charuco", (640, 360), seed=0)
    on, off = scene.render(0.01), scene.render(0.2)  # 4 Hz: on for the first 125 ms
    assert on.mean() > 3 * off.mean()
    aruco = cv2.aruco
    board = aruco.CharucoBoard((9, 6), 1.0, 0.75, aruco.getPredefinedDictionary(aruco.DICT_4X4_50))
    detector = aruco.CharucoDetector(board)
    corners, ids, _, _ = detector.detectBoard((np.clip(on, 0, 1) ** (1 / 2.2) * 255).astype(np.uint8))
    assert ids is not None and len(ids) >= 20


def test_led_scene_makes_bands_in_rs_frames():
    rig = small_rig(scene=SceneConfig(name="led", led_hz=2000.0))
    frame = next(rig.frames(0.02)).image.astype(np.float64)
    profile = frame.mean(axis=1)
    bright = profile > profile.mean()
    transitions = int(np.count_nonzero(np.diff(bright.astype(int))))
    # 96 rows x 50 us = 4.8 ms of readout at 2 kHz: about 19 edges
    assert 15 <= transitions <= 22


def test_config_round_trips_through_json():
    config = SimConfig(scene=SceneConfig(name="blade"), seed=9)
    assert SimConfig.from_dict(config.to_dict()) == config
    with pytest.raises(ValueError, match="unknown key"):
        SimConfig.from_dict({"colour": 1})


def test_a_refreshing_monitor_reaches_the_boards_rows_in_turn():
    # monitor_scan_s: the board's whites switch band by band from its top row to its bottom one.
    from drivers.sim.scenes import make_scene

    still = make_scene("charuco", (320, 180), seed=3)
    lcd = make_scene("charuco", (320, 180), seed=3, monitor_scan_s=0.016)
    np.testing.assert_array_equal(lcd.render(0.05), still.render(0.05))  # lit all over: no seams between bands
    first = float(still.discontinuities(0.05, 0.2)[0])  # the board's switch off, all at once without a scan
    switches = lcd.discontinuities(0.05, 0.2)
    assert len(switches) == 24 and first < switches[0] < switches[-1] < first + 0.016
    mid = lcd.render(first + 0.008) - still.render(first - 0.001)  # half way down the scan: top dark, bottom lit
    changed = np.abs(mid) > 0.1
    rows = np.flatnonzero(changed.any(axis=1))
    lit_rows = np.flatnonzero((np.abs(still.render(first - 0.001) - still.render(first + 0.001)) > 0.1).any(axis=1))
    assert rows.min() == lit_rows.min() and rows.max() < lit_rows.max() - 20


@pytest.mark.parametrize("name", ["objects", "crossing"])
def test_fast_objects_are_in_view_at_their_meeting_time(name):
    """A late frame of a fast scene still shows its objects (`meet_s`); from the session's start they would be gone."""
    speed, meet = 6000.0, 0.05  # 300 px by then: more than the view's width
    moving = make_scene(name, (160, 96), seed=3, speed=speed, meet_s=meet)
    still = dataclasses.replace(moving, layers=moving.layers[:1])  # the background alone
    assert float(np.abs(moving.render(meet) - still.render(meet)).mean()) > 0.02
    if name == "crossing":  # a still camera: without the meeting time nothing at all moves by then
        late = make_scene(name, (160, 96), seed=3, speed=speed)
        assert float(np.abs(late.render(meet) - late.render(meet + 0.002)).max()) == 0


@pytest.mark.parametrize("name", ["objects", "crossing"])
def test_objects_are_cut_from_the_sprite_texture(name):
    """`sprite_texture` changes the objects alone: the background and the objects' shapes and paths stay."""
    own = make_scene(name, (160, 96), seed=3, texture="dead_leaves")
    other = make_scene(name, (160, 96), seed=3, texture="dead_leaves", sprite_texture="checker")
    np.testing.assert_array_equal(own.layers[0].texture, other.layers[0].texture)
    for a, b in zip(own.layers[1:], other.layers[1:], strict=True):
        np.testing.assert_array_equal(a.alpha, b.alpha)
        np.testing.assert_array_equal(a.motion.matrices(np.array([0.01])), b.motion.matrices(np.array([0.01])))
        assert float(np.abs(a.texture - b.texture).mean()) > 0.05
    assert other.params["sprite_texture"] == "checker" and "sprite_texture" not in own.params


def test_sprite_texture_is_checked():
    """An unknown sprite texture, or one for a scene without objects, is refused with its name."""
    with pytest.raises(ValueError, match="no-such"):
        make_scene("objects", (64, 48), sprite_texture="no-such")
    with pytest.raises(ValueError, match="no-such"):
        SceneConfig(name="objects", sprite_texture="no-such")
    with pytest.raises(ValueError, match="moving objects"):
        SceneConfig(name="pan", sprite_texture="checker")

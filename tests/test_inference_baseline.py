"""Event representations and the physics-only (EvUnroll Eq. 4) baseline against simulated truth."""

from __future__ import annotations

import numpy as np
import pytest

from calib import Calibration
from drivers.events import EVENT_DTYPE
from drivers.interface import decode_packets
from drivers.sim import EventCameraConfig, RSCameraConfig, SceneConfig, SimConfig, SimRig
from inference.physics import estimate_contrast, physics_unroll, signed_event_sum
from inference.representations import RSTiming, row_aligned_stack, split_stack, time_map, voxel_stack

TIMING = RSTiming(t0_us=1000.0, line_time_us=10.0, exposure_us=100.0, height=4)  # window 130 us


def _events(rows):
    cd = np.zeros(len(rows), EVENT_DTYPE)
    for i, (x, y, p, t) in enumerate(rows):
        cd[i] = (x, y, p, t)
    return cd


def test_voxel_and_split_stacks_bin_polarities_in_time():
    cd = _events([(0, 0, 1, 1000), (0, 0, 0, 1070), (1, 2, 1, 1129), (1, 2, 1, 1130), (2, 3, 1, 999)])
    v = voxel_stack(cd, TIMING, 3, bins=2)
    assert v.shape == (2, 4, 3) and v[0, 0, 0] == 1 and v[1, 0, 0] == -1 and v[1, 2, 1] == 1
    assert v.sum() == 1  # the event at 1130 (window end) and the one before t0 fall outside
    s = split_stack(cd, TIMING, 3, target_us=1064, bins=1)
    assert s[0, 0, 0] == 1 and s[1, 0, 0] == -1 and s[1, 2, 1] == 1


def test_row_aligned_stack_uses_each_rows_own_window():
    cd = _events([(0, 0, 1, 1010), (0, 3, 1, 1010), (0, 3, 1, 1040)])
    r = row_aligned_stack(cd, TIMING, 1, bins=10)
    # row 0 starts at 1000: 1010 is bin 1; row 3 starts at 1030: 1010 is before it, 1040 is bin 1
    assert r[1, 0, 0] == 1 and r[1, 3, 0] == 1 and r.sum() == 2


def test_time_map_rows_and_target():
    m = time_map(TIMING, 2, target_us=1065)
    mid = (np.arange(4) * 10 + 50) / 130
    np.testing.assert_allclose(m[0, :, 0], mid, rtol=1e-6)
    np.testing.assert_allclose(m[1, :, 1], mid - 0.5, rtol=1e-6)


def test_signed_sum_counts_events_between_row_time_and_target():
    cd = _events([(0, 0, 1, 1060), (0, 0, 0, 1040), (0, 1, 1, 1055)])
    # row 0 mid 1050: target 1070 counts +1 (1060); target 1030 counts -(-1) for the OFF at 1040
    assert signed_event_sum(cd, TIMING, 1, 1070)[0, 0] == 1
    assert signed_event_sum(cd, TIMING, 1, 1030)[0, 0] == 1
    assert signed_event_sum(cd, TIMING, 1, 1050)[0, 0] == 0  # at the row's own time nothing changes


@pytest.mark.parametrize("scene", ["pan", "objects"])
def test_physics_baseline_beats_the_rs_input(scene):
    ev = EventCameraConfig(width=320, height=180, scale=1.0, rotation_deg=0.0, offset_px=(0.0, 0.0))
    config = SimConfig(rs=RSCameraConfig(width=320, height=180, line_time_ns=80_000, exposure_ns=1_000_000),
                       events=ev, scene=SceneConfig(name=scene, speed=600.0), seed=4)
    rig = SimRig(config)
    frames = list(rig.frames(0.3))
    cd = np.concatenate([d.cd for d in decode_packets(rig.event_packets(0.3))])
    clock = config.clock
    scale = 1 / (clock.ev_per_rs * 1000)
    calibration = Calibration(rs_size=(320, 180), event_size=(320, 180),
                              homography_event_to_rs=np.linalg.inv(rig.event_from_rs), clock_scale=scale,
                              clock_offset_us=-clock.ev_at_rs_zero * scale)
    mapped = calibration.map_events(cd)
    f, g = frames[3], frames[4]
    timing = RSTiming(f.exposure_start_ns / 1e3, f.line_time_ns / 1e3, f.exposure_ns / 1e3, f.height)
    contrast = estimate_contrast(f.image, g.image, mapped,
                                 timing, RSTiming(g.exposure_start_ns / 1e3, timing.line_time_us,
                                                  timing.exposure_us, g.height))
    assert 0.2 < contrast < 0.32  # the simulated sensor's mean threshold is 0.25

    def psnr(a, b):
        return 10 * np.log10(255**2 / np.mean((a.astype(float) - b.astype(float)) ** 2))

    gains = []
    for frac in (0.0, 0.5, 1.0):
        target = timing.t0_us + frac * timing.window_us
        truth = np.clip(rig.gs_image(int(target * 1000)), 0, 1) * 255
        out = physics_unroll(f.image, mapped, timing, [target], contrast=contrast)[0]
        assert out.dtype == np.uint8 and out.shape == f.image.shape
        gains.append(psnr(out, truth) - psnr(f.image, truth))
    print(f"\nphysics baseline on {scene}: PSNR gain over the RS input {np.round(gains, 2).tolist()} dB")
    assert min(gains) > 3.0


def test_physics_baseline_keeps_float_images_unrounded():
    from drivers.events import EVENT_DTYPE
    from inference.physics import physics_unroll
    from inference.representations import RSTiming

    image = np.full((4, 5), 0.4, np.float32)
    out = physics_unroll(image, np.zeros(0, EVENT_DTYPE), RSTiming(0, 10, 100, 4), [50])[0]
    assert out.dtype == np.float32 and np.allclose(out, 0.4, atol=1e-6)

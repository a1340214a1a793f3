"""The "realistic" event-sensor noise preset reproduces the statistics it was fitted from (drivers.sim.noise_fit)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from drivers.events import EVENT_DTYPE
from drivers.interface import decode_packets
from drivers.sim import EventCameraConfig, RSCameraConfig, SceneConfig, SimConfig, SimRig
from drivers.sim.event_camera import NOISE_PRESETS
from drivers.sim.noise_fit import default_recordings, fit_events, fit_file, summarise

REALISTIC = NOISE_PRESETS["realistic"]


def _events(scene: str, camera: EventCameraConfig, duration: float, *, speed: float = 400.0,
            seed: int = 1) -> np.ndarray:
    config = SimConfig(rs=RSCameraConfig(width=200, height=150, fps=30), events=camera,
                       scene=SceneConfig(name=scene, speed=speed), seed=seed)
    rig = SimRig(config)
    return np.concatenate([d.cd for d in decode_packets(rig.event_packets(duration))] or [np.zeros(0, EVENT_DTYPE)])


def test_ideal_preset_is_the_default_camera():
    assert EventCameraConfig().with_noise("ideal") == EventCameraConfig()
    with pytest.raises(ValueError, match="unknown noise preset"):
        EventCameraConfig().with_noise("grainy")


def test_realistic_background_and_hot_pixels_come_back_from_simulated_output():
    camera = EventCameraConfig(width=200, height=150, scale=1.0, rotation_deg=0.0).with_noise("realistic")
    cd = _events("static", camera, 2.0)
    fit = fit_events(cd, camera.width, camera.height)
    assert fit.background_hz == pytest.approx(REALISTIC["background_hz"], rel=0.15)
    assert fit.hot_pixel_fraction == pytest.approx(REALISTIC["hot_pixel_fraction"], rel=0.25)
    assert fit.hot_pixel_hz == pytest.approx(REALISTIC["hot_pixel_hz"], rel=0.25)


def test_realistic_refractory_period_comes_back_from_simulated_output():
    # A fast pan drives pixels hard enough to reach their dead time; the other noise is off.
    camera = dataclasses.replace(EventCameraConfig(width=120, height=90).with_noise("realistic"), jitter_us=0.0,
                                 background_hz=0.0, hot_pixel_fraction=0.0)
    fit = fit_events(_events("pan", camera, 0.03, speed=20000.0), camera.width, camera.height)
    free = dataclasses.replace(camera, refractory_us=0.0)
    unlimited = fit_events(_events("pan", free, 0.03, speed=20000.0), camera.width, camera.height)
    # The lower edge of driven pixels' intervals sits at the dead time (1 us: the event clock's rounding),
    # where without one the same scene fires faster.
    assert REALISTIC["refractory_us"] - 1 <= fit.min_interval_us <= REALISTIC["refractory_us"] + 3
    assert unlimited.min_interval_us < REALISTIC["refractory_us"] - 1


def test_jitter_moves_each_event_by_the_presets_spread():
    # Jitter is applied after the threshold and refractory logic, so both runs make the same events.
    camera = dataclasses.replace(EventCameraConfig(width=80, height=60).with_noise("realistic"), background_hz=0.0,
                                 hot_pixel_fraction=0.0)
    exact = _events("pan", dataclasses.replace(camera, jitter_us=0.0), 0.05, speed=1500.0)
    jittered = _events("pan", camera, 0.05, speed=1500.0)
    assert len(exact) == len(jittered)
    key = ("y", "x", "t")
    exact, jittered = np.sort(exact, order=key), np.sort(jittered, order=key)
    # Per pixel, events keep their order under a jitter well below the refractory gap plus the step.
    same_pixel = (exact["x"] == jittered["x"]) & (exact["y"] == jittered["y"])
    assert same_pixel.all()
    error = jittered["t"].astype(np.int64) - exact["t"].astype(np.int64)
    inside = np.abs(error) < 500  # a packet edge clips a few
    assert np.std(error[inside]) == pytest.approx(REALISTIC["jitter_us"], rel=0.1)


def test_fit_on_the_real_recordings_matches_the_preset():
    files = default_recordings()
    if len(files) < 2:
        pytest.skip("../shared/data/prophesee/ is not here")
    fitted = summarise([fit_file(f) for f in files])
    for key in ("background_hz", "hot_pixel_fraction", "hot_pixel_hz", "refractory_us", "jitter_us"):
        measured = fitted["jitter_us_bound" if key == "jitter_us" else key]
        assert REALISTIC[key] == pytest.approx(measured, rel=0.05), key
    assert REALISTIC["c_sigma"] == pytest.approx(0.25 * fitted["threshold_sigma_rel"], rel=0.05)

"""Sync-box markers in calibration: pulses both cameras stamp are exact clock pairs (offset and drift
without a trigger wire); pulses only the event camera stamps bound the offset through the host clock."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from calib import calibrate as cal
from calib.markers import Marker, marker_report, match_markers, rs_bound_us
from calib.time_sync import SyncMethod
from drivers.events import TRIGGER_DTYPE
from drivers.session.reader import SessionReader
from drivers.sim import ClockModel, EventCameraConfig, RSCameraConfig, SceneConfig, SimConfig, SimRig, SyncConfig
from rig.simulate import simulate_session

SECONDS = 2.0


def _rig(sync_box: str, drift_ppm: float, seed: int) -> SimConfig:
    # A scene with no light steps at all (a pan): without the wire, only the markers can give the drift.
    return SimConfig(rs=RSCameraConfig(width=320, height=180), events=EventCameraConfig(width=320, height=180),
                     scene=SceneConfig(name="pan"), clock=ClockModel(drift_ppm=drift_ppm),
                     sync=SyncConfig(enabled=False, sync_box=sync_box), seed=seed)


@pytest.fixture(scope="module", params=["both", "events"])
def marked_session(request, tmp_path_factory):
    config = _rig(request.param, -45.0, 17)
    path = tmp_path_factory.mktemp("markers") / f"{request.param}.mcap"
    simulate_session(path, config, SECONDS, truth_per_frame=0)
    return request.param, config, path


def test_simulated_markers_are_stored_as_the_recorder_stores_them(marked_session):
    kind, config, path = marked_session
    with SessionReader(path) as s:
        records = s.sync_marker_records()
        first_host = next(iter(s.frames())).host_time_ns
    assert [m.label for m in records] == ["start", "stop"]
    truth = SimRig(config).sync_box_markers(SECONDS)
    assert [m.host_time_ns for m in records] == [t["host_time_ns"] for t in truth]
    # host clock of frames and packets: the start pulse 0.2 s into the session, a readout and a
    # transfer (under 20 ms) after the first frame's arrival
    assert abs(records[0].host_time_ns - first_host - 0.2e9) < 0.02e9
    assert all(m.rs_time_ns > 0 for m in records) == (kind == "both")


def test_markers_are_matched_to_their_trigger_edges_and_taken_out_of_the_triggers(marked_session):
    _, config, path = marked_session
    data = cal.load_session_data(path)
    truth = SimRig(config).sync_box_markers(SECONDS)
    assert [m.event_us for m in data.markers] == [float(t["rise_us"]) for t in truth]
    assert len(data.triggers) == 0  # no wire: every trigger edge was the box's


def test_stamped_markers_give_offset_and_drift_without_the_wire(marked_session):
    kind, config, path = marked_session
    result = cal.calibrate_rig(cal.load_session_data(path), parts=("sync",))
    truth = config.clock.event_to_rs
    t_event = config.clock.ev_us(np.linspace(0.0, SECONDS, 21))
    error = float(np.abs(result.sync.clock.rs_us(t_event) - truth.rs_us(t_event)).max())
    print(f"\nsync box '{kind}': {result.sync.method}, clock error {error:.1f} us max, drift "
          f"{result.sync.drift_ppm:+.2f} ppm (true -45), markers {result.sync.markers}")
    if kind == "both":
        # two 1 us stamps 1.6 s apart: the clock to a few us, the drift to a few ppm
        assert result.sync.method == SyncMethod.MARKERS and error < 5 and abs(result.sync.drift_ppm + 45) < 3
        assert all(abs(m["residual_us"]) < 3 for m in result.sync.markers)
        assert "sync-box markers both cameras stamped: 2" in result.sources["sync"]
    else:
        # the event side alone never sets the clock; it is checked against the host-clock bound
        assert result.sync.method != SyncMethod.MARKERS
        assert all(m["within_bound"] for m in result.sync.markers)
        assert "host-clock bound (event side only)" in result.sources["sync"]


def test_host_time_bound_holds_the_true_edge_and_refuses_a_blink_period_off(marked_session):
    kind, config, path = marked_session
    if kind != "events":
        pytest.skip("the bound is for markers the RS camera did not stamp")
    data = cal.load_session_data(path)
    truth = config.clock.event_to_rs
    for m in data.markers:
        lo, hi = rs_bound_us(m, data.frames)
        true_rs = float(truth.rs_us(m.event_us))
        assert lo <= true_rs <= hi and hi - lo < 0.11e6  # a wide bound, and it says so
    true_sync = cal.SyncResult(truth.scale, truth.offset_us, SyncMethod.LIGHT_STEPS)
    off = dataclasses.replace(true_sync, offset_us=truth.offset_us + 250_000.0)  # one 4 Hz blink period
    assert all(r["within_bound"] for r in marker_report(true_sync, data.markers, data.frames))
    assert not any(r["within_bound"] for r in marker_report(off, data.markers, data.frames))


def test_light_step_session_fits_markers_with_the_steps(tmp_path):
    # An LED session (light steps in every frame): the stamped markers join the steps' fit.
    config = SimConfig(rs=RSCameraConfig(width=320, height=180, exposure_ns=150_000, line_time_ns=30_000),
                       events=EventCameraConfig(width=320, height=180), scene=SceneConfig(name="led"),
                       clock=ClockModel(drift_ppm=35.0), sync=SyncConfig(enabled=False, sync_box="both"), seed=23)
    path = tmp_path / "led.mcap"
    simulate_session(path, config, SECONDS, truth_per_frame=0)
    result = cal.calibrate_rig(cal.load_session_data(path))
    truth = config.clock.event_to_rs
    t_event = config.clock.ev_us(np.linspace(0.0, SECONDS, 21))
    error = float(np.abs(result.sync.clock.rs_us(t_event) - truth.rs_us(t_event)).max())
    print(f"\nLED session with markers: {result.sources['sync']}; clock error {error:.1f} us")
    assert result.sync.method == SyncMethod.LIGHT_STEPS and result.sync.steps["markers"] == 2
    assert error < 5 and all(abs(m["residual_us"]) < 3 for m in result.sync.markers)
    assert "2 sync-box markers" in result.sources["sync"] and "sync-box markers: start " in result.sources["sync"]


def test_a_marker_without_its_trigger_edge_is_reported_not_used():
    markers, _ = match_markers([("start", 5_000_000_000, 0)], np.zeros(0, TRIGGER_DTYPE), np.arange(5.0),
                               np.arange(5.0))
    assert not markers[0].stamped and not np.isfinite(markers[0].event_us)
    sync = cal.SyncResult(1.0, 0.0, SyncMethod.CONTENT)
    assert marker_report(sync, markers, [])[0]["status"] == "no trigger edge found at its host time"
    assert Marker("x", 0.0, 1.0, 2.0).stamped


def test_rig_simulate_takes_the_sync_box_and_rig_record_keeps_its_own():
    from rig.cli import build_parser
    from rig.commands.record import sim_config_from_args

    parser = build_parser()
    args = parser.parse_args(["simulate", "--out", "x.mcap", "--no-triggers", "--sync-box", "events"])
    config = sim_config_from_args(args)
    assert config.sync.sync_box == "events" and not config.sync.enabled
    assert sim_config_from_args(parser.parse_args(["simulate", "--out", "x.mcap"])).sync.sync_box == "off"
    record = parser.parse_args(["record", "--rs", "sim", "--ev", "sim", "--out", "x.mcap", "--duration", "1",
                                "--sync-box"])
    assert record.sync_box is True and sim_config_from_args(record).sync.sync_box == "off"  # the real box


@pytest.mark.slow
def test_calibration_and_correction_give_one_session_the_same_clock(tmp_path):
    # No wire, a sync box, and a calibration clock from another recording: `rig correct` re-syncs the session.
    # It reads the session through calibration's loader, so the box's edges are markers there too (exact
    # pairs), not stray trigger edges that leave it the content's milliseconds.
    from calib.session_sync import session_clock
    from inference.dataset import true_calibration

    config = _rig("both", 23.0, 5)
    path = tmp_path / "boxed.mcap"
    simulate_session(path, config, SECONDS, truth_per_frame=0)
    data = cal.load_session_data(path)
    calibrated = cal.calibrate_sync(data)
    stale = dataclasses.replace(true_calibration(SimRig(config)), clock_offset_us=1e6)  # another recording's clock
    with SessionReader(path) as session:
        resynced, record = session_clock(session, stale)
    assert record["source"] == "session content (sync markers)"
    assert len(data.markers) == 2 and calibrated.method == SyncMethod.MARKERS
    t_event = np.linspace(data.markers[0].event_us, data.markers[-1].event_us, 9)  # the whole session
    own = calibrated.scale * t_event + calibrated.offset_us
    assert np.abs(resynced.event_time_to_rs_us(t_event) - own).max() < 1.0

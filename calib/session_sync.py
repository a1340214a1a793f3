"""The clock of one recording: its own trigger edges, else its content, else the calibration's.

Event cameras restart their clock when they start streaming, so a calibration session's offset
rarely holds for a later recording. `session_clock` re-syncs a session before it is corrected, from
the same loader and the same sync as `rig calibrate sync` (`read_session_data`, `calibrate_sync`),
so both give one session the same clock; only the session's ends are read.
"""

from __future__ import annotations

import dataclasses

from calib.calibrate import HEAD_FRAMES, SessionData, calibrate_sync, read_session_data
from calib.calibration import Calibration
from calib.errors import CalibrationError
from calib.time_sync import sync_from_host_clock

__all__ = ["END_FRAMES", "HOST_CLOCK_AGREES_US", "session_clock"]

HOST_CLOCK_AGREES_US = 20_000  # below this, the host clock is no evidence that the event clock restarted
END_FRAMES = 10  # a seekable session's trigger sync reads this many frames at each end: drift over the whole


def session_clock(session, calibration: Calibration) -> tuple[Calibration, dict]:
    """The calibration with this session's clock, and a record of where that clock came from.

    `session` is an open `SessionReader`. Its first frames and the events of the same seconds go
    through the calibration's own sync (with the calibration's homography): trigger edges when it has
    them (sync-box pulses set apart, as calibration sets them apart); without, only if the host clock
    both streams arrived on disagrees with the calibration's clock by more than 20 ms (a restarted
    clock), the content estimate (host clock, then frame changes against events pixel by pixel, good
    to a few ms). An imported capture has no common host clock and keeps the calibration's.
    """
    # Triggers and packet timing first: a trigger or host-clock answer needs no CD events kept. A seekable
    # session gives both its ends cheaply, so its drift is measured across the recording, not its head.
    from drivers.session.stream import SessionStream

    ends = SessionStream(session).seekable
    data = read_session_data(session, head_frames=END_FRAMES if ends else HEAD_FRAMES,
                             tail_frames=END_FRAMES if ends else 0, keep_cd=False)
    calibrated = {"source": "calibration", "scale": calibration.clock_scale, "offset_us": calibration.clock_offset_us}
    triggered = int((data.triggers["p"] == 1).sum()) >= 3
    if not triggered:
        host = sync_from_host_clock(data.frames, data.packet_host_us, data.packet_end_us)
        if host is None:
            return calibration, calibrated
        disagreement = abs(_off_by(calibration, 1.0, host.offset_us, data.packet_end_us[0]))
        if disagreement < HOST_CLOCK_AGREES_US:
            return calibration, {**calibrated, "host_clock_agrees_within_us": disagreement}
        data = read_session_data(session, head_frames=HEAD_FRAMES)  # the content sync needs the events
    return _own_clock(data, calibration, calibrated, triggered)


def _own_clock(data: SessionData, calibration: Calibration, calibrated: dict, triggered: bool,
               ) -> tuple[Calibration, dict]:
    try:
        sync = calibrate_sync(data, homography_event_to_rs=calibration.homography_event_to_rs)
    except CalibrationError as error:
        return calibration, {**calibrated, "note": f"this session's own sync failed: {error}"}
    first = float(data.triggers["t"].min()) if triggered else float(data.packet_end_us[0])
    own = {"source": "session triggers" if sync.method == "triggers" else f"session content ({sync.method})",
           "scale": sync.scale, "offset_us": sync.offset_us, "pairs": sync.pairs,
           "residual_rms_us": sync.residual_rms_us,
           "calibration_off_by_us": _off_by(calibration, sync.scale, sync.offset_us, first)}
    return dataclasses.replace(calibration, clock_scale=sync.scale, clock_offset_us=sync.offset_us), own


def _off_by(calibration: Calibration, scale: float, offset_us: float, t_event: float) -> float:
    """How far the calibration's clock is from (scale, offset) at event time `t_event`, in us."""
    return round(float(calibration.event_time_to_rs_us(t_event) - (scale * t_event + offset_us)), 3)

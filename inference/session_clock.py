"""The clock model for one session: its own trigger edges, else its content, else the calibration's.

Event cameras restart their clock when they start streaming, so a calibration session's offset
rarely holds for a later recording. `session_clock` re-syncs a session before it is corrected.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np

from calib.calibration import Calibration
from calib.errors import CalibrationError
from drivers.events import EVENT_DTYPE
from drivers.interface import decode_packets
from drivers.session.reader import SessionReader

__all__ = ["session_clock"]


def session_clock(session: SessionReader, calibration: Calibration) -> tuple[Calibration, dict]:
    """The calibration with this session's clock, and a record of where that clock came from.

    The session's first frames and the events of the same seconds go through the calibration's
    own sync (`calib.calibrate.calibrate_sync`, with the calibration's homography): trigger edges
    when it has them; without, only if the host clock both streams arrived on disagrees with the
    calibration's clock by more than 20 ms (a restarted clock), the content estimate (host clock,
    then frame changes against events pixel by pixel, good to a few ms). An imported capture has no
    common host clock and keeps the calibration's.
    """
    from calib.calibrate import calibrate_sync
    from calib.time_sync import sync_from_host_clock

    data = _session_head(session, calibration)
    calibrated = {"source": "calibration", "scale": calibration.clock_scale, "offset_us": calibration.clock_offset_us}

    def off_by(scale: float, offset: float, t_event: float) -> float:
        return round(float(calibration.event_time_to_rs_us(t_event) - (scale * t_event + offset)), 3)

    triggered = int((data.triggers["p"] == 1).sum()) >= 3
    if not triggered:
        host = sync_from_host_clock(data.frames, data.packet_host_us, data.packet_end_us)
        if host is None:
            return calibration, calibrated
        disagreement = abs(off_by(1.0, host.offset_us, data.packet_end_us[0]))
        if disagreement < 20_000:
            return calibration, {**calibrated, "host_clock_agrees_within_us": disagreement}
    try:
        sync = calibrate_sync(data, homography_event_to_rs=calibration.homography_event_to_rs)
    except CalibrationError as error:
        return calibration, {**calibrated, "note": f"this session's own sync failed: {error}"}
    first = float(data.triggers["t"].min()) if triggered else float(data.packet_end_us[0])
    own = {"source": "session triggers" if sync.method == "triggers" else f"session content ({sync.method})",
           "scale": sync.scale, "offset_us": sync.offset_us, "pairs": sync.pairs,
           "residual_rms_us": sync.residual_rms_us, "calibration_off_by_us": off_by(sync.scale, sync.offset_us, first)}
    return dataclasses.replace(calibration, clock_scale=sync.scale, clock_offset_us=sync.offset_us), own


def _session_head(session: SessionReader, calibration: Calibration, *, head_frames: int = 40,
                  max_packets: int = 4000):
    """The first `head_frames` frames, the events of the same seconds, and the trigger edges, as `SessionData`."""
    from calib.calibrate import SessionData
    from drivers.events import TRIGGER_DTYPE

    head = list(itertools.islice(session.frames(), head_frames))
    # An imported capture's "host" times are sensor times (rig import says so in its metadata): no common clock.
    host_clock = session.metadata().get("rig", {}).get("kind") != "imported"
    host_end = max((f.host_time_ns for f in head), default=0) + 200_000_000
    triggers, kept, packet_host, packet_end = [], [], [], []
    for k, d in enumerate(decode_packets(session.packets())):
        if len(d.triggers):
            triggers.append(d.triggers)
        if host_clock and 0 < d.packet.host_time_ns <= host_end and len(d.cd):
            kept.append(d.cd)
            packet_host.append(d.packet.host_time_ns / 1e3)
            packet_end.append(float(d.cd["t"].max()))
        past_head = host_clock and d.packet.host_time_ns > host_end
        if k >= max_packets or past_head or sum(int((t["p"] == 1).sum()) for t in triggers) >= 60:
            break
    cd = np.concatenate(kept) if kept else np.zeros(0, EVENT_DTYPE)
    return SessionData(session.path, head, cd[np.argsort(cd["t"], kind="stable")],
                       np.concatenate(triggers) if triggers else np.zeros(0, TRIGGER_DTYPE),
                       tuple(calibration.event_size), np.array(packet_host), np.array(packet_end))

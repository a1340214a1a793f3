"""Summaries of session files for `rig info`: topics, counts, duration, rates, drops, devices."""

from __future__ import annotations

import os

from drivers.interface import decode_packets
from drivers.session import messages
from drivers.session.header import SessionHeader
from drivers.session.reader import SessionReader

__all__ = ["CALIBRATION_ATTACHMENT", "summarize_in_progress", "summarize_session"]

CALIBRATION_ATTACHMENT = "calibration.json"


def summarize_in_progress(path: str | os.PathLike) -> dict:
    """What a session still being recorded holds so far: the messages of its complete chunks (read as
    `rig recover` reads a file without a summary), without decoding the events."""
    from drivers.session.recover import survey_session

    survey = survey_session(path)
    start, end = survey.start_ns, survey.end_ns
    duration = (end - start) / 1e9 if start is not None and end is not None and end > start else 0.0
    return {"file": str(path), "in_progress": True, "topics": dict(sorted(survey.messages.items())),
            "duration_s": duration, "chunks": survey.chunks_kept, "bytes": survey.bytes_total,
            "frames": survey.messages.get(messages.IMAGE_TOPIC, 0),
            "event_packets": survey.messages.get(messages.EVENTS_TOPIC, 0)}


def summarize_session(path: str | os.PathLike) -> dict:
    """Read a session once (events decoded to count them exactly) and return JSON-ready facts."""
    with SessionReader(path) as session:
        counts = session.topic_counts()
        start, end = session.time_range_ns()
        header = SessionHeader.read(session)
        events = triggers = 0
        geometry = None
        t_range = [None, None]
        for d in decode_packets(session.packets()):
            geometry = geometry or [d.packet.width, d.packet.height]
            events += len(d.cd)
            triggers += len(d.triggers)
            if len(d.cd):
                lo, hi = int(d.cd["t"][0]), int(d.cd["t"][-1])
                t_range = [lo if t_range[0] is None else min(t_range[0], lo), max(t_range[1] or hi, hi)]
        frame_size = None
        for frame in session.frames():
            frame_size = [frame.width, frame.height, frame.pixel_format]
            break
        checked = session.verify()  # the chunks of every other topic too, and each topic's total
        recording, recovered, finished = header.recording, header.recovered, header.finished
        duration = (end - start) / 1e9 if end > start else 0.0
        n_frames = counts.get("/rs/image", 0)
        return {
            "file": str(session.path),
            "topics": counts,
            "duration_s": duration,
            "frames": n_frames,
            "frame_rate_hz": n_frames / duration if duration > 0 else None,
            "frame_size": frame_size,
            "event_packets": counts.get("/events", 0),
            "events": events,
            "event_rate_ev_per_s": events / duration if duration > 0 else None,
            "event_geometry": geometry,
            "event_time_us": t_range,
            "triggers": triggers,
            "drops": {"frames": recording.get("frames", {}).get("dropped"),
                      "event_packets": recording.get("events", {}).get("dropped")} if finished else None,
            "gaps": {name: recording.get(name, {}).get("gaps", []) for name in ("frames", "events")}
            if finished else None,
            # Complete: the recording finished, and no `rig recover` since found anything damaged.
            "complete": finished and recovered.get("complete", True),
            "recovered": recovered or None,
            "devices": header.devices,
            "software": header.software_version,
            "calibration": CALIBRATION_ATTACHMENT in session.attachment_names(),
            "truth": header.truth is not None or counts.get(messages.TRUTH_IMAGE_TOPIC, 0) > 0,
            "correction": header.correction,  # set in the output of `rig correct`
            "chunks": checked,
        }

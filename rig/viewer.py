"""A session as a rerun recording: RS frames, event frames, trigger edges and truth on time lines.

Every item is placed on the `host_time` timeline (the one clock all topics share) and on its own
sensor clock: `rs_time` for frames and truth (RS camera clock), `event_time` for events and
triggers (event camera clock). Event frames accumulate `window_us` of events: ON red, OFF blue.
The recording carries a blueprint (`blueprint`): RS frames, event frames and GS frames side by side,
the event rate and trigger edges below, all on `host_time`.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from drivers.events import event_image
from drivers.interface import decode_packets
from drivers.session import messages
from drivers.session.reader import SessionReader
from rig.viewer_target import ViewerTarget, viewer_target

__all__ = ["blueprint", "session_to_rerun"]


def _to_u8(image: np.ndarray, bit_depth: int) -> np.ndarray:
    return image if image.dtype == np.uint8 else (image >> max(bit_depth - 8, 0)).astype(np.uint8)


def blueprint(*, corrected: bool, truth: bool):
    """The viewer layout: RS | events | GS (corrected and/or truth) in a row, rates below, one timeline.

    `host_time` is the clock every topic shares, so the views move together as the timeline plays.
    """
    import rerun.blueprint as rrb

    images = [rrb.Spatial2DView(origin="rs", name="RS input"),
              rrb.Spatial2DView(origin="events", contents="events/frame", name="events (ON red, OFF blue)")]
    if corrected:
        images.append(rrb.Spatial2DView(origin="gs", name="GS corrected"))
    if truth:
        images.append(rrb.Spatial2DView(origin="truth", name="GS truth"))
    plots = rrb.Horizontal(rrb.TimeSeriesView(origin="events/rate", name="event rate (Mev/s)"),
                           rrb.TimeSeriesView(origin="triggers", name="trigger edges"))
    return rrb.Blueprint(rrb.Vertical(rrb.Horizontal(*images), plots, row_shares=[3, 1]),
                         rrb.TimePanel(timeline="host_time", state="expanded"),
                         rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"))


def session_to_rerun(session_path: str | os.PathLike, target: str | os.PathLike | ViewerTarget, *,
                     window_us: int = 5000, corrected: str | os.PathLike | None = None) -> int:
    """Log a session to rerun: to an .rrd file (a path) or a viewer (`rig.viewer_target`). Returns the number
    of items logged.

    `corrected`: the corrected.mcap `rig correct` wrote for this session; its GS frames join the timelines.
    """
    import rerun as rr

    if not isinstance(target, ViewerTarget):
        target = viewer_target(rrd=target)
    session_path = Path(session_path)
    rec = rr.RecordingStream("hybrid_rig", recording_id=session_path.stem)
    with SessionReader(session_path) as session:
        has_truth = bool(session.topic_counts().get(messages.TRUTH_IMAGE_TOPIC))
    layout = blueprint(corrected=corrected is not None, truth=has_truth)
    target.attach(rec, layout)
    logged = 0

    def at(host_ns: int, clock: str, sensor_ns: int) -> None:
        rec.reset_time()  # each item carries only its own clocks
        rec.set_time("host_time", timestamp=np.datetime64(int(host_ns), "ns"))
        rec.set_time(clock, timestamp=np.datetime64(int(sensor_ns), "ns"))

    with SessionReader(session_path) as session:
        clocks = []  # (exposure start, host time) of each frame: puts the truth on host_time too
        for frame in session.frames():
            at(frame.host_time_ns, "rs_time", frame.exposure_start_ns)
            rec.log("rs/image", rr.Image(_to_u8(frame.image, frame.bit_depth)))  # Bayer shown as its mosaic
            clocks.append((frame.exposure_start_ns, frame.host_time_ns))
            logged += 1
        starts = np.array([c[0] for c in clocks], np.int64)
        for t_ns, image in session.truth_images():
            k = max(int(np.searchsorted(starts, t_ns, side="right")) - 1, 0) if len(starts) else None
            if k is None:
                rec.reset_time()
                rec.set_time("rs_time", timestamp=np.datetime64(int(t_ns), "ns"))
            else:  # the frame's own host/RS pairing: the truth shows beside the frame it belongs to
                at(clocks[k][1] + (t_ns - clocks[k][0]), "rs_time", t_ns)
            # Linear, like the RS counts beside it.
            rec.log("truth/gs_image", rr.Image(np.rint(np.clip(image, 0, 1) * 255).astype(np.uint8)))
            logged += 1
        pending, window_end, last_host = [], None, 0
        for d in decode_packets(session.packets()):
            last_host = d.packet.host_time_ns
            for tr in d.triggers:
                at(d.packet.host_time_ns, "event_time", int(tr["t"]) * 1000)
                rec.log(f"triggers/channel_{int(tr['id'])}", rr.Scalars([float(tr["p"])]))
                logged += 1
            cd = d.cd
            while len(cd):
                if window_end is None:
                    window_end = int(cd["t"][0]) + window_us
                cut = int(np.searchsorted(cd["t"], window_end))
                pending.append(cd[:cut])
                cd = cd[cut:]
                if len(cd):
                    events = np.concatenate(pending)
                    at(last_host, "event_time", window_end * 1000)
                    rec.log("events/frame", rr.Image(event_image(events, d.packet.width, d.packet.height)))
                    rec.log("events/rate", rr.Scalars([len(events) / window_us]))  # Mev/s
                    logged += 1
                    pending, window_end = [], window_end + window_us
    if corrected is not None:
        with SessionReader(corrected) as output:
            for host_ns, t_ns, image in output.gs_images():
                at(host_ns, "rs_time", t_ns)
                rec.log("gs/image", rr.Image(image))
                logged += 1
    target.finish(rec)
    return logged

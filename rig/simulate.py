"""Record a fully simulated session: the sim rig's two backends plus its ground truth."""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Iterator

import numpy as np

from drivers.session.writer import DEFAULT_CHUNK_BYTES, SessionWriter
from drivers.sim import SimConfig, SimEventSource, SimFrameSource, SimRig
from rig.recorder import RecordingResult, record

__all__ = ["device_metadata", "simulate_session"]


def device_metadata(frames, events) -> dict:
    """The `devices` metadata record of a session, from the backends' DeviceInfo."""
    out = {}
    for role, source in (("rs", frames), ("events", events)):
        if source is not None:
            info = source.info
            out[role] = {"model": info.model, "serial": info.serial, "firmware": info.firmware,
                         "width": info.width, "height": info.height, "backend": info.backend, "live": info.live,
                         **({"encoding": info.encoding.value} if info.encoding else {}), **info.extra}
    return out


def truth_images(rig: SimRig, duration_s: float, per_frame: int) -> Iterator[tuple[np.ndarray, int, int]]:
    """GS truth at `per_frame` evenly spaced times across each frame's readout window."""
    rs = rig.config.rs
    window_ns = (rs.height - 1) * rs.line_time_ns + rs.exposure_ns
    for k in range(rig.frame_count(duration_s)):
        tau0 = float(rig.frame_start_tau(k))
        for j in range(per_frame):
            frac = 0.5 if per_frame == 1 else j / (per_frame - 1)
            tau = tau0 + frac * window_ns * 1e-9
            yield rig.scene.render(tau), rig.config.clock.rs_ns(tau), rig.config.clock.host_ns(tau)


def simulate_session(out: str | os.PathLike, config: SimConfig, duration_s: float, *, compression: str = "zstd",
                     chunk_bytes: int = DEFAULT_CHUNK_BYTES, truth_per_frame: int = 1,
                     stop: threading.Event | None = None,
                     progress: Callable[[str], None] | None = None,
                     view: Callable[[object], None] | None = None) -> RecordingResult:
    """Simulate `duration_s` of the rig into a session file at `out`; `view`: as `rig.recorder.record`'s."""
    rig = SimRig(config)
    frames, events = SimFrameSource(rig, duration_s), SimEventSource(rig, duration_s)
    writer = SessionWriter(out, compression=compression, chunk_bytes=chunk_bytes)
    writer.add_metadata("rig", {"kind": "simulated", "config": config.to_dict()})
    writer.add_metadata("devices", device_metadata(frames, events))
    writer.add_metadata("truth", {"note": "ground truth of a simulated rig", **rig.truth(),
                                  "sim_config": config.to_dict(), "truth_per_frame": truth_per_frame})
    truth = truth_images(rig, duration_s, truth_per_frame) if truth_per_frame > 0 else None
    # The sync box's markers, on the topic and clocks the recorder stores them with (/sync/markers:
    # host time of the command, the RS camera's stamp where it gives one); their edges are in the events.
    for marker in rig.sync_box_markers(duration_s):
        writer.write_marker(marker["label"], marker["host_time_ns"], marker["rs_time_ns"])
    with frames, events:
        return record(writer, frames, events, truth=truth, stop=stop, progress=progress, view=view)

"""Record a fully simulated session: the sim rig's two backends plus its ground truth."""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Iterator

import numpy as np

from drivers.session.header import SessionHeader
from drivers.session.writer import DEFAULT_CHUNK_BYTES, SessionWriter
from drivers.sim import SimConfig, SimEventSource, SimFrameSource, SimRig
from rig.recorder import RecordingResult, record

__all__ = ["simulate_session", "simulated_truth", "truth_images"]


def simulated_truth(rig: SimRig, truth_per_frame: int) -> dict:
    """The `truth` record of a simulated session (`drivers.session.header`)."""
    return {"note": "ground truth of a simulated rig", **rig.truth(), "sim_config": rig.config.to_dict(),
            "truth_per_frame": truth_per_frame}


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
    SessionHeader.of_sources({"kind": "simulated", "config": config.to_dict()}, frames, events,
                             truth=simulated_truth(rig, truth_per_frame)).write(writer)
    truth = truth_images(rig, duration_s, truth_per_frame) if truth_per_frame > 0 else None
    # The sync box's markers, on the topic and clocks the recorder stores them with (/sync/markers:
    # host time of the command, the RS camera's stamp where it gives one); their edges are in the events.
    for marker in rig.sync_box_markers(duration_s):
        writer.write_marker(marker["label"], marker["host_time_ns"], marker["rs_time_ns"])
    with frames, events:
        return record(writer, frames, events, truth=truth, stop=stop, progress=progress, view=view)

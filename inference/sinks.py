"""Where corrected frames go: one small protocol, one class per output, and a registry by name.

    sinks = open_sinks(("png", "mp4"), out_dir, SinkContext(fps=30.0, provenance=plan.provenance()))
    for result in results: for sink in sinks: sink.add(result)
    paths = {sink.kind: sink.close() for sink in sinks}

Each sink opens its file on the first frame it is given, so a run refused before that writes
nothing. The MCAP uses the ROS 2 profile like our sessions (sensor_msgs/msg/Image, header.stamp =
target time on the RS clock); the rerun recording puts RS input, window events and GS output on one
`rs_time` timeline. A new output format is one class here with a `kind`, added to `SINKS`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from drivers.events import event_image
from drivers.session import messages
from inference.windows import Corrected

__all__ = ["OUTPUT_KINDS", "SINKS", "Sink", "SinkContext", "gs_png_path", "open_sinks"]


@dataclass(frozen=True)
class SinkContext:
    fps: float = 30.0  # of the MP4
    provenance: dict = field(default_factory=dict)  # what made this output: the MCAP's `correction` record
    name: str = "correction"  # the rerun recording's id


class Sink(Protocol):
    kind: str

    def add(self, result: Corrected) -> None: ...

    def close(self) -> Path | None:
        """Finish the file; its path (None when nothing was written)."""
        ...


def gs_png_path(frames_dir: Path, index: int, k: int) -> Path:
    """Where the k-th GS frame of RS frame `index` goes (and where a resumed run reads it back)."""
    return frames_dir / f"frame{index:06d}_gs{k:02d}.png"


def _bgr(image: np.ndarray) -> np.ndarray:
    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2BGR)


class PngSink:
    kind = "png"

    def __init__(self, out_dir: Path, context: SinkContext) -> None:
        self.path = out_dir / "frames"
        self._opened = False

    def add(self, result: Corrected) -> None:
        self.path.mkdir(parents=True, exist_ok=True)
        self._opened = True
        for k, image in enumerate(result.gs):
            cv2.imwrite(str(gs_png_path(self.path, result.window.index, k)), _bgr(image))

    def close(self) -> Path | None:
        return self.path if self._opened else None


class Mp4Sink:
    kind = "mp4"

    def __init__(self, out_dir: Path, context: SinkContext) -> None:
        self.path, self._fps, self._video = out_dir / "gs.mp4", context.fps, None

    def add(self, result: Corrected) -> None:
        if self._video is None:
            self._video = self._encoder()
        for image in result.gs:
            self._video.write(image)

    def _encoder(self):
        """The one place the MP4 encoder is chosen (H.264 through PyAV: browsers and players play it)."""
        from inference.video import VideoWriter

        self.path.parent.mkdir(parents=True, exist_ok=True)
        return VideoWriter(self.path, fps=self._fps)

    def close(self) -> Path | None:
        if self._video is None:
            return None
        self._video.close()
        return self.path


class McapSink:
    kind = "mcap"

    def __init__(self, out_dir: Path, context: SinkContext) -> None:
        self.path, self._provenance = out_dir / "corrected.mcap", context.provenance
        self._file = self._writer = self._schema = None

    def add(self, result: Corrected) -> None:
        if self._writer is None:
            from mcap.writer import CompressionType
            from mcap_ros2.writer import Writer

            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
            self._writer = Writer(self._file, compression=CompressionType.ZSTD)
            self._schema = self._writer.register_msgdef(messages.IMAGE_TYPE, messages.MSGDEFS[messages.IMAGE_TYPE])
            self._writer.add_metadata("correction", {k: json.dumps(v) for k, v in self._provenance.items()})
        window = result.window
        encoding = "mono8" if result.gs[0].ndim == 2 else "rgb8"
        for t, image in zip(window.targets_us, result.gs, strict=True):
            log_ns = int((window.host_time_ns or round(window.timing.t0_us * 1000)) + (t - window.timing.t0_us) * 1000)
            msg = messages.image_message(image, encoding, int(round(t * 1000)), "gs")
            self._writer.write_message(messages.GS_IMAGE_TOPIC, self._schema, msg, log_time=log_ns,
                                       publish_time=log_ns)

    def close(self) -> Path | None:
        if self._writer is None:
            return None
        self._writer.finish()
        self._file.close()
        return self.path


class RerunSink:
    kind = "rerun"

    def __init__(self, out_dir: Path, context: SinkContext) -> None:
        self.path, self._name, self._recording = out_dir / "correction.rrd", context.name, None

    def add(self, result: Corrected) -> None:
        import rerun as rr

        if self._recording is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._recording = rr.RecordingStream("hybrid_rig_correct", recording_id=self._name)
            self._recording.save(str(self.path))
        rec, window = self._recording, result.window
        rs, events = window.rs, window.events
        rec.set_time("rs_time", timestamp=np.datetime64(int(round(window.timing.t0_us * 1000)), "ns"))
        rec.log("rs/image", rr.Image(rs))
        inside = events[(events["x"] < rs.shape[1]) & (events["y"] < rs.shape[0])]
        rec.log("rs/events", rr.Image(event_image(inside, rs.shape[1], rs.shape[0])))
        for t, image in zip(window.targets_us, result.gs, strict=True):
            rec.set_time("rs_time", timestamp=np.datetime64(int(round(t * 1000)), "ns"))
            rec.log("gs/image", rr.Image(image))

    def close(self) -> Path | None:
        if self._recording is None:
            return None
        self._recording.flush()
        self._recording.disconnect()
        return self.path


SINKS: dict[str, type] = {sink.kind: sink for sink in (PngSink, Mp4Sink, McapSink, RerunSink)}
OUTPUT_KINDS = tuple(SINKS)


def open_sinks(kinds, out_dir: str | Path, context: SinkContext) -> list[Sink]:
    """One sink per kind (files open on the first frame).

    Raises:
        ValueError: an unknown kind (the message lists the known ones).
    """
    unknown = sorted(set(kinds) - set(SINKS))
    if unknown:
        raise ValueError(f"unknown outputs {unknown}; choose from {', '.join(OUTPUT_KINDS)}")
    return [SINKS[kind](Path(out_dir), context) for kind in kinds]

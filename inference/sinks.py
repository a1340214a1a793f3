"""Where corrected frames go: one small protocol, one class per output, and a registry by name.

    sinks = open_sinks(("png", "mp4"), out_dir, SinkContext(fps=30.0, provenance=plan.provenance()))
    for result in results: for sink in sinks: sink.add(result)
    paths = {sink.kind: sink.close() for sink in sinks}

Each sink opens its file on the first frame it is given, so a run refused before that writes
nothing. The MCAP uses the ROS 2 profile like our sessions (sensor_msgs/msg/Image, header.stamp =
target time on the RS clock); the rerun recording puts RS input, window events and GS output on one
`rs_time` timeline. A new output format is one `_FileSink` subclass here with a `kind`, added to `SINKS`.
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


class _FileSink:
    """A sink whose file opens on its first frame (so a refused run leaves nothing behind)."""

    kind = ""
    filename = ""  # in the output folder

    def __init__(self, out_dir: Path, context: SinkContext) -> None:
        self.path, self.context, self._handle = out_dir / self.filename, context, None

    def add(self, result: Corrected) -> None:
        if self._handle is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._handle = self._open(result)
        self._write(self._handle, result)

    def close(self) -> Path | None:
        if self._handle is None:
            return None
        self._finish(self._handle)
        self._handle = None
        return self.path

    def _open(self, first: Corrected):
        raise NotImplementedError

    def _write(self, handle, result: Corrected) -> None:
        raise NotImplementedError

    def _finish(self, handle) -> None:
        pass


class PngSink(_FileSink):
    kind = "png"
    filename = "frames"

    def _open(self, first: Corrected) -> Path:
        self.path.mkdir(exist_ok=True)
        return self.path

    def _write(self, folder: Path, result: Corrected) -> None:
        for k, image in enumerate(result.gs):
            cv2.imwrite(str(gs_png_path(folder, result.window.index, k)), _bgr(image))


class Mp4Sink(_FileSink):
    kind = "mp4"
    filename = "gs.mp4"

    def _open(self, first: Corrected):
        """The one place the MP4 encoder is chosen (H.264 through PyAV: browsers and players play it)."""
        from inference.video import VideoWriter

        return VideoWriter(self.path, fps=self.context.fps)

    def _write(self, video, result: Corrected) -> None:
        for image in result.gs:
            video.write(image)

    def _finish(self, video) -> None:
        video.close()


class McapSink(_FileSink):
    kind = "mcap"
    filename = "corrected.mcap"

    def _open(self, first: Corrected):
        from mcap.writer import CompressionType
        from mcap_ros2.writer import Writer

        file = open(self.path, "wb")  # noqa: SIM115 - closed in _finish()
        writer = Writer(file, compression=CompressionType.ZSTD)
        schema = writer.register_msgdef(messages.IMAGE_TYPE, messages.MSGDEFS[messages.IMAGE_TYPE])
        writer.add_metadata("correction", {k: json.dumps(v) for k, v in self.context.provenance.items()})
        return file, writer, schema

    def _write(self, handle, result: Corrected) -> None:
        _, writer, schema = handle
        window = result.window
        encoding = "mono8" if result.gs[0].ndim == 2 else "rgb8"
        for t, image in zip(window.targets_us, result.gs, strict=True):
            log_ns = int((window.host_time_ns or round(window.timing.t0_us * 1000)) + (t - window.timing.t0_us) * 1000)
            msg = messages.image_message(image, encoding, int(round(t * 1000)), "gs")
            writer.write_message(messages.GS_IMAGE_TOPIC, schema, msg, log_time=log_ns, publish_time=log_ns)

    def _finish(self, handle) -> None:
        file, writer, _ = handle
        writer.finish()
        file.close()


class RerunSink(_FileSink):
    kind = "rerun"
    filename = "correction.rrd"

    def _open(self, first: Corrected):
        import rerun as rr

        recording = rr.RecordingStream("hybrid_rig_correct", recording_id=self.context.name)
        recording.save(str(self.path))
        return recording

    def _write(self, rec, result: Corrected) -> None:
        import rerun as rr

        window = result.window
        rs, events = window.rs, window.events
        rec.set_time("rs_time", timestamp=np.datetime64(int(round(window.timing.t0_us * 1000)), "ns"))
        rec.log("rs/image", rr.Image(rs))
        inside = events[(events["x"] < rs.shape[1]) & (events["y"] < rs.shape[0])]
        rec.log("rs/events", rr.Image(event_image(inside, rs.shape[1], rs.shape[0])))
        for t, image in zip(window.targets_us, result.gs, strict=True):
            rec.set_time("rs_time", timestamp=np.datetime64(int(round(t * 1000)), "ns"))
            rec.log("gs/image", rr.Image(image))

    def _finish(self, rec) -> None:
        rec.flush()
        rec.disconnect()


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

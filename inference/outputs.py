"""What `rig correct` writes: a PNG sequence, an MP4 of the GS video, an MCAP with /gs/image, a rerun file.

Each output opens on the first corrected frame, so a run refused before that writes nothing.
The MCAP uses the ROS 2 profile like our sessions (sensor_msgs/msg/Image, header.stamp = target
time on the RS clock); the rerun recording puts RS input, window events and GS output on one
`rs_time` timeline.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from drivers.events import event_image
from drivers.interface import RSFrame
from drivers.session import messages
from inference.video import VideoWriter

__all__ = ["OUTPUT_KINDS", "CorrectionOutputs"]

OUTPUT_KINDS = ("png", "mp4", "mcap", "rerun")


def _bgr(image: np.ndarray) -> np.ndarray:
    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2BGR)


class CorrectionOutputs:
    def __init__(self, out_dir: Path, kinds: tuple[str, ...] = OUTPUT_KINDS, *, fps: float = 30.0,
                 provenance: dict | None = None) -> None:
        unknown = set(kinds) - set(OUTPUT_KINDS)
        if unknown:
            raise ValueError(f"unknown outputs {sorted(unknown)}; choose from {', '.join(OUTPUT_KINDS)}")
        self.out_dir, self.kinds, self.fps = Path(out_dir), kinds, fps
        self.provenance = provenance or {}  # what made this output: goes into the MCAP as the `correction` record
        self.paths: dict[str, Path] = {}
        self._video = self._mcap = self._mcap_file = self._rerun = None
        self._schema = None

    def _open(self, shape: tuple[int, ...]) -> None:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        if "png" in self.kinds:
            self.paths["png"] = self.out_dir / "frames"
            self.paths["png"].mkdir(exist_ok=True)
        if "mp4" in self.kinds:
            path = self.out_dir / "gs.mp4"
            self._video = VideoWriter(path, fps=self.fps)  # H.264: browsers and players play it
            self.paths["mp4"] = path
        if "mcap" in self.kinds:
            from mcap.writer import CompressionType
            from mcap_ros2.writer import Writer

            path = self.out_dir / "corrected.mcap"
            self._mcap_file = open(path, "wb")  # noqa: SIM115 - closed in close()
            self._mcap = Writer(self._mcap_file, compression=CompressionType.ZSTD)
            self._schema = self._mcap.register_msgdef(messages.IMAGE_TYPE, messages.MSGDEFS[messages.IMAGE_TYPE])
            self._mcap.add_metadata("correction", {k: json.dumps(v) for k, v in self.provenance.items()})
            self.paths["mcap"] = path
        if "rerun" in self.kinds:
            import rerun as rr

            path = self.out_dir / "correction.rrd"
            self._rerun = rr.RecordingStream("hybrid_rig_correct", recording_id=self.out_dir.name)
            self._rerun.save(str(path))
            self.paths["rerun"] = path

    def add(self, index: int, frame: RSFrame, rs: np.ndarray, events: np.ndarray, t0_us: float,
            targets_us: list[float], gs: list[np.ndarray]) -> None:
        """One RS frame's results: its input (uint8), window events (RS pixels), GS frames at targets."""
        if not self.paths:
            self._open(gs[0].shape)
        if "png" in self.paths:
            for k, image in enumerate(gs):
                cv2.imwrite(str(self.paths["png"] / f"frame{index:06d}_gs{k:02d}.png"), _bgr(image))
        if self._video is not None:
            for image in gs:
                self._video.write(image)
        if self._mcap is not None:
            encoding = "mono8" if gs[0].ndim == 2 else "rgb8"
            for t, image in zip(targets_us, gs, strict=True):
                log_ns = int((frame.host_time_ns or frame.exposure_start_ns) + (t - t0_us) * 1000)
                msg = messages.image_message(image, encoding, int(round(t * 1000)), "gs")
                self._mcap.write_message(messages.GS_IMAGE_TOPIC, self._schema, msg, log_time=log_ns,
                                         publish_time=log_ns)
        if self._rerun is not None:
            import rerun as rr

            rec = self._rerun
            rec.set_time("rs_time", timestamp=np.datetime64(int(round(t0_us * 1000)), "ns"))
            rec.log("rs/image", rr.Image(rs))
            rec.log("rs/events", rr.Image(event_image(events[(events["x"] < rs.shape[1]) & (events["y"] < rs.shape[0])],
                                                      rs.shape[1], rs.shape[0])))
            for t, image in zip(targets_us, gs, strict=True):
                rec.set_time("rs_time", timestamp=np.datetime64(int(round(t * 1000)), "ns"))
                rec.log("gs/image", rr.Image(image))

    def close(self) -> dict[str, Path]:
        if self._video is not None:
            self._video.close()
        if self._mcap is not None:
            self._mcap.finish()
            self._mcap_file.close()
        if self._rerun is not None:
            self._rerun.flush()
            self._rerun.disconnect()
        self._video = self._mcap = self._rerun = None
        return dict(self.paths)

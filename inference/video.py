"""H.264 MP4 video from uint8 frames, through PyAV (its wheel carries FFmpeg and libx264).

Browsers and common players play H.264 in yuv420p, which needs even frame sizes: odd sizes are
padded by one edge-replicated row or column. Mono frames are written as grey colour frames.

    with VideoWriter("out.mp4", fps=30) as video:
        for frame in frames:        # HxW or HxWx3 RGB uint8, all the same size
            video.write(frame)
"""

from __future__ import annotations

import os
from fractions import Fraction
from pathlib import Path

import numpy as np

from drivers.errors import RigError

__all__ = ["VideoWriter"]


class VideoWriter:
    """An H.264 (yuv420p) MP4 writer; the file opens on the first frame, so no frame means no file."""

    def __init__(self, path: str | os.PathLike, *, fps: float = 30.0, crf: int = 20, preset: str = "veryfast") -> None:
        if not fps > 0:
            raise ValueError(f"VideoWriter: fps must be positive, not {fps}")
        self.path, self.fps, self.crf, self.preset = Path(path), fps, crf, preset
        self.frames = 0
        self._container = self._stream = None
        self._shape: tuple[int, int] | None = None

    def _open(self, height: int, width: int) -> None:
        import av

        try:
            self._container = av.open(str(self.path), mode="w")
        except OSError as error:
            raise RigError(f"{self.path}: cannot write the video here ({error.strerror or error})") from None
        # A rational rate keeps the timestamps exact for rates like 29.97.
        self._stream = self._container.add_stream("libx264", rate=Fraction(self.fps).limit_denominator(1001))
        self._stream.width, self._stream.height = width + width % 2, height + height % 2
        self._stream.pix_fmt = "yuv420p"
        self._stream.options = {"crf": str(self.crf), "preset": self.preset}
        self._container.metadata["comment"] = "hybrid-rig"
        self._shape = (height, width)

    def write(self, frame: np.ndarray) -> None:
        """One HxW (mono) or HxWx3 (RGB) uint8 frame; every frame must have the first one's size."""
        import av

        if frame.dtype != np.uint8 or frame.ndim not in (2, 3) or (frame.ndim == 3 and frame.shape[2] != 3):
            raise ValueError(f"VideoWriter: frames must be HxW or HxWx3 uint8, not {frame.shape} {frame.dtype}")
        if self._container is None:
            self._open(*frame.shape[:2])
        if frame.shape[:2] != self._shape:
            raise ValueError(f"VideoWriter: frame of {frame.shape[1]}x{frame.shape[0]} in a "
                             f"{self._shape[1]}x{self._shape[0]} video")
        rgb = np.repeat(frame[..., None], 3, axis=2) if frame.ndim == 2 else frame
        pad = ((0, self._stream.height - rgb.shape[0]), (0, self._stream.width - rgb.shape[1]), (0, 0))
        if any(p[1] for p in pad):
            rgb = np.pad(rgb, pad, mode="edge")
        self._mux(av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24"))
        self.frames += 1

    def _mux(self, picture) -> None:
        """Encode one picture (None: flush) into the file; FFmpeg opens the file lazily, so errors come here."""
        try:
            for packet in self._stream.encode(picture):
                self._container.mux(packet)
        except OSError as error:
            raise RigError(f"{self.path}: cannot write the video ({error.strerror or error})") from None

    def close(self) -> Path | None:
        """Flush the encoder and finish the file; returns its path, or None when no frame came."""
        if self._container is None:
            return None
        try:
            self._mux(None)
            self._container.close()
        except OSError as error:
            raise RigError(f"{self.path}: cannot write the video ({error.strerror or error})") from None
        finally:
            self._container = self._stream = None
        return self.path

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

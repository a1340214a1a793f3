"""The simulated rolling-shutter camera: rows exposed one after another, blur, noise, bit depth.

Row r (in readout order) is exposed over [t0 + r * line_time, t0 + r * line_time + exposure].
Each row is rendered from the scene at its own times (several sub-samples across its exposure,
which is the motion blur), never approximated by warping a global-shutter image.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drivers.interface import LUMA_WEIGHTS, ReadoutDirection
from drivers.sim.scene import Scene

__all__ = ["RSCameraConfig", "render_rs_image", "to_sensor_counts"]

PIXEL_FORMATS = ("mono8", "mono16", "rgb8", "bayer_rggb8")


@dataclass(frozen=True)
class RSCameraConfig:
    """Rolling-shutter camera settings (times in ns).

    Attributes:
        width, height: image size in pixels.
        fps: frame rate.
        line_time_ns: delay between the exposure starts of consecutive rows.
        exposure_ns: exposure of each row.
        readout: top-to-bottom (default) or bottom-to-top.
        pixel_format: "mono8", "mono16" (12 significant bits), "rgb8" or "bayer_rggb8".
        read_noise_dn: read noise standard deviation in output counts.
        full_well_e: electrons at full scale (sets the shot noise); 0 disables shot noise.
        blur_samples: sub-samples per row across the exposure; 0 picks enough for < 0.5 px steps.
    """

    width: int = 640
    height: int = 360
    fps: float = 20.0
    line_time_ns: int = 40_000
    exposure_ns: int = 2_000_000
    readout: ReadoutDirection = ReadoutDirection.TOP_TO_BOTTOM
    pixel_format: str = "mono8"
    read_noise_dn: float = 0.8
    full_well_e: float = 10_000.0
    blur_samples: int = 0

    def __post_init__(self) -> None:
        if self.pixel_format not in PIXEL_FORMATS:
            raise ValueError(f"RSCameraConfig: pixel_format must be one of {PIXEL_FORMATS}, not {self.pixel_format!r}")
        readout_ns = (self.height - 1) * self.line_time_ns + self.exposure_ns
        if readout_ns > 1e9 / self.fps:
            raise ValueError(f"RSCameraConfig: readout plus exposure ({readout_ns / 1e6:.2f} ms) exceeds the frame "
                             f"period ({1e3 / self.fps:.2f} ms)")

    @property
    def bit_depth(self) -> int:
        return 12 if self.pixel_format == "mono16" else 8

    @property
    def frame_period_ns(self) -> int:
        return round(1e9 / self.fps)

    def row_offsets_ns(self) -> np.ndarray:
        """(H,) exposure start of each image row relative to the frame's first row read out."""
        order = np.arange(self.height, dtype=np.int64)
        if self.readout is ReadoutDirection.BOTTOM_TO_TOP:
            order = order[::-1]
        return order * self.line_time_ns


def render_rs_image(scene: Scene, config: RSCameraConfig, t0_s: float) -> np.ndarray:
    """Noise-free RS image (float32 linear intensity, (H, W[, 3])) for a frame whose first row starts at t0_s."""
    rows = t0_s + config.row_offsets_ns() * 1e-9
    exposure = config.exposure_ns * 1e-9
    samples = config.blur_samples or max(1, min(32, math.ceil(scene.max_speed() * exposure / 0.5)))
    # rows.min(): read bottom-to-top, the first image row is the last one exposed.
    if not config.blur_samples and len(scene.discontinuities(rows.min(), rows.max() + exposure)):
        samples = max(samples, 32)  # a blink inside an exposure: integrate it finely, it makes the bands
    acc = None
    for k in range(samples):
        img = scene.render_rows(rows + (k + 0.5) / samples * exposure)
        acc = img if acc is None else acc + img
    return acc / np.float32(samples)


def to_sensor_counts(image: np.ndarray, config: RSCameraConfig, rng: np.random.Generator) -> np.ndarray:
    """Add shot and read noise and quantise to the pixel format (uint8, or uint16 with 12 bits)."""
    full = (1 << config.bit_depth) - 1
    if config.pixel_format in ("rgb8", "bayer_rggb8") and image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    if config.pixel_format in ("mono8", "mono16") and image.ndim == 3:
        image = image @ LUMA_WEIGHTS
    signal = np.clip(image, 0, 1)
    if config.full_well_e > 0:
        electrons = signal * config.full_well_e
        signal = (electrons + rng.standard_normal(signal.shape, np.float32) * np.sqrt(electrons)) / config.full_well_e
    counts = signal * full + rng.standard_normal(signal.shape, np.float32) * config.read_noise_dn
    counts = np.clip(np.rint(counts), 0, full)
    if config.pixel_format == "bayer_rggb8":
        mosaic = np.empty(counts.shape[:2], counts.dtype)
        mosaic[0::2, 0::2] = counts[0::2, 0::2, 0]
        mosaic[0::2, 1::2] = counts[0::2, 1::2, 1]
        mosaic[1::2, 0::2] = counts[1::2, 0::2, 1]
        mosaic[1::2, 1::2] = counts[1::2, 1::2, 2]
        counts = mosaic
    return counts.astype(np.uint16 if config.bit_depth > 8 else np.uint8)
